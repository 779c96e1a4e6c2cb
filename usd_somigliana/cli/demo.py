"""``usdsomigliana demo``: write, bind and deform the built-in demo scene."""

from __future__ import annotations

import os
import sys

from .. import schema_plugin_path
from ..demo import run_demo
from ..util.text import size_text
from .common import progress, say
from .options import PROG


def add_parser(sub, common) -> None:
    """The ``demo`` subcommand's options."""
    p = sub.add_parser(
        "demo", parents=[common], help="write, bind and deform the built-in demo scene",
        description="Write the built-in demo scene (a limb in a cage that bends and twists "
                    "over 48 frames) to OUTDIR/scene.usda, bind it (bind.usdc) and deform "
                    "it (deformed.usdc).")
    p.add_argument("outdir", metavar="OUTDIR", nargs="?", default="somigliana_demo",
                   help="folder to write into (default: ./somigliana_demo)")
    p.set_defaults(func=run)


def run(args) -> int:

    result = run_demo(args.outdir, progress=progress())
    def rel(path) -> str:
        """The path relative to the working folder when it lies under it, else absolute."""
        path = os.path.abspath(path)
        inside = os.path.commonpath([path, os.getcwd()]) == os.getcwd()
        return os.path.relpath(path) if inside else path

    print(f"wrote the usd_somigliana demo in {args.outdir}:")
    described = [
        (result.scene, f"the input: a limb and its cage, animated over {result.n_frames} frames"),
        (result.bind, "the binding (sublayers scene.usda)"),
        (result.deformed, "the deformed points (sublayers bind.usdc)"),
    ]
    for path, what in described:
        print(f"  {rel(path)}  {size_text(os.path.getsize(path))}  {what}")
    say(args, "timings: " + ", ".join(f"{k} {v:.2f} s" for k, v in result.seconds.items()))
    for line in result.notes:
        print(f"note: {line}", file=sys.stderr)
    print(f"\nlook at it:\n"
          f"  PXR_PLUGINPATH_NAME={schema_plugin_path()} usdview {rel(result.deformed)}\n"
          f"  (play frames 1-{result.n_frames}; View > Display Purposes > Guide shows the cage)\n"
          f"  {PROG} info {rel(result.bind)}\n"
          f"  {PROG} check {rel(result.deformed)}")
    return 0
