"""``usdsomigliana cage``: make a cage around meshes, or close the holes of a hand-made one,
in a new layer."""

from __future__ import annotations

import argparse

from .common import existing_file, progress
from .options import number, positive_int, prim_path, prim_paths, time_code


def _positive(text: str) -> float:
    value = number(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"expected a number > 0; got {text!r}")
    return value


def add_parser(sub, common) -> None:
    """The ``cage`` subcommand's options."""
    p = sub.add_parser(
        "cage", parents=[common], help="make a cage around meshes, or close a cage's holes",
        description="Write OUTPUT, a layer that sublayers INPUT and holds a cage. With "
                    "--meshes: a new guide-purpose Mesh around the meshes in world space "
                    "(closed, outward, no crossing faces, every point inside at least the "
                    "margin from it), ready for bind. With --repair: the hand-made cage "
                    "CAGE with each hole filled by triangles of its own points, checked as "
                    "bind checks a cage; a hole that cannot be filled is refused with the "
                    "reason, and nothing is written.")
    p.add_argument("input", metavar="INPUT", help="the scene")
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--meshes", type=prim_paths, metavar="PRIM[,PRIM...]",
                      help="make a cage around these point-based prims")
    what.add_argument("--repair", type=prim_path, metavar="CAGE",
                      help="close the holes of this open cage Mesh")
    p.add_argument("--faces", type=positive_int("--faces"), default=300, metavar="N",
                   help="triangles of the cage made (within 15%%; default 300)")
    p.add_argument("--margin", type=_positive, metavar="M",
                   help="least distance from any point to the cage made, in world units "
                        "(default 1%% of the meshes' largest extent)")
    p.add_argument("--resolution", type=positive_int("--resolution"), metavar="R",
                   help="grid cells along the meshes' longest side (default 64; finer "
                        "follows thin parts more closely)")
    p.add_argument("--path", type=prim_path, metavar="CAGE_PATH",
                   help="where the cage made goes (default: SomiglianaCage beside the first "
                        "mesh)")
    p.add_argument("--time", type=time_code, metavar="T",
                   help="when the meshes or the cage are read (default: the default time)")
    p.add_argument("-o", "--out", required=True, metavar="OUTPUT", help="the layer to write")
    p.set_defaults(func=run, usage_error=p.error)


def run(args) -> int:
    from ..usd import make_cage_file, repair_cage_file

    existing_file(args.input)
    kwargs = {} if args.time is None else {"time": args.time}
    if args.meshes is not None:
        path, _, faces = make_cage_file(args.input, args.out, args.meshes,
                                        target_faces=args.faces, margin=args.margin,
                                        path=args.path, resolution=args.resolution,
                                        progress=progress(), **kwargs)
        print(f"{path}: a cage of {len(faces)} triangles around "
              f"{', '.join(args.meshes)}; wrote {args.out}")
        return 0
    repair = repair_cage_file(args.input, args.out, args.repair, **kwargs)
    if not repair.loops:
        print(f"{args.repair}: the cage is closed: nothing to fill; {args.out} not written")
        return 0
    print(f"{args.repair}: {repair.describe()}; wrote {args.out}")
    return 0
