"""Gauss-Legendre reference quadrature for the 2D coordinates (tests and benchmarks only).

This module evaluates the 2D Somigliana matrices T_i and K_k, the stored nu-independent
fields of the 2D binding layout and the 2D Green coordinates by brute-force composite
Gauss-Legendre quadrature of their *defining* integrals (docs/theory.md sections 2-3, the
module docstring of :mod:`usd_somigliana.binding.objects`), with no closed-form step in between.
It exists to check the closed form of :mod:`usd_somigliana.coordinates2d`: the kernels are
smooth on every edge for a point away from the cage, so the rule converges exponentially
there; it has no near-singular treatment and is not meant for points close to the cage.

Everything is plain vectorised numpy over (points, edges, nodes); memory is
O(N V n_nodes), so keep N modest.
"""

from __future__ import annotations

import numpy as np

from .geometry.cage import as_query_points, validate_polygon
from .parameters import parameter

__all__ = ["reference_fields_2d", "reference_green_2d", "reference_somigliana_2d"]


def _nodes(polygon, order: int, subdivisions: int):
    """Composite Gauss-Legendre nodes on every edge.

    Returns y (V, Q, 2) node positions, wt (V, Q) arclength weights and t (V, Q) the edge
    parameter in [0, 1] (so N_start = 1 - t, N_end = t).
    """
    if not (isinstance(order, (int, np.integer)) and order >= 1):
        raise ValueError(f"order must be a positive integer; got {order!r}")
    if not (isinstance(subdivisions, (int, np.integer)) and subdivisions >= 1):
        raise ValueError(f"subdivisions must be a positive integer; got {subdivisions!r}")
    g, gw = np.polynomial.legendre.leggauss(int(order))
    m = int(subdivisions)
    # Sub-interval j covers [j/m, (j+1)/m] of the edge parameter.
    t = ((np.arange(m)[:, None] + 0.5 * (g[None, :] + 1.0)) / m).ravel()
    tw = np.tile(0.5 * gw / m, m)
    p0 = polygon.points
    e = np.roll(p0, -1, axis=0) - p0
    y = p0[:, None, :] + t[None, :, None] * e[:, None, :]
    wt = polygon.lengths[:, None] * tw[None, :]
    return y, wt, np.broadcast_to(t, wt.shape)


def _prepare(cage_points, points, order, subdivisions):
    poly = validate_polygon(cage_points)
    x = as_query_points(points, 2)
    y, wt, t = _nodes(poly, order, subdivisions)
    r = y[None, :, :, :] - x[:, None, None, :]          # (N, V, Q, 2), r = y - x
    return poly, x, r, wt, t


def _to_vertices(per_edge_start: np.ndarray, per_edge_end: np.ndarray) -> np.ndarray:
    """Sum the start-vertex and end-vertex contributions of edges into vertices (axis 1)."""
    return per_edge_start + np.roll(per_edge_end, 1, axis=1)


def reference_somigliana_2d(cage_points, points, poisson_ratio: float, *, order: int = 24,
                            subdivisions: int = 8):
    """2D Somigliana matrices by quadrature of the kernels of docs/theory.md section 2.

    Parameters
    ----------
    cage_points : (V, 2) float array
        Counter-clockwise polygon.
    points : (N, 2) float array
        Query points (inside or outside, away from the cage).
    poisson_ratio : float in (-1, 0.5)
    order : int >= 1
        Gauss-Legendre nodes per sub-interval.
    subdivisions : int >= 1
        Sub-intervals per edge.

    Returns
    -------
    T : (N, V, 2, 2) float64 array
        T_i = sum over the two edges at i of int N_i T(y - x, n) ds.
    K : (N, V, 2, 2) float64 array
        K_k = int over edge k of K(y - x) ds (mu = 1).
    """
    nu = parameter("poisson_ratio").check(poisson_ratio)
    poly, _x, r, wt, t = _prepare(cage_points, points, order, subdivisions)
    a = 1.0 / (2.0 * np.pi)
    b = a / (4.0 * (1.0 - nu))
    rr = np.einsum("...i,...i->...", r, r)
    R = np.sqrt(rr)
    rh = r / R[..., None]
    n = poly.normals[None, :, None, :]
    nr = np.einsum("...i,...i->...", n, rh)
    eye = np.eye(2)
    ker_t = ((1.0 - 2.0 * nu) * (nr[..., None, None] * eye
                                 + n[..., :, None] * rh[..., None, :]
                                 - rh[..., :, None] * n[..., None, :])
             + 2.0 * nr[..., None, None] * rh[..., :, None] * rh[..., None, :])
    ker_t /= (4.0 * np.pi * (1.0 - nu) * R)[..., None, None]
    ker_k = (-(a - b) * np.log(R)[..., None, None] * eye
             + b * r[..., :, None] * r[..., None, :] / rr[..., None, None])
    w0 = wt * (1.0 - t)
    w1 = wt * t
    t_start = np.einsum("vq,nvqij->nvij", w0, ker_t)
    t_end = np.einsum("vq,nvqij->nvij", w1, ker_t)
    K = np.einsum("vq,nvqij->nvij", wt, ker_k)
    return _to_vertices(t_start, t_end), K


def reference_fields_2d(cage_points, points, *, order: int = 24, subdivisions: int = 8):
    """The stored 2D binding rows (N, 5V + 4F) by quadrature of their definitions.

    Per vertex: phi = (1/2pi) sum_e int N_i (r.n)/|r|^2 ds; w with
    w J = (1/2pi) sum_e (n a^T - a n^T), a = int_e N_i r/|r|^2 ds (J the +90 degree rotation);
    S = (1/pi) sum_e d_e int_e N_i r r^T/|r|^4 ds with d_e = (x - y).n. Per edge:
    psi = -(1/2pi) int log|r| ds and H = (1/4pi) int r r^T/|r|^2 ds. Symmetric entries in the
    order xx, yy, xy (see :mod:`usd_somigliana.binding.objects`).

    Parameters
    ----------
    cage_points : (V, 2) float array
    points : (N, 2) float array
    order, subdivisions : int >= 1
        As in :func:`reference_somigliana_2d`.

    Returns
    -------
    (N, 5V + 4V) float64 array
    """
    poly, x, r, wt, t = _prepare(cage_points, points, order, subdivisions)
    N, V = x.shape[0], poly.n_vertices
    rr = np.einsum("...i,...i->...", r, r)
    n = poly.normals[None, :, None, :]
    rn = np.einsum("...i,...i->...", r, n)              # r.n = -d_e
    w0 = wt * (1.0 - t)
    w1 = wt * t

    def vsum(f):
        return _to_vertices(np.einsum("vq,nvq...->nv...", w0, f),
                            np.einsum("vq,nvq...->nv...", w1, f))

    phi = vsum(rn / rr) / (2.0 * np.pi)
    # skew part: (n a^T - a n^T)_{10} = n_y a_x - n_x a_y, per edge before summing
    skew = (n[..., 1] * r[..., 0] - n[..., 0] * r[..., 1]) / rr
    w = vsum(skew) / (2.0 * np.pi)
    rrT = r[..., :, None] * r[..., None, :]
    S = vsum(-rn[..., None, None] * rrT / (rr * rr)[..., None, None]) / np.pi
    psi = -np.einsum("vq,nvq->nv", wt, 0.5 * np.log(rr)) / (2.0 * np.pi)
    H = np.einsum("vq,nvqij->nvij", wt, rrT / rr[..., None, None]) / (4.0 * np.pi)
    vert = np.stack([phi, w, S[..., 0, 0], S[..., 1, 1], S[..., 0, 1]], axis=-1)
    edge = np.stack([psi, H[..., 0, 0], H[..., 1, 1], H[..., 0, 1]], axis=-1)
    return np.concatenate([vert.reshape(N, 5 * V), edge.reshape(N, 4 * V)], axis=1)


def reference_green_2d(cage_points, points, *, order: int = 24, subdivisions: int = 8):
    """2D Green coordinates by quadrature (Lipman, Levin, Cohen-Or 2008).

    Parameters
    ----------
    cage_points : (V, 2) float array
    points : (N, 2) float array
    order, subdivisions : int >= 1
        As in :func:`reference_somigliana_2d`.

    Returns
    -------
    phi : (N, V) float64 array
        (1/2pi) sum_e int N_i (r.n)/|r|^2 ds.
    psi : (N, V) float64 array
        -(1/2pi) int_k log|r| ds, multiplying the outward unit normal of edge k.
    """
    poly, _x, r, wt, t = _prepare(cage_points, points, order, subdivisions)
    rr = np.einsum("...i,...i->...", r, r)
    rn = np.einsum("...i,...i->...", r, poly.normals[None, :, None, :])
    phi = _to_vertices(np.einsum("vq,nvq->nv", wt * (1.0 - t), rn / rr),
                       np.einsum("vq,nvq->nv", wt * t, rn / rr)) / (2.0 * np.pi)
    psi = -np.einsum("vq,nvq->nv", wt, 0.5 * np.log(rr)) / (2.0 * np.pi)
    return phi, psi
