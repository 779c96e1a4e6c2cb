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

from ..util.checks import ParameterError

__all__ = ["FRAME_DECIMALS", "MAX_FRAMES", "as_frames", "frame_stride", "frame_text",
           "frames_spec", "parse_frames", "velocity_neighbours"]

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
        ``1001:1100x2``, ``1001:1010x0.25``, ``1100:1001x-1``, ``-5:3``, ``1, 5, 10:20``);
        spaces around parts are allowed. A reversed range needs its negative stride.

    Returns
    -------
    list of float
        Ascending, unique, rounded to :data:`FRAME_DECIMALS` decimals.

    Raises
    ------
    ValueError
        If ``spec`` is not a string, is empty, has an empty or invalid part (zero stride,
        stride of the wrong sign, a range whose end precedes its start without a negative
        stride such as ``10:5``, non-finite frames), or enumerates more than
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
        if end < start and "x" not in part:
            raise ValueError(f"frame spec {spec!r}: {part!r} runs backwards; a reversed range "
                             f"needs a negative stride ({_reversed(part)}), or write "
                             f"{_forward(part)}")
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


def _reversed(part: str) -> str:
    return f"{part}x-1"


def _forward(part: str) -> str:
    start, _, end = part.partition(":")
    return f"{end.strip()}:{start.strip()}"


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


def frame_text(t: float) -> str:
    """A frame as specs and file names write it: ``1001``, ``1001.25`` (15 digits)."""
    return format(float(t), ".15g")


def frames_spec(frames: list) -> str:
    """A frame spec of ascending frames, the inverse of :func:`parse_frames`: ``A:B``,
    ``A:BxS`` when they are evenly spaced, else a comma-separated list."""
    if len(frames) == 1:
        return frame_text(frames[0])
    steps = np.diff(frames)
    if np.allclose(steps, steps[0], rtol=0, atol=1e-9):
        stride = float(steps[0])
        tail = "" if abs(stride - 1.0) < 1e-12 else f"x{frame_text(stride)}"
        return f"{frame_text(frames[0])}:{frame_text(frames[-1])}{tail}"
    return ",".join(frame_text(t) for t in frames)


def frame_stride(spec) -> float | None:
    """The stride of a one-part ``START:ENDxSTRIDE`` frame spec (``1001:1100x2`` gives 2),
    else None (a list, several parts, or no stride given)."""
    if not isinstance(spec, str) or "," in spec or "x" not in spec:
        return None
    try:
        return float(UsdUtils.TimeCodeRange.CreateFromFrameSpec(spec.strip()).stride)
    except Tf.ErrorException:
        return None


def velocity_neighbours(frames: list, within: list, span: tuple | None,
                        stride: float | None = None) -> tuple:
    """The frames beyond the ends of ``frames`` whose points the end velocities difference.

    A bake of ``frames`` that is one run of a longer range ``within`` (a farm chunk) takes
    the velocities at its first and last frames from the neighbouring frames of ``within``,
    so that the chunks together equal one bake of ``within``. At the ends of ``within`` the
    neighbour is one spacing further out (the spacing of the two end frames, or ``stride``,
    or 1 for a single frame) and is used only where something is animated there: inside
    ``span``, the time range of the authored samples that move the result. Beyond it every
    frame holds the same points, so a one-sided difference gives the same velocity.

    Parameters
    ----------
    frames : list of float
        Ascending frames to write; a contiguous run of ``within``.
    within : list of float
        Ascending frames of the whole range.
    span : (float, float) or None
        First and last authored sample that moves the result (None: nothing is animated).
    stride : float > 0, optional

    Returns
    -------
    (before, after) : float or None each
        None where the end velocity is one-sided.

    Raises
    ------
    ParameterError
        If ``frames`` is not a contiguous run of ``within`` (naming ``within``).
    """
    index = {t: i for i, t in enumerate(within)}
    outside = [t for t in frames if t not in index]
    if outside:
        raise ParameterError("within", f"must contain every frame written; {len(outside)} of "
                                       f"them are not among its frames {within[0]:g} to "
                                       f"{within[-1]:g} (first {outside[0]:g})")
    first = index[frames[0]]
    if within[first:first + len(frames)] != list(frames):
        skipped = next(t for t in within[first:] if t not in set(frames))
        raise ParameterError("within", f"must hold the frames written as one run of "
                                       f"consecutive frames; they skip its frame {skipped:g}")
    last = first + len(frames) - 1

    def outward(end: float, inner: float | None, sign: float) -> float | None:
        step = abs(end - inner) if inner is not None else (stride or 1.0)
        t = round(end + sign * step, FRAME_DECIMALS) + 0.0
        return t if span is not None and span[0] <= t <= span[1] else None

    before = within[first - 1] if first > 0 else outward(
        within[0], within[1] if len(within) > 1 else None, -1.0)
    after = within[last + 1] if last + 1 < len(within) else outward(
        within[-1], within[-2] if len(within) > 1 else None, 1.0)
    return before, after
