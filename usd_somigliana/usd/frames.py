"""Frame specs: OpenUSD's ``1001:1100x2`` syntax, parsed once for every tool and function.

:func:`parse_frames` reads the frame specs of OpenUSD's own tools with
``UsdUtils.TimeCodeRange.CreateFromFrameSpec``; :func:`as_frames` also takes lists of
numbers. Frames are rounded to :data:`FRAME_DECIMALS` decimals, so that a spec's accumulated
strides and the same frame written directly are one frame.
"""

from __future__ import annotations

import math

import numpy as np
from pxr import Tf, UsdUtils

from ..checks import ParameterError

__all__ = ["FRAME_DECIMALS", "MAX_FRAMES", "as_frames", "parse_frames"]

#: Frame values are rounded to this many decimals, so that a spec's accumulated strides
#: (1 + 7 x 0.1 = 1.7000000000000002) and the same frame written directly (1.7) are one frame.
FRAME_DECIMALS = 9

#: Most frames one spec may produce: guards against specs such as "1:1e12" that would
#: otherwise enumerate forever.
MAX_FRAMES = 1_000_000


def parse_frames(spec: str) -> list[float]:
    """Frames of an OpenUSD frame spec, sorted and without duplicates.

    Parameters
    ----------
    spec : str
        Comma-separated parts, each ``FRAME``, ``START:END`` or ``START:ENDxSTRIDE`` as read
        by ``pxr.UsdUtils.TimeCodeRange.CreateFromFrameSpec`` (``1001``, ``1001:1100``,
        ``1001:1100x2``, ``1001:1010x0.25``, ``1, 5, 10:20``); spaces around parts are allowed.

    Returns
    -------
    list of float
        Ascending, unique, rounded to :data:`FRAME_DECIMALS` decimals.

    Raises
    ------
    ValueError
        If ``spec`` is not a string, is empty, has an empty or invalid part (zero stride,
        stride of the wrong sign, non-finite frames), or enumerates more than
        :data:`MAX_FRAMES` frames; the message names the spec.

    Examples
    --------
    >>> parse_frames("1:2x0.25")
    [1.0, 1.25, 1.5, 1.75, 2.0]
    >>> parse_frames("10, 1:3, 2")
    [1.0, 2.0, 3.0, 10.0]
    """
    if not isinstance(spec, str):
        raise ParameterError("frames", f"must be a frame spec string such as '1001:1100x2'; "
                                       f"got {spec!r}")
    parts = [part.strip() for part in spec.split(",")]
    if not spec.strip():
        raise ValueError(f"frame spec {spec!r} is empty; give e.g. '1001:1100'")
    frames: set[float] = set()
    for part in parts:
        if not part:
            raise ValueError(f"frame spec {spec!r} has an empty part")
        try:
            r = UsdUtils.TimeCodeRange.CreateFromFrameSpec(part)
        except Tf.ErrorException as exc:
            raise ValueError(f"invalid frame spec {spec!r}: {part!r} is not FRAME, START:END "
                             f"or START:ENDxSTRIDE ({_tf_message(exc)})") from None
        start, end, stride = r.startTimeCode.GetValue(), r.endTimeCode.GetValue(), r.stride
        if not (math.isfinite(start) and math.isfinite(end)) or not r.IsValid():
            raise ValueError(f"invalid frame spec {spec!r}: {part!r} is not a finite range")
        count = math.floor((end - start) / stride + 1e-9) + 1
        if count > MAX_FRAMES:
            raise ValueError(f"frame spec {spec!r}: {part!r} has {count} frames, more than "
                             f"{MAX_FRAMES}")
        for t in r:
            frames.add(round(t.GetValue(), FRAME_DECIMALS) + 0.0)
    if not frames:
        raise ValueError(f"frame spec {spec!r} has no frames")
    return sorted(frames)


def _tf_message(exc: Exception) -> str:
    """The last quoted message of a Tf error (without file and line)."""
    text = str(exc).strip()
    if "'" in text:
        inner = text[text.find(" : ") + 3:] if " : " in text else text
        return inner.strip().strip("'")
    return text


def as_frames(frames, name: str = "frames") -> list[float]:
    """Frames from a frame spec or numbers: sorted, unique, rounded as :func:`parse_frames`
    rounds; :class:`ParameterError` naming ``name`` otherwise."""
    if isinstance(frames, str):
        return parse_frames(frames)
    if isinstance(frames, (int, float, np.number)) and not isinstance(frames, bool):
        frames = [frames]
    try:
        values = [float(t) for t in frames]
    except (TypeError, ValueError):
        raise ParameterError(name, f"must be a frame spec or a list of numbers; got "
                                   f"{frames!r}") from None
    if not values:
        raise ParameterError(name, "is empty: give at least one frame")
    bad = [t for t in values if not math.isfinite(t)]
    if bad:
        raise ParameterError(name, f"must be finite; got {bad[0]!r}")
    return sorted({round(t, FRAME_DECIMALS) + 0.0 for t in values})
