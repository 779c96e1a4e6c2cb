"""Rotations: the log and exponential maps, the Cayley (Gibbs) map, polar rotations.

The maps between rotations and their Lie-algebra vectors that the corotational deformation
blends and averages face and vertex rotations with (docs/theory.md section 6, steps 2-3),
batched over any leading axes. Rotations are 3x3 (2x2 in 2D) matrices acting on column
vectors.
"""

from __future__ import annotations

import numpy as np

from ..util import tolerances as tol
from .mesh import cross, dot, unit

__all__ = [
    "edge_frames",
    "exp_rotation",
    "from_gibbs_vector",
    "gibbs_vector",
    "log_rotation",
    "polar_rotation",
    "raise_cayley_singular",
    "rotation_2d",
    "skew",
    "wrap_angle",
]


def skew(w: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 3, 3) cross-product matrices [w]_x."""
    w = np.asarray(w, dtype=np.float64)
    out = np.zeros(w.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -w[..., 2], w[..., 1]
    out[..., 1, 0], out[..., 1, 2] = w[..., 2], -w[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -w[..., 1], w[..., 0]
    return out


def log_rotation(R: np.ndarray) -> np.ndarray:
    """Rotation vectors of (..., 3, 3) rotations, accurate at every angle up to pi.

    Below 90 degrees the axis comes from the skew part; beyond it from the symmetric part
    (R + R^T)/2 - cos(theta) I = (1 - cos(theta)) k k^T, which stays well conditioned at
    180 degrees. At 180 degrees (skew part below ``tolerances.LOG_MAP_PI``) the sign of the
    axis is canonical (largest component positive), so that neighbouring faces turned by
    exactly 180 degrees agree.
    """
    tr = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]
    c = np.clip(0.5 * (tr - 1.0), -1.0, 1.0)
    v = 0.5 * np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0],
                        R[..., 1, 0] - R[..., 0, 1]], axis=-1)
    s = np.linalg.norm(v, axis=-1)
    theta = np.arctan2(s, c)
    factor = np.where(s > 0.0, theta / np.where(s > 0.0, s, 1.0), 1.0)
    omega = v * factor[..., None]
    wide = c < 0.0
    if wide.any():
        Rw, vw, cw, tw = R[wide], v[wide], c[wide], theta[wide]
        B = 0.5 * (Rw + np.swapaxes(Rw, -1, -2)) - cw[:, None, None] * np.eye(3)
        j = np.argmax(np.diagonal(B, axis1=-2, axis2=-1), axis=-1)
        k = B[np.arange(B.shape[0]), :, j]
        k = k / np.linalg.norm(k, axis=-1)[:, None]
        flip = (dot(k, vw) < 0.0) & (np.linalg.norm(vw, axis=-1) > tol.LOG_MAP_PI)
        k[flip] *= -1.0
        omega[wide] = tw[:, None] * k
    return omega


def exp_rotation(w: np.ndarray) -> np.ndarray:
    """Rotations (..., 3, 3) of rotation vectors (..., 3) (Rodrigues' formula)."""
    th = np.linalg.norm(w, axis=-1)
    small = th < 1e-4
    ths = np.where(small, 1.0, th)
    a = np.where(small, 1.0 - th * th / 6.0, np.sin(ths) / ths)
    half = np.where(small, 0.5 - th * th / 24.0, 2.0 * (np.sin(0.5 * ths) / ths) ** 2)
    K = skew(w)
    return np.eye(3) + a[..., None, None] * K + half[..., None, None] * (K @ K)


def gibbs_vector(R: np.ndarray) -> np.ndarray:
    """Cayley (Gibbs) vectors tan(theta/2) k of (..., 3, 3) rotations.

    The Cayley map of the authors' code, cay(M) = (I - M)(I + M)^-1, sends a rotation with
    Gibbs vector q to the skew matrix -[q]_x and back, so cay(blend cay(R)) is the rotation
    of Gibbs vector blend q. Raises ValueError at 180 degrees, where it is singular.
    """
    den = 1.0 + R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]
    bad = den <= tol.CAYLEY_SINGULAR
    if bad.any():
        raise_cayley_singular(np.argwhere(bad)[0][-2:])
    v = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0],
                  R[..., 1, 0] - R[..., 0, 1]], axis=-1)
    return v / den[..., None]


def from_gibbs_vector(q: np.ndarray) -> np.ndarray:
    """Rotations (..., 3, 3) of Gibbs vectors (..., 3)."""
    K = skew(q)
    f = 2.0 / (1.0 + dot(q, q))
    return np.eye(3) + f[..., None, None] * (K + K @ K)


def polar_rotation(M: np.ndarray) -> np.ndarray:
    """Rotation factor (det +1) of the polar decomposition of (..., 3, 3) matrices."""
    U, _, Vt = np.linalg.svd(M)
    R = U @ Vt
    neg = np.linalg.det(R) < 0.0
    if neg.any():
        U[neg, :, -1] *= -1.0
        R[neg] = U[neg] @ Vt[neg]
    return R


def rotation_2d(theta: np.ndarray) -> np.ndarray:
    """(...,) angles -> (..., 2, 2) rotation matrices."""
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([np.stack([c, -s], axis=-1), np.stack([s, c], axis=-1)], axis=-2)


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Wrap angles to (-pi, pi]."""
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


def edge_frames(t: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Frames [unit(t), n x unit(t), n] as columns: (..., 3, 3)."""
    t = unit(t)
    return np.stack([t, cross(n, t), n], axis=-1)


def raise_cayley_singular(where) -> None:
    """Raise the ValueError of rotation_blend="cayley" at 180 degrees; ``where`` is
    (frame, face)."""
    fr, k = (int(i) for i in where)
    raise ValueError(f"rotation_blend='cayley' is singular: face {k} of frame {fr} is rotated "
                     f"by 180 degrees relative to the global rotation; use rotation_blend='log'")
