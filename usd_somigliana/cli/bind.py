"""``usdsomigliana bind``: bind meshes to a cage into a binding layer."""

from __future__ import annotations

import sys
import time

from ..binding.extension import OUTSIDE_MODES
from ..compression import DEFAULT_TOLERANCE, LAYOUTS, MAX_TOLERANCE, MIN_RATIO
from ..farm import bind_distributed
from ..kinds import KIND_NAMES
from .common import existing_file, log_lines, progress, say
from .options import (
    add_cluster,
    add_parameters,
    binding_name,
    parameters,
    prim_path,
    prim_paths,
    ratio,
    time_code,
    tolerance,
)


def add_parser(sub, common) -> None:
    """The ``bind`` subcommand's options."""
    p = sub.add_parser(
        "bind", parents=[common], help="bind meshes to a cage, writing a binding layer",
        description="Compute cage coordinates of the meshes' points and write them, with "
                    "the SomiglianaBindingAPI schema, into OUTPUT: a layer that sublayers "
                    "INPUT and holds only overrides.")
    p.add_argument("input", metavar="INPUT", help="the scene (.usd, .usda, .usdc)")
    p.add_argument("--cage", required=True, type=prim_path, metavar="PRIM",
                   help="the cage: a closed, manifold, outward-facing Mesh (triangles, quads "
                        "or convex polygons) around the meshes; 'check INPUT --cage PRIM' "
                        "checks it first")
    p.add_argument("--meshes", required=True, type=prim_paths, metavar="PRIM[,PRIM...]",
                   help="the point-based prims to bind")
    p.add_argument("--time", type=time_code, metavar="T",
                   help="time code of the rest pose (default: the default time, or the "
                        "stage's start time code when the cage is only time sampled)")
    p.add_argument("--coordinates", choices=KIND_NAMES, default=KIND_NAMES[0],
                   help=f"kind of coordinates (default: {KIND_NAMES[0]})")
    p.add_argument("--name", type=binding_name, metavar="NAME",
                   help="add or replace the meshes' binding of this name (its properties "
                        "are somigliana:NAME:*), beside their other bindings: deform blends "
                        "a prim's bindings by their --weightPrimvar (default: the unnamed "
                        "binding, a prim's only or first one)")
    p.add_argument("--outside", choices=OUTSIDE_MODES, default="extend",
                   help="points outside, on, or in an overlap of the cage: bind them anchored "
                        "to their closest face (extend, the default) or refuse them (error)")
    group = p.add_argument_group("compression")
    group.add_argument("--tolerance", type=tolerance, metavar="T",
                       help=f"store the coordinates compressed (formatVersion 2), the deformed "
                            f"points within T times the cage's largest extent of the dense "
                            f"ones; T in [0, {MAX_TOLERANCE:g}), default {DEFAULT_TOLERANCE:g}; "
                            f"0 stores them dense and exact (formatVersion 1)")
    group.add_argument("--min-ratio", type=ratio, default=MIN_RATIO, metavar="R",
                       dest="min_ratio",
                       help=f"store a prim dense unless compression makes it R times "
                            f"smaller (default {MIN_RATIO:g}, and then also where it would "
                            f"bind slower than dense, unless dense does not fit in memory; "
                            f"1: whenever it is smaller)")
    group.add_argument("--layout", choices=LAYOUTS, default="auto",
                       help="with a tolerance: auto stores each prim as the estimate "
                            "chooses, somigliana coordinates in the nested layout of "
                            "formatVersion 3 where its build predicts, on its first leaves, "
                            "a bind no longer than dense, otherwise dense or in the flat "
                            "blocks of formatVersion 2 (with --workers or --scheduler only "
                            "those); nested stores the nested layout whatever it costs "
                            "(with --workers or --scheduler a task per subtree)")
    add_parameters(p, "stored on the binding", stored=False)
    add_cluster(p, "compute (and compress) the coordinate rows block by block",
                 "(the bind layer is written here)")
    p.add_argument("--force", action="store_true",
                   help="bind even where the estimated peak memory exceeds the free memory "
                        "(the estimate, printed with -v, comes from N, V, F, the kind and the "
                        "tolerance before anything is computed)")
    p.add_argument("-o", "--out", required=True, metavar="OUTPUT",
                   help="the binding layer to write")
    p.set_defaults(func=run, usage_error=p.error)


def run(args) -> int:
    from ..usd import bind_file

    if args.layout == "nested" and args.coordinates != "somigliana":
        args.usage_error(f"--layout nested stores somigliana coordinates only; got "
                         f"--coordinates {args.coordinates}")
    if args.layout == "nested" and args.tolerance == 0:
        args.usage_error("--layout nested compresses; --tolerance 0 stores dense")
    existing_file(args.input)
    start = time.perf_counter()
    tolerance = DEFAULT_TOLERANCE if args.tolerance is None else args.tolerance
    options = dict(time=args.time, coordinates=args.coordinates, progress=progress(),
                   outside=args.outside, tolerance=tolerance, min_ratio=args.min_ratio,
                   force=args.force, on_estimate=_announce(args), name=args.name,
                   layout=args.layout, **parameters(args))
    if args.workers is not None or args.scheduler is not None:
        bound = bind_distributed(args.input, args.out, args.cage, args.meshes,
                                 workers=args.workers, scheduler=args.scheduler,
                                 log=log_lines(), **options)
    else:
        bound = bind_file(args.input, args.out, args.cage, args.meshes, **options)
    which = "" if args.name is None else f" as binding {args.name}"
    say(args, f"bound {', '.join(str(p) for p in bound)} to {args.cage}{which} "
               f"({args.coordinates}) in {time.perf_counter() - start:.2f} s; wrote {args.out}")
    for line in bound.notes:
        print(f"note: {line}", file=sys.stderr)
    asked = args.tolerance is not None or args.layout == "nested"
    for line in bound.storage.values():   # a note when compression was asked for, else -v
        if asked:
            print(f"note: {line}", file=sys.stderr)
        else:
            say(args, line)
    return 0


#: A bind estimated to take at least this long, or to need at least this much memory at its
#: peak, is announced before it starts even without -v: a user should know before waiting.
LONG_SECONDS = 30.0
LARGE_BYTES = 2 ** 30


def _announce(args):
    """What bind calls with its estimate before it computes anything: a note on stderr
    with -v, or when the bind is long or large."""
    def announce(estimate) -> None:
        if args.verbose or estimate.seconds >= LONG_SECONDS or \
                estimate.peak_bytes >= LARGE_BYTES:
            print(f"note: estimated: {estimate.describe()}", file=sys.stderr, flush=True)
    return announce
