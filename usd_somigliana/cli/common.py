"""What the subcommands share once their arguments are parsed: data errors, progress,
verbose lines, opening the input stage, and the bound prims a ``--mask`` selects."""

from __future__ import annotations

import os
import sys


class DataError(Exception):
    """A data error found by the command itself (exit 1)."""


def progress():
    return True if sys.stderr.isatty() else None


def say(args, message: str) -> None:
    if args.verbose:
        print(message, file=sys.stderr)


def existing_file(path: str) -> str:
    if not os.path.isfile(path):
        raise DataError(f"{path}: no such file")
    return path


def open_stage(path: str, *, resolved: bool = True):
    """The stage of ``path``; with ``resolved``, a sublayer, reference or payload that does
    not resolve is a data error naming it (``check`` reports those itself)."""
    from pxr import Usd

    from ..usd.composition import require_resolved

    existing_file(path)
    stage = Usd.Stage.Open(path)
    if stage is None:
        raise DataError(f"{path}: USD could not open it")
    if resolved:
        require_resolved(stage, path)
    return stage


def log_lines():
    """One line per unit of farm work on stderr, when it is not a terminal (logs)."""
    if sys.stderr.isatty():
        return None
    return lambda line: print(line, file=sys.stderr, flush=True)


def masked_prims(path: str, mask: list[str]) -> list[str]:
    """The bound prims at or under the --mask paths (OpenUSD's population-mask sense)."""
    from ..usd import bound_prims

    stage = open_stage(path)
    prims = []
    for root in mask:
        if not stage.GetPrimAtPath(root):
            raise DataError(f"--mask: {root} does not exist in {path}")
        found = [str(p.GetPath()) for p in bound_prims(stage, root)]
        if not found:
            raise DataError(f"--mask: no prim at or under {root} has SomiglianaBindingAPI "
                             f"applied")
        prims += [p for p in found if p not in prims]
    return prims


def fmt(value) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    if value == "":
        return '""'
    return str(value)
