"""The entry point: the parser built from one small function per subcommand, and ``main``,
which maps what went wrong to the exit codes (0 ok, 1 data error, 2 usage error, 130, 143
and 129 on SIGINT, SIGTERM and SIGHUP)."""

from __future__ import annotations

import argparse
import os
import re
import sys

from .. import __version__
from ..farm import FarmError
from ..parameters import BIND_OPTIONS
from ..util.checks import ParameterError
from ..util.signals import Terminated, terminate_on_signals
from . import bind, cage, check, deform, demo, info, inspect, stitch
from .common import DataError
from .options import PROG, joined_frame_specs

EPILOG = f"""\
examples:
  {PROG} bind   shot.usda --cage /World/Cage --meshes /World/Body -o bind.usdc
  {PROG} deform bind.usdc --frames 1001:1100 -o deformed.usdc
  {PROG} info   bind.usdc
  {PROG} inspect bind.usdc --prim /World/Body --influence 3 -o influence.usda
  {PROG} check  shot.usda --strict
  {PROG} cage   shot.usda --repair /World/Cage -o closed.usda
  {PROG} demo   ./somigliana_demo

To view the results in usdview, register the schema first:
  PXR_PLUGINPATH_NAME=$(python -c "import usd_somigliana; print(usd_somigliana.schema_plugin_path())") usdview deformed.usdc
"""


def build_parser() -> argparse.ArgumentParser:
    """The argparse parser of ``usdsomigliana`` (subcommands bind, deform, stitch, info, inspect, check, cage, demo)."""

    parser = argparse.ArgumentParser(
        prog=PROG, formatter_class=argparse.RawDescriptionHelpFormatter, epilog=EPILOG,
        description="Somigliana, Green and mean value cage deformation of USD meshes.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    verbose = {"action": "store_true", "help": "say what was done, with timings, on stderr"}
    parser.add_argument("-v", "--verbose", **verbose)
    common = argparse.ArgumentParser(add_help=False)
    # SUPPRESS: a subcommand without -v keeps the value of a -v given before it.
    common.add_argument("-v", "--verbose", default=argparse.SUPPRESS, **verbose)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for command in (bind, deform, stitch, info, inspect, check, cage, demo):
        command.add_parser(sub, common)
    return parser


#: The options that set library parameters, for data errors about them (ParameterError).
OPTIONS = {"cage_path": "--cage", "mesh_paths": "--meshes", "prims": "--mask",
            "save_every": "--saveEvery", "time": "--time", "coordinates": "--coordinates",
            "chunk": "--chunk", "workers": "--workers", "scheduler": "--scheduler",
            "within": "--within", "chunk_paths": "CHUNK", "manifest_path": "--manifest",
            "tolerance": "--tolerance", "target_faces": "--faces", "margin": "--margin",
            "resolution": "--resolution", "min_ratio": "--min-ratio", "force": "--force",
            **{entry.name: entry.flag for entry in BIND_OPTIONS}}


#: The location part of a pxr.Tf error ("Error in 'Func' at line 12 in file f.cpp : ").
TF_LOCATION = re.compile(r"Error in '[^']*' at line \d+ in file \S+ : ")


def one_line(exc: BaseException) -> str:
    """An exception's message on one line, without USD's source locations; an error about a
    library parameter (:class:`usd_somigliana.ParameterError`) names its option."""
    if isinstance(exc, ParameterError) and exc.parameter in OPTIONS:
        text = exc.renamed(OPTIONS[exc.parameter])
    else:
        text = str(exc)
    text = " ".join(part.strip() for part in text.splitlines() if part.strip())
    text = TF_LOCATION.sub("", text).replace("''", "'").strip(" '")
    return text or type(exc).__name__


def main(argv=None) -> int:
    """Run ``usdsomigliana``; return the exit code (0 ok, 1 data error, 2 usage error)."""
    parser = build_parser()
    try:
        args = parser.parse_args(joined_frame_specs(argv))
    except SystemExit as exc:  # --help, --version and usage errors (argparse exits 2)
        return exc.code if isinstance(exc.code, int) else 2
    try:
        with terminate_on_signals():
            return args.func(args)
    except Terminated as exc:
        # A farm scheduler's pre-emption (SIGTERM) or a closed terminal (SIGHUP): the
        # writers have removed their temporary files on the way out.
        print(f"error: {exc}", file=sys.stderr)
        return exc.exit_code
    except BrokenPipeError:
        # The reader of our output went away (`usdsomigliana info x | head -1`): not an error
        # of ours, and nothing more can be printed; keep Python from complaining at exit.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        if isinstance(exc, DataError) or is_data_error(exc):
            print(f"error: {one_line(exc)}", file=sys.stderr)
            return 1
        raise


def is_data_error(exc: BaseException) -> bool:
    if isinstance(exc, (ValueError, OSError)):
        return True
    from ..usd import SchemaRegistrationError

    if isinstance(exc, SchemaRegistrationError):
        return True

    if isinstance(exc, FarmError):
        return True
    try:
        from pxr import Tf
    except ImportError:
        return False
    return isinstance(exc, Tf.ErrorException)
