"""Compiled per-point finishing steps of the deformer (numba, compiled on first use).

After the one (N, B) x (B, ncol * frames) product of :mod:`usd_somigliana.deformation.evaluation`, every
point needs a tiny amount of work per frame: a 3x3 (2x2) solve for the local variant, a
rotation for the global one, plus the evaluation origin. In numpy those steps cost more than
the product itself (temporaries of size N x frames x 12 in float64); here they read the product
once, in its own dtype, and write the (frames, N, d) float64 result directly.

The kernels are serial: they do a few dozen operations per point and frame, a few percent of
the product they follow, and on a machine shared with other work a parallel region's thread
start-up and synchronisation would cost more than that (``benchmarks/bench_deform.py``).

Nothing here is compiled at import: importing this module defines the functions, numba
compiles them (or loads them from its on-disk cache) on first call.
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: Points per block: the kernels walk the product row-block by row-block (a block of rows of
#: a 34-frame float32 product is ~400 kB, inside L2) and write each frame's slice of the block
#: contiguously.
BLOCK = 256


@njit(cache=True)
def solve_frames_3d(P, center, out):  # pragma: no cover - compiled
    """out[j, n] = center[j] + M^-1 b, M = P[n, 12j:12j+9] (row-major), b = P[n, 12j+9:12j+12].

    The 3x3 system is solved by its adjugate in float64: x = (b0 (r1 x r2) + b1 (r2 x r0)
    + b2 (r0 x r1)) / det, r the rows of M.
    """
    n_points = P.shape[0]
    n_frames = out.shape[0]
    for n0 in range(0, n_points, BLOCK):
        n1 = min(n_points, n0 + BLOCK)
        for j in range(n_frames):
            for n in range(n0, n1):
                m = P[n, 12 * j:12 * j + 12]
                a00, a01, a02 = np.float64(m[0]), np.float64(m[1]), np.float64(m[2])
                a10, a11, a12 = np.float64(m[3]), np.float64(m[4]), np.float64(m[5])
                a20, a21, a22 = np.float64(m[6]), np.float64(m[7]), np.float64(m[8])
                b0, b1, b2 = np.float64(m[9]), np.float64(m[10]), np.float64(m[11])
                # rows' cross products: c12 = r1 x r2, c20 = r2 x r0, c01 = r0 x r1
                c12x = a11 * a22 - a12 * a21
                c12y = a12 * a20 - a10 * a22
                c12z = a10 * a21 - a11 * a20
                c20x = a21 * a02 - a22 * a01
                c20y = a22 * a00 - a20 * a02
                c20z = a20 * a01 - a21 * a00
                c01x = a01 * a12 - a02 * a11
                c01y = a02 * a10 - a00 * a12
                c01z = a00 * a11 - a01 * a10
                inv = 1.0 / (a00 * c12x + a01 * c12y + a02 * c12z)
                out[j, n, 0] = center[j, 0] + (b0 * c12x + b1 * c20x + b2 * c01x) * inv
                out[j, n, 1] = center[j, 1] + (b0 * c12y + b1 * c20y + b2 * c01y) * inv
                out[j, n, 2] = center[j, 2] + (b0 * c12z + b1 * c20z + b2 * c01z) * inv


@njit(cache=True)
def solve_frames_2d(P, center, out):  # pragma: no cover - compiled
    """2D counterpart of :func:`solve_frames_3d`: P[n, 6j:6j+4] is M, P[n, 6j+4:6j+6] is b."""
    n_points = P.shape[0]
    n_frames = out.shape[0]
    for n0 in range(0, n_points, BLOCK):
        n1 = min(n_points, n0 + BLOCK)
        for j in range(n_frames):
            for n in range(n0, n1):
                m = P[n, 6 * j:6 * j + 6]
                a00, a01 = np.float64(m[0]), np.float64(m[1])
                a10, a11 = np.float64(m[2]), np.float64(m[3])
                b0, b1 = np.float64(m[4]), np.float64(m[5])
                inv = 1.0 / (a00 * a11 - a01 * a10)
                out[j, n, 0] = center[j, 0] + (a11 * b0 - a01 * b1) * inv
                out[j, n, 1] = center[j, 1] + (a00 * b1 - a10 * b0) * inv


@njit(cache=True)
def rotate_frames(P, R, center, out):  # pragma: no cover - compiled
    """out[j, n] = center[j] + R[j] y with y = P[n, d j : d j + d] (global variant, Green, MVC
    with R = I)."""
    n_points = P.shape[0]
    n_frames, d = out.shape[0], out.shape[2]
    for n0 in range(0, n_points, BLOCK):
        n1 = min(n_points, n0 + BLOCK)
        for j in range(n_frames):
            for n in range(n0, n1):
                o = d * j
                for a in range(d):
                    acc = center[j, a]
                    for b in range(d):
                        acc += R[j, a, b] * np.float64(P[n, o + b])
                    out[j, n, a] = acc
