"""Compiled kernel for 3D mean value coordinates (Ju, Schaefer, Warren 2005).

This module owns the per-point evaluation of normalized mean value coordinates with respect
to a closed triangle cage. Validation and the inside test live in
:func:`usd_somigliana.coordinates.mean_value_coordinates`; the kernel here trusts its inputs.
The numba kernel compiles (or loads from its on-disk cache) on the first call, not on import.

Formulation
-----------
For a query point x every cage vertex p_j is seen as the unit vector u_j = (p_j - x)/d_j,
d_j = |p_j - x|. A triangle (p_0, p_1, p_2) projects to a spherical triangle with sides

    theta_i = angle(u_{i+1}, u_{i-1}) = 2 atan2(|u_{i+1} - u_{i-1}|, |u_{i+1} + u_{i-1}|)

(Ju's 2 asin(|u_{i+1} - u_{i-1}|/2), written so that it stays accurate for theta_i near pi,
i.e. near an edge), half perimeter h = sum(theta)/2, the spherical excess (solid angle)
E = 2 |atan2(det, 1 + u_0.u_1 + u_1.u_2 + u_2.u_0)| with det = det[u_0, u_1, u_2] (Van
Oosterom & Strackee), and vertex angles A_i. Ju's per-triangle weight of corner i is

    w_i = (theta_i - c_{i+1} theta_{i-1} - c_{i-1} theta_{i+1}) / (d_i sin theta_{i+1} s_{i-1})

with c_i = cos A_i and s_i = sign(det) sin A_i; it is the integral over the spherical
triangle of N_i / rho (N_i the hat function at the ray's hit point, rho the hit distance),
and the coordinates are w / sum(w). This kernel evaluates the same quantity without the
cancellations of the textbook form:

- s_{i-1} = det / (sin theta_i sin theta_{i+1}) (the sine rule of the triple product), so
  w_i = num_i sin theta_i / (d_i det) with no sqrt(1 - c^2) near c = -1 (x near a face).
- 1 + c_i = 2 sin(h) sin(h - theta_i) / (sin theta_{i+1} sin theta_{i-1}) and
  1 - c_i = 2 sin(h - theta_{i+1}) sin(h - theta_{i-1}) / (sin theta_{i+1} sin theta_{i-1})
  (spherical half-angle formulas); each c_i is taken from the smaller of the two, and
  num_i is regrouped accordingly, so that the sum of the thetas in it is one of 2h,
  2(h - theta_j), each computed directly.
- When x is close to the plane of a face outside it, the smallest h - theta_j is a small
  difference of O(1) angles; it is recomputed from L'Huilier's theorem,
  tan(E/4)^2 = tan(h/2) prod_j tan((h - theta_j)/2), with the accurate excess E.
- When x is close to the line of an edge outside it, the face is a sliver with a short side
  and the two corners of that side have c_a ~ -c_b; if both are ~0 they are forced to the
  two different forms above, so that both use the same small h - theta and c_a + c_b does
  not become a difference of independent rounding errors.

With these, the coordinates stay at round-off: against the plain formula in 40-digit
arithmetic, at most 1.3e-15 over about 3000 points on the test cages (including a cage with
an edge line through its interior) within 1e-14 to 1e-1 of the cage size from faces, edges,
vertices, extended face planes and extended edge lines. The textbook form (asin sides,
sqrt(1 - c^2), eps = 1e-12) lost up to 6e-7 near faces, 2e-5 near edges and 3e-10 near
extended face planes on the same kind of points.

Degenerate configurations (the public function refuses points on the cage, so these only
matter for direct callers):

- x within ``vertex_eps`` of a vertex: that vertex's indicator.
- x on an edge (pi - theta < ``on_eps``): linear interpolation along the edge.
- x on a face (2 pi - E < 2 ``on_eps`` with det ~ 0): the face's barycentric coordinates,
  proportional to sin(theta_i) d_{i-1} d_{i+1}.
- E < ``skip_eps`` (x in the face plane outside the face, or on the line of one of its
  edges): the face is skipped; its exact weights are O(E).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from ..util import tolerances as tol

__all__ = ["mean_value_chunk_3d"]


@nb.njit(parallel=True, cache=True)
def _mvc_kernel(cage_points, cage_faces, edges, face_edges, points, out, vertex_eps, on_eps,
                skip_eps):
    """Normalized MVC of every point; face_edges[f, k] is the edge opposite corner k."""
    n = points.shape[0]
    nv = cage_points.shape[0]
    nf = cage_faces.shape[0]
    ne = edges.shape[0]
    for p in nb.prange(n):
        x0, x1, x2 = points[p, 0], points[p, 1], points[p, 2]
        row = out[p]
        row[:] = 0.0
        d = np.empty(nv)
        u = np.empty((nv, 3))
        hit = -1
        for j in range(nv):
            a0 = cage_points[j, 0] - x0
            a1 = cage_points[j, 1] - x1
            a2 = cage_points[j, 2] - x2
            dj = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
            if dj < vertex_eps:
                hit = j
                break
            d[j] = dj
            u[j, 0] = a0 / dj
            u[j, 1] = a1 / dj
            u[j, 2] = a2 / dj
        if hit >= 0:
            row[hit] = 1.0
            continue

        # Per edge (shared by two faces): the angle it subtends and its sine.
        eth = np.empty(ne)
        eph = np.empty(ne)  # pi - theta, accurate also when theta ~ pi
        est = np.empty(ne)
        for e in range(ne):
            ia, ib = edges[e, 0], edges[e, 1]
            g0 = u[ia, 0] - u[ib, 0]
            g1 = u[ia, 1] - u[ib, 1]
            g2 = u[ia, 2] - u[ib, 2]
            lm = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)  # 2 sin(theta / 2)
            g0 = u[ia, 0] + u[ib, 0]
            g1 = u[ia, 1] + u[ib, 1]
            g2 = u[ia, 2] + u[ib, 2]
            lp = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)  # 2 cos(theta / 2)
            if lp < 2.0 * on_eps:
                # x on this edge: linear interpolation between its end points.
                hit = e
                break
            eth[e] = 2.0 * math.atan2(lm, lp)
            eph[e] = 2.0 * math.atan2(lp, lm)
            est[e] = 0.5 * lm * lp
        if hit >= 0:
            ia, ib = edges[hit, 0], edges[hit, 1]
            row[ia] = d[ib] / (d[ia] + d[ib])
            row[ib] = d[ia] / (d[ia] + d[ib])
            continue

        th = np.empty(3)
        st = np.empty(3)
        sk = np.empty(3)
        ss = np.empty(3)
        lo = np.empty(3)
        plus = np.empty(3, dtype=np.bool_)
        face_hit = -1
        for f in range(nf):
            i0, i1, i2 = cage_faces[f, 0], cage_faces[f, 1], cage_faces[f, 2]
            for k in range(3):
                e = face_edges[f, k]
                th[k] = eth[e]
                st[k] = est[e]
            det = (u[i0, 0] * (u[i1, 1] * u[i2, 2] - u[i1, 2] * u[i2, 1])
                   + u[i0, 1] * (u[i1, 2] * u[i2, 0] - u[i1, 0] * u[i2, 2])
                   + u[i0, 2] * (u[i1, 0] * u[i2, 1] - u[i1, 1] * u[i2, 0]))
            den = 1.0 + (u[i0, 0] * u[i1, 0] + u[i0, 1] * u[i1, 1] + u[i0, 2] * u[i1, 2]
                         + u[i1, 0] * u[i2, 0] + u[i1, 1] * u[i2, 1] + u[i1, 2] * u[i2, 2]
                         + u[i2, 0] * u[i0, 0] + u[i2, 1] * u[i0, 1] + u[i2, 2] * u[i0, 2])
            if den < 0.0 and abs(det) < on_eps * -den:
                face_hit = f  # x on the face: in its plane and inside it
                break
            excess = 2.0 * abs(math.atan2(det, den))
            if excess < skip_eps:
                continue
            # tan(E/4), from the complement 2 pi - E when E > pi (near a face)
            if den >= 0.0:
                te = math.tan(0.25 * excess)
            else:
                te = 1.0 / math.tan(0.5 * math.atan2(abs(det), -den))
            h = 0.5 * (th[0] + th[1] + th[2])
            pmh = math.pi - h
            m = 0
            big = 0
            for k in range(3):
                sk[k] = h - th[k]
                if sk[k] < sk[m]:
                    m = k
                if th[k] > th[big]:
                    big = k
            b1 = (big + 1) % 3
            b2 = (big + 2) % 3
            phi_big = eph[face_edges[f, big]]
            if phi_big < 0.5 * min(sk[b1], sk[b2]):
                # x near the edge opposite corner `big` (theta ~ pi): h - theta_big and
                # pi - h are both small and sum to pi - theta_big. L'Huilier's theorem
                # with tan(h/2) = 1/tan((pi - h)/2) gives their ratio tan((h - theta)/2) /
                # tan((pi - h)/2) = rho; solve for both without cancellation.
                rho = te * te / (math.tan(0.5 * sk[b1]) * math.tan(0.5 * sk[b2]))
                tt = math.tan(0.5 * phi_big)
                q = (1.0 + rho) + math.sqrt((1.0 + rho) * (1.0 + rho) + 4.0 * rho * tt * tt)
                sk[big] = 2.0 * math.atan(2.0 * rho * tt / q)
                pmh = 2.0 * math.atan(2.0 * tt / q)
                h = math.pi - pmh
            elif sk[m] < 0.25 * h and sk[m] < pmh:
                # h - theta_m cancels (x near the plane of the face, outside it):
                # L'Huilier's theorem tan(E/4)^2 = tan(h/2) prod tan((h - theta_j)/2).
                tm = te * te / (math.tan(0.5 * h) * math.tan(0.5 * sk[(m + 1) % 3])
                                * math.tan(0.5 * sk[(m + 2) % 3]))
                sk[m] = 2.0 * math.atan(tm)
            sh = math.sin(pmh)
            for k in range(3):
                ss[k] = math.sin(sk[k])
            # c_k from 1 + c_k (plus: lo = a) or from 1 - c_k (lo = -b), whichever is
            # smaller. A sliver with a short side c (x near the line of that edge, outside
            # it) has A_a + A_b ~ pi at the two corners of that side, so c_a ~ -c_b; when
            # both are ~0 the two must use the same small h - theta (one plus form, one
            # minus form), or c_a + c_b is a difference of independent errors.
            c = 0
            for k in range(3):
                if th[k] < th[c]:
                    c = k
            ca = (c + 1) % 3
            cb = (c + 2) % 3
            for k in range(3):
                k1 = (k + 1) % 3
                k2 = (k + 2) % 3
                q = 1.0 / (st[k1] * st[k2])
                a = 2.0 * sh * ss[k] * q  # 1 + cos A_k
                plus[k] = a < 1.0
                lo[k] = a if plus[k] else -2.0 * ss[k1] * ss[k2] * q  # -(1 - cos A_k)
            if (th[c] < 0.01 * min(th[ca], th[cb]) and plus[ca] == plus[cb]
                    and abs(1.0 - abs(lo[ca])) < 0.5 and abs(1.0 - abs(lo[cb])) < 0.5):
                q = 1.0 / (st[c] * st[ca])
                if plus[cb]:
                    lo[cb] = -2.0 * ss[c] * ss[ca] * q
                else:
                    lo[cb] = 2.0 * sh * ss[cb] * q
                plus[cb] = not plus[cb]
            for k in range(3):
                k1 = (k + 1) % 3
                k2 = (k + 2) % 3
                # num = theta_k - c_k1 theta_k2 - c_k2 theta_k1 with c = lo - 1 (plus) or
                # c = 1 + lo (not plus); the theta sum is then 2h, 2 sk[k1], 2 sk[k2] or
                # -2 sk[k]. (lo of the plus form can be -0 when sin(h) rounds below 0.)
                if plus[k1]:
                    base = 2.0 * h if plus[k2] else 2.0 * sk[k1]
                else:
                    base = 2.0 * sk[k2] if plus[k2] else -2.0 * sk[k]
                num = base - lo[k1] * th[k2] - lo[k2] * th[k1]
                vk = cage_faces[f, k]
                row[vk] += num * st[k] / (d[vk] * det)
        if face_hit >= 0:
            row[:] = 0.0
            for k in range(3):
                e = face_edges[face_hit, k]
                ia, ib = edges[e, 0], edges[e, 1]
                row[cage_faces[face_hit, k]] = est[e] * d[ia] * d[ib]
        total = 0.0
        for j in range(nv):
            total += row[j]
        inv = 1.0 / total
        for j in range(nv):
            row[j] *= inv


def _edges_opposite(cage_faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unique edges (E, 2) and, per face corner k, the index of the edge opposite it."""
    a = np.roll(cage_faces, -1, axis=1).ravel()  # corner k + 1
    b = np.roll(cage_faces, -2, axis=1).ravel()  # corner k + 2
    pairs = np.stack([np.minimum(a, b), np.maximum(a, b)], axis=1)
    edges, inverse = np.unique(pairs, axis=0, return_inverse=True)
    return (np.ascontiguousarray(edges, dtype=np.int64),
            np.ascontiguousarray(inverse.reshape(cage_faces.shape), dtype=np.int64))


def mean_value_chunk_3d(cage_points, cage_faces, points, out) -> None:
    """Write normalized 3D mean value coordinates of ``points`` into ``out``.

    Parameters
    ----------
    cage_points : (V, 3) float64 array
        Cage vertices (of a validated cage: closed, outward, no degenerate faces).
    cage_faces : (F, 3) int64 array
        Cage triangles, counter-clockwise seen from outside.
    points : (n, 3) float64 array
        Query points. Every point gets the (signed) mean value coordinates; they are
        positive for points inside a convex cage.
    out : (n, V) float64 array, C-contiguous and writable
        Receives the coordinates, each row summing to 1.

    Raises
    ------
    ValueError
        If ``out`` does not have shape (n, V), dtype float64, or is not C-contiguous and
        writable.

    Notes
    -----
    Ju, Schaefer, Warren, "Mean Value Coordinates for Closed Triangular Meshes", SIGGRAPH
    2005, in the cancellation-free per-triangle form of this module's docstring. A point
    within ``tolerances.MVC_VERTEX`` (relative to the cage size) of a vertex gets that
    vertex's indicator; a point on an edge or a face (angular tolerance
    ``tolerances.MVC_ON_CAGE``) the linear interpolation on it; a face seen under a solid
    angle below ``tolerances.MVC_SKIP_SOLID_ANGLE`` is skipped.
    """
    cage_points = np.ascontiguousarray(cage_points, dtype=np.float64)
    cage_faces = np.ascontiguousarray(cage_faces, dtype=np.int64)
    points = np.ascontiguousarray(points, dtype=np.float64)
    shape = (points.shape[0], cage_points.shape[0])
    if out.shape != shape or out.dtype != np.float64:
        raise ValueError(f"out must be {shape} float64; got shape {out.shape} and dtype "
                         f"{out.dtype}")
    if not out.flags.c_contiguous or not out.flags.writeable:
        raise ValueError("out must be a C-contiguous, writable array")
    if points.shape[0] == 0:
        return
    edges, face_edges = _edges_opposite(cage_faces)
    size = float(np.linalg.norm(cage_points.max(axis=0) - cage_points.min(axis=0)))
    _mvc_kernel(cage_points, cage_faces, edges, face_edges, points, out,
                tol.MVC_VERTEX * size, tol.MVC_ON_CAGE, tol.MVC_SKIP_SOLID_ANGLE)
