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
            if d < dmin:
                dmin = d
        winding[p] = tot * _INV_2PI
        dist[p] = dmin


@njit(cache=True, inline="always")
def _edge_local(cage, k, j, x, y):  # pragma: no cover - compiled
    """Edge frame and local coordinates of (x, y) for edge k -> j.

    Returns tx, ty, nx, ny, L, s0, s1, h, alpha, R0^2, R1^2. The subtended angle and the
    height come from the cross and dot products of r0 = p0 - x and r1 = p1 - x, which are
    bit-identical in the two edges sharing a vertex: the angles then telescope to 2 pi to
    round-off even next to a vertex, and h is accurate relative to the nearer endpoint
    distance (a projection of the far endpoint's vector would carry ulp * L of error).
    """
    ex = cage[j, 0] - cage[k, 0]
    ey = cage[j, 1] - cage[k, 1]
    L = math.sqrt(ex * ex + ey * ey)
    tx = ex / L
    ty = ey / L
    nx = ty
    ny = -tx
    r0x = cage[k, 0] - x
    r0y = cage[k, 1] - y
    r1x = cage[j, 0] - x
    r1y = cage[j, 1] - y
    cr = r0x * r1y - r0y * r1x
    alpha = math.atan2(cr, r0x * r1x + r0y * r1y)
    h = -cr / L
    s0 = r0x * tx + r0y * ty
    s1 = r1x * tx + r1y * ty
    R0sq = r0x * r0x + r0y * r0y
    R1sq = r1x * r1x + r1y * r1y
    return tx, ty, nx, ny, L, s0, s1, h, alpha, R0sq, R1sq


@njit(cache=True, parallel=True)
def _somigliana_kernel(cage, pts, out):  # pragma: no cover - compiled
    V = cage.shape[0]
    base = 5 * V
    for p in prange(pts.shape[0]):
        x = pts[p, 0]
        y = pts[p, 1]
        row = out[p]
        for q in range(base + 4 * V):
            row[q] = 0.0
        for k in range(V):
            j = k + 1 if k + 1 < V else 0
            tx, ty, nx, ny, L, s0, s1, h, alpha, R0sq, R1sq = _edge_local(cage, k, j, x, y)
            lR0 = 0.5 * math.log(R0sq)
            lR1 = 0.5 * math.log(R1sq)
            A1 = lR1 - lR0
            invL = 1.0 / L
            # Green vertex weight: (1/2pi) int N (r.n)/R^2 ds with (r.n) = -h.
            row[5 * k] += (s1 * alpha + h * A1) * invL * _INV_2PI
            row[5 * j] += (-s0 * alpha - h * A1) * invL * _INV_2PI
            # S = (1/pi) h int N r r^T/R^4 ds, r r^T = s^2 tt - h s (tn + nt) + h^2 nn.
            g0 = h / R0sq
            g1 = h / R1sq
            h3J0 = 0.5 * (s1 * g1 - s0 * g0) - 0.5 * alpha
            h2J1 = -0.5 * h * (g1 - g0)
            h3J1 = h * h2J1
            hJ2 = -alpha - h3J0
            h2J2 = h * hJ2
            hJ3 = h * A1 - h3J1
            for side in range(2):
                if side == 0:
                    c0 = s1 * invL
                    c1 = -invL
                    vi = k
                else:
                    c0 = -s0 * invL
                    c1 = invL
                    vi = j
                tt = (c0 * hJ2 + c1 * hJ3) * _INV_PI
                tn = -(c0 * h2J1 + c1 * h2J2) * _INV_PI
                nn = (c0 * h3J0 + c1 * h3J1) * _INV_PI
                row[5 * vi + 2] += tt * tx * tx + 2.0 * tn * tx * nx + nn * nx * nx
                row[5 * vi + 3] += tt * ty * ty + 2.0 * tn * ty * ny + nn * ny * ny
                row[5 * vi + 4] += tt * tx * ty + tn * (tx * ny + nx * ty) + nn * nx * ny
            # Edge fields: psi = -(1/2pi) int log R, H = (1/4pi) int r r^T/R^2.
            ha = h * alpha
            e = base + 4 * k
            row[e] = -(s1 * lR1 - s0 * lR0 - L - ha) * _INV_2PI
            tt = (L + ha) * _INV_4PI
            tn = -h * A1 * _INV_4PI
            nn = -ha * _INV_4PI
            row[e + 1] = tt * tx * tx + 2.0 * tn * tx * nx + nn * nx * nx
            row[e + 2] = tt * ty * ty + 2.0 * tn * ty * ny + nn * ny * ny
            row[e + 3] = tt * tx * ty + tn * (tx * ny + nx * ty) + nn * nx * ny
        # Skew weight from the exact identity w_i = psi_i/L_i - psi_{i-1}/L_{i-1}.
        for i in range(V):
            km = i - 1 if i > 0 else V - 1
            exm = cage[i, 0] - cage[km, 0]
            eym = cage[i, 1] - cage[km, 1]
            jn = i + 1 if i + 1 < V else 0
            exn = cage[jn, 0] - cage[i, 0]
            eyn = cage[jn, 1] - cage[i, 1]
            row[5 * i + 1] = (row[base + 4 * i] / math.sqrt(exn * exn + eyn * eyn)
                              - row[base + 4 * km] / math.sqrt(exm * exm + eym * eym))


@njit(cache=True, parallel=True)
def _green_kernel(cage, pts, phi, psi):  # pragma: no cover - compiled
    V = cage.shape[0]
    for p in prange(pts.shape[0]):
        x = pts[p, 0]
        y = pts[p, 1]
        for i in range(V):
            phi[p, i] = 0.0
        for k in range(V):
            j = k + 1 if k + 1 < V else 0
            tx, ty, nx, ny, L, s0, s1, h, alpha, R0sq, R1sq = _edge_local(cage, k, j, x, y)
            lR0 = 0.5 * math.log(R0sq)
            lR1 = 0.5 * math.log(R1sq)
            hA1 = h * (lR1 - lR0)
            phi[p, k] += (s1 * alpha + hA1) / L * _INV_2PI
            phi[p, j] += (-s0 * alpha - hA1) / L * _INV_2PI
            psi[p, k] = -(s1 * lR1 - s0 * lR0 - L - h * alpha) * _INV_2PI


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
        r_first = 0.0
        t_prev = 0.0
        t_first = 0.0
        for k in range(V):
            j = k + 1 if k + 1 < V else 0
            ax = cage[k, 0] - x
            ay = cage[k, 1] - y
            bx = cage[j, 0] - x
            by = cage[j, 1] - y
            ra = math.sqrt(ax * ax + ay * ay)
            rb = math.sqrt(bx * bx + by * by)
            A = ax * by - ay * bx
            D = ax * bx + ay * by
            if D >= 0.0:
                t = A / (ra * rb + D)
            else:
                t = (ra * rb - D) / A
            if k == 0:
                t_first = t
                r_first = ra
            else:
                # vertex k sits between edges k-1 and k
                row[k] = (t_prev + t) / ra
                total += row[k]
            t_prev = t
        row[0] = (t_prev + t_first) / r_first
        total += row[0]
        inv = 1.0 / total
        for i in range(V):
            row[i] *= inv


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
    _somigliana_kernel(polygon.points, np.ascontiguousarray(pts, dtype=np.float64), out)


def green_chunk(polygon, pts: np.ndarray, phi: np.ndarray, psi: np.ndarray) -> None:
    """Fill ``phi`` (n, V) and ``psi`` (n, V) with 2D Green coordinates of ``pts``."""
    _green_kernel(polygon.points, np.ascontiguousarray(pts, dtype=np.float64), phi, psi)


def mean_value_chunk(polygon, pts: np.ndarray, w: np.ndarray) -> None:
    """Fill ``w`` (n, V) with 2D mean value coordinates of ``pts`` (points off the cage)."""
    _mean_value_kernel(polygon.points, np.ascontiguousarray(pts, dtype=np.float64), w)
