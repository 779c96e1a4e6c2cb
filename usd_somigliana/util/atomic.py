"""Atomic file output: one writer per target, a temporary file next to it, moved into place.

Every file the package writes (bind and deform layers, the demo scene, the examples' pictures)
goes through :func:`atomic_output`, so that

- a failure, an interrupt or a termination signal (see :mod:`usd_somigliana.util.signals`) never
  leaves a half-written file at the output path, nor the temporary file, and an existing file
  there stays as it was until the new one is complete;
- a second writer of the same output, while the first runs, is refused with
  :class:`OutputBusyError` (an exclusive lock on a hidden ``.NAME.EXT.lock`` file next to the
  output, held for the whole write and removed after it);
- temporary files of the same output left by a run that was killed outright (SIGKILL, a lost
  node) are removed by the next writer, which holds the lock, so no live process owns them.
"""

from __future__ import annotations

import os
import secrets
import socket
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from .signals import check_terminated

try:
    import fcntl
except ImportError:        # not POSIX: writes stay atomic, concurrent writers are not refused
    fcntl = None

__all__ = ["OutputBusyError", "atomic_output", "output_lock", "remove_stale",
           "temporary_name", "write_atomically"]


class OutputBusyError(OSError):
    """Another process is writing the same output file."""


def temporary_name(path) -> Path:
    """A fresh hidden name next to ``path`` with its extension: ``.NAME.tmp-1a2b3c4d.EXT``
    (the same extension, so that writers choosing a format by extension choose the same)."""
    path = Path(path)
    return path.with_name(f".{path.stem}.tmp-{secrets.token_hex(4)}{path.suffix}")


def _lock_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.lock")


@contextmanager
def output_lock(path) -> Iterator[None]:
    """Hold the exclusive writer's lock of an output file, or raise :class:`OutputBusyError`.

    The lock is ``flock`` on ``.NAME.EXT.lock`` next to the output (created, and removed when
    released); the holder's host and pid are written into it for the message of the refused.
    """
    target = Path(path)
    if fcntl is None:
        yield
        return
    lock = _lock_name(target)
    while True:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 200, 0).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise OutputBusyError(f"{target} is being written by another process ({holder}); "
                                  f"wait for it to finish or write to another file") from None
        # The path may have been removed (and re-created) by the previous holder between our
        # open and our lock: hold the lock of the file the path names now.
        try:
            same = os.path.samestat(os.fstat(fd), os.stat(lock))
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"host {socket.gethostname()}, pid {os.getpid()}\n".encode(), 0)
        yield
    finally:
        try:
            os.unlink(lock)
        except FileNotFoundError:
            pass
        os.close(fd)


def _remove_stale_temporaries(target: Path) -> None:
    """Remove temporary files of ``target`` left by killed runs (call holding its lock):
    ours (``.NAME.tmp-1a2b3c4d.EXT``) and the ones USD's layer save makes of them while it
    writes (``.NAME.tmp-1a2b3c4d.`` and 6 random characters, in place of the extension)."""
    token = "[0-9a-f]" * 8
    for pattern in (f".{target.stem}.tmp-*{target.suffix}",
                    f".{target.stem}.tmp-{token}.??????"):
        for stale in target.parent.glob(pattern):
            try:
                stale.unlink()
            except FileNotFoundError:
                pass


def remove_stale(path) -> bool:
    """Remove the temporary files of ``path`` that killed writers left, unless a live writer
    holds its lock (then leave everything alone and return False)."""
    try:
        with output_lock(path):
            _remove_stale_temporaries(Path(path))
    except OutputBusyError:
        return False
    return True


@contextmanager
def atomic_output(path) -> Iterator[str]:
    """Yield a temporary path to write ``path`` through; move it into place on success.

    Holds :func:`output_lock` throughout (a concurrent writer of ``path`` raises
    :class:`OutputBusyError` before anything is written) and first removes temporary files
    of ``path`` that killed runs left. On a clean exit the temporary file (which the body
    must have written) gets the usual mode of a new file (0666 minus the umask) and replaces
    ``path`` with ``os.replace``; on any exception, KeyboardInterrupt and
    :class:`usd_somigliana.util.signals.Terminated` included, it is removed and ``path`` is left
    alone.

    Examples
    --------
    >>> import os, tempfile
    >>> folder = tempfile.mkdtemp()
    >>> with atomic_output(os.path.join(folder, "out.txt")) as tmp:
    ...     _ = open(tmp, "w").write("done")
    >>> os.listdir(folder)
    ['out.txt']
    """
    target = Path(path)
    with output_lock(target):
        _remove_stale_temporaries(target)
        temp = temporary_name(target)
        try:
            yield str(temp)
            check_terminated()            # never publish after a termination signal
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(temp, 0o666 & ~umask)
            os.replace(temp, target)
        except BaseException:
            if temp.exists():
                temp.unlink()
            raise


def write_atomically(path, write) -> None:
    """Write ``path`` through ``write(temporary_path)`` (:func:`atomic_output`), creating its
    folder if needed; on failure ``path`` is left alone and no temporary file remains."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    with atomic_output(target) as temp:
        write(temp)
