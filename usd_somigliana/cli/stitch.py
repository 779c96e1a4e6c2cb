"""``usdsomigliana stitch``: stitch the chunk layers of one bake into one layer."""

from __future__ import annotations

import time

from ..util.text import plural
from .common import existing_file, say


def add_parser(sub, common) -> None:
    """The ``stitch`` subcommand's options."""
    p = sub.add_parser(
        "stitch", parents=[common], help="stitch chunk layers of one bake into one layer",
        description="Write OUTPUT: a layer that sublayers the chunks' input and reads the "
                    "chunk layers (outputs of 'deform --frames A:B --within WHOLE') as value "
                    "clips, so that it reads as one bake of all their frames.")
    p.add_argument("chunks", nargs="+", metavar="CHUNK", help="the chunk layers, any order")
    p.add_argument("--manifest", metavar="PATH",
                   help="the clip manifest to write, a second small layer (default: "
                        "OUTPUT_STEM.manifest.usda; an existing file is replaced only if an "
                        "earlier stitch wrote it)")
    p.add_argument("-o", "--out", required=True, metavar="OUTPUT",
                   help="the stitching layer to write")
    p.set_defaults(func=run, usage_error=p.error)


def run(args) -> int:
    from ..usd import stitch_files

    for path in args.chunks:
        existing_file(path)
    start = time.perf_counter()
    report = stitch_files(args.chunks, args.out, manifest_path=args.manifest)
    say(args, f"stitched {plural(len(report.chunks), 'chunk')} ({len(report.frames)} frames "
               f"from {report.frames[0]:g} to {report.frames[-1]:g}) in "
               f"{time.perf_counter() - start:.2f} s; wrote {args.out} and {report.manifest}")
    return 0
