"""Atomic file output: write to a temporary file next to the target, then move it into place.

Every file the package writes (bind and deform layers, the demo scene, the examples' pictures)
goes through :func:`atomic_output`, so that a failure never leaves a half-written file at the
output path and an existing file there stays as it was until the new one is complete.
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

__all__ = ["atomic_output", "temporary_name", "write_atomically"]


def temporary_name(path) -> Path:
    """A fresh hidden name next to ``path`` with its extension: ``.NAME.tmp-1a2b3c4d.EXT``
    (the same extension, so that writers choosing a format by extension choose the same)."""
    path = Path(path)
    return path.with_name(f".{path.stem}.tmp-{secrets.token_hex(4)}{path.suffix}")


@contextmanager
def atomic_output(path) -> Iterator[str]:
    """Yield a temporary path to write ``path`` through; move it into place on success.

    On a clean exit the temporary file (which the body must have written) gets the usual mode
    of a new file (0666 minus the umask) and replaces ``path`` with ``os.replace``; on any
    exception, KeyboardInterrupt included, it is removed and ``path`` is left alone.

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
    temp = temporary_name(target)
    try:
        yield str(temp)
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
