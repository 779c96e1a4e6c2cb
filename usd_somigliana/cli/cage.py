"""``usdsomigliana cage``: close the holes of a hand-made cage in a new layer."""

from __future__ import annotations

from .common import existing_file
from .options import prim_path, time_code


def add_parser(sub, common) -> None:
    """The ``cage`` subcommand's options."""
    p = sub.add_parser(
        "cage", parents=[common], help="repair a cage: close its holes",
        description="Write OUTPUT: a layer that sublayers INPUT and gives the cage Mesh at "
                    "CAGE a closed topology, each boundary loop filled with triangles of its "
                    "own points, oriented like the faces around it; the result is checked as "
                    "bind checks a cage. A hole that cannot be filled (it folds over itself "
                    "or touches itself, or the filled cage crosses itself) is refused with "
                    "the reason, and nothing is written.")
    p.add_argument("input", metavar="INPUT", help="the scene with the cage")
    p.add_argument("--repair", required=True, type=prim_path, metavar="CAGE",
                   help="the open cage Mesh to close")
    p.add_argument("--time", type=time_code, metavar="T",
                   help="when the cage's points are read (default: the default time, or "
                        "its first sample)")
    p.add_argument("-o", "--out", required=True, metavar="OUTPUT", help="the layer to write")
    p.set_defaults(func=run, usage_error=p.error)


def run(args) -> int:
    from ..usd import repair_cage_file

    existing_file(args.input)
    kwargs = {} if args.time is None else {"time": args.time}
    repair = repair_cage_file(args.input, args.out, args.repair, **kwargs)
    if not repair.loops:
        print(f"{args.repair}: the cage is closed: nothing to fill; {args.out} not written")
        return 0
    print(f"{args.repair}: {repair.describe()}; wrote {args.out}")
    return 0
