"""3D mean value coordinates: partition of unity, linear and affine precision, positivity on
convex cages, hand-solved cases, agreement with two independent evaluations (the plain Ju et
al. formula in 40-digit arithmetic, and direct quadrature of the defining sphere integral),
degenerate points of the kernel, and refusals of the public function."""

import cages
import numpy as np
import pytest
import tolerances as tol
from numpy.testing import assert_allclose

from usd_somigliana import mean_value_coordinates, validate_cage
from usd_somigliana.kernels.mean_value import mean_value_chunk_3d
from usd_somigliana.reference import triangle_rule

CONVEX = ("tetrahedron", "cube", "icosphere")


def _kernel(v, f, x):
    x = np.atleast_2d(np.asarray(x, float))
    out = np.empty((len(x), len(v)))
    mean_value_chunk_3d(v, f, x, out)
    return out


def _winding(v, f, x):
    """Winding numbers by summed solid angles (Van Oosterom & Strackee), independent of the
    package's kernels."""
    u = v[None, :, :] - x[:, None, :]
    u /= np.linalg.norm(u, axis=2)[..., None]
    a, b, c = u[:, f[:, 0]], u[:, f[:, 1]], u[:, f[:, 2]]
    det = np.einsum("nfi,nfi->nf", a, np.cross(b, c))
    den = (1 + np.einsum("nfi,nfi->nf", a, b) + np.einsum("nfi,nfi->nf", b, c)
           + np.einsum("nfi,nfi->nf", c, a))
    return (2 * np.arctan2(det, den)).sum(axis=1) / (4 * np.pi)


def near_points(v, f, dists=(1e-9, 1e-7, 1e-4, 1e-2)):
    """Points pushed inward from face centroids, edge midpoints (along the mean inward
    normal of the two faces) and vertices (along the mean inward normal of their faces),
    at the given fractions of the cage size (the public function refuses points closer
    than tolerances.ON_CAGE = 1e-10); points that land outside are dropped."""
    cage = validate_cage(v, f)
    n = cage.normals
    p0, p1, p2 = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    edge_n = np.zeros((len(cage.edges), 3))
    np.add.at(edge_n, cage.face_edges.ravel(), np.repeat(n, 3, axis=0))
    vert_n = np.zeros_like(v)
    for k in range(3):
        np.add.at(vert_n, f[:, k], n)
    edge_n /= np.linalg.norm(edge_n, axis=1)[:, None]
    vert_n /= np.linalg.norm(vert_n, axis=1)[:, None]
    mid = 0.5 * (v[cage.edges[:, 0]] + v[cage.edges[:, 1]])
    pts = []
    for d in dists:
        s = d * cage.size
        pts += [(p0 + p1 + p2) / 3 - s * n, mid - s * edge_n, v - s * vert_n,
                0.9 * p0 + 0.07 * p1 + 0.03 * p2 - s * n]
    pts = np.vstack(pts)
    return pts[np.abs(_winding(v, f, pts) - 1) < 1e-6]


def extended_plane_points():
    """Interior points of the l_prism on and within 1e-12 to 1e-6 of the planes of its two
    reflex walls (x = 1 and y = 1 extended into the interior), where those faces are seen
    edge-on from outside themselves."""
    rng = np.random.default_rng(3)
    out = []
    for e in (0.0, 1e-12, -1e-12, 1e-9, -1e-9, 1e-6):
        a, b = rng.uniform(0.05, 0.95, 2)
        out += [[a, 1.0 + e, b], [1.0 + e, a, b]]
    return np.array(out)


@pytest.fixture(scope="module", params=sorted(cages.CAGES_3D))
def bound(request):
    name = request.param
    v, f = cages.CAGES_3D[name]()
    x = np.vstack([cages.inside_points_3d(v, f, 30, np.random.default_rng(0)),
                   near_points(v, f)])
    if name == "dented_cube":
        x = np.vstack([x, cages.dented_cube_edge_line_points()])
    if name == "l_prism":
        x = np.vstack([x, extended_plane_points()])
    return name, v, f, x, mean_value_coordinates(v, f, x)


def test_shapes_and_finite(bound):
    _, v, _, x, b = bound
    assert b.vertex_weights.shape == (len(x), len(v))
    assert np.isfinite(b.vertex_weights).all()


def test_partition_of_unity(bound):
    _, _, _, x, b = bound
    assert_allclose(b.vertex_weights.sum(axis=1), np.ones(len(x)), rtol=0,
                    atol=tol.MVC_ROUNDOFF)


def test_linear_precision(bound):
    _, v, _, x, b = bound
    size = validate_cage(*cages.CAGES_3D[bound[0]]()).size
    assert_allclose(b.vertex_weights @ v, x, rtol=0, atol=tol.MVC_ROUNDOFF * size)


def test_reproduces_a_random_affine_map(bound):
    _, v, _, x, b = bound
    rng = np.random.default_rng(1)
    A = np.eye(3) + 0.5 * rng.normal(size=(3, 3))
    t = rng.normal(size=3)
    moved = v @ A.T + t
    scale = np.abs(moved).max()
    assert_allclose(b.vertex_weights @ moved, x @ A.T + t, rtol=0,
                    atol=tol.MVC_ROUNDOFF * scale)


@pytest.mark.parametrize("name", CONVEX)
def test_positive_inside_convex_cages(name):
    v, f = cages.CAGES_3D[name]()
    x = np.vstack([cages.inside_points_3d(v, f, 30, np.random.default_rng(0)),
                   near_points(v, f)])
    assert (mean_value_coordinates(v, f, x).vertex_weights > 0).all()


def test_negative_weights_occur_in_the_non_convex_l_prism():
    # Not a defect: MVC are only guaranteed positive on convex cages (Ju et al. 2005).
    # Behind the reflex edge of the L the far vertices get negative weights.
    v, f = cages.l_prism()
    w = _kernel(v, f, [[1.9, 0.1, 0.5]])
    assert w.min() < -1e-4


def test_tetrahedron_gives_barycentric_coordinates():
    v, f = cages.tetrahedron()
    rng = np.random.default_rng(2)
    lam = rng.dirichlet(np.ones(4), size=20)
    x = lam @ v
    assert_allclose(mean_value_coordinates(v, f, x).vertex_weights, lam, rtol=0,
                    atol=tol.MVC_ROUNDOFF)


def test_centre_of_the_icosahedron_weighs_all_vertices_equally():
    v, f = cages.icosphere(0)
    w = mean_value_coordinates(v, f, [[0.0, 0.0, 0.0]]).vertex_weights
    assert_allclose(w, np.full((1, 12), 1.0 / 12.0), rtol=0, atol=tol.MVC_ROUNDOFF)


def test_centre_of_the_cube_is_symmetric_under_inversion():
    # the triangulated cube is symmetric under x -> 1 - x (vertex i -> 7 - i), not under
    # all cube symmetries (the face diagonals break them), so w_i = w_{7-i} only
    v, f = cages.cube()
    w = mean_value_coordinates(v, f, [[0.5, 0.5, 0.5]]).vertex_weights[0]
    assert_allclose(w, w[::-1], rtol=0, atol=tol.MVC_ROUNDOFF)
    assert np.ptp(w) > 1e-3  # ... and the diagonals do matter


# --- agreement with independent evaluations ----------------------------------------------

def _ju_mp(v, f, x, mp):
    """Textbook Ju et al. (2005) formula (asin sides, sqrt(1 - c^2)) in mpmath arithmetic."""
    X = [mp.mpf(float(c)) for c in x]
    d, u = [], []
    for p in v:
        a = [mp.mpf(float(p[k])) - X[k] for k in range(3)]
        r = mp.sqrt(sum(t * t for t in a))
        d.append(r)
        u.append([t / r for t in a])
    w = [mp.mpf(0)] * len(v)
    for tri in f:
        U = [u[i] for i in tri]
        th = [2 * mp.asin(mp.sqrt(sum((U[(k + 1) % 3][q] - U[(k + 2) % 3][q]) ** 2
                                      for q in range(3))) / 2) for k in range(3)]
        h = sum(th) / 2
        det = mp.det(mp.matrix(U))
        if det == 0:
            continue
        sign = 1 if det > 0 else -1
        c = [2 * mp.sin(h) * mp.sin(h - th[k]) / (mp.sin(th[(k + 1) % 3]) * mp.sin(th[(k + 2) % 3]))
             - 1 for k in range(3)]
        s = [sign * mp.sqrt(1 - ck * ck) for ck in c]
        for k in range(3):
            k1, k2 = (k + 1) % 3, (k + 2) % 3
            w[tri[k]] += ((th[k] - c[k1] * th[k2] - c[k2] * th[k1])
                          / (d[tri[k]] * mp.sin(th[k1]) * s[k2]))
    total = sum(w)
    return np.array([float(t / total) for t in w])


def test_matches_the_textbook_formula_in_40_digit_arithmetic(bound):
    mpmath = pytest.importorskip("mpmath")
    _, v, f, x, b = bound
    rng = np.random.default_rng(4)
    # the hardest points: those near the cage, on extended lines and planes
    pick = rng.choice(np.arange(30, len(x)), size=min(10, len(x) - 30), replace=False)
    with mpmath.workdps(40):
        ref = np.array([_ju_mp(v, f, x[i], mpmath.mp) for i in pick])
    assert_allclose(b.vertex_weights[pick], ref, rtol=0, atol=tol.MVC_ROUNDOFF)


def _sphere_integral_mvc(v, f, x, n):
    """MVC from their definition, w_i ~ int over the unit sphere of N_i / rho, written as a
    surface integral: w_i ~ sum_f int_f N_i (r.n_f)/|r|^4 dA (signed, r = y - x)."""
    normals = validate_cage(v, f).normals
    w = np.zeros(len(v))
    for tri, nrm in zip(f, normals):
        pts, wts, hats = triangle_rule(*v[tri], n=n)
        r = pts - x
        w[tri] += hats.T @ (wts * (r @ nrm) / np.einsum("ij,ij->i", r, r) ** 2)
    return w / w.sum()


@pytest.mark.parametrize("name, x", [
    ("tetrahedron", [0.2, 0.15, 0.3]),
    ("cube", [0.3, 0.6, 0.7]),
    ("cube", [0.25, 0.25, 0.7]),
    ("l_prism", [1.5, 0.5, 0.5]),
    ("l_prism", [0.5, 1.5, 0.5]),
    ("dented_cube", [0.3, 0.6, 0.35]),
])
def test_matches_direct_quadrature_of_the_sphere_integral(name, x):
    # points at least a quarter of an edge from the cage, where the n = 32 rule has
    # converged to round-off (n = 16 leaves 1e-11)
    v, f = cages.CAGES_3D[name]()
    x = np.asarray(x, float)
    assert_allclose(_kernel(v, f, x)[0], _sphere_integral_mvc(v, f, x, 32), rtol=0,
                    atol=tol.REFERENCE_CONVERGED)


@pytest.mark.parametrize("name", sorted(cages.CAGES_3D))
def test_kernel_stays_accurate_closer_than_the_public_function_allows(name):
    # 1e-14 to 1e-11 of the cage size from faces, edges and vertices
    mpmath = pytest.importorskip("mpmath")
    v, f = cages.CAGES_3D[name]()
    x = near_points(v, f, dists=(1e-14, 1e-11))
    x = x[np.random.default_rng(6).choice(len(x), size=8, replace=False)]
    w = _kernel(v, f, x)
    size = validate_cage(v, f).size
    assert_allclose(w.sum(axis=1), 1.0, rtol=0, atol=tol.MVC_ROUNDOFF)
    assert_allclose(w @ v, x, rtol=0, atol=tol.MVC_ROUNDOFF * size)
    with mpmath.workdps(40):
        ref = np.array([_ju_mp(v, f, p, mpmath.mp) for p in x])
    assert_allclose(w, ref, rtol=0, atol=tol.MVC_ROUNDOFF)


def test_continuous_across_an_extended_face_plane():
    # On the plane of a reflex wall of the L the wall is skipped (seen edge-on); just off
    # it, it is computed: the two paths must join smoothly (the gradient here is O(1)).
    v, f = cages.l_prism()
    x = np.array([[0.4, 1.0 + e, 0.3] for e in (-1e-12, 0.0, 1e-12)])
    w = _kernel(v, f, x)
    assert_allclose(w[0], w[1], rtol=0, atol=1e-11)
    assert_allclose(w[2], w[1], rtol=0, atol=1e-11)


# --- degenerate points (kernel only; the public function refuses them) --------------------

def test_kernel_at_a_vertex_gives_its_indicator():
    v, f = cages.cube()
    w = _kernel(v, f, v[5] + 1e-16)
    assert_allclose(w[0], np.eye(len(v))[5], rtol=0, atol=0)


def test_kernel_on_an_edge_interpolates_along_it():
    v, f = cages.cube()
    x = 0.3 * v[0] + 0.7 * v[4]  # edge (0, 4)
    expected = np.zeros(len(v))
    expected[[0, 4]] = 0.3, 0.7
    assert_allclose(_kernel(v, f, x)[0], expected, rtol=0, atol=tol.MVC_ROUNDOFF)


def test_kernel_on_a_face_gives_its_barycentric_coordinates():
    v, f = cages.icosphere(1)
    lam = np.array([0.2, 0.5, 0.3])
    x = lam @ v[f[7]]
    expected = np.zeros(len(v))
    expected[f[7]] = lam
    assert_allclose(_kernel(v, f, x)[0], expected, rtol=0, atol=tol.MVC_ROUNDOFF)


def test_kernel_tends_to_the_face_limit():
    # approaching a face from inside, the coordinates converge to its barycentric ones,
    # linearly in the distance
    v, f = cages.cube()
    lam = np.array([0.2, 0.5, 0.3])
    y = lam @ v[f[4]]
    expected = np.zeros(len(v))
    expected[f[4]] = lam
    inward = -validate_cage(v, f).normals[4]
    gaps = [np.abs(_kernel(v, f, y + d * inward)[0] - expected).max() for d in (1e-4, 1e-6)]
    assert gaps[1] < 2e-2 * gaps[0]


# --- the public function --------------------------------------------------------------------

def test_chunks_give_the_same_rows():
    v, f = cages.l_prism()
    x = cages.inside_points_3d(v, f, 20, np.random.default_rng(5), near=False)
    a = mean_value_coordinates(v, f, x).vertex_weights
    b = mean_value_coordinates(v, f, x, chunk_size=3).vertex_weights
    assert_allclose(a, b, rtol=0, atol=0)


def test_refuses_points_outside_or_on_the_cage():
    v, f = cages.cube()
    with pytest.raises(ValueError, match="not strictly inside"):
        mean_value_coordinates(v, f, [[0.5, 0.5, 0.5], [1.5, 0.5, 0.5]], outside="error")
    with pytest.raises(ValueError, match="not strictly inside"):
        mean_value_coordinates(v, f, [[0.5, 0.5, 0.0]], outside="error")


def test_refuses_an_open_cage():
    v, f = cages.cube()
    with pytest.raises(ValueError, match="not closed"):
        mean_value_coordinates(v, f[:-1], [[0.5, 0.5, 0.5]])


def test_kernel_rejects_a_wrong_output_array():
    v, f = cages.cube()
    with pytest.raises(ValueError, match="out must be"):
        mean_value_chunk_3d(v, f, np.full((2, 3), 0.5), np.empty((2, 7)))
    with pytest.raises(ValueError, match="out must be"):
        mean_value_chunk_3d(v, f, np.full((2, 3), 0.5), np.empty((8, 2)).T)


def test_real_garment_asset(garment):
    # 5,021 garment vertices in an 18-vertex hand-made cage, the closest 0.4% of its size
    # from it
    cv, cf, _, mv, _ = garment
    w = mean_value_coordinates(cv, cf, mv).vertex_weights
    assert_allclose(w.sum(axis=1), 1.0, rtol=0, atol=tol.MVC_ROUNDOFF)
    assert_allclose(w @ cv, mv, rtol=0, atol=tol.MVC_ROUNDOFF * validate_cage(cv, cf).size)
