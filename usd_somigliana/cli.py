"""``usdsomigliana``: bind, deform, inspect and check cage bindings in USD files.

Each subcommand is a thin wrapper over one library call (:mod:`usd_somigliana.usd`), in the
manner of OpenUSD's own tools (usdchecker, usdrecord): positional inputs, ``-o/--out``, frame
specs such as ``1001:1100x2``, ``--mask PRIM[,PRIM...]``, ``--strict``.

Exit codes: 0 success, 1 a data error (a missing or unreadable file, a prim that is not
there or not usable, a failed check, an output another process is writing; one line
``error: ...`` on stderr), 2 a usage error (argparse), 130 on SIGINT, 143 on SIGTERM and 129
on SIGHUP (no temporary file is left behind). Outputs are written to a temporary file and
moved into place, so a failure never leaves a partial file behind. Progress bars appear on
long work only when stderr is a terminal.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys
import time

from .checks import ParameterError
from .compression import DEFAULT_TOLERANCE, MAX_TOLERANCE, MIN_RATIO
from .extension import OUTSIDE_MODES
from .kinds import KIND_NAMES
from .parameters import BIND_OPTIONS, OVERRIDABLE
from .signals import Terminated, terminate_on_signals
from .text import plural, ratio_text, size_text

__all__ = ["build_parser", "main"]

_PROG = "usdsomigliana"

_EPILOG = f"""\
examples:
  {_PROG} bind   shot.usda --cage /World/Cage --meshes /World/Body -o bind.usdc
  {_PROG} deform bind.usdc --frames 1001:1100 -o deformed.usdc
  {_PROG} info   bind.usdc
  {_PROG} check  shot.usda --strict
  {_PROG} demo   ./somigliana_demo

To view the results in usdview, register the schema first:
  PXR_PLUGINPATH_NAME=$(python -c "import usd_somigliana; print(usd_somigliana.schema_plugin_path())") usdview deformed.usdc
"""


# --- argument types (usage errors exit 2) -----------------------------------------------

def _parameter_type(entry):
    """The argparse type of a real evaluation parameter: its table check, with the short
    symbol (``nu``) the messages use."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{entry.symbol} must be a number; "
                                             f"got {text!r}") from None
        try:
            return entry.check(value, name=entry.symbol)
        except ParameterError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    parse.__name__ = entry.name  # argparse names the type in some messages
    return parse


def _number(text: str) -> float:
    """The float ``text`` spells, or nan when it spells none."""
    try:
        return float(text)
    except ValueError:
        return math.nan


def _time_code(text: str) -> float:
    value = _number(text)
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"--time must be a finite number; got {text!r}")
    return value


def _positive_int(option: str):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = 0
        if value < 1:
            raise argparse.ArgumentTypeError(f"must be an integer >= 1; got {text!r}")
        return value

    parse.__name__ = option.lstrip("-")
    return parse


def _tolerance(text: str) -> float:
    """--tolerance: a number in [0, MAX_TOLERANCE) (0: dense and exact)."""
    from .compression import check_tolerance

    try:
        value = float(text)
        check_tolerance(value)
    except (ValueError, ParameterError):
        raise argparse.ArgumentTypeError(
            f"must be a number in [0, {MAX_TOLERANCE:g}) (a fraction of the cage's extent; 0 "
            f"for dense, exact coordinates); got {text!r}") from None
    return value


def _ratio(text: str) -> float:
    value = _number(text)
    if not (value >= 1.0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"must be a number >= 1; got {text!r}")
    return value


def _address(text: str) -> str:
    if not text.strip() or any(c.isspace() for c in text.strip()):
        raise argparse.ArgumentTypeError(f"--scheduler must be an address such as "
                                         f"tcp://host:8786; got {text!r}")
    return text.strip()


def _prim_path(text: str) -> str:
    from pxr import Sdf

    if not Sdf.Path.IsValidPathString(text) or not Sdf.Path(text).IsAbsolutePath() \
            or not Sdf.Path(text).IsPrimPath():
        raise argparse.ArgumentTypeError(f"{text!r} is not an absolute prim path "
                                         f"(like /World/Body)")
    return text


def _prim_paths(text: str) -> list[str]:
    paths = [p.strip() for p in text.split(",") if p.strip()]
    if not paths:
        raise argparse.ArgumentTypeError("expected PRIM[,PRIM...]; got an empty list")
    return [_prim_path(p) for p in paths]


def _frames(text: str) -> str:
    """A valid frame spec, kept as given (its stride matters to the end velocities)."""
    from .usd import parse_frames

    try:
        parse_frames(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


#: The options whose value is a frame spec, which may start with a minus sign.
_FRAME_OPTIONS = ("--frames", "--within")

#: A frame spec that starts with a negative frame (``-5:3``, ``-10``, ``-2.5:4x0.5,7``).
_NEGATIVE_SPEC = re.compile(r"^-(\d|\.\d)")


def _joined_frame_specs(argv):
    """``argv`` with ``--frames -5:3`` joined into ``--frames=-5:3``.

    argparse reads a value that starts with ``-`` as an option unless it is a plain negative
    number, so a frame spec starting with a negative frame would need the ``=`` form;
    OpenUSD's tools take it after a space.
    """
    args = list(sys.argv[1:] if argv is None else argv)
    out = []
    i = 0
    while i < len(args):
        if args[i] in _FRAME_OPTIONS and i + 1 < len(args) and _NEGATIVE_SPEC.match(args[i + 1]):
            out.append(f"{args[i]}={args[i + 1]}")
            i += 2
        else:
            out.append(args[i])
            i += 1
    return out


# --- the parser --------------------------------------------------------------------------

def _add_cluster(parser, what: str, workers_default: str, group: bool = False) -> None:
    """--workers K | --scheduler ADDRESS (the Dask cluster of a farm run)."""
    target = parser if group else parser.add_argument_group("farm runs")
    both = target.add_mutually_exclusive_group()
    both.add_argument("--workers", type=_positive_int("--workers"), metavar="K",
                      help=f"{what} on a local Dask cluster of K worker processes "
                           f"{workers_default}")
    both.add_argument("--scheduler", type=_address, metavar="ADDRESS",
                      help=f"{what} on the running Dask cluster whose scheduler is at "
                           f"ADDRESS (tcp://host:8786)")


def _primvar_name(text: str) -> str:
    """--weightPrimvar: a primvar name, with or without its ``primvars:`` namespace."""
    name = text.strip().removeprefix("primvars:")
    if not name or any(c.isspace() for c in name):
        raise argparse.ArgumentTypeError(f"must be a primvar name such as mask or "
                                         f"primvars:mask; got {text!r}")
    return name


def _add_parameters(parser: argparse.ArgumentParser, what: str, stored: bool) -> None:
    """The options of the evaluation parameters that have one (the parameter table): at
    bind every one, at deform (``stored``) those it can override."""
    group = parser.add_argument_group(f"evaluation parameters ({what})")
    for entry in (OVERRIDABLE if stored else BIND_OPTIONS):
        if stored:
            default = "default: the value stored on the binding"
        elif entry.value == "real":
            default = f"{entry.fallback:g} by default"
        else:
            default = f"default: {entry.fallback or 'none'}"
        if entry.value == "choice":
            kind = {"choices": entry.python_choices}
            values = ""
        elif entry.value == "name":
            kind = {"type": _primvar_name}
            values = ""
        else:
            kind = {"type": _parameter_type(entry)}
            values = f", in {entry.range_text}"
        metavar = None if entry.value == "choice" else entry.metavar  # show the choices
        group.add_argument(entry.flag, metavar=metavar, dest=entry.name,
                           help=f"{entry.doc}{values}; {default}", **kind)


def build_parser() -> argparse.ArgumentParser:
    """The argparse parser of ``usdsomigliana`` (subcommands bind, deform, info, check, demo)."""
    from . import __version__

    parser = argparse.ArgumentParser(
        prog=_PROG, formatter_class=argparse.RawDescriptionHelpFormatter, epilog=_EPILOG,
        description="Somigliana, Green and mean value cage deformation of USD meshes.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    verbose = {"action": "store_true", "help": "say what was done, with timings, on stderr"}
    parser.add_argument("-v", "--verbose", **verbose)
    common = argparse.ArgumentParser(add_help=False)
    # SUPPRESS: a subcommand without -v keeps the value of a -v given before it.
    common.add_argument("-v", "--verbose", default=argparse.SUPPRESS, **verbose)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser(
        "bind", parents=[common], help="bind meshes to a cage, writing a binding layer",
        description="Compute cage coordinates of the meshes' points and write them, with "
                    "the SomiglianaBindingAPI schema, into OUTPUT: a layer that sublayers "
                    "INPUT and holds only overrides.")
    p.add_argument("input", metavar="INPUT", help="the scene (.usd, .usda, .usdc)")
    p.add_argument("--cage", required=True, type=_prim_path, metavar="PRIM",
                   help="the cage: a closed, manifold, outward-facing Mesh (triangles, quads "
                        "or convex polygons) around the meshes; 'check INPUT --cage PRIM' "
                        "checks it first")
    p.add_argument("--meshes", required=True, type=_prim_paths, metavar="PRIM[,PRIM...]",
                   help="the point-based prims to bind")
    p.add_argument("--time", type=_time_code, metavar="T",
                   help="time code of the rest pose (default: the default time, or the "
                        "stage's start time code when the cage is only time sampled)")
    p.add_argument("--coordinates", choices=KIND_NAMES, default=KIND_NAMES[0],
                   help=f"kind of coordinates (default: {KIND_NAMES[0]})")
    p.add_argument("--outside", choices=OUTSIDE_MODES, default="extend",
                   help="points outside, on, or in an overlap of the cage: bind them anchored "
                        "to their closest face (extend, the default) or refuse them (error)")
    group = p.add_argument_group("compression")
    group.add_argument("--tolerance", type=_tolerance, metavar="T",
                       help=f"store the coordinates compressed (formatVersion 2), the deformed "
                            f"points within T times the cage's largest extent of the dense "
                            f"ones; T in [0, {MAX_TOLERANCE:g}), default {DEFAULT_TOLERANCE:g}; "
                            f"0 stores them dense and exact (formatVersion 1)")
    group.add_argument("--min-ratio", type=_ratio, default=MIN_RATIO, metavar="R",
                       dest="min_ratio",
                       help=f"store a prim dense unless compression makes it R times "
                            f"smaller (default {MIN_RATIO:g}; 1: whenever it is smaller)")
    _add_parameters(p, "stored on the binding", stored=False)
    _add_cluster(p, "compute (and compress) the coordinate rows block by block",
                 "(the bind layer is written here)")
    p.add_argument("-o", "--out", required=True, metavar="OUTPUT",
                   help="the binding layer to write")
    p.set_defaults(func=_cmd_bind, usage_error=p.error)

    p = sub.add_parser(
        "deform", parents=[common], help="bake deformed points for a frame range",
        description="Evaluate the bindings of INPUT at every frame and write the points, "
                    "extent, recomputed normals and velocities as time samples into OUTPUT, "
                    "a layer that sublayers INPUT.")
    p.add_argument("input", metavar="INPUT", help="a scene with bound prims")
    p.add_argument("--frames", required=True, type=_frames, metavar="FRAMESPEC",
                   help="frames to write, e.g. 1001:1100, 1001:1100x2 or 1,5,10")
    p.add_argument("--mask", type=_prim_paths, metavar="PRIM[,PRIM...]",
                   help="deform only the bound prims at or under these paths")
    p.add_argument("--saveEvery", type=_positive_int("--saveEvery"), default=50, metavar="N",
                   help="save the output every N frames to bound memory (default: 50)")
    p.add_argument("--stretchPrimvars", action="store_true", default=None,
                   help="also bake primvars:somigliana:stretch and principalStretch (area and "
                        "principal stretch per point, for look development); default: as "
                        "each binding's somigliana:stretchPrimvars says")
    p.add_argument("--within", type=_frames, metavar="FRAMESPEC",
                   help="the whole range these frames are a chunk of: the velocities at the "
                        "first and last frame use its neighbouring frames, so that chunks "
                        "baked apart stitch into one bake (default: --frames)")
    _add_parameters(p, "override the stored ones; Somigliana bindings only", stored=True)
    farm = p.add_argument_group("farm runs")
    farm.add_argument("--chunk", type=_positive_int("--chunk"), metavar="N",
                      help="cut the frames into chunks of N, bake each into its own layer in "
                           "OUTPUT_STEM.chunks/ on a Dask cluster (without --workers or "
                           "--scheduler: a local one, one worker per core) and make OUTPUT a "
                           "layer that stitches them as value clips; a rerun keeps the "
                           "chunks that are complete and up to date")
    _add_cluster(farm, "with --chunk: bake the chunks",
                 "(default: one per core)", group=True)
    farm.add_argument("--plan", action="store_true",
                      help="with --chunk: print the chunk and stitch commands as JSON for a "
                           "farm manager and run nothing (the chunk folder is created, so "
                           "that the commands run as printed)")
    p.add_argument("-o", "--out", required=True, metavar="OUTPUT",
                   help="the layer of deformed points to write")
    p.set_defaults(func=_cmd_deform, usage_error=p.error)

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
    p.set_defaults(func=_cmd_stitch, usage_error=p.error)

    p = sub.add_parser(
        "info", parents=[common], help="list the bound prims of a file",
        description="List the bound prims of FILE: their cage, coordinates, parameters and "
                    "binding sizes (N points, V cage points, F cage triangles, MiB stored).")
    p.add_argument("file", metavar="FILE")
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    p.set_defaults(func=_cmd_info)

    p = sub.add_parser(
        "check", parents=[common], help="validate the bindings of a file",
        description="Run the usdSomigliana validators (and USD's composition check) on "
                    "FILE, as usdchecker does: exit 1 on errors, and with --strict on "
                    "warnings too.")
    p.add_argument("file", metavar="FILE")
    p.add_argument("--strict", action="store_true", help="warnings fail the check too")
    p.add_argument("--allValidators", action="store_true",
                   help="also run every other validator registered with USD")
    p.add_argument("--cage", type=_prim_path, metavar="PRIM",
                   help="check only this Mesh as a cage, bound or not (before a bind): "
                        "closed, manifold, no bowtie vertices, outward, faces thick enough "
                        "for float32, no self-intersections")
    p.add_argument("--time", type=_time_code, metavar="T",
                   help="with --cage: the time code to read it at (default: the default "
                        "time, or its first sample when it is only time sampled)")
    p.set_defaults(func=_cmd_check, usage_error=p.error)

    p = sub.add_parser(
        "demo", parents=[common], help="write, bind and deform the built-in demo scene",
        description="Write the built-in demo scene (a limb in a cage that bends and twists "
                    "over 48 frames) to OUTDIR/scene.usda, bind it (bind.usdc) and deform "
                    "it (deformed.usdc).")
    p.add_argument("outdir", metavar="OUTDIR", nargs="?", default="somigliana_demo",
                   help="folder to write into (default: ./somigliana_demo)")
    p.set_defaults(func=_cmd_demo)
    return parser


# --- helpers -----------------------------------------------------------------------------

class _DataError(Exception):
    """A data error found by the command itself (exit 1)."""


def _progress():
    return True if sys.stderr.isatty() else None


def _say(args, message: str) -> None:
    if args.verbose:
        print(message, file=sys.stderr)


def _existing_file(path: str) -> str:
    if not os.path.isfile(path):
        raise _DataError(f"{path}: no such file")
    return path


def _open_stage(path: str, *, resolved: bool = True):
    """The stage of ``path``; with ``resolved``, a sublayer, reference or payload that does
    not resolve is a data error naming it (``check`` reports those itself)."""
    from pxr import Usd

    from .usd.composition import require_resolved

    _existing_file(path)
    stage = Usd.Stage.Open(path)
    if stage is None:
        raise _DataError(f"{path}: USD could not open it")
    if resolved:
        require_resolved(stage, path)
    return stage


def _parameters(args) -> dict:
    """The evaluation parameters the command's options give (None: not given)."""
    entries = BIND_OPTIONS if args.command == "bind" else OVERRIDABLE
    return {entry.name: getattr(args, entry.name) for entry in entries}


# --- subcommands -------------------------------------------------------------------------

def _cmd_bind(args) -> int:
    from .usd import bind_file

    _existing_file(args.input)
    start = time.perf_counter()
    tolerance = DEFAULT_TOLERANCE if args.tolerance is None else args.tolerance
    options = dict(time=args.time, coordinates=args.coordinates, progress=_progress(),
                   outside=args.outside, tolerance=tolerance, min_ratio=args.min_ratio,
                   **_parameters(args))
    if args.workers is not None or args.scheduler is not None:
        from .farm import bind_distributed
        bound = bind_distributed(args.input, args.out, args.cage, args.meshes,
                                 workers=args.workers, scheduler=args.scheduler,
                                 log=_log_lines(), **options)
    else:
        bound = bind_file(args.input, args.out, args.cage, args.meshes, **options)
    _say(args, f"bound {', '.join(str(p) for p in bound)} to {args.cage} "
               f"({args.coordinates}) in {time.perf_counter() - start:.2f} s; wrote {args.out}")
    for line in bound.notes:
        print(f"note: {line}", file=sys.stderr)
    for line in bound.storage.values():   # a note when --tolerance was given, else with -v
        if args.tolerance is not None:
            print(f"note: {line}", file=sys.stderr)
        else:
            _say(args, line)
    return 0


def _log_lines():
    """One line per unit of farm work on stderr, when it is not a terminal (logs)."""
    if sys.stderr.isatty():
        return None
    return lambda line: print(line, file=sys.stderr, flush=True)


def _cmd_deform(args) -> int:
    from .usd import deform_file

    _existing_file(args.input)
    if args.chunk is None:
        for given, option in ((args.workers, "--workers"), (args.scheduler, "--scheduler"),
                              (args.plan or None, "--plan")):
            if given is not None:
                args.usage_error(f"{option} needs --chunk N (a farm run cuts the frames into "
                                 f"chunks)")
    elif args.within is not None:
        args.usage_error("--within is for a single chunk; with --chunk the run computes "
                         "each chunk's range itself")
    if args.plan and (args.workers is not None or args.scheduler is not None):
        args.usage_error("--plan runs nothing, so it takes no --workers or --scheduler")
    start = time.perf_counter()
    prims = _masked_prims(args.input, args.mask) if args.mask else None
    if args.chunk is not None:
        return _deform_chunked(args, prims, start)
    report = deform_file(args.input, args.out, args.frames, prims=prims,
                         save_every=args.saveEvery, progress=_progress(),
                         stretch_primvars=args.stretchPrimvars, within=args.within,
                         **_parameters(args))
    _say(args, f"deformed {_describe_report(report)} in {time.perf_counter() - start:.2f} s; "
               f"wrote {args.out}")
    for line in report.lines():
        print(f"note: {line}", file=sys.stderr)
    return 0


def _deform_chunked(args, prims, start: float) -> int:
    from .farm import chunk_folder, plan_chunks

    if args.plan:
        return _print_plan(args, plan_chunks(args.out, args.frames, args.chunk), prims)
    from .farm import deform_chunked

    report = deform_chunked(args.input, args.out, args.frames, args.chunk,
                            workers=args.workers, scheduler=args.scheduler, prims=prims,
                            save_every=args.saveEvery, stretch_primvars=args.stretchPrimvars,
                            progress=_progress(), log=_log_lines(), **_parameters(args))
    counts = ", ".join(f"{report.count(s)} {s}" for s in ("baked", "reused", "retried")
                       if report.count(s))
    for line in report.notes:
        print(f"note: {line}", file=sys.stderr)
    print(f"{plural(len(report.chunks), 'chunk')} ({counts}) in {chunk_folder(args.out)}; "
          f"stitched into {args.out} in {time.perf_counter() - start:.2f} s", file=sys.stderr)
    return 0


def _print_plan(args, chunks, prims) -> int:
    """The farm plan as JSON on stdout: each chunk's command, then the stitch command. The
    chunk folder is created, so that the commands run as printed."""
    from .farm import chunk_folder
    from .usd import plan_deform
    from .usd.files import check_paths, open_input

    source, output = check_paths(args.input, args.out)
    stage = open_input(source, [(output, "output")],
                       [(chunk_folder(output), "the chunk folder")])
    plan_deform(stage, args.frames, prims=prims, stretch_primvars=args.stretchPrimvars,
                **_parameters(args))  # refuse what the chunks would refuse, before printing
    options = []
    if args.mask:
        options += ["--mask", ",".join(args.mask)]
    options += ["--saveEvery", str(args.saveEvery)]
    if args.stretchPrimvars:
        options += ["--stretchPrimvars"]
    for entry in OVERRIDABLE:
        value = getattr(args, entry.name)
        if value is not None:
            options += [entry.flag, repr(float(value))]
    folder = chunk_folder(output)
    os.makedirs(folder, exist_ok=True)
    plan = {
        "chunks": [{"frames": c.spec,
                    "command": [_PROG, "deform", source, "--frames", c.spec, "--within",
                                args.frames, *options, "-o", c.path]} for c in chunks],
        "stitch": {"command": [_PROG, "stitch", *(c.path for c in chunks), "--manifest",
                               os.path.join(folder, "manifest.usda"), "-o", output]},
    }
    print(json.dumps(plan, indent=2))
    return 0


def _cmd_stitch(args) -> int:
    from .usd import stitch_files

    for path in args.chunks:
        _existing_file(path)
    start = time.perf_counter()
    report = stitch_files(args.chunks, args.out, manifest_path=args.manifest)
    _say(args, f"stitched {plural(len(report.chunks), 'chunk')} ({len(report.frames)} frames "
               f"from {report.frames[0]:g} to {report.frames[-1]:g}) in "
               f"{time.perf_counter() - start:.2f} s; wrote {args.out} and {report.manifest}")
    return 0


def _masked_prims(path: str, mask: list[str]) -> list[str]:
    """The bound prims at or under the --mask paths (OpenUSD's population-mask sense)."""
    from .usd import bound_prims

    stage = _open_stage(path)
    prims = []
    for root in mask:
        if not stage.GetPrimAtPath(root):
            raise _DataError(f"--mask: {root} does not exist in {path}")
        found = [str(p.GetPath()) for p in bound_prims(stage, root)]
        if not found:
            raise _DataError(f"--mask: no prim at or under {root} has SomiglianaBindingAPI "
                             f"applied")
        prims += [p for p in found if p not in prims]
    return prims


def _describe_report(report) -> str:
    return (f"{plural(len(report.prims), 'prim')} ({plural(report.n_points, 'point')}) on "
            f"{plural(len(report.cages), 'cage')} over {plural(len(report.frames), 'frame')}")


def _cmd_info(args) -> int:
    from .usd import binding_summary, bound_prims

    stage = _open_stage(args.file)
    summaries = [binding_summary(p) for p in bound_prims(stage)]
    if args.json:
        print(json.dumps({"file": args.file, "boundPrims": summaries}, indent=2))
        return 0
    start, end = stage.GetStartTimeCode(), stage.GetEndTimeCode()
    times = f", time codes {start:g}-{end:g}" if stage.HasAuthoredTimeCodeRange() else ""
    print(f"{args.file}: {plural(len(summaries), 'bound prim')}{times}")
    for s in summaries:
        when = "the default time" if s["bindTime"] is None else f"time {s['bindTime']:g}"
        params = " ".join(f"{k}={_fmt(v['value'])}" + ("*" if v.get("timeSamples") else "")
                          for k, v in s["parameters"].items())
        status = "ok" if not s["problems"] else (
            f"{plural(len(s['problems']), 'problem')} (first: {s['problems'][0]}); run "
            f"'{_PROG} check {args.file}'")
        print(f"{s['prim']}\n"
              f"  cage         {s['cage'] or '(none)'}\n"
              f"  coordinates  {s['coordinates']}, bound at {when}\n"
              f"  binding      N={s['N']} points, V={s['V']} cage points, F={s['F']} cage "
              f"triangles, {_describe_storage(s)}\n"
              f"  parameters   {params}\n"
              + (f"  extended     {_describe_extended(s['extended'])}\n"
                 if s.get("extended") else "")
              + f"  status       {status}")
    if any(v.get("timeSamples") for s in summaries for v in s["parameters"].values()):
        print("(* animated: the default value is shown)")
    return 0


def _describe_storage(s: dict) -> str:
    if s.get("storage") != "compressed":
        return f"{size_text(s['bytes'])} dense"
    return (f"{size_text(s['bytes'])} compressed within {_fmt(s['tolerance'])} "
            f"({size_text(s['denseBytes'])} dense, {ratio_text(s['denseBytes'], s['bytes'])})")


def _describe_extended(e: dict) -> str:
    return (f"{e['outside']} outside, {e['onCage']} on the cage, {e['overlap']} in an overlap; "
            f"farthest {e['farthest']:.2g} of the cage size")


def _fmt(value) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    if value == "":
        return '""'
    return str(value)


def _cmd_check(args) -> int:
    from pxr import UsdValidation

    from .usd.validation import validate

    stage = _open_stage(args.file, resolved=False)
    if args.cage is not None:
        return _check_cage(args, stage)
    if args.time is not None:
        args.usage_error("--time is for --cage PRIM (the validators read every time)")
    registry = UsdValidation.ValidationRegistry()
    extra = []
    if args.allValidators:
        extra = list(registry.GetOrLoadAllValidators())
    elif registry.HasValidator("usdValidation:CompositionErrorTest"):
        extra = [registry.GetOrLoadValidatorByName("usdValidation:CompositionErrorTest")]
    errors = validate(stage, extra_validators=extra)
    kinds = UsdValidation.ValidationErrorType
    n_errors = sum(e.GetType() == kinds.Error for e in errors)
    n_warnings = sum(e.GetType() == kinds.Warn for e in errors)
    for e in errors:
        label = {kinds.Error: "Error", kinds.Warn: "Warning"}.get(e.GetType(), "Info")
        print(f"{label}: ({e.GetIdentifier()}) {e.GetMessage()}")
    failed = n_errors > 0 or (args.strict and n_warnings > 0)
    summary = f"{plural(n_errors, 'error')}, {plural(n_warnings, 'warning')}"
    print(f"{'Failed' if failed else 'Success'}! {args.file}: {summary}")
    return 1 if failed else 0


def _check_cage(args, stage) -> int:
    """``check FILE --cage PRIM``: the cage's own checks, in check's words and exit codes."""
    from .usd import check_cage

    if args.allValidators:
        args.usage_error("--cage checks one cage; --allValidators is for the whole file")
    problems = check_cage(stage, args.cage, time=args.time)
    n_errors = sum(p.severity == "error" for p in problems)
    n_warnings = len(problems) - n_errors
    for p in problems:
        label = "Error" if p.severity == "error" else "Warning"
        print(f"{label}: (usdSomigliana:cage:{p.kind}) {p.message}")
    failed = n_errors > 0 or (args.strict and n_warnings > 0)
    summary = f"{plural(n_errors, 'error')}, {plural(n_warnings, 'warning')}"
    print(f"{'Failed' if failed else 'Success'}! {args.file} cage {args.cage}: {summary}")
    return 1 if failed else 0


def _cmd_demo(args) -> int:
    from . import schema_plugin_path
    from .demo import run_demo

    result = run_demo(args.outdir, progress=_progress())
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
    _say(args, "timings: " + ", ".join(f"{k} {v:.2f} s" for k, v in result.seconds.items()))
    for line in result.notes:
        print(f"note: {line}", file=sys.stderr)
    print(f"\nlook at it:\n"
          f"  PXR_PLUGINPATH_NAME={schema_plugin_path()} usdview {rel(result.deformed)}\n"
          f"  (play frames 1-{result.n_frames}; View > Display Purposes > Guide shows the cage)\n"
          f"  {_PROG} info {rel(result.bind)}\n"
          f"  {_PROG} check {rel(result.deformed)}")
    return 0


# --- entry point -------------------------------------------------------------------------

#: The options that set library parameters, for data errors about them (ParameterError).
_OPTIONS = {"cage_path": "--cage", "mesh_paths": "--meshes", "prims": "--mask",
            "save_every": "--saveEvery", "time": "--time", "coordinates": "--coordinates",
            "chunk": "--chunk", "workers": "--workers", "scheduler": "--scheduler",
            "within": "--within", "chunk_paths": "CHUNK", "manifest_path": "--manifest",
            "tolerance": "--tolerance", "min_ratio": "--min-ratio",
            **{entry.name: entry.flag for entry in BIND_OPTIONS}}

#: The location part of a pxr.Tf error ("Error in 'Func' at line 12 in file f.cpp : ").
_TF_LOCATION = re.compile(r"Error in '[^']*' at line \d+ in file \S+ : ")


def _one_line(exc: BaseException) -> str:
    """An exception's message on one line, without USD's source locations; an error about a
    library parameter (:class:`usd_somigliana.ParameterError`) names its option."""
    if isinstance(exc, ParameterError) and exc.parameter in _OPTIONS:
        text = exc.renamed(_OPTIONS[exc.parameter])
    else:
        text = str(exc)
    text = " ".join(part.strip() for part in text.splitlines() if part.strip())
    text = _TF_LOCATION.sub("", text).replace("''", "'").strip(" '")
    return text or type(exc).__name__


def main(argv=None) -> int:
    """Run ``usdsomigliana``; return the exit code (0 ok, 1 data error, 2 usage error)."""
    parser = build_parser()
    try:
        args = parser.parse_args(_joined_frame_specs(argv))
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
        if isinstance(exc, _DataError) or _is_data_error(exc):
            print(f"error: {_one_line(exc)}", file=sys.stderr)
            return 1
        raise


def _is_data_error(exc: BaseException) -> bool:
    if isinstance(exc, (ValueError, OSError)):
        return True
    from .usd import SchemaRegistrationError

    if isinstance(exc, SchemaRegistrationError):
        return True
    from .farm import FarmError

    if isinstance(exc, FarmError):
        return True
    try:
        from pxr import Tf
    except ImportError:
        return False
    return isinstance(exc, Tf.ErrorException)


if __name__ == "__main__":
    sys.exit(main())
