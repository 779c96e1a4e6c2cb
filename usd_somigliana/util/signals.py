"""Termination signals as exceptions, so that every cleanup runs as for Ctrl-C.

Farm schedulers pre-empt tasks with SIGTERM, and a closed terminal sends SIGHUP. Python's
default for both is to die on the spot, leaving temporary files behind. Inside
:func:`terminate_on_signals` the long loops raise :class:`Terminated` at their next check
point (:func:`check_terminated`) instead, a ``BaseException`` like ``KeyboardInterrupt``, so
the ``finally`` and ``except BaseException`` blocks of the writers
(:func:`usd_somigliana.util.atomic.atomic_output`) remove what they started; the command line then
exits with 128 + the signal number (143 for SIGTERM, 129 for SIGHUP), as shells do.

Ctrl-C (SIGINT) is deferred the same way and raises ``KeyboardInterrupt`` at the check
point (exit code 130). Python's own handler raises it wherever the main thread is, and when
that is inside a callback from compiled code (USD's, numba's), the exception is printed and
dropped there, and the run went on to finish as if nothing had been pressed.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["DEFERRED", "SIGNALS", "Terminated", "check_terminated", "terminate_on_signals"]

#: The signals turned into :class:`Terminated`.
SIGNALS = (signal.SIGTERM, signal.SIGHUP)
#: Every signal deferred to the check points: :data:`SIGNALS` and SIGINT, which raises
#: ``KeyboardInterrupt`` there.
DEFERRED = SIGNALS + (signal.SIGINT,)


class Terminated(BaseException):
    """The process received a termination signal (``signum``)."""

    def __init__(self, signum: int):
        super().__init__(f"terminated by {signal.Signals(signum).name}")
        self.signum = signum

    def __reduce__(self):
        return type(self), (self.signum,)

    @property
    def exit_code(self) -> int:
        """128 + the signal number, the exit status shells report for it."""
        return 128 + self.signum


#: The signal received inside :func:`terminate_on_signals`, if any.
_received: int | None = None


def _on_signal(signum, _frame):
    """The first signal is noted, and the run stops at its next check point (the handler
    raising where the signal lands could be inside C++ calling Python, which would print the
    exception and go on); a second one raises at once."""
    global _received
    if _received is None:
        _received = signum
        return
    _raise(signum)


def _raise(signum: int):
    if signum == signal.SIGINT:
        raise KeyboardInterrupt
    raise Terminated(signum)


def check_terminated() -> None:
    """Raise :class:`Terminated` if a termination signal has arrived.

    The check points: every chunk of a bind, every batch of frames and every baked frame of
    a deformation, and the writers' final move (so nothing is published after a signal).
    """
    if _received is not None:
        _raise(_received)


@contextmanager
def terminate_on_signals() -> Iterator[None]:
    """Within the block, SIGTERM and SIGHUP raise :class:`Terminated`, SIGINT
    ``KeyboardInterrupt``, at the next check point (a second signal at once); a signal
    ignored on entry (``nohup``, a shell's background job) stays ignored.

    The previous handlers come back afterwards. Outside the main thread (where Python cannot
    install handlers) the block runs unchanged.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    global _received
    # A signal ignored when the run starts stays ignored: nohup ignores SIGHUP so that a
    # closed terminal does not stop the job, and shells start background jobs with SIGINT
    # ignored so that Ctrl-C reaches only the foreground.
    previous = {s: signal.signal(s, _on_signal) for s in DEFERRED
                if signal.getsignal(s) is not signal.SIG_IGN}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        _received = None
