"""The option groups and argument types every subcommand shares: prim paths, frame specs,
numbers, the evaluation parameters of the parameter table, the farm cluster.

Argument types raise ``argparse.ArgumentTypeError``: argparse turns them into usage errors
(exit 2) that name the option."""

from __future__ import annotations

import argparse
import math
import re
import sys

from ..compression import MAX_TOLERANCE, check_tolerance
from ..parameters import BIND_OPTIONS, OVERRIDABLE
from ..util.checks import ParameterError

PROG = "usdsomigliana"


def parameter_type(entry):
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


def number(text: str) -> float:
    """The float ``text`` spells, or nan when it spells none."""
    try:
        return float(text)
    except ValueError:
        return math.nan


def time_code(text: str) -> float:
    value = number(text)
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"--time must be a finite number; got {text!r}")
    return value


def positive_int(option: str):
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


def tolerance(text: str) -> float:
    """--tolerance: a number in [0, MAX_TOLERANCE) (0: dense and exact)."""

    try:
        value = float(text)
        check_tolerance(value)
    except (ValueError, ParameterError):
        raise argparse.ArgumentTypeError(
            f"must be a number in [0, {MAX_TOLERANCE:g}) (a fraction of the cage's extent; 0 "
            f"for dense, exact coordinates); got {text!r}") from None
    return value


def ratio(text: str) -> float:
    value = number(text)
    if not (value >= 1.0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"must be a number >= 1; got {text!r}")
    return value


def address(text: str) -> str:
    if not text.strip() or any(c.isspace() for c in text.strip()):
        raise argparse.ArgumentTypeError(f"--scheduler must be an address such as "
                                         f"tcp://host:8786; got {text!r}")
    return text.strip()


def prim_path(text: str) -> str:
    from pxr import Sdf

    if not Sdf.Path.IsValidPathString(text) or not Sdf.Path(text).IsAbsolutePath() \
            or not Sdf.Path(text).IsPrimPath():
        raise argparse.ArgumentTypeError(f"{text!r} is not an absolute prim path "
                                         f"(like /World/Body)")
    return text


def binding_name(text: str) -> str:
    """--name / --binding: a binding's name (see :func:`usd_somigliana.usd.check_binding_name`)."""
    from ..usd.schema import check_binding_name

    try:
        return check_binding_name(text)
    except ParameterError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("name ")) from None


def prim_paths(text: str) -> list[str]:
    paths = [p.strip() for p in text.split(",") if p.strip()]
    if not paths:
        raise argparse.ArgumentTypeError("expected PRIM[,PRIM...]; got an empty list")
    return [prim_path(p) for p in paths]


def frames(text: str) -> str:
    """A valid frame spec, kept as given (its stride matters to the end velocities)."""
    from ..usd import parse_frames

    try:
        parse_frames(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


#: The options whose value is a frame spec, which may start with a minus sign.
FRAME_OPTIONS = ("--frames", "--within")


#: A frame spec that starts with a negative frame (``-5:3``, ``-10``, ``-2.5:4x0.5,7``).
NEGATIVE_SPEC = re.compile(r"^-(\d|\.\d)")


def joined_frame_specs(argv):
    """``argv`` with ``--frames -5:3`` joined into ``--frames=-5:3``.

    argparse reads a value that starts with ``-`` as an option unless it is a plain negative
    number, so a frame spec starting with a negative frame would need the ``=`` form;
    OpenUSD's tools take it after a space.
    """
    args = list(sys.argv[1:] if argv is None else argv)
    out = []
    i = 0
    while i < len(args):
        if args[i] in FRAME_OPTIONS and i + 1 < len(args) and NEGATIVE_SPEC.match(args[i + 1]):
            out.append(f"{args[i]}={args[i + 1]}")
            i += 2
        else:
            out.append(args[i])
            i += 1
    return out


def add_cluster(parser, what: str, workers_default: str, group: bool = False) -> None:
    """--workers K | --scheduler ADDRESS (the Dask cluster of a farm run)."""
    target = parser if group else parser.add_argument_group("farm runs")
    both = target.add_mutually_exclusive_group()
    both.add_argument("--workers", type=positive_int("--workers"), metavar="K",
                      help=f"{what} on a local Dask cluster of K worker processes "
                           f"{workers_default}")
    both.add_argument("--scheduler", type=address, metavar="ADDRESS",
                      help=f"{what} on the running Dask cluster whose scheduler is at "
                           f"ADDRESS (tcp://host:8786)")


def primvar_name(text: str) -> str:
    """--weightPrimvar: a primvar name, with or without its ``primvars:`` namespace."""
    name = text.strip().removeprefix("primvars:")
    if not name or any(c.isspace() for c in name):
        raise argparse.ArgumentTypeError(f"must be a primvar name such as mask or "
                                         f"primvars:mask; got {text!r}")
    return name


def add_parameters(parser: argparse.ArgumentParser, what: str, stored: bool) -> None:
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
            kind = {"type": primvar_name}
            values = ""
        else:
            kind = {"type": parameter_type(entry)}
            values = f", in {entry.range_text}"
        metavar = None if entry.value == "choice" else entry.metavar  # show the choices
        group.add_argument(entry.flag, metavar=metavar, dest=entry.name,
                           help=f"{entry.doc}{values}; {default}", **kind)


def parameters(args) -> dict:
    """The evaluation parameters the command's options give (None: not given)."""
    entries = BIND_OPTIONS if args.command == "bind" else OVERRIDABLE
    return {entry.name: getattr(args, entry.name) for entry in entries}
