"""``usdsomigliana inspect``: what a binding does, as colours on its points in a new layer."""

from __future__ import annotations

import argparse
import time

from .common import existing_file, say
from .options import binding_name, prim_path


def _indices(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected cage vertex indices like 3 or 3,7,12; got "
                                         f"{text!r}") from None
    if not values or min(values) < 0:
        raise argparse.ArgumentTypeError(f"expected indices >= 0; got {text!r}")
    return values


def _index(text: str) -> int:
    values = _indices(text)
    if len(values) != 1:
        raise argparse.ArgumentTypeError(f"expected one cage face index; got {text!r}")
    return values[0]


def add_parser(sub, common) -> None:
    """The ``inspect`` subcommand's options."""
    p = sub.add_parser(
        "inspect", parents=[common], help="colour a bound prim's points by what its binding does",
        description="Write OUTPUT: a layer that sublayers INPUT and gives the bound prim "
                    "primvars:displayColor (vertex; a colour ramp whose range the layer's "
                    "comment gives, or one colour per category) and the raw values as "
                    "primvars:somigliana:inspect, so that any viewer shows them.")
    p.add_argument("input", metavar="INPUT", help="a file with the bound prim (a bind layer)")
    p.add_argument("--prim", required=True, type=prim_path, metavar="PRIM",
                   help="the bound prim")
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--influence", type=_indices, metavar="V[,V...]",
                      help="how much these cage vertices move each point (the norm of "
                           "their coordinates, summed)")
    what.add_argument("--face-influence", type=_index, metavar="F", dest="face_influence",
                      help="how much this cage triangle moves each point")
    what.add_argument("--outside", action="store_true",
                      help="the points bound outside (orange), on (red) or in an overlap "
                           "(purple) of the cage, and their distances to it")
    what.add_argument("--error", action="store_true",
                      help="a compressed binding's error per point over the cage's extent, "
                           "against its dense rows (recomputed)")
    what.add_argument("--stretch", metavar="FRAME",
                      help="the area stretch around each point at FRAME (1 at rest)")
    p.add_argument("--binding", type=binding_name, metavar="NAME",
                   help="inspect the prim's binding of this name (bind --name; default: its "
                        "unnamed binding)")
    p.add_argument("-o", "--out", required=True, metavar="OUTPUT", help="the layer to write")
    p.set_defaults(func=run, usage_error=p.error)


def run(args) -> int:
    from ..usd import inspect_file

    existing_file(args.input)
    start = time.perf_counter()
    found = inspect_file(args.input, args.out, args.prim, influence=args.influence,
                         face_influence=args.face_influence, outside=args.outside,
                         error=args.error, stretch=args.stretch, binding=args.binding)
    if found.categories is not None:
        detail = ", ".join(f"{count} {name}" for name, count in found.categories.items())
    else:
        detail = f"from {found.low:.4g} to {found.high:.4g}"
    print(f"{found.prim}: {found.what}: {detail}; wrote {args.out}")
    say(args, f"inspected in {time.perf_counter() - start:.2f} s")
    return 0
