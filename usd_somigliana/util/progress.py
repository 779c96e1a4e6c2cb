"""Progress reporting: a bar on a terminal, silence in logs and CI, or a user callable."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable

from .checks import ParameterError


class _Null:
    def __call__(self, done: int) -> None:
        pass

    def close(self) -> None:
        pass


class _Callback:
    def __init__(self, fn: Callable[[int, int], None], total: int):
        self.fn, self.total = fn, total

    def __call__(self, done: int) -> None:
        self.fn(int(done), self.total)

    def close(self) -> None:
        pass


class _Bar:
    """A one-line text bar on a terminal stream, redrawn at most every 0.1 s."""

    def __init__(self, total: int, label: str, stream):
        self.total, self.label, self.stream = max(int(total), 1), label, stream
        self.start = time.perf_counter()
        self.last = 0.0
        self.drawn = False

    def __call__(self, done: int) -> None:
        now = time.perf_counter()
        if done < self.total and now - self.last < 0.1:
            return
        self.last = now
        frac = min(done / self.total, 1.0)
        width = 30
        fill = round(width * frac)
        elapsed = now - self.start
        eta = elapsed * (1 - frac) / frac if frac > 0 else 0.0
        self.stream.write(f"\r{self.label} [{'#' * fill}{'.' * (width - fill)}] "
                          f"{done}/{self.total} {elapsed:5.1f}s eta {eta:5.1f}s")
        self.stream.flush()
        self.drawn = True

    def close(self) -> None:
        if self.drawn:
            self.stream.write("\n")
            self.stream.flush()


def check_progress(progress):
    """``progress`` if it is None, a bool or a callable(done, total);
    :class:`~usd_somigliana.util.checks.ParameterError` naming ``progress`` otherwise."""
    if progress is None or isinstance(progress, bool) or callable(progress):
        return progress
    raise ParameterError("progress", f"must be None, a bool or a callable(done, total); "
                                     f"got {progress!r}")


def make_progress(progress, total: int, label: str):
    """Turn the public ``progress`` argument into a reporter ``r(done)`` with ``r.close()``.

    ``progress`` is None/False (silent), True (a bar on stderr, only when stderr is a
    terminal, so logs and CI stay quiet) or a callable ``progress(done, total)``.
    """
    if progress is None or progress is False:
        return _Null()
    if progress is True:
        stream = sys.stderr
        if hasattr(stream, "isatty") and stream.isatty():
            return _Bar(total, label, stream)
        return _Null()
    return _Callback(check_progress(progress), total)
