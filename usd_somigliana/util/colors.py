"""Colours for values on points: a perceptual ramp and a few distinct category colours.

The ramp runs from dark blue-violet through teal and green to yellow, with lightness rising
evenly along it (the anchors are the viridis colour map's, sampled at eleven even steps), so
that equal steps of a value look like equal steps of colour and the ramp reads in grey too.
Colours are returned as linear RGB, what ``primvars:displayColor`` holds: the anchors are
sRGB-encoded and decoded here, so a viewer that encodes its output shows the ramp as designed.
"""

from __future__ import annotations

import numpy as np

__all__ = ["CATEGORY_COLORS", "ramp", "srgb_to_linear"]

#: The ramp's anchors, sRGB in [0, 1], low to high.
_ANCHORS = np.array([
    (0.267, 0.005, 0.329), (0.283, 0.141, 0.458), (0.254, 0.265, 0.530),
    (0.207, 0.372, 0.553), (0.164, 0.471, 0.558), (0.128, 0.567, 0.551),
    (0.135, 0.659, 0.518), (0.267, 0.749, 0.441), (0.478, 0.821, 0.318),
    (0.741, 0.873, 0.150), (0.993, 0.906, 0.144),
])

#: sRGB colours of the point categories of a binding: inside, outside, on the cage, in an
#: overlap (grey, orange, red, purple: told apart with the common colour-vision deficiencies).
CATEGORY_COLORS = np.array([
    (0.70, 0.70, 0.70), (0.90, 0.60, 0.00), (0.84, 0.15, 0.16), (0.58, 0.40, 0.74),
])


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    """sRGB-encoded values in [0, 1] to linear ones (the standard's piecewise curve)."""
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def ramp(values: np.ndarray, low: float, high: float) -> np.ndarray:
    """(n, 3) linear RGB colours of ``values`` (n,) on the ramp from ``low`` to ``high``
    (values outside are clamped; NaN gets the low end; ``high == low`` gives the middle)."""
    v = np.asarray(values, dtype=np.float64)
    span = high - low
    t = np.full(v.shape, 0.5) if not span > 0 else (v - low) / span
    t = np.clip(np.nan_to_num(t, nan=0.0), 0.0, 1.0) * (len(_ANCHORS) - 1)
    i = np.minimum(t.astype(np.int64), len(_ANCHORS) - 2)
    w = (t - i)[:, None]
    return srgb_to_linear((1.0 - w) * _ANCHORS[i] + w * _ANCHORS[i + 1])
