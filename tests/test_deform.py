"""Tests of usd_somigliana.deform: the corotational Somigliana deformer and its Green and
mean value peers, in 3D and 2D.

Three kinds of checks: the per-frame algebra (the coefficient-matrix product against an
explicit evaluation with vertex_matrices / face_matrices, the rotation maps against their
definitions), invariances of the method (rest pose, similarity of the cage, similarity of the
whole scene), and physical effects of nu and gamma.
"""

from __future__ import annotations

import itertools
from functools import cache

import numpy as np
import pytest
import tolerances as tol
from cages import CAGES_3D, POLYGONS_2D, icosphere, inside_points_3d
from numpy.testing import assert_allclose

import usd_somigliana as us
from usd_somigliana import deform
from usd_somigliana.binding.objects import SomiglianaBinding
from usd_somigliana.deform import _evaluate
from usd_somigliana.deformation.cage_motion import frame_quantities, swept_volumes, umeyama
from usd_somigliana.deformation.evaluation import coefficient_matrix
from usd_somigliana.geometry.rotations import (
    exp_rotation,
    from_gibbs_vector,
    gibbs_vector,
    log_rotation,
    polar_rotation,
    rotation_2d,
)

OPTIONS = list(itertools.product(
    (0.0, 0.5, 1.0),                       # blend
    (0.0, 1.5),                            # bulge
    ("solid_angle", "swept_volume"),       # bulge_type
    ("polar", "first_edge"),               # face_rotation
    ("log", "cayley"),                     # rotation_blend
    (True, False),                         # force_balance
))


def _opts(blend, bulge, bulge_type, face_rotation, rotation_blend, force_balance):
    return {"blend": blend, "bulge": bulge, "bulge_type": bulge_type,
            "face_rotation": face_rotation, "rotation_blend": rotation_blend,
            "force_balance": force_balance}


# --- scenes ---------------------------------------------------------------------------------

@cache
def bound_3d(name: str):
    v, f = CAGES_3D[name]()
    pts = inside_points_3d(v, f, 20, np.random.default_rng(0), near=False)
    near = inside_points_3d(v, f, 0, np.random.default_rng(1), near=True)[::7]
    return v, f, us.somigliana_coordinates(v, f, np.vstack([pts, near]))


def inside_points_2d(poly: np.ndarray, n: int, rng) -> np.ndarray:
    from usd_somigliana.kernels.rows2d import classify

    p = us.validate_polygon(poly)
    cand = rng.uniform(poly.min(axis=0), poly.max(axis=0), size=(40 * n, 2))
    w, dist = classify(p, cand)
    return cand[(np.abs(w - 1.0) < 1e-6) & (dist > 1e-3 * p.size)][:n]


@cache
def bound_2d(name: str):
    v = POLYGONS_2D[name]()
    return v, us.somigliana_coordinates_2d(v, inside_points_2d(v, 30, np.random.default_rng(2)))


def tube(n_around: int = 12, n_rings: int = 5, height: float = 3.0):
    """Closed tube cage: rings of a regular polygon of radius 1 along z, with fan caps."""
    ang = 2.0 * np.pi * np.arange(n_around) / n_around
    ring = np.c_[np.cos(ang), np.sin(ang)]
    v = [np.c_[ring, np.full(n_around, height * r / (n_rings - 1))] for r in range(n_rings)]
    v = np.vstack(v + [[[0.0, 0.0, 0.0], [0.0, 0.0, height]]])
    bottom, top = len(v) - 2, len(v) - 1
    f = []
    for r in range(n_rings - 1):
        for i in range(n_around):
            j = (i + 1) % n_around
            a, b, c, d = r * n_around + i, r * n_around + j, (r + 1) * n_around + j, \
                (r + 1) * n_around + i
            f += [[a, b, c], [a, c, d]]
    last = (n_rings - 1) * n_around
    for i in range(n_around):
        j = (i + 1) % n_around
        f += [[bottom, j, i], [top, last + i, last + j]]
    return v, np.array(f)


def strip_polygon(n_side: int = 7, height: float = 3.0):
    """2D counterpart of the tube: a 1 x height rectangle with n_side vertices per long side."""
    ys = np.linspace(0.0, height, n_side)
    return np.array([[0.5, y] for y in ys] + [[-0.5, y] for y in ys[::-1]])


def mesh_volume(p, f):
    return np.einsum("ij,ij->", p[f[:, 0]], np.cross(p[f[:, 1]], p[f[:, 2]])) / 6.0


def random_similarity(rng, dim: int):
    s = rng.uniform(0.5, 2.0)
    t = rng.uniform(-3.0, 3.0, dim)
    if dim == 3:
        R = exp_rotation(rng.uniform(-1, 1, 3) * 2.5)      # angles up to ~4 rad -> up to pi
    else:
        R = rotation_2d(np.array(rng.uniform(-np.pi, np.pi)))
    return s, R, t


def deformed_cage(v, rng, amount=0.15):
    size = np.linalg.norm(np.ptp(v, axis=0))
    return v + amount * size * rng.uniform(-1, 1, v.shape)


# --- the per-frame algebra ------------------------------------------------------------------

@pytest.mark.parametrize("dim", [3, 2])
@pytest.mark.parametrize("blend", [0.0, 0.4, 1.0])
def test_coefficient_product_matches_explicit_evaluation(dim, blend):
    """data @ C gives sum_i R_i T_i R_i^T and the right-hand side of docs/theory.md 6.8 exactly as
    the explicit matrices from vertex_matrices / face_matrices do (random binding numbers, so
    no identity of the coordinates is used)."""
    rng = np.random.default_rng(3)
    if dim == 3:
        v, f = icosphere(1)
        cage = us.validate_cage(v, f)
        B = 10 * cage.n_vertices + 7 * cage.n_faces
    else:
        v = POLYGONS_2D["star"]()
        cage = us.validate_polygon(v)
        B = 5 * cage.n_vertices + 4 * cage.n_faces
    n, nu = 7, 0.35
    b = SomiglianaBinding(cage=cage, points=rng.standard_normal((n, dim)),
                          data=rng.standard_normal((n, B)))
    X = np.stack([deformed_cage(v, rng) for _ in range(3)])
    fq = frame_quantities(cage, X, poisson_ratio=nu, bulge=0.8, blend=blend,
                          bulge_type="swept_volume")
    P = (b.data @ coefficient_matrix(cage, X, fq, nu)).reshape(n, 3, -1)
    T, K = b.vertex_matrices(nu), b.face_matrices(nu)
    for j in range(3):
        u = X[j] - fq.center[j]
        tn = fq.traction[j][:, None] * cage.normals
        if blend == 0.0:
            Rg = fq.Rg[j]
            rhs = np.einsum("nvab,vb->na", T, u @ Rg) + np.einsum("nkab,kb->na", K, tn)
            assert P.shape[-1] == dim
            assert_allclose(P[:, j], rhs, rtol=tol.IDENTITY_RTOL, atol=tol.IDENTITY_RTOL * 100)
        else:
            RTR = np.einsum("vab,nvbc,vdc->nvad", fq.Rv[j], T, fq.Rv[j])
            rhs = (np.einsum("nvab,vb->na", RTR, u)
                   + np.einsum("kab,nkbc,kc->na", fq.Rf[j], K, tn))
            M = RTR.sum(axis=1).reshape(n, dim * dim)
            assert_allclose(P[:, j, :dim * dim], M, rtol=tol.IDENTITY_RTOL,
                            atol=tol.IDENTITY_RTOL * 100)
            assert_allclose(P[:, j, dim * dim:], rhs, rtol=tol.IDENTITY_RTOL,
                            atol=tol.IDENTITY_RTOL * 100)


@pytest.mark.parametrize("dim", [3, 2])
def test_deform_solves_the_local_system(dim):
    """The compiled solve gives x = c + M^-1 b for the product of the random binding."""
    rng = np.random.default_rng(4)
    if dim == 3:
        v, f = icosphere(1)
        cage, nv, nf = us.validate_cage(v, f), 10, 7
    else:
        v = POLYGONS_2D["square"]()
        cage, nv, nf = us.validate_polygon(v), 5, 4
    n = 11
    data = 0.01 * rng.standard_normal((n, nv * cage.n_vertices + nf * cage.n_faces))
    b = SomiglianaBinding(cage=cage, points=np.zeros((n, dim)), data=data)
    X = deformed_cage(v, rng)[None]
    kw = {"poisson_ratio": 0.2, "bulge": 0.0, "blend": 1.0}
    fq = frame_quantities(cage, X, **kw)
    P = (data @ coefficient_matrix(cage, X, fq, 0.2)).reshape(n, dim * dim + dim)
    M = P[:, :dim * dim].reshape(n, dim, dim)
    expect = fq.center[0] + np.linalg.solve(M, P[:, dim * dim:, None])[..., 0]
    assert_allclose(_evaluate(b, X, dtype=np.float64, **kw)[0], expect,
                    rtol=tol.IDENTITY_RTOL, atol=tol.IDENTITY_RTOL)


def test_batches_of_frames_equal_single_frames():
    v, _f, b = bound_3d("icosphere")
    rng = np.random.default_rng(5)
    X = np.stack([deformed_cage(v, rng) for _ in range(5)])
    kw = {"poisson_ratio": 0.3, "bulge": 1.0, "blend": 0.7, "dtype": np.float64}
    one_by_one = np.stack([deform(b, x, **kw) for x in X])
    assert deform(b, X, **kw).shape == (5, b.n_points, 3)
    assert_allclose(deform(b, X, **kw), one_by_one, rtol=0, atol=tol.FLOAT64_EVAL)
    # Several products (one frame each) instead of one wide product: same numbers.
    opts = {k: kw[k] for k in ("poisson_ratio", "bulge", "blend", "dtype")}
    assert_allclose(_evaluate(b, X, product_bytes=1, **opts), one_by_one, rtol=0,
                    atol=tol.FLOAT64_EVAL)


def test_output_is_float64_and_empty_batches_work():
    v, _f, b = bound_3d("cube")
    out = deform(b, v.astype(np.float32))
    assert out.dtype == np.float64 and out.shape == (b.n_points, 3)
    assert deform(b, np.empty((0,) + v.shape)).shape == (0, b.n_points, 3)


def test_log_and_exp_are_inverse_up_to_180_degrees():
    rng = np.random.default_rng(6)
    axes = rng.standard_normal((50, 3))
    axes /= np.linalg.norm(axes, axis=1)[:, None]
    angles = np.r_[0.0, 1e-9, 1e-5, rng.uniform(0, np.pi, 41),
                   np.pi - 1e-5, np.pi - 1e-9, np.pi, np.pi, np.pi, np.pi][:50]
    w = axes * angles[:, None]
    R = exp_rotation(w)
    assert_allclose(np.swapaxes(R, 1, 2) @ R, np.broadcast_to(np.eye(3), R.shape),
                    atol=tol.IDENTITY_RTOL)
    back = log_rotation(R)
    assert np.isfinite(back).all()
    assert_allclose(exp_rotation(back), R, atol=tol.IDENTITY_RTOL)
    below = angles < np.pi - 1e-6                       # unique logarithm there
    assert_allclose(back[below], w[below], atol=tol.IDENTITY_RTOL)


def test_log_of_exact_half_turns_has_a_canonical_axis_sign():
    """Two faces turned by exactly 180 degrees about +k and -k (the same rotation) must get
    the same rotation vector, or their vertex average would collapse to the identity."""
    k = np.array([0.0, 0.6, 0.8])
    R = np.stack([2.0 * np.outer(k, k) - np.eye(3), 2.0 * np.outer(-k, -k) - np.eye(3)])
    w = log_rotation(R)
    assert_allclose(w[0], w[1], atol=tol.IDENTITY_RTOL)
    assert_allclose(np.linalg.norm(w, axis=1), np.pi, atol=tol.IDENTITY_RTOL)


def test_gibbs_vectors_reproduce_the_cayley_map_of_the_reference():
    """R_g cay(blend cay(R_g^T r)) with cay(M) = (I - M)(I + M)^-1, literally, against the
    Gibbs-vector form used by rotation_blend="cayley"."""
    rng = np.random.default_rng(7)
    I = np.eye(3)

    def cay(M):
        return (I - M) @ np.linalg.inv(I + M)

    for _ in range(20):
        Rg, r = exp_rotation(rng.uniform(-1.5, 1.5, 3)), exp_rotation(rng.uniform(-1.5, 1.5, 3))
        blend = rng.uniform()
        literal = Rg @ cay(blend * cay(Rg.T @ r))
        assert_allclose(Rg @ from_gibbs_vector(blend * gibbs_vector(Rg.T @ r)), literal,
                        atol=tol.IDENTITY_RTOL)


def test_polar_rotation_is_vertex_order_independent_and_first_edge_is_not():
    v, f = icosphere(1)
    rng = np.random.default_rng(8)
    X = deformed_cage(v, rng, 0.1)[None]
    rolled = f[:, [1, 2, 0]]
    kw = {"poisson_ratio": 0.3, "bulge": 0.0, "blend": 1.0}
    a = frame_quantities(us.validate_cage(v, f), X, **kw)
    b = frame_quantities(us.validate_cage(v, rolled), X, **kw)
    assert_allclose(a.Rf, b.Rf, atol=tol.IDENTITY_RTOL)
    assert_allclose(a.stretch, b.stretch, rtol=tol.IDENTITY_RTOL)
    kw["face_rotation"] = "first_edge"
    a = frame_quantities(us.validate_cage(v, f), X, **kw)
    b = frame_quantities(us.validate_cage(v, rolled), X, **kw)
    assert np.abs(a.Rf - b.Rf).max() > 1e3 * tol.IDENTITY_RTOL


def test_polar_face_rotation_and_stretch_from_the_tangent_gradient():
    """The polar R_k is the polar rotation of [e1 e2 n][E1 E2 n0]^-1 and lambda_k the mean
    singular value of the 2x2 tangent gradient, computed here independently in face frames."""
    v, f = icosphere(1)
    cage = us.validate_cage(v, f)
    X = deformed_cage(v, np.random.default_rng(9), 0.1)
    fq = frame_quantities(cage, X[None], poisson_ratio=0.3, bulge=0.0, blend=1.0)
    for k in range(0, cage.n_faces, 9):
        i0, i1, i2 = f[k]
        E = np.c_[v[i1] - v[i0], v[i2] - v[i0]]
        e = np.c_[X[i1] - X[i0], X[i2] - X[i0]]
        n = np.cross(e[:, 0], e[:, 1])
        n /= np.linalg.norm(n)
        G = np.c_[e, n] @ np.linalg.inv(np.c_[E, cage.normals[k]])
        assert_allclose(fq.Rf[0, k], polar_rotation(G), atol=tol.IDENTITY_RTOL)
        # orthonormal tangent bases of the rest and deformed faces
        Q0 = np.linalg.qr(E)[0]
        Q = np.linalg.qr(e)[0]
        tF = Q.T @ e @ np.linalg.inv(Q0.T @ E)
        assert_allclose(fq.stretch[0, k], np.linalg.svd(tF, compute_uv=False).mean(),
                        rtol=tol.IDENTITY_RTOL)


@pytest.mark.parametrize("amount", [0.05, 0.3, 0.8])
def test_polar_face_rotations_match_the_svd_at_any_deformation(amount):
    """The closed-form polar rotation (first-edge frame turned by the 2x2 polar angle) is the
    SVD's polar factor of G = [e1 e2 n][E1 E2 n0]^-1 face by face, from slight to violent
    deformations (faces sheared, shrunk and turned past 90 degrees), and a face collapsed
    to a segment (no deformed plane) takes the SVD's factor of its G."""
    v, f = icosphere(1)
    cage = us.validate_cage(v, f)
    rng = np.random.default_rng(31)
    X = deformed_cage(v, rng, amount)
    i0, i1, i2 = f[3]
    X[i2] = X[i0] + 0.5 * (X[i1] - X[i0])                  # face 3 collapses to a segment
    fq = frame_quantities(cage, X[None], poisson_ratio=0.3, bulge=0.0, blend=1.0)
    for k, (i0, i1, i2) in enumerate(f):
        e = np.c_[X[i1] - X[i0], X[i2] - X[i0]]
        n = np.cross(e[:, 0], e[:, 1])
        if np.linalg.norm(n) == 0.0:
            n = fq.Rg[0] @ cage.normals[k]
        G = np.c_[e, n / np.linalg.norm(n)] @ np.linalg.inv(
            np.c_[v[i1] - v[i0], v[i2] - v[i0], cage.normals[k]])
        assert_allclose(fq.Rf[0, k], polar_rotation(G), atol=tol.IDENTITY_RTOL)
        sigma = np.linalg.svd(G, compute_uv=False)
        assert_allclose(fq.stretch[0, k], 0.5 * np.sqrt(max(np.sum(sigma ** 2) - 1.0
                                                            + 2.0 * np.prod(sigma), 0.0)),
                        rtol=tol.IDENTITY_RTOL, atol=tol.IDENTITY_RTOL)


@pytest.mark.parametrize("rotation_blend", ["log", "cayley"])
def test_blended_face_and_vertex_rotations_follow_their_definitions(rotation_blend):
    """R_k = R_g m(blend m^-1(R_g^T r_k)) and R_i = R_g m(area-weighted mean of m^-1(R_g^T R_f)),
    with m = exp (rotation vectors) or the Cayley map (Gibbs vectors), written out per face
    and per vertex here."""
    v, f = icosphere(1)
    cage = us.validate_cage(v, f)
    X = deformed_cage(v, np.random.default_rng(22), 0.2)
    blend = 0.35
    fq = frame_quantities(cage, X[None], poisson_ratio=0.3, bulge=0.0, blend=blend,
                          rotation_blend=rotation_blend)
    to, back = ((log_rotation, exp_rotation) if rotation_blend == "log"
                else (gibbs_vector, from_gibbs_vector))
    Rg = fq.Rg[0]
    algebra = []
    for k, (i0, i1, i2) in enumerate(f):
        e = np.c_[X[i1] - X[i0], X[i2] - X[i0]]
        n = np.cross(e[:, 0], e[:, 1])
        G = np.c_[e, n / np.linalg.norm(n)] @ np.linalg.inv(
            np.c_[v[i1] - v[i0], v[i2] - v[i0], cage.normals[k]])
        algebra.append(blend * to(Rg.T @ polar_rotation(G)))
        assert_allclose(fq.Rf[0, k], Rg @ back(algebra[k]), atol=tol.IDENTITY_RTOL)
    algebra = np.array(algebra)
    for i in range(0, len(v), 5):
        around = np.flatnonzero((f == i).any(axis=1))
        w = cage.areas[around]
        mean = (w[:, None] * algebra[around]).sum(axis=0) / w.sum()
        assert_allclose(fq.Rv[0, i], Rg @ back(mean), atol=tol.IDENTITY_RTOL)


def test_blended_rotations_2d_are_angles():
    v = POLYGONS_2D["star"]()
    poly = us.validate_polygon(v)
    X = deformed_cage(v, np.random.default_rng(23), 0.1)
    blend = 0.6
    fq = frame_quantities(poly, X[None], poisson_ratio=0.3, bulge=0.0, blend=blend)
    fq_c = frame_quantities(poly, X[None], poisson_ratio=0.3, bulge=0.0, blend=blend,
                            rotation_blend="cayley")
    tg = np.arctan2(fq.Rg[0, 1, 0], fq.Rg[0, 0, 0])
    E = np.roll(v, -1, axis=0) - v
    e = np.roll(X, -1, axis=0) - X
    rel = np.angle((e[:, 0] + 1j * e[:, 1]) / (E[:, 0] + 1j * E[:, 1]) * np.exp(-1j * tg))
    assert_allclose(fq.Rf[0], rotation_2d(tg + blend * rel), atol=tol.IDENTITY_RTOL)
    assert_allclose(fq_c.Rf[0], rotation_2d(tg + 2 * np.arctan(blend * np.tan(rel / 2))),
                    atol=tol.IDENTITY_RTOL)
    L = poly.lengths
    prev = np.roll(np.arange(len(v)), 1)                 # edge i-1 ends at vertex i
    mean = (L[prev] * blend * rel[prev] + L * blend * rel) / (L[prev] + L)
    assert_allclose(fq.Rv[0], rotation_2d(tg + mean), atol=tol.IDENTITY_RTOL)
    assert_allclose(fq.stretch[0], blend * np.linalg.norm(e, axis=1) / L
                    + (1 - blend) * fq.sg[0], rtol=tol.IDENTITY_RTOL)


def test_bulge_measures_follow_their_definitions_3d():
    """beta = (Omega - Omega0) / (4 pi), Omega = 2 atan2(|det|, 1 + sum of dots) of the face's
    unit vertex normals (rest-area weighted current face normals), or the swept volume over the
    rest volume; eta = lambda exp(gamma beta). Written out face by face here."""
    v, f = icosphere(1)
    cage = us.validate_cage(v, f)
    X = deformed_cage(v, np.random.default_rng(24), 0.2)
    gamma = 1.7
    fq = frame_quantities(cage, X[None], poisson_ratio=0.3, bulge=gamma, blend=0.8)

    def vertex_normal(P, i):
        acc = np.zeros(3)
        for k in np.flatnonzero((f == i).any(axis=1)):
            a, b, c = P[f[k]]
            acc += cage.areas[k] * np.cross(b - a, c - b)
        return acc / np.linalg.norm(acc)

    def omega(P, k):
        a, b, c = (vertex_normal(P, i) for i in f[k])
        det = abs(a @ np.cross(b, c))
        return 2.0 * np.arctan2(det, 1.0 + a @ b + b @ c + c @ a)

    for k in range(0, len(f), 7):
        beta = (omega(X, k) - omega(v, k)) / (4.0 * np.pi)
        assert_allclose(fq.beta[0, k], beta, rtol=tol.IDENTITY_RTOL, atol=tol.IDENTITY_RTOL)
    assert np.ptp(fq.beta) > tol.VISIBLE_EFFECT
    assert_allclose(fq.eta, fq.stretch * np.exp(gamma * fq.beta), rtol=tol.IDENTITY_RTOL)
    sw = frame_quantities(cage, X[None], poisson_ratio=0.3, bulge=gamma, blend=0.8,
                          bulge_type="swept_volume")
    reg = sw.sg[0] * v @ sw.Rg[0].T + sw.tg[0]
    assert_allclose(sw.beta[0], swept_volumes(X[None], reg[None], f)[0] / cage.volume,
                    rtol=tol.IDENTITY_RTOL, atol=tol.IDENTITY_RTOL)


def test_bulge_measures_follow_their_definitions_2d():
    """2D: beta = wrap(theta - theta0) / (2 pi), theta the signed angle between the edge's
    endpoint normals; swept: the signed area between the edge and the fitted edge over the
    rest area."""
    v = POLYGONS_2D["star"]()
    poly = us.validate_polygon(v)
    X = deformed_cage(v, np.random.default_rng(25), 0.1)
    fq = frame_quantities(poly, X[None], poisson_ratio=0.3, bulge=1.0, blend=1.0)

    def angles(P):
        e = np.roll(P, -1, axis=0) - P
        perp = np.c_[e[:, 1], -e[:, 0]] * poly.lengths[:, None]
        nv = perp + np.roll(perp, 1, axis=0)             # edges i and i-1 meet at vertex i
        z = nv[:, 0] + 1j * nv[:, 1]
        return np.angle(np.roll(z, -1) / z)

    d = angles(X) - angles(v)
    d = np.angle(np.exp(1j * d))
    assert_allclose(fq.beta[0], d / (2 * np.pi), atol=tol.IDENTITY_RTOL)
    sw = frame_quantities(poly, X[None], poisson_ratio=0.3, bulge=1.0, blend=1.0,
                          bulge_type="swept_volume")
    reg = sw.sg[0] * v @ sw.Rg[0].T + sw.tg[0]
    for k in range(len(v)):
        q = np.array([X[k], X[(k + 1) % len(v)], reg[(k + 1) % len(v)], reg[k]])
        area = 0.5 * np.sum(q[:, 0] * np.roll(q[:, 1], -1) - np.roll(q[:, 0], -1) * q[:, 1])
        assert_allclose(sw.beta[0, k], area / poly.area, rtol=tol.IDENTITY_RTOL,
                        atol=tol.IDENTITY_RTOL)


def test_umeyama_recovers_a_similarity():
    rng = np.random.default_rng(10)
    v, _ = icosphere(1)
    s, R, t = random_similarity(rng, 3)
    center, Rg, sg, tg = umeyama(v, (s * v @ R.T + t)[None])
    assert_allclose(Rg[0], R, atol=tol.IDENTITY_RTOL)
    assert_allclose(sg[0], s, rtol=tol.IDENTITY_RTOL)
    assert_allclose(tg[0], t, atol=tol.IDENTITY_RTOL * 10)
    assert_allclose(center[0], (s * v @ R.T + t).mean(axis=0), atol=tol.IDENTITY_RTOL * 10)


def test_force_balance_zeroes_the_net_traction():
    v, f = icosphere(1)
    cage = us.validate_cage(v, f)
    X = deformed_cage(v, np.random.default_rng(11), 0.2)[None]
    for fb in (True, False):
        fq = frame_quantities(cage, X, poisson_ratio=0.3, bulge=2.0, blend=1.0,
                              force_balance=fb)
        net = np.einsum("k,k,kab,kb->a", cage.areas, fq.traction[0], fq.Rf[0], cage.normals)
        scale = np.sum(cage.areas * np.abs(fq.traction[0]))
        if fb:
            assert np.abs(net).max() < tol.IDENTITY_RTOL * scale
        else:
            assert np.abs(net).max() > 1e-3 * scale


def test_swept_volume_of_a_face_moved_along_its_normal():
    """Deformed = registered + h n on one face: its swept prism has volume A h, signed."""
    v, f = icosphere(1)
    cage = us.validate_cage(v, f)
    k, h = 5, 0.03
    for sign in (1.0, -1.0):
        X = v.copy()
        X[f[k]] += sign * h * cage.normals[k]
        vol = swept_volumes(X[None], v[None], f)[0]
        assert_allclose(vol[k], sign * h * cage.areas[k], rtol=tol.IDENTITY_RTOL)
        others = np.setdiff1d(np.arange(len(f)), [k])
        # neighbours sweep too (they share moved vertices), faces away from k do not
        far = others[~np.isin(f[others], f[k]).any(axis=1)]
        assert_allclose(vol[far], 0.0, atol=tol.IDENTITY_RTOL)


def test_rest_frame_quantities_are_the_identity():
    for name in CAGES_3D:
        v, f = CAGES_3D[name]()
        cage = us.validate_cage(v, f)
        for opts in OPTIONS[::5]:
            fq = frame_quantities(cage, v[None], poisson_ratio=0.3, **_opts(*opts))
            assert_allclose(fq.Rf[0], np.broadcast_to(np.eye(3), fq.Rf[0].shape),
                            atol=tol.IDENTITY_RTOL)
            assert_allclose(fq.stretch, 1.0, rtol=tol.IDENTITY_RTOL)
            assert_allclose(fq.traction, 2 * 1.3 / 0.4, rtol=tol.IDENTITY_RTOL)


# --- invariances ----------------------------------------------------------------------------

@pytest.mark.parametrize("name", list(CAGES_3D))
def test_rest_pose_returns_the_points_3d(name):
    v, _f, b = bound_3d(name)
    size = b.cage.size
    for nu in (-0.5, 0.0, 0.3, 0.49):
        for opts in OPTIONS:
            out = deform(b, v, poisson_ratio=nu, dtype=np.float64, **_opts(*opts))
            assert_allclose(out, b.points, rtol=0, atol=tol.FLOAT64_EVAL * size)
    for opts in OPTIONS[::3]:
        out = deform(b, v, poisson_ratio=0.3, **_opts(*opts))      # float32 product
        assert_allclose(out, b.points, rtol=0, atol=tol.FLOAT32_EVAL * size)


@pytest.mark.parametrize("name", list(POLYGONS_2D))
def test_rest_pose_returns_the_points_2d(name):
    v, b = bound_2d(name)
    for nu in (-0.5, 0.0, 0.3, 0.49):
        for opts in OPTIONS:
            out = deform(b, v, poisson_ratio=nu, dtype=np.float64, **_opts(*opts))
            assert_allclose(out, b.points, rtol=0, atol=tol.FLOAT64_EVAL * b.cage.size)
    out = deform(b, v)
    assert_allclose(out, b.points, rtol=0, atol=tol.FLOAT32_EVAL * b.cage.size)


@pytest.mark.parametrize("name", list(CAGES_3D))
def test_similarity_of_the_cage_moves_points_by_the_same_similarity_3d(name):
    v, _f, b = bound_3d(name)
    rng = np.random.default_rng(12)
    for i, opts in enumerate(OPTIONS):
        s, R, t = random_similarity(rng, 3)
        nu = (0.0, 0.3, 0.45)[i % 3]
        out = deform(b, s * v @ R.T + t, poisson_ratio=nu, dtype=np.float64, **_opts(*opts))
        assert_allclose(out, s * b.points @ R.T + t, rtol=0,
                        atol=tol.FLOAT64_EVAL * s * b.cage.size)
    s, R, t = random_similarity(rng, 3)
    out = deform(b, s * v @ R.T + t, bulge=1.0)                     # float32 product
    assert_allclose(out, s * b.points @ R.T + t, rtol=0, atol=tol.FLOAT32_EVAL * s * b.cage.size)


@pytest.mark.parametrize("name", list(POLYGONS_2D))
def test_similarity_of_the_cage_moves_points_by_the_same_similarity_2d(name):
    v, b = bound_2d(name)
    rng = np.random.default_rng(13)
    for i, opts in enumerate(OPTIONS):
        s, R, t = random_similarity(rng, 2)
        out = deform(b, s * v @ R.T + t, poisson_ratio=(0.0, 0.3, 0.45)[i % 3],
                     dtype=np.float64, **_opts(*opts))
        assert_allclose(out, s * b.points @ R.T + t, rtol=0,
                        atol=tol.FLOAT64_EVAL * s * b.cage.size)


@pytest.mark.parametrize("name", ["cube", "l_prism", "l_shape"])
def test_binding_and_deforming_in_a_similar_frame_gives_the_similar_result(name):
    """The paper's invariance: x~(sR x + t) = s R x~(x) + t for any deformed cage, when the
    cage, the points and the deformed cage are all moved by the same similarity."""
    rng = np.random.default_rng(14)
    if name in CAGES_3D:
        v, f, b = bound_3d(name)
        s, R, t = random_similarity(rng, 3)
        b2 = us.somigliana_coordinates(s * v @ R.T + t, f, s * b.points @ R.T + t)
    else:
        v, b = bound_2d(name)
        s, R, t = random_similarity(rng, 2)
        b2 = us.somigliana_coordinates_2d(s * v @ R.T + t, s * b.points @ R.T + t)
    X = deformed_cage(v, rng, 0.1)
    for opts in OPTIONS[::2]:
        kw = {"poisson_ratio": 0.3, "dtype": np.float64, **_opts(*opts)}
        expect = s * deform(b, X, **kw) @ R.T + t
        assert_allclose(deform(b2, s * X @ R.T + t, **kw), expect, rtol=0,
                        atol=tol.FLOAT64_EVAL * s * b.cage.size)


@pytest.mark.parametrize("name", list(POLYGONS_2D))
def test_2d_large_poisson_ratio_limit_is_the_green_deformation(name):
    """In 2D, nu -> infinity with gamma = 0 gives the 2D Green (Cauchy-Green) deformation.
    deform refuses nu >= 0.5, so the limit is taken through the private _evaluate, which
    skips validation; the gap closes like 1/nu."""
    v, b = bound_2d(name)
    X = deformed_cage(v, np.random.default_rng(16), 0.1)[None]
    green = deform(b.green(), X[0], dtype=np.float64)
    assert_allclose(green, deform(us.green_coordinates_2d(v, b.points), X[0],
                                  dtype=np.float64), atol=tol.FLOAT64_EVAL * b.cage.size)
    for blend in (0.0, 0.5, 1.0):
        gaps = []
        for nu in (1e6, 1e9):
            sc = _evaluate(b, X, poisson_ratio=nu, bulge=0.0, blend=blend, dtype=np.float64)[0]
            gaps.append(np.abs(sc - green).max() / b.cage.size)
        assert gaps[1] < tol.DEFORM_NU_LIMIT_2D
        assert 300.0 < gaps[0] / gaps[1] < 3000.0                  # O(1/nu) convergence


# --- physical effects -------------------------------------------------------------------------

@pytest.mark.parametrize("factor", [0.8, 1.25])
def test_higher_poisson_ratio_changes_volume_less(factor):
    """Squeeze (0.8) or stretch (1.25) the middle ring of a tube cage: a closed mesh inside
    loses / gains less volume with nu = 0.45 than with nu = 0, and lengthens / shortens along
    the tube instead (the Poisson effect). Global variant: in the local one the tractions
    s_k ~ lambda_k / (1 - 2 nu) amplify the non-uniform tangent stretches as nu -> 0.5 (the
    method's behaviour, reproduced by the reference options too), so volume is not monotone."""
    v, f = tube()
    sv, sf = icosphere(1)
    sv = 0.45 * sv + [0.0, 0.0, 1.5]
    b = us.somigliana_coordinates(v, f, sv)
    X = v.copy()
    X[np.abs(v[:, 2] - 1.5) < 1e-9, :2] *= factor
    change, length = {}, {}
    for nu in (0.0, 0.45):
        out = deform(b, X, poisson_ratio=nu, blend=0.0, dtype=np.float64)
        change[nu] = abs(mesh_volume(out, sf) / mesh_volume(sv, sf) - 1.0)
        length[nu] = np.ptp(out[:, 2]) / np.ptp(sv[:, 2])
    assert change[0.45] < 0.7 * change[0.0]
    if factor < 1:
        assert length[0.45] > length[0.0] > 1.0
    else:
        assert length[0.45] < length[0.0] < 1.0


def _bent_tube(angle_deg: float):
    v, f = tube(n_rings=7)
    piv = np.array([0.0, 0.0, 1.5])
    X = v.copy()
    top, mid = v[:, 2] > 1.6, np.abs(v[:, 2] - 1.5) < 1e-9
    X[top] = (v[top] - piv) @ exp_rotation(np.array([np.deg2rad(angle_deg), 0, 0])).T + piv
    half = exp_rotation(np.array([np.deg2rad(angle_deg / 2), 0, 0]))
    X[mid] = (v[mid] - piv) @ half.T + piv
    return v, f, X, half


@pytest.mark.parametrize("bulge_type", ["solid_angle", "swept_volume"])
@pytest.mark.parametrize("blend", [0.0, 1.0])
def test_bulge_pushes_out_the_convex_side_of_a_bend_3d(bulge_type, blend):
    v, f, X, half = _bent_tube(60.0)
    p = np.array([[0.0, 0.9, 1.5]])                     # near the outer (convex) side
    normal = half @ [0.0, 1.0, 0.0]
    b = us.somigliana_coordinates(v, f, p)
    base = deform(b, X, blend=blend, dtype=np.float64)
    dn = [float((deform(b, X, bulge=g, blend=blend, bulge_type=bulge_type, dtype=np.float64)
                 - base)[0] @ normal) for g in (0.5, 2.0)]
    assert dn[1] > dn[0] > tol.VISIBLE_EFFECT * b.cage.size


@pytest.mark.parametrize("bulge_type", ["solid_angle", "swept_volume"])
@pytest.mark.parametrize("blend", [0.0, 1.0])
def test_bulge_pushes_out_the_convex_side_of_a_bend_2d(bulge_type, blend):
    poly = strip_polygon()
    piv = np.array([0.0, 1.5])
    X = poly.copy()
    top, mid = poly[:, 1] > 1.6, np.abs(poly[:, 1] - 1.5) < 1e-9
    X[top] = (poly[top] - piv) @ rotation_2d(np.deg2rad(60.0)).T + piv
    X[mid] = (poly[mid] - piv) @ rotation_2d(np.deg2rad(30.0)).T + piv
    b = us.somigliana_coordinates_2d(poly, [[0.42, 1.5]])
    normal = rotation_2d(np.deg2rad(30.0)) @ [1.0, 0.0]
    base = deform(b, X, blend=blend, dtype=np.float64)
    dn = [float((deform(b, X, bulge=g, blend=blend, bulge_type=bulge_type, dtype=np.float64)
                 - base)[0] @ normal) for g in (0.5, 2.0)]
    assert dn[1] > dn[0] > tol.VISIBLE_EFFECT * b.cage.size


def test_half_turn_of_part_of_the_cage_gives_no_nan_3d():
    """The top of a tube turned by exactly 180 degrees about its axis: the cap faces' local
    rotations are half turns relative to the global one. The log map handles them; the
    Cayley map of the reference is singular there and is refused."""
    v, f = tube()
    X = v.copy()
    top = v[:, 2] > 2.9
    X[top] = v[top] @ exp_rotation(np.array([0.0, 0.0, np.pi])).T
    b = us.somigliana_coordinates(v, f, [[0.0, 0.0, 2.5], [0.5, 0.1, 2.8], [0.1, 0.2, 1.0]])
    fq = frame_quantities(b.cage, X[None], poisson_ratio=0.3, bulge=1.0, blend=1.0)
    rel = np.einsum("ba,kbc->kac", fq.Rg[0], fq.Rf[0])
    assert np.isclose(np.trace(rel, axis1=1, axis2=2).min(), -1.0)    # a half turn exists
    for opts in OPTIONS:
        if opts[0] > 0 and opts[4] == "cayley":
            with pytest.raises(ValueError, match="cayley.*180 degrees"):
                deform(b, X, **_opts(*opts))
            continue
        assert np.isfinite(deform(b, X, **_opts(*opts))).all()


def test_half_turn_of_an_edge_gives_no_nan_2d():
    poly = strip_polygon()
    X = poly.copy()
    top = np.flatnonzero(np.abs(poly[:, 1] - 3.0) < 1e-9)
    X[top] = X[top[::-1]]                                # the top edge turned by 180 degrees
    b = us.somigliana_coordinates_2d(poly, [[0.0, 2.5], [0.3, 1.0]])
    for blend in (0.5, 1.0):
        assert np.isfinite(deform(b, X, blend=blend, bulge=1.0)).all()
        with pytest.raises(ValueError, match="cayley"):
            deform(b, X, blend=blend, rotation_blend="cayley")


def test_float32_agrees_with_float64():
    v, _f, b = bound_3d("l_prism")
    X = deformed_cage(v, np.random.default_rng(17), 0.1)
    for blend in (0.0, 1.0):
        kw = {"poisson_ratio": 0.3, "bulge": 1.0, "blend": blend}
        assert_allclose(deform(b, X, **kw), deform(b, X, dtype=np.float64, **kw), rtol=0,
                        atol=tol.FLOAT32_EVAL * b.cage.size)


# --- Green and mean value peers ---------------------------------------------------------------

@pytest.mark.parametrize("name", list(CAGES_3D))
def test_green_and_mean_value_deform_3d(name):
    v, f = CAGES_3D[name]()
    p = inside_points_3d(v, f, 20, np.random.default_rng(18), near=False)
    g, m = us.green_coordinates(v, f, p), us.mean_value_coordinates(v, f, p)
    rng = np.random.default_rng(19)
    s, R, t = random_similarity(rng, 3)
    A = np.eye(3) + 0.4 * rng.uniform(-1, 1, (3, 3))
    size = g.cage.size
    for dt, atol in ((np.float64, tol.FLOAT64_EVAL), (np.float32, tol.FLOAT32_EVAL)):
        assert_allclose(deform(g, v, dtype=dt), p, rtol=0, atol=atol * size)
        assert_allclose(deform(g, s * v @ R.T + t, dtype=dt), s * p @ R.T + t, rtol=0,
                        atol=atol * s * size)
        assert_allclose(deform(m, v @ A.T + t, dtype=dt), p @ A.T + t, rtol=0,
                        atol=atol * 3 * size)
    # Parameters that do not apply are accepted (validated) and ignored.
    assert_allclose(deform(g, 2 * v, poisson_ratio=0.45, bulge=3.0, blend=0.2),
                    deform(g, 2 * v), rtol=0, atol=0)
    with pytest.raises(ValueError, match="poisson_ratio"):
        deform(m, v, poisson_ratio=0.5)


@pytest.mark.parametrize("name", list(POLYGONS_2D))
def test_green_and_mean_value_deform_2d(name):
    v = POLYGONS_2D[name]()
    p = inside_points_2d(v, 20, np.random.default_rng(20))
    g, m = us.green_coordinates_2d(v, p), us.mean_value_coordinates_2d(v, p)
    rng = np.random.default_rng(21)
    s, R, t = random_similarity(rng, 2)
    A = np.eye(2) + 0.4 * rng.uniform(-1, 1, (2, 2))
    size = g.cage.size
    assert_allclose(deform(g, s * v @ R.T + t, dtype=np.float64), s * p @ R.T + t, rtol=0,
                    atol=tol.FLOAT64_EVAL * s * size)
    assert_allclose(deform(m, v @ A.T + t, dtype=np.float64), p @ A.T + t, rtol=0,
                    atol=tol.FLOAT64_EVAL * 3 * size)


def test_green_stretch_factor_of_lipman():
    """s_t = sqrt(|u~|^2|v|^2 - 2(u~.v~)(u.v) + |v~|^2|u|^2) / (sqrt(8) A): 1 at rest, the
    scale under a similarity, and sqrt((a^2 + b^2)/2) for a stretch of a right triangle's legs
    by a and b (the mean of the squared singular values)."""
    from usd_somigliana.deformation.cage_motion import green_face_terms as _green_face_terms

    v, f = CAGES_3D["tetrahedron"]()
    cage = us.validate_cage(v, f)
    _, s = _green_face_terms(cage, v[None])
    assert_allclose(s, 1.0, rtol=tol.IDENTITY_RTOL)
    _, s = _green_face_terms(cage, (v @ np.diag([2.0, 3.0, 1.0]))[None])
    k = int(np.flatnonzero(np.abs(cage.normals[:, 2]) > 0.99)[0])   # the face in z = 0
    assert_allclose(s[0, k], np.sqrt((4.0 + 9.0) / 2.0), rtol=tol.IDENTITY_RTOL)


# --- validation -------------------------------------------------------------------------------

@pytest.mark.parametrize("kwargs, match", [
    ({"poisson_ratio": 0.5}, "poisson_ratio"),
    ({"poisson_ratio": 0.7}, "poisson_ratio"),
    ({"poisson_ratio": -1.0}, "poisson_ratio"),
    ({"poisson_ratio": float("nan")}, "poisson_ratio"),
    ({"poisson_ratio": "soft"}, "poisson_ratio"),
    ({"bulge": -0.1}, "bulge"),
    ({"bulge": float("inf")}, "bulge"),
    ({"bulge": float("nan")}, "bulge"),
    ({"bulge": None}, "bulge"),
    ({"blend": -0.01}, "blend"),
    ({"blend": 1.01}, "blend"),
    ({"blend": float("nan")}, "blend"),
    ({"bulge_type": "volume"}, "bulge_type"),
    ({"face_rotation": "svd"}, "face_rotation"),
    ({"rotation_blend": "slerp"}, "rotation_blend"),
    ({"force_balance": "yes"}, "force_balance"),
    ({"dtype": np.int32}, "dtype"),
    ({"dtype": "half"}, "dtype"),
])
def test_rejects_bad_parameters(kwargs, match):
    v, _f, b = bound_3d("tetrahedron")
    with pytest.raises(ValueError, match=match):
        deform(b, v, **kwargs)


def test_rejects_bad_cage_points_and_bindings():
    v, _f, b = bound_3d("tetrahedron")
    for bad in (v[:-1], v[:, :2], v[None, None], np.zeros((3, 5, 3)), v.astype(str)):
        with pytest.raises(ValueError, match="deformed_cage_points"):
            deform(b, bad)
    nan = v.copy()
    nan[2, 1] = np.nan
    with pytest.raises(ValueError, match="deformed_cage_points must be finite.*vertex 2"):
        deform(b, nan)
    with pytest.raises(ValueError, match="frame 1, vertex 2"):
        deform(b, np.stack([v, nan]))
    with pytest.raises(ValueError, match="binding"):
        deform(b.data, v)


def test_garment_asset_deforms_in_float32_like_float64(garment):
    """The real garment in its hand-made cage (points down to 0.4% of the cage size from it),
    posed: finite, and the float32 product within FLOAT32_EVAL of float64."""
    cv, cf, dv, mv, _ = garment
    b = us.somigliana_coordinates(cv, cf, mv[::4])
    assert_allclose(deform(b, cv, bulge=1.0, dtype=np.float64), b.points, rtol=0,
                    atol=tol.FLOAT64_EVAL * b.cage.size)
    for blend in (0.0, 1.0):
        kw = {"blend": blend, "bulge": 1.0}
        exact = deform(b, dv, dtype=np.float64, **kw)
        assert np.isfinite(exact).all()
        assert_allclose(deform(b, dv, **kw), exact, rtol=0, atol=tol.FLOAT32_EVAL * b.cage.size)


def test_parameters_are_numbers_in_every_api():
    """deform, the binding's matrices and the USD layer share one check: text and booleans
    are refused the same way everywhere (a pipeline passing "0.3" gets told)."""
    v, f = CAGES_3D["cube"]()
    b = us.somigliana_coordinates(v, f, [[0.5, 0.5, 0.5]])
    for kw in ({"poisson_ratio": "0.3"}, {"bulge": "0.5"}, {"blend": True}):
        with pytest.raises(ValueError, match=f"{next(iter(kw))} must be a number in"):
            deform(b, v, **kw)
    with pytest.raises(ValueError, match="poisson_ratio must be a number in"):
        b.vertex_matrices("0.3")
    assert deform(b, v, poisson_ratio=np.float32(0.2), bulge=1, blend=np.int64(0)).shape == (1, 3)


def test_a_bulge_that_would_overflow_is_refused_with_its_name():
    """--bulge 1e9 used to print numpy's overflow warning and then blame the cage: now the
    range is [0, 100], and a normal stretch that still overflows is refused naming bulge,
    with no warning reaching the terminal."""
    import warnings

    v, f = CAGES_3D["cube"]()
    b = us.somigliana_coordinates(v, f, [[0.5, 0.5, 0.5]])
    with pytest.raises(us.ParameterError, match=r"bulge must be in \[0, 100\]; got 1000000000"):
        deform(b, v, bulge=1e9)
    assert deform(b, v, bulge=100.0).shape == (1, 3)          # the bound itself is accepted
    # A swept volume many times the cage's: exp(gamma beta) overflows even at gamma = 100.
    squashed = v.copy()
    squashed[v[:, 2] > 0.5, 2] = 40.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match="bulge 100 makes the normal stretch of face"):
            deform(b, squashed, bulge=100.0, bulge_type="swept_volume")
