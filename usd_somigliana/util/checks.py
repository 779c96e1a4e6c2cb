"""Argument checks shared by the public functions, each failure naming its argument.

Every check raises :class:`ParameterError`, a ``ValueError`` that carries the name of the
argument it is about, so that a caller with its own vocabulary (the command line names
options, the USD layer names attributes) can say the same thing in its own words without
rewriting the message text.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "ParameterError",
    "check_bool",
    "check_choice",
    "check_chunk_size",
    "check_dtype",
    "check_real",
    "interval_text",
]


class ParameterError(ValueError):
    """A ``ValueError`` about one named argument.

    Parameters
    ----------
    parameter : str
        The Python name of the argument (``"poisson_ratio"``, ``"prims"``).
    detail : str
        What is wrong, as it reads after the name (``"must be in (-1, 0.5); got 0.7"``).
    sep : str, default " "
        What separates the name from the detail in the message (``": "`` for messages such
        as ``"prims: /World/X does not exist on the stage"``).

    Attributes
    ----------
    parameter, detail, sep
        As given; ``str(error)`` is ``parameter + sep + detail``.
    """

    def __init__(self, parameter: str, detail: str, sep: str = " "):
        super().__init__(f"{parameter}{sep}{detail}")
        self.parameter, self.detail, self.sep = parameter, detail, sep

    def __reduce__(self):
        return type(self), (self.parameter, self.detail, self.sep)

    def renamed(self, name: str) -> str:
        """The message with ``name`` (an option, an attribute) in place of the parameter."""
        return f"{name}{self.sep}{self.detail}"


def interval_text(lo: float, hi: float, lo_open: bool, hi_open: bool) -> str:
    """``"(-1, 0.5)"``, ``"[0, 1]"``, ``"[0, inf)"``: an interval as the messages write it."""
    return ("(" if lo_open else "[") + f"{lo:g}, {hi:g}" + (")" if hi_open else "]")


def check_real(value, name: str, lo: float, hi: float, lo_open: bool, hi_open: bool) -> float:
    """A real number (int, float or numpy scalar; not bool or str) in an interval, as float.

    Raises
    ------
    ParameterError
        ``"<name> must be a number in <interval>; got <value>"`` for a non-number,
        ``"<name> must be in <interval>; got <value>"`` for NaN, infinities and values out of
        the interval.
    """
    interval = interval_text(lo, hi, lo_open, hi_open)
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.number)):
        raise ParameterError(name, f"must be a number in {interval}; got {value!r}")
    v = float(value)
    ok = math.isfinite(v) and (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
    if not ok:
        raise ParameterError(name, f"must be in {interval}; got {value!r}")
    return v


def check_choice(value, name: str, choices: tuple[str, ...]) -> str:
    """One of a tuple of strings; ``"<name> must be one of 'a', 'b'; got 'c'"`` otherwise."""
    if not isinstance(value, str) or value not in choices:
        raise ParameterError(name, f"must be one of {', '.join(map(repr, choices))}; "
                                   f"got {value!r}")
    return value


def check_bool(value, name: str) -> bool:
    """A bool (Python or numpy); ``"<name> must be a bool; got ..."`` otherwise."""
    if not isinstance(value, (bool, np.bool_)):
        raise ParameterError(name, f"must be a bool; got {value!r}")
    return bool(value)


def check_dtype(dtype, name: str = "dtype") -> np.dtype:
    """A floating precision: numpy.float32 or numpy.float64 (anything ``np.dtype`` reads)."""
    try:
        dt = np.dtype(dtype)
    except TypeError:
        raise ParameterError(name, f"must be numpy.float32 or numpy.float64; "
                                   f"got {dtype!r}") from None
    if dt not in (np.dtype(np.float32), np.dtype(np.float64)):
        raise ParameterError(name, f"must be numpy.float32 or numpy.float64; got {dtype!r}")
    return dt


def check_chunk_size(chunk_size, name: str = "chunk_size") -> int | None:
    """None or a positive integer (not bool)."""
    if chunk_size is not None and (not isinstance(chunk_size, (int, np.integer))
                                   or isinstance(chunk_size, bool) or chunk_size <= 0):
        raise ParameterError(name, f"must be a positive integer or None; got {chunk_size!r}")
    return None if chunk_size is None else int(chunk_size)
