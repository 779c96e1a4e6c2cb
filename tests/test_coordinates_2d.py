"""2D Somigliana, Green and mean value coordinates: identities, quadrature, limits, refusals.

Each identity is checked on the square, the L-shape and the star polygon, on seeded random
interior points plus points 1e-6 to 1e-2 of the polygon size from edges and vertices and
points on extended edge lines (where the subtended angle of an edge is exactly 0).
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import tolerances as tol
from cages import POLYGONS_2D
from numpy.testing import assert_allclose

from usd_somigliana import (
    green_coordinates_2d,
    mean_value_coordinates_2d,
    somigliana_coordinates_2d,
    validate_polygon,
)
from usd_somigliana.binding.objects import SomiglianaBinding
from usd_somigliana.kernels import rows2d as k2
from usd_somigliana.reference2d import (
    reference_fields_2d,
    reference_green_2d,
    reference_somigliana_2d,
)

NUS = (-0.9, 0.0, 0.3, 0.49)
J = np.array([[0.0, -1.0], [1.0, 0.0]])
NAMES = sorted(POLYGONS_2D)

# --- independent geometry helpers (plain numpy, not the library's kernels) -------------


def _cross(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _even_odd_inside(v: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Ray-casting point-in-polygon test (a horizontal ray to +x)."""
    a, b = v, np.roll(v, -1, axis=0)
    px, py = x[:, None, 0], x[:, None, 1]
    crosses = (a[None, :, 1] > py) != (b[None, :, 1] > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        xint = a[None, :, 0] + (py - a[None, :, 1]) * (b[None, :, 0] - a[None, :, 0]) \
            / (b[None, :, 1] - a[None, :, 1])
    return (np.count_nonzero(crosses & (px < xint), axis=1) % 2) == 1


def _distance(v: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Distance of every point to the polygon's edge segments."""
    a, e = v, np.roll(v, -1, axis=0) - v
    d = x[:, None, :] - a[None]
    t = np.clip(np.einsum("nvi,vi->nv", d, e) / np.einsum("vi,vi->v", e, e), 0.0, 1.0)
    return np.linalg.norm(d - t[..., None] * e[None], axis=2).min(axis=1)


def _test_points(v: np.ndarray, rng, inside: bool, n_random: int = 40) -> np.ndarray:
    """Random points plus near-edge, near-vertex and extended-edge-line points.

    ``inside`` picks the interior (True) or the exterior (False) of the polygon.
    """
    poly = validate_polygon(v)
    size, nrm = poly.size, poly.normals
    nxt = np.roll(v, -1, axis=0)
    side = -1.0 if inside else 1.0
    lo, hi = v.min(0) - 0.5 * size, v.max(0) + 0.5 * size
    if inside:
        lo, hi = v.min(0), v.max(0)
    cand = [rng.uniform(lo, hi, size=(40 * n_random, 2))]
    bis = nrm + np.roll(nrm, 1, axis=0)              # outward bisector at every vertex
    bis /= np.linalg.norm(bis, axis=1)[:, None]
    for d in (1e-6, 1e-4, 1e-2):
        for t in (0.5, 0.1, 0.9):
            cand.append((1 - t) * v + t * nxt + side * d * size * nrm)   # near edges
        cand.append(v + side * d * size * bis)                          # near vertices
        tang = (nxt - v) / poly.lengths[:, None]
        cand.append(v + d * size * (tang + side * nrm))                 # near vertex, along edge
    line = [v + t * (nxt - v) for t in (-2.0, -0.75, -0.3, 1.3, 1.75, 3.0)]
    cand.append(np.vstack(line))                                         # extended edge lines
    cand = np.vstack(cand)
    keep = (_even_odd_inside(v, cand) == inside) & (_distance(v, cand) > 0.5e-6 * size)
    # thin out the random ones, keep all structured ones
    n_rand = 40 * n_random
    rand_idx = np.flatnonzero(keep[:n_rand])[:n_random]
    return np.vstack([cand[rand_idx], cand[n_rand:][keep[n_rand:]]])


@pytest.fixture(scope="module", params=NAMES)
def case(request):
    """(name, polygon vertices, Polygon, interior points, Somigliana binding)."""
    v = POLYGONS_2D[request.param]()
    rng = np.random.default_rng(7)
    x = _test_points(v, rng, inside=True)
    b = somigliana_coordinates_2d(v, x)
    return request.param, v, validate_polygon(v), x, b


def _sigma(A, nu):
    eps = 0.5 * (A + A.T)
    return 2.0 * nu / (1.0 - 2.0 * nu) * np.trace(eps) * np.eye(2) + 2.0 * eps


# --- the point sets themselves ---------------------------------------------------------


def test_point_sets_cover_near_and_line_cases(case):
    name, v, poly, x, _ = case
    d = _distance(v, x) / poly.size
    assert np.count_nonzero(d < 2e-6) >= len(v)          # points within ~1e-6 of the cage
    if name != "square":                                  # square edge lines stay outside
        a, e = v, np.roll(v, -1, axis=0) - v
        cr = np.abs(_cross(e[None], x[:, None, :] - a[None])) / poly.lengths
        assert np.count_nonzero(cr.min(axis=1) < 1e-12 * poly.size) >= 1


# --- Somigliana: identities ------------------------------------------------------------


@pytest.mark.parametrize("nu", NUS)
def test_partition_of_unity_inside(case, nu):
    _, _, _, x, b = case
    T = b.vertex_matrices(nu)
    assert_allclose(T.sum(axis=1), np.broadcast_to(np.eye(2), (len(x), 2, 2)),
                    rtol=0, atol=tol.IDENTITY_RTOL)


@pytest.mark.parametrize("name", NAMES)
def test_partition_of_unity_is_zero_outside(name):
    v = POLYGONS_2D[name]()
    poly = validate_polygon(v)
    x = _test_points(v, np.random.default_rng(3), inside=False)
    winding, _ = k2.classify(poly, x)
    assert_allclose(winding, 0.0, atol=tol.IDENTITY_RTOL)
    data = np.empty((len(x), 9 * len(v)))
    k2.somigliana_chunk(poly, x, data)
    b = SomiglianaBinding(cage=poly, points=x, data=data)
    for nu in NUS:
        assert_allclose(b._vertex_matrices(nu).sum(axis=1), 0.0, atol=tol.IDENTITY_RTOL)
    phi, psi = np.empty((len(x), len(v))), np.empty((len(x), len(v)))
    k2.green_chunk(poly, x, phi, psi)
    assert_allclose(phi.sum(axis=1), 0.0, atol=tol.IDENTITY_RTOL)
    # outside, the representation formula of the identity map gives 0, not x
    assert_allclose(phi @ v + psi @ poly.normals, 0.0, atol=tol.IDENTITY_RTOL * poly.size)


@pytest.mark.parametrize("nu", NUS)
def test_linear_precision(case, nu):
    _, v, poly, x, b = case
    c = 2.0 / (1.0 - 2.0 * nu)
    y = (np.einsum("nvij,vj->ni", b.vertex_matrices(nu), v)
         + np.einsum("nkij,kj->ni", b.face_matrices(nu), c * poly.normals))
    assert_allclose(y, x, rtol=0, atol=tol.IDENTITY_RTOL * poly.size)


@pytest.mark.parametrize("nu", NUS)
def test_affine_precision(case, nu):
    _, v, poly, x, b = case
    rng = np.random.default_rng(11)
    T, K = b.vertex_matrices(nu), b.face_matrices(nu)
    for _ in range(3):
        A = rng.normal(size=(2, 2))
        t = rng.normal(size=2)
        y = (np.einsum("nvij,vj->ni", T, v @ A.T + t)
             + np.einsum("nkij,kj->ni", K, poly.normals @ _sigma(A, nu).T))
        assert_allclose(y, x @ A.T + t, rtol=0,
                        atol=tol.IDENTITY_RTOL * poly.size * (1 + np.abs(A).max()))


def test_face_matrices_are_symmetric_and_vertex_matrices_are_not(case):
    _, _, _, _, b = case
    K = b.face_matrices(0.3)
    assert_allclose(K, np.swapaxes(K, -1, -2), rtol=0, atol=0)
    T = b.vertex_matrices(0.3)
    assert np.abs(T - np.swapaxes(T, -1, -2)).max() > 1e-3


@pytest.mark.parametrize("nu", NUS)
def test_trace_identity_with_green(case, nu):
    _, v, _, x, b = case
    phi = green_coordinates_2d(v, x).vertex_weights
    T = b.vertex_matrices(nu)
    assert_allclose(np.trace(T, axis1=-2, axis2=-1) / 2.0, phi, rtol=0,
                    atol=tol.IDENTITY_RTOL)


def test_green_part_of_binding_equals_green_coordinates(case):
    _, v, _, x, b = case
    g, gb = green_coordinates_2d(v, x), b.green()
    assert_allclose(gb.vertex_weights, g.vertex_weights, rtol=0, atol=tol.IDENTITY_RTOL)
    assert_allclose(gb.face_weights, g.face_weights, rtol=0, atol=tol.IDENTITY_RTOL)


# --- Somigliana: closed form against quadrature ---------------------------------------


def _far_points(v, poly, rng, inside: bool, n: int = 25, dmin: float = 0.02):
    lo, hi = v.min(0) - 0.6 * poly.size, v.max(0) + 0.6 * poly.size
    cand = rng.uniform(lo, hi, size=(400 * n, 2))
    ok = (_even_odd_inside(v, cand) == inside) & (_distance(v, cand) >= dmin * poly.size)
    return cand[ok][:n]


@pytest.mark.parametrize("inside", [True, False])
@pytest.mark.parametrize("name", NAMES)
def test_fields_match_quadrature_away_from_cage(name, inside):
    v = POLYGONS_2D[name]()
    poly = validate_polygon(v)
    x = _far_points(v, poly, np.random.default_rng(5), inside)
    assert len(x) >= 10
    data = np.empty((len(x), 9 * len(v)))
    k2.somigliana_chunk(poly, x, data)
    ref = reference_fields_2d(v, x, subdivisions=32)
    assert_allclose(data, ref, rtol=0, atol=tol.QUADRATURE_2D_RTOL * np.abs(ref).max())


@pytest.mark.parametrize("nu", NUS)
@pytest.mark.parametrize("name", NAMES)
def test_matrices_match_kernel_quadrature(name, nu):
    """The assembly of coordinates.py (2D layout) against the raw kernels of docs/theory.md."""
    v = POLYGONS_2D[name]()
    poly = validate_polygon(v)
    x = _far_points(v, poly, np.random.default_rng(6), True, n=12)
    b = somigliana_coordinates_2d(v, x)
    T, K = reference_somigliana_2d(v, x, nu, subdivisions=32)
    assert_allclose(b.vertex_matrices(nu), T, rtol=0,
                    atol=tol.QUADRATURE_2D_RTOL * np.abs(T).max())
    assert_allclose(b.face_matrices(nu), K, rtol=0,
                    atol=tol.QUADRATURE_2D_RTOL * np.abs(K).max())


@pytest.mark.parametrize("name", NAMES)
def test_green_matches_quadrature(name):
    v = POLYGONS_2D[name]()
    poly = validate_polygon(v)
    x = _far_points(v, poly, np.random.default_rng(8), True)
    g = green_coordinates_2d(v, x)
    phi, psi = reference_green_2d(v, x, subdivisions=32)
    assert_allclose(g.vertex_weights, phi, rtol=0, atol=tol.QUADRATURE_2D_RTOL)
    assert_allclose(g.face_weights, psi, rtol=0,
                    atol=tol.QUADRATURE_2D_RTOL * np.abs(psi).max())


# --- nu -> infinity: Somigliana becomes Green (Cauchy-Green) ------------------------


def _deformed(v, rng, amount=0.15):
    size = np.linalg.norm(v.max(0) - v.min(0))
    th = rng.uniform(-0.5, 0.5)
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    S = np.array([[1.3, 0.2], [-0.1, 0.8]])
    vt = v @ (R @ S).T + rng.normal(scale=amount * size, size=v.shape) + [0.3, -0.2]
    validate_polygon(vt)                     # still a counter-clockwise polygon
    return vt


def _green_deformation(g, v, vt):
    et = np.roll(vt, -1, axis=0) - vt
    nt = np.stack([et[:, 1], -et[:, 0]], axis=1) / np.linalg.norm(et, axis=1)[:, None]
    s = np.linalg.norm(et, axis=1) / validate_polygon(v).lengths
    return g.vertex_weights @ vt + g.face_weights @ (s[:, None] * nt)


def test_large_nu_vertex_matrices_tend_to_green(case):
    _, _, _, _, b = case
    vd = b.vertex_data
    limit = vd[..., 0, None, None] * np.eye(2) + vd[..., 1, None, None] * J
    assert_allclose(b._vertex_matrices(1e9), limit, rtol=0, atol=tol.NU_LIMIT_2D)
    psi = b.face_data[..., 0]
    K = b._face_matrices(1e9)
    assert_allclose(K, psi[..., None, None] * np.eye(2), rtol=0,
                    atol=tol.NU_LIMIT_2D * max(1.0, np.abs(psi).max()))


def test_large_nu_somigliana_deformation_is_green_deformation(case):
    _, v, _poly, x, b = case
    rng = np.random.default_rng(13)
    g = green_coordinates_2d(v, x)
    for _ in range(3):
        vt = _deformed(v, rng)
        sc = np.einsum("nvij,vj->ni", b._vertex_matrices(1e9), vt)
        gc = _green_deformation(g, v, vt)
        assert_allclose(sc, gc, rtol=0, atol=tol.NU_LIMIT_2D * np.abs(vt).max())
        # the limit itself is exact: sum_i (phi_i I + w_i J) v~_i is the GC deformation
        vd = b.vertex_data
        exact = vd[..., 0] @ vt + (vd[..., 1] @ vt) @ J.T
        assert_allclose(exact, gc, rtol=0, atol=tol.IDENTITY_RTOL * np.abs(vt).max())


# --- Green and mean value coordinates -------------------------------------------------


def test_green_partition_of_unity_and_linear_precision(case):
    _, v, poly, x, _ = case
    g = green_coordinates_2d(v, x)
    assert_allclose(g.vertex_weights.sum(axis=1), 1.0, rtol=0, atol=tol.IDENTITY_RTOL)
    assert_allclose(g.vertex_weights @ v + g.face_weights @ poly.normals, x, rtol=0,
                    atol=tol.IDENTITY_RTOL * poly.size)


def test_green_deformation_reproduces_similarities(case):
    """GC deformation is exact for similarity maps of the cage (Lipman et al. 2008)."""
    _, v, poly, x, _ = case
    g = green_coordinates_2d(v, x)
    th, s, t = 0.7, 1.8, np.array([-0.4, 2.0])
    M = s * np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    assert_allclose(_green_deformation(g, v, v @ M.T + t), x @ M.T + t, rtol=0,
                    atol=tol.IDENTITY_RTOL * poly.size * s)


def test_mean_value_partition_of_unity_and_linear_precision(case):
    _, v, poly, x, _ = case
    m = mean_value_coordinates_2d(v, x)
    assert_allclose(m.vertex_weights.sum(axis=1), 1.0, rtol=0, atol=tol.IDENTITY_RTOL)
    assert_allclose(m.vertex_weights @ v, x, rtol=0, atol=tol.IDENTITY_RTOL * poly.size)


def _mean_value_naive(v, x):
    """Floater's formula with tan(alpha/2) from atan2 angles (fine away from the cage)."""
    r = v[None] - x[:, None]
    rn = np.linalg.norm(r, axis=2)
    rr = np.roll(r, -1, axis=1)
    alpha = np.arctan2(_cross(r, rr), np.einsum("nvi,nvi->nv", r, rr))
    t = np.tan(alpha / 2)
    w = (np.roll(t, 1, axis=1) + t) / rn
    return w / w.sum(axis=1, keepdims=True)


@pytest.mark.parametrize("name", NAMES)
def test_mean_value_matches_naive_formula_away_from_cage(name):
    v = POLYGONS_2D[name]()
    poly = validate_polygon(v)
    x = _far_points(v, poly, np.random.default_rng(9), True)
    m = mean_value_coordinates_2d(v, x)
    assert_allclose(m.vertex_weights, _mean_value_naive(v, x), rtol=0,
                    atol=tol.IDENTITY_RTOL)


def test_mean_value_square_centre_positive_and_edge_limit():
    sq = POLYGONS_2D["square"]()
    m = mean_value_coordinates_2d(sq, [[0.5, 0.5], [0.3, 0.6]])
    assert_allclose(m.vertex_weights[0], 0.25, rtol=0, atol=tol.IDENTITY_RTOL)
    assert (m.vertex_weights > 0).all()
    # next to an edge the weights approach linear interpolation along that edge:
    # at height d above (0.3, 0), w -> (0.7, 0.3, 0, 0) with an O(d log d) error
    d = 1e-8
    w = mean_value_coordinates_2d(sq, [[0.3, d]]).vertex_weights[0]
    assert_allclose(w, [0.7, 0.3, 0.0, 0.0], rtol=0, atol=10 * d * abs(np.log(d)))


# --- chunking, progress, laziness -------------------------------------------------------


@pytest.mark.parametrize("fn", [somigliana_coordinates_2d, green_coordinates_2d,
                                mean_value_coordinates_2d])
def test_chunking_and_progress(fn):
    v = POLYGONS_2D["star"]()
    x = _test_points(v, np.random.default_rng(1), inside=True, n_random=10)
    calls = []
    one = fn(v, x)
    many = fn(v, x, chunk_size=7, progress=lambda done, total: calls.append((done, total)))
    for attr in ("data", "vertex_weights", "face_weights"):
        if hasattr(one, attr):
            assert_allclose(getattr(many, attr), getattr(one, attr), rtol=0, atol=0)
    n = len(x)
    assert calls[-1] == (n, n)
    assert [c[0] for c in calls] == sorted(c[0] for c in calls)
    assert len(calls) == -(-n // 7)


def test_import_compiles_nothing():
    code = ("import sys, usd_somigliana; "
            "print('usd_somigliana.kernels.rows2d' in sys.modules, 'numba' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.split()[0] == "False"


# --- refusals ---------------------------------------------------------------------------

FUNCS = [somigliana_coordinates_2d, green_coordinates_2d, mean_value_coordinates_2d]
SQUARE = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)


@pytest.mark.parametrize("fn", FUNCS)
def test_rejects_bad_point_shapes(fn):
    with pytest.raises(ValueError, match=r"points must be \(N, 2\)"):
        fn(SQUARE, [[0.5, 0.5, 0.5]])
    with pytest.raises(ValueError, match=r"points must be \(N, 2\)"):
        fn(SQUARE, [0.5, 0.5])
    with pytest.raises(ValueError, match="points must be finite"):
        fn(SQUARE, [[0.5, np.nan]])


@pytest.mark.parametrize("fn", FUNCS)
def test_rejects_bad_cages(fn):
    with pytest.raises(ValueError, match=r"cage_points must be \(V, 2\)"):
        fn(np.c_[SQUARE, np.zeros(4)], [[0.5, 0.5]])
    with pytest.raises(ValueError, match="clockwise"):
        fn(SQUARE[::-1], [[0.5, 0.5]])
    with pytest.raises(ValueError, match="at least 3 vertices"):
        fn(SQUARE[:2], [[0.5, 0.5]])
    with pytest.raises(ValueError, match="zero length"):
        fn(np.vstack([SQUARE[:2], SQUARE[1:]]), [[0.5, 0.5]])


@pytest.mark.parametrize("fn", FUNCS)
def test_rejects_outside_points(fn):
    with pytest.raises(ValueError, match=r"2 of 3 points are not strictly inside.*0 on it, "
                                         r"2 outside.*\[0, 2\]"):
        fn(SQUARE, [[1.5, 0.5], [0.5, 0.5], [-1e-6, 0.5]])
    # the notch of the L-shape is outside although inside its bounding box
    with pytest.raises(ValueError, match="1 outside"):
        fn(POLYGONS_2D["l_shape"](), [[1.5, 1.5]])


@pytest.mark.parametrize("fn", FUNCS)
def test_rejects_points_on_the_cage(fn):
    on = [[0.5, 0.0], [1.0, 1.0], [0.5, 1.0 - 1e-12], [0.25, 0.5]]
    with pytest.raises(ValueError, match=r"3 of 4 points .*\(3 on it, 0 outside\).*\[0, 1, 2\]"):
        fn(SQUARE, on)


@pytest.mark.parametrize("fn", FUNCS)
def test_rejects_bad_chunk_size_and_progress(fn):
    for bad in (0, -3, 2.5, True):
        with pytest.raises(ValueError, match="chunk_size must be a positive integer"):
            fn(SQUARE, [[0.5, 0.5]], chunk_size=bad)
    with pytest.raises(ValueError, match="progress must be"):
        fn(SQUARE, [[0.5, 0.5]], progress="yes")


def test_rejects_bad_poisson_ratio():
    b = somigliana_coordinates_2d(SQUARE, [[0.5, 0.5]])
    for bad in (0.5, -1.0, np.nan, "soft"):
        with pytest.raises(ValueError, match="poisson_ratio must be"):
            b.vertex_matrices(bad)
        with pytest.raises(ValueError, match="poisson_ratio must be"):
            b.face_matrices(bad)


def test_float32_storage_2d_is_the_rounded_float64_binding():
    import cages

    from usd_somigliana import (
        green_coordinates_2d,
        mean_value_coordinates_2d,
        somigliana_coordinates_2d,
    )

    poly = cages.star_polygon()
    x = 0.3 * np.random.default_rng(6).uniform(-1, 1, (30, 2))
    for fn in (somigliana_coordinates_2d, green_coordinates_2d, mean_value_coordinates_2d):
        a, b = fn(poly, x), fn(poly, x, dtype=np.float32, chunk_size=8)
        for name in ("data", "vertex_weights", "face_weights"):
            if hasattr(a, name):
                assert getattr(b, name).dtype == np.float32
                assert np.array_equal(getattr(b, name), getattr(a, name).astype(np.float32))
