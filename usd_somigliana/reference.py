"""The published quadrature of the Somigliana and Green integrals (tests and benchmarks only).

This module owns a direct numerical evaluation of the coordinates, independent of the closed
form: the rule of Chen, de Goes and Desbrun (2023) described in docs/theory.md section 5. Each
cage triangle is split through its edge midpoints and centroid into three quadrilaterals and
each gets an n x n Gauss-Legendre rule mapped bilinearly, 3 n^2 points per face (n = 32, the
reference code's default, is 3072 points; n = 50 is 7500). The kernels of docs/theory.md section 2
(r = y - x, outward normals, mu = 1, the traction kernel with the SC sign) are summed over
those points with no near-singular treatment, so the result is accurate only for points well
away from the cage (see :func:`reference_somigliana`).

The numba kernel compiles (or loads from its on-disk cache) on the first call. Memory is
bounded: one reference rule of 3 n^2 points is shared by all faces (the face points are
mapped on the fly), and query points are processed in chunks.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from .geometry.cage import as_query_points, validate_cage
from .parameters import parameter

__all__ = ["reference_green", "reference_somigliana", "triangle_rule"]

#: Query points per kernel call: bounds the per-chunk moment arrays to
#: _CHUNK * F * 31 float64 (2.9 MB for the paper's 184-face cage).
_CHUNK = 64


def _check_order(n) -> int:
    if isinstance(n, (bool, np.bool_)) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n must be a positive integer (Gauss-Legendre points per direction);"
                         f" got {n!r}")
    return int(n)


@lru_cache(maxsize=16)
def _reference_rule(n: int) -> tuple[np.ndarray, np.ndarray]:
    """The 3 n^2 point rule on the reference triangle, in barycentric coordinates.

    Returns ``hats`` (3 n^2, 3), the barycentric coordinates of the points (equal to the hat
    functions of the three corners), and ``weights`` (3 n^2,), summing to 1: the weights of a
    triangle of area A are ``A * weights``.
    """
    x, w = np.polynomial.legendre.leggauss(n)
    s = 0.5 * (x + 1.0)
    ws = 0.5 * w
    S, T = np.meshgrid(s, s, indexing="ij")
    W = np.outer(ws, ws)
    S, T, W = S.ravel(), T.ravel(), W.ravel()
    eye = np.eye(3)
    centroid = np.full(3, 1.0 / 3.0)
    hats, weights = [], []
    for k in range(3):
        # Quad a, b, c, d (counter-clockwise): corner k, midpoint of edge (k, k+1),
        # centroid, midpoint of edge (k, k+2); mapped bilinearly from [0, 1]^2.
        a = eye[k]
        b = 0.5 * (eye[k] + eye[(k + 1) % 3])
        c = centroid
        d = 0.5 * (eye[k] + eye[(k + 2) % 3])
        B = np.stack([(1 - S) * (1 - T), S * (1 - T), S * T, (1 - S) * T], axis=1)
        hats.append(B @ np.stack([a, b, c, d]))
        # Jacobian in the (lambda_1, lambda_2) plane, where the triangle has area 1/2.
        xs = (1 - T)[:, None] * (b - a) + T[:, None] * (c - d)
        xt = (1 - S)[:, None] * (d - a) + S[:, None] * (c - b)
        jac = np.abs(xs[:, 1] * xt[:, 2] - xs[:, 2] * xt[:, 1])
        weights.append(2.0 * W * jac)
    hats = np.ascontiguousarray(np.vstack(hats))
    weights = np.ascontiguousarray(np.concatenate(weights))
    hats.setflags(write=False)
    weights.setflags(write=False)
    return hats, weights


def triangle_rule(p0, p1, p2, n: int = 32) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The paper's 3 n^2 point quadrature rule on one triangle.

    Parameters
    ----------
    p0, p1, p2 : (3,) float arrays
        The triangle's corners.
    n : int >= 1, optional
        Gauss-Legendre points per direction in each of the three quadrilaterals (default 32).

    Returns
    -------
    points : (3 n^2, 3) float64 array
        Quadrature points on the triangle.
    weights : (3 n^2,) float64 array
        Positive weights, summing to the triangle's area.
    hats : (3 n^2, 3) float64 array
        The hat functions N_0, N_1, N_2 of the corners at the points (their barycentric
        coordinates); each row sums to 1.

    Raises
    ------
    ValueError
        If a corner is not a finite 3-vector or ``n`` is not a positive integer.

    Notes
    -----
    The triangle is split through its edge midpoints and centroid into three quadrilaterals,
    each mapped bilinearly from [0, 1]^2 with an n x n Gauss-Legendre product rule (Chen,
    de Goes, Desbrun 2023, supplemental code). The Jacobian of a planar bilinear map is
    affine in each variable, so the rule integrates polynomials of total degree <= 2n - 2
    on the triangle exactly.

    Examples
    --------
    >>> pts, w, hats = triangle_rule([0, 0, 0], [1, 0, 0], [0, 1, 0], n=4)
    >>> pts.shape, round(float(w.sum()), 12), bool(np.allclose(hats.sum(axis=1), 1))
    ((48, 3), 0.5, True)
    """
    corners = []
    for name, p in (("p0", p0), ("p1", p1), ("p2", p2)):
        try:
            arr = np.asarray(p, dtype=np.float64)
        except (TypeError, ValueError):
            arr = None
        if arr is None or arr.shape != (3,) or not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} must be a finite 3-vector; got {p!r}")
        corners.append(arr)
    n = _check_order(n)
    hats, w = _reference_rule(n)
    P = np.stack(corners)
    area = 0.5 * float(np.linalg.norm(np.cross(P[1] - P[0], P[2] - P[0])))
    return hats @ P, area * w, hats.copy()


def _sym(s: np.ndarray) -> np.ndarray:
    """(..., 6) xx, yy, zz, xy, xz, yz -> (..., 3, 3)."""
    idx = np.array([[0, 3, 4], [3, 1, 5], [4, 5, 2]])
    return s[..., idx]


def _moments(cage, pts: np.ndarray, n: int, full: bool):
    """Quadrature moments of a chunk of points, per face f and corner k:

    a (m, F, 3) = int N_k (r.n)/|r|^3, b (m, F, 3, 3) = int N_k r/|r|^3,
    c (m, F, 3, 6) = int N_k (r.n) r r^T/|r|^5, p (m, F) = int 1/|r|,
    q (m, F, 6) = int r r^T/|r|^3 (symmetric parts as xx, yy, zz, xy, xz, yz).
    """
    hats, wref = _reference_rule(n)
    m, F = pts.shape[0], cage.n_faces
    a = np.empty((m, F, 3))
    p = np.empty((m, F))
    if full:
        b = np.empty((m, F, 3, 3))
        c = np.empty((m, F, 3, 6))
        q = np.empty((m, F, 6))
    else:
        b = np.empty((1, 1, 1, 1))
        c = np.empty((1, 1, 1, 1))
        q = np.empty((1, 1, 1))
    from .kernels.reference import moments_kernel

    moments_kernel(cage.points, cage.faces, cage.normals, cage.areas, hats, wref, pts, full,
                    a, b, c, p, q)
    return a, b, c, p, q


def _prepare(cage_points, cage_faces, points, n):
    cage = validate_cage(cage_points, cage_faces)
    pts = as_query_points(points, 3)
    n = _check_order(n)
    return cage, pts, n


def reference_somigliana(cage_points, cage_faces, points, poisson_ratio: float, n: int = 32
                         ) -> tuple[np.ndarray, np.ndarray]:
    """Somigliana matrix weights by the paper's direct quadrature (a slow reference).

    Parameters
    ----------
    cage_points : (V, 3) float array
        Cage vertices.
    cage_faces : (F, 3) int array
        Cage triangles, counter-clockwise seen from outside (a closed, outward cage).
    points : (N, 3) float array
        Query points, inside or outside the cage but not on it.
    poisson_ratio : float in (-1, 0.5)
        The Poisson ratio nu.
    n : int >= 1, optional
        Gauss-Legendre order of :func:`triangle_rule` (3 n^2 points per face; default 32).

    Returns
    -------
    T : (N, V, 3, 3) float64 array
        T_i(x) = sum over the faces f around vertex i of int_f N_i(y) T(y - x, n_f) dA, with
        the traction kernel of docs/theory.md section 2 (SC sign, mu = 1); sum_i T_i = I inside
        the cage and 0 outside.
    K : (N, F, 3, 3) float64 array
        K_k(x) = int_k K(y - x) dA, the Kelvin kernel (symmetric).

    Raises
    ------
    ValueError
        If the cage is invalid (see :func:`usd_somigliana.validate_cage`), ``points`` is not
        (N, 3) finite, ``poisson_ratio`` is outside (-1, 0.5), or ``n`` is not a positive
        integer.

    Notes
    -----
    No near-singular treatment, as in the paper: the error grows quickly as points approach
    the cage (docs/theory.md section 5 gives measured figures). Cost is N x F x 3 n^2 kernel
    evaluations, in parallel over the query points.

    Examples
    --------
    >>> import numpy as np
    >>> v = 10 * np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    >>> f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
    ...               [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    >>> T, K = reference_somigliana(v, f, [[5.0, 5.0, 5.0]], 0.3, n=8)
    >>> bool(np.allclose(T.sum(axis=1), np.eye(3), atol=1e-6))
    True
    """
    cage, pts, n = _prepare(cage_points, cage_faces, points, n)
    nu = parameter("poisson_ratio").check(poisson_ratio)
    N, V, F = pts.shape[0], cage.n_vertices, cage.n_faces
    T = np.zeros((N, V, 3, 3))
    K = np.empty((N, F, 3, 3))
    nrm = cage.normals
    ct = 1.0 / (8.0 * math.pi * (1.0 - nu))
    ck = 1.0 / (16.0 * math.pi * (1.0 - nu))
    eye = np.eye(3)
    for lo in range(0, N, _CHUNK):
        hi = min(N, lo + _CHUNK)
        a, b, c, p, q = _moments(cage, pts[lo:hi], n, full=True)
        # T^f_k = [(1 - 2 nu)(a I + n b^T - b n^T) + 3 c] / (8 pi (1 - nu))
        nb_ = np.einsum("fi,mfkj->mfkij", nrm, b)
        Tf = (1.0 - 2.0 * nu) * (a[..., None, None] * eye + nb_ - np.swapaxes(nb_, -1, -2))
        Tf = ct * (Tf + 3.0 * _sym(c))
        Tc = T[lo:hi]
        for k in range(3):
            np.add.at(Tc, (slice(None), cage.faces[:, k]), Tf[:, :, k])
        # K_f = [(3 - 4 nu) p I + q] / (16 pi (1 - nu))
        K[lo:hi] = ck * ((3.0 - 4.0 * nu) * p[..., None, None] * eye + _sym(q))
    return T, K


def reference_green(cage_points, cage_faces, points, n: int = 32
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Green coordinates by the paper's direct quadrature (a slow reference).

    Parameters
    ----------
    cage_points : (V, 3) float array
    cage_faces : (F, 3) int array
        Counter-clockwise seen from outside (a closed, outward cage).
    points : (N, 3) float array
        Query points, not on the cage.
    n : int >= 1, optional
        Gauss-Legendre order of :func:`triangle_rule` (default 32).

    Returns
    -------
    phi : (N, V) float64 array
        phi_i = (1/4pi) sum over the faces f around i of int_f N_i (r.n_f)/|r|^3 dA, r = y - x
        (sums to 1 inside the cage, 0 outside).
    psi : (N, F) float64 array
        psi_f = (1/4pi) int_f 1/|r| dA (positive), so that x = sum phi_i v_i + sum psi_f n_f
        inside the cage.

    Raises
    ------
    ValueError
        As :func:`reference_somigliana` (without the Poisson ratio).
    """
    cage, pts, n = _prepare(cage_points, cage_faces, points, n)
    N, V, F = pts.shape[0], cage.n_vertices, cage.n_faces
    phi = np.zeros((N, V))
    psi = np.empty((N, F))
    for lo in range(0, N, _CHUNK):
        hi = min(N, lo + _CHUNK)
        a, _, _, p, _ = _moments(cage, pts[lo:hi], n, full=False)
        pc = phi[lo:hi]
        for k in range(3):
            np.add.at(pc, (slice(None), cage.faces[:, k]), a[:, :, k])
        psi[lo:hi] = p
    phi /= 4.0 * math.pi
    psi /= 4.0 * math.pi
    return phi, psi
