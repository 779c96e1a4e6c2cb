"""Numba kernels for the 2D (polygon) coordinates, in closed form.

Every integral over a cage edge is elementary. For edge k from p0 to p1 (length L, unit
tangent tau, outward unit normal n = (tau_y, -tau_x)) and a query point x, write
y = x + s tau - h n with h = (x - p0).n the signed height of x over the edge line (positive
outside), s in [s0, s1], s0 = (p0 - x).tau, s1 = (p1 - x).tau, R^2 = s^2 + h^2, and

- alpha = atan2(-h L, s0 s1 + h^2) = atan2(r0 x r1, r0 . r1) (r0 = p0 - x, r1 = p1 - x), the
  signed angle that the edge subtends at x (= -h int ds/R^2; atan2 keeps it continuous off
  the edge and exactly 0 on its extended line),
- A1 = int s ds/R^2 = log(R1/R0),
- int log R ds = s1 log R1 - s0 log R0 - L - h alpha,
- h^3 int ds/R^4 = (s1 h/R1^2 - s0 h/R0^2)/2 - alpha/2, h^2 int s ds/R^4 = -(h^2/R1^2 - h^2/R0^2)/2,
  and the higher moments by s^2 = R^2 - h^2.

Only products such as h int ds/R^2 appear, never int ds/R^2 alone, so nothing blows up for
points near an edge line; the only singularities are the genuine ones on the cage.

The skew weight w_i of the Somigliana vertex matrix (the ``w`` field of the 2D layout) obeys
the exact identity w_i = psi_i/L_i - psi_{i-1}/L_{i-1} (the log|x - v_i| terms of the two edges
at vertex i cancel), which is how it is evaluated: it is what makes the nu -> infinity limit
of SC the 2D Green (Cauchy-Green) deformation.

The kernels run in parallel over points (``prange``), write straight into the caller's
output rows, and are compiled on first call (``cache=True`` keeps the machine code on disk).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

_INV_2PI = 1.0 / (2.0 * math.pi)
_INV_PI = 1.0 / math.pi
_INV_4PI = 1.0 / (4.0 * math.pi)


@njit(cache=True, parallel=True)
def _classify_kernel(cage, pts, winding, dist):  # pragma: no cover - compiled
    V = cage.shape[0]
    for p in prange(pts.shape[0]):
        x = pts[p, 0]
        y = pts[p, 1]
        tot = 0.0
        dmin = np.inf
        for k in range(V):
            j = k + 1 if k + 1 < V else 0
            ax = cage[k, 0] - x
            ay = cage[k, 1] - y
            bx = cage[j, 0] - x
            by = cage[j, 1] - y
            tot += math.atan2(ax * by - ay * bx, ax * bx + ay * by)
            ex = bx - ax
            ey = by - ay
            t = -(ax * ex + ay * ey) / (ex * ex + ey * ey)
            if t < 0.0:
                t = 0.0
            elif t > 1.0:
                t = 1.0
            qx = ax + t * ex
            qy = ay + t * ey
            d = math.sqrt(qx * qx + qy * qy)
            dmin = min(dmin, d)
        winding[p] = tot * _INV_2PI
        dist[p] = dmin


@njit(cache=True, inline="always")
def _sym_entries(tt, tn, nn, tx, ty):  # pragma: no cover - compiled
    """xx, yy, xy of tt tau tau^T + tn (tau n^T + n tau^T) + nn n n^T, n = (ty, -tx)."""
    xx = tt * tx * tx + 2.0 * tn * tx * ty + nn * ty * ty
    yy = tt * ty * ty - 2.0 * tn * tx * ty + nn * tx * tx
    xy = (tt - nn) * tx * ty + tn * (ty * ty - tx * tx)
    return xx, yy, xy


@njit(cache=True, inline="always")
def _edge_local(r0x, r0y, r1x, r1y, tx, ty, L):  # pragma: no cover - compiled
    """Local coordinates s0, s1, h and subtended angle alpha of the point for one edge.

    r0 = p0 - x and r1 = p1 - x are the *same* floating-point vectors in the two edges that
    share a vertex (the callers compute them once per vertex), so the angles telescope to
    2 pi to round-off even next to a vertex; h = -(r0 x r1)/L is accurate relative to the
    nearer endpoint distance (a projection of the far endpoint's vector would carry ulp * L
    of error, i.e. 1e-10 relative at 1e-6 of the size).
    """
    cr = r0x * r1y - r0y * r1x
    alpha = math.atan2(cr, r0x * r1x + r0y * r1y)
    h = -cr / L
    s0 = r0x * tx + r0y * ty
    s1 = r1x * tx + r1y * ty
    return s0, s1, h, alpha


@njit(cache=True, parallel=True)
def _somigliana_kernel(cage, frames, pts, out):  # pragma: no cover - compiled
    V = cage.shape[0]
    base = 5 * V
    for p in prange(pts.shape[0]):
        x = pts[p, 0]
        y = pts[p, 1]
        row = out[p]
        for q in range(base):
            row[q] = 0.0
        # vertex 0, kept for the closing edge
        f0x = cage[0, 0] - x
        f0y = cage[0, 1] - y
        f0sq = f0x * f0x + f0y * f0y
        f0l = 0.5 * math.log(f0sq)
        r0x, r0y, R0sq, lR0 = f0x, f0y, f0sq, f0l
        for k in range(V):
            j = k + 1 if k + 1 < V else 0
            if j == 0:
                r1x, r1y, R1sq, lR1 = f0x, f0y, f0sq, f0l
            else:
                r1x = cage[j, 0] - x
                r1y = cage[j, 1] - y
                R1sq = r1x * r1x + r1y * r1y
                lR1 = 0.5 * math.log(R1sq)
            tx = frames[k, 0]
            ty = frames[k, 1]
            L = frames[k, 2]
            invL = 1.0 / L
            s0, s1, h, alpha = _edge_local(r0x, r0y, r1x, r1y, tx, ty, L)
            A1 = lR1 - lR0
            ha = h * alpha
            # Green vertex weight: (1/2pi) int N (r.n)/R^2 ds with (r.n) = -h.
            row[5 * k] += (s1 * alpha + h * A1) * invL * _INV_2PI
            row[5 * j] -= (s0 * alpha + h * A1) * invL * _INV_2PI
            # Edge fields: psi = -(1/2pi) int log R, H = (1/4pi) int r r^T/R^2.
            psi = -(s1 * lR1 - s0 * lR0 - L - ha) * _INV_2PI
            e = base + 4 * k
            row[e] = psi
            xx, yy, xy = _sym_entries((L + ha) * _INV_4PI, -h * A1 * _INV_4PI,
                                      -ha * _INV_4PI, tx, ty)
            row[e + 1] = xx
            row[e + 2] = yy
            row[e + 3] = xy
            # Skew weight from the exact identity w_i = psi_i/L_i - psi_{i-1}/L_{i-1}.
            row[5 * k + 1] += psi * invL
            row[5 * j + 1] -= psi * invL
            # S = (1/pi) h int N r r^T/R^4 ds, r r^T = s^2 tt - h s (tn + nt) + h^2 nn,
            # from the h-weighted moments h^m int s^q/R^4 (all finite as h -> 0 off the edge).
            g0 = h / R0sq
            g1 = h / R1sq
            h3J0 = 0.5 * (s1 * g1 - s0 * g0) - 0.5 * alpha
            h2J1 = -0.5 * h * (g1 - g0)
            h3J1 = h * h2J1
            hJ2 = -alpha - h3J0
            h2J2 = h * hJ2
            hJ3 = h * A1 - h3J1
            # start vertex: N = (s1 - s)/L; end vertex: N = (s - s0)/L
            c = invL * _INV_PI
            xx, yy, xy = _sym_entries((s1 * hJ2 - hJ3) * c, -(s1 * h2J1 - h2J2) * c,
                                      (s1 * h3J0 - h3J1) * c, tx, ty)
            row[5 * k + 2] += xx
            row[5 * k + 3] += yy
            row[5 * k + 4] += xy
            xx, yy, xy = _sym_entries((hJ3 - s0 * hJ2) * c, -(h2J2 - s0 * h2J1) * c,
                                      (h3J1 - s0 * h3J0) * c, tx, ty)
            row[5 * j + 2] += xx
            row[5 * j + 3] += yy
            row[5 * j + 4] += xy
            r0x, r0y, R0sq, lR0 = r1x, r1y, R1sq, lR1


@njit(cache=True, parallel=True)
def _green_kernel(cage, frames, pts, phi, psi):  # pragma: no cover - compiled
    V = cage.shape[0]
    for p in prange(pts.shape[0]):
        x = pts[p, 0]
        y = pts[p, 1]
        for i in range(V):
            phi[p, i] = 0.0
        f0x = cage[0, 0] - x
        f0y = cage[0, 1] - y
        f0l = 0.5 * math.log(f0x * f0x + f0y * f0y)
        r0x, r0y, lR0 = f0x, f0y, f0l
        for k in range(V):
            j = k + 1 if k + 1 < V else 0
            if j == 0:
                r1x, r1y, lR1 = f0x, f0y, f0l
            else:
                r1x = cage[j, 0] - x
                r1y = cage[j, 1] - y
                lR1 = 0.5 * math.log(r1x * r1x + r1y * r1y)
            L = frames[k, 2]
            s0, s1, h, alpha = _edge_local(r0x, r0y, r1x, r1y, frames[k, 0], frames[k, 1], L)
            hA1 = h * (lR1 - lR0)
            phi[p, k] += (s1 * alpha + hA1) / L * _INV_2PI
            phi[p, j] -= (s0 * alpha + hA1) / L * _INV_2PI
            psi[p, k] = -(s1 * lR1 - s0 * lR0 - L - h * alpha) * _INV_2PI
            r0x, r0y, lR0 = r1x, r1y, lR1


@njit(cache=True, parallel=True)
def _mean_value_kernel(cage, pts, w):  # pragma: no cover - compiled
    V = cage.shape[0]
    for p in prange(pts.shape[0]):
        x = pts[p, 0]
        y = pts[p, 1]
        # tan(alpha_k / 2) of the angle subtended by edge k, without cancellation:
        # A/(r r' + D) when D >= 0, (r r' - D)/A otherwise (A = cross, D = dot).
        row = w[p]
        total = 0.0
        t_prev = 0.0
        t_first = 0.0
        fx = cage[0, 0] - x
        fy = cage[0, 1] - y
        r_first = math.sqrt(fx * fx + fy * fy)
        ax, ay, ra = fx, fy, r_first
        for k in range(V):
            j = k + 1 if k + 1 < V else 0
            if j == 0:
                bx, by, rb = fx, fy, r_first
            else:
                bx = cage[j, 0] - x
                by = cage[j, 1] - y
                rb = math.sqrt(bx * bx + by * by)
            A = ax * by - ay * bx
            D = ax * bx + ay * by
            if D >= 0.0:
                t = A / (ra * rb + D)
            else:
                t = (ra * rb - D) / A
            if k == 0:
                t_first = t
            else:
                # vertex k sits between edges k-1 and k
                row[k] = (t_prev + t) / ra
                total += row[k]
            t_prev = t
            ax, ay, ra = bx, by, rb
        row[0] = (t_prev + t_first) / r_first
        total += row[0]
        inv = 1.0 / total
        for i in range(V):
            row[i] *= inv


def edge_frames(polygon) -> np.ndarray:
    """(V, 3) per edge: unit tangent (tx, ty) and length L; the outward normal is (ty, -tx)."""
    e = np.roll(polygon.points, -1, axis=0) - polygon.points
    L = np.sqrt(np.einsum("ij,ij->i", e, e))
    return np.ascontiguousarray(np.c_[e / L[:, None], L])


def classify(polygon, pts: np.ndarray):
    """Winding numbers and distances to the polygon.

    Parameters
    ----------
    polygon : Polygon
    pts : (N, 2) float64 array

    Returns
    -------
    winding : (N,) float64 array
        Sum of subtended angles over 2 pi: 1 inside, 0 outside.
    dist : (N,) float64 array
        Euclidean distance to the closest edge segment.
    """
    n = pts.shape[0]
    winding = np.empty(n)
    dist = np.empty(n)
    _classify_kernel(polygon.points, np.ascontiguousarray(pts, dtype=np.float64), winding, dist)
    return winding, dist


def somigliana_chunk(polygon, pts: np.ndarray, out: np.ndarray) -> None:
    """Fill ``out`` (n, 5V + 4V), C-contiguous float64, with the 2D binding rows of ``pts``.

    Valid for any point off the cage (inside or outside); no validation is done here.
    """
    _somigliana_kernel(polygon.points, edge_frames(polygon),
                       np.ascontiguousarray(pts, dtype=np.float64), out)


def green_chunk(polygon, pts: np.ndarray, phi: np.ndarray, psi: np.ndarray) -> None:
    """Fill ``phi`` (n, V) and ``psi`` (n, V) with 2D Green coordinates of ``pts``."""
    _green_kernel(polygon.points, edge_frames(polygon),
                  np.ascontiguousarray(pts, dtype=np.float64), phi, psi)


def mean_value_chunk(polygon, pts: np.ndarray, w: np.ndarray) -> None:
    """Fill ``w`` (n, V) with 2D mean value coordinates of ``pts`` (points off the cage)."""
    _mean_value_kernel(polygon.points, np.ascontiguousarray(pts, dtype=np.float64), w)
