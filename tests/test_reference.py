"""The paper's 3 n^2 Gauss-Legendre reference quadrature (usd_somigliana.reference): exactness
of the rule, convergence, the identities of docs/theory.md section 3 far from the cage, the trace
identities between its Somigliana and Green outputs, an exact single-layer integral, and its
input checks."""

import itertools
from math import factorial

import cages
import numpy as np
import pytest
import tolerances as tol
from numpy.testing import assert_allclose

from usd_somigliana import validate_cage
from usd_somigliana.reference import reference_green, reference_somigliana, triangle_rule

NUS = (-0.5, 0.0, 0.3, 0.49)


def _random_triangle(seed=0):
    return np.random.default_rng(seed).normal(size=(3, 3))


# --- the rule ------------------------------------------------------------------------------

@pytest.mark.parametrize("n", [1, 2, 3, 5, 8])
def test_rule_integrates_polynomials_of_degree_2n_minus_2_exactly(n):
    # int_T l0^a l1^b l2^c dA = 2 A a! b! c! / (a + b + c + 2)! for the barycentric l_k
    P = _random_triangle(n)
    area = 0.5 * np.linalg.norm(np.cross(P[1] - P[0], P[2] - P[0]))
    _, w, hats = triangle_rule(*P, n=n)
    for deg in range(2 * n - 1):
        for a in range(deg + 1):
            for b in range(deg + 1 - a):
                c = deg - a - b
                exact = 2 * area * factorial(a) * factorial(b) * factorial(c) / factorial(deg + 2)
                quad = np.sum(w * hats[:, 0] ** a * hats[:, 1] ** b * hats[:, 2] ** c)
                assert_allclose(quad, exact, rtol=tol.REFERENCE_RULE_EXACT)


@pytest.mark.parametrize("n", [2, 3, 4])
def test_rule_is_not_exact_at_degree_2n_minus_1(n):
    # The bilinear map of a non-parallelogram quad has a non-constant (affine) Jacobian, so
    # the n x n Gauss rule loses one degree: exact to 2n - 2 (above), not 2n - 1 (the error
    # at degree 2n - 1 falls quickly with n: 5e-4, 2e-5, 4e-7 for n = 2, 3, 4).
    P = _random_triangle(n)
    area = 0.5 * np.linalg.norm(np.cross(P[1] - P[0], P[2] - P[0]))
    _, w, hats = triangle_rule(*P, n=n)
    d = 2 * n - 1
    exact = 2 * area * factorial(d) / factorial(d + 2)
    assert abs(np.sum(w * hats[:, 0] ** d) / exact - 1) > 1e3 * tol.REFERENCE_RULE_EXACT


def test_rule_shapes_weights_and_hats():
    P = _random_triangle(7)
    pts, w, hats = triangle_rule(*P, n=6)
    assert pts.shape == (108, 3) and w.shape == (108,) and hats.shape == (108, 3)
    assert (w > 0).all() and (hats >= 0).all()
    assert_allclose(hats.sum(axis=1), 1.0, rtol=0, atol=1e-15)
    assert_allclose(hats @ P, pts, rtol=0, atol=1e-15)
    area = 0.5 * np.linalg.norm(np.cross(P[1] - P[0], P[2] - P[0]))
    assert_allclose(w.sum(), area, rtol=tol.REFERENCE_RULE_EXACT)
    # first moment: the centroid
    assert_allclose(w @ pts, area * P.mean(axis=0), rtol=0,
                    atol=tol.REFERENCE_RULE_EXACT * area * np.abs(P).max())


def test_paper_sizes():
    # n = 32 is the reference code's 3072 points per face, n = 50 the slides' 7500
    P = _random_triangle(1)
    assert triangle_rule(*P, n=32)[0].shape[0] == 3072
    assert triangle_rule(*P, n=50)[0].shape[0] == 7500


@pytest.mark.parametrize("bad", [0, -2, 2.5, True, "8"])
def test_rule_rejects_a_bad_order(bad):
    with pytest.raises(ValueError, match="n must be a positive integer"):
        triangle_rule(*_random_triangle(), n=bad)


def test_rule_rejects_a_bad_corner():
    P = _random_triangle()
    with pytest.raises(ValueError, match="p1 must be a finite 3-vector"):
        triangle_rule(P[0], P[1][:2], P[2])
    with pytest.raises(ValueError, match="p2 must be a finite 3-vector"):
        triangle_rule(P[0], P[1], [0.0, np.nan, 1.0])


# --- convergence ---------------------------------------------------------------------------

def test_quadrature_converges_for_a_far_point():
    v, f = cages.tetrahedron()
    x = np.array([[2.0, -1.5, 1.0]])  # about 2 cage sizes away
    ref_T, ref_K = reference_somigliana(v, f, x, 0.3, n=32)
    ref_phi, ref_psi = reference_green(v, f, x, n=32)
    errs = []
    for n in (1, 2, 4, 8):
        T, K = reference_somigliana(v, f, x, 0.3, n=n)
        phi, psi = reference_green(v, f, x, n=n)
        errs.append(max(np.abs(T - ref_T).max(), np.abs(K - ref_K).max(),
                        np.abs(phi - ref_phi).max(), np.abs(psi - ref_psi).max()))
    assert all(b < 0.1 * a for a, b in itertools.pairwise(errs)), errs
    assert errs[-1] < tol.REFERENCE_CONVERGED


# --- identities far from the cage ----------------------------------------------------------

def _far_points(v):
    """The centre of the cage and two points 0.09 of the diagonal from it (all at least 0.2
    of the diagonal from the cube's faces), and two points well outside."""
    cage_size = np.linalg.norm(v.max(axis=0) - v.min(axis=0))
    c = 0.5 * (v.min(axis=0) + v.max(axis=0))
    inside = c + cage_size * np.array([[0, 0, 0], [0.06, -0.05, 0.04], [-0.07, 0.0, 0.05]])
    outside = c + cage_size * np.array([[1.5, 0, 0], [-0.8, -0.9, 1.2]])
    return inside, outside, cage_size


@pytest.fixture(scope="module")
def big_cube():
    v, f = cages.cube(10.0)
    inside, outside, size = _far_points(v)
    x = np.vstack([inside, outside])
    res = {nu: reference_somigliana(v, f, x, nu, n=32) for nu in NUS}
    phi, psi = reference_green(v, f, x, n=32)
    return v, f, validate_cage(v, f), inside, outside, size, res, phi, psi


@pytest.mark.parametrize("nu", NUS)
def test_partition_of_unity_inside_and_zero_outside(big_cube, nu):
    _, _, _, inside, _, _, res, _, _ = big_cube
    S = res[nu][0].sum(axis=1)
    ni = len(inside)
    assert_allclose(S[:ni], np.broadcast_to(np.eye(3), (ni, 3, 3)), rtol=0,
                    atol=tol.REFERENCE_CONVERGED)
    assert_allclose(S[ni:], 0.0, rtol=0, atol=tol.REFERENCE_CONVERGED)


@pytest.mark.parametrize("nu", NUS)
def test_linear_precision(big_cube, nu):
    v, _, cage, inside, _, size, res, _, _ = big_cube
    T, K = res[nu]
    ni = len(inside)
    c = 2.0 * (1.0 + nu) / (1.0 - 2.0 * nu)
    y = (np.einsum("nvij,vj->ni", T[:ni], v)
         + np.einsum("nfij,fj->ni", K[:ni], c * cage.normals))
    assert_allclose(y, inside, rtol=0, atol=tol.REFERENCE_CONVERGED * size)


@pytest.mark.parametrize("nu", NUS)
def test_affine_precision(big_cube, nu):
    # checks every sign and constant of both kernels at once (docs/theory.md section 3)
    v, _, cage, inside, _, size, res, _, _ = big_cube
    T, K = res[nu]
    ni = len(inside)
    rng = np.random.default_rng(3)
    A = np.eye(3) + 0.3 * rng.normal(size=(3, 3))
    t = rng.normal(size=3)
    eps = 0.5 * (A + A.T)
    sigma = 2.0 * nu / (1.0 - 2.0 * nu) * np.trace(eps) * np.eye(3) + 2.0 * eps
    y = (np.einsum("nvij,vj->ni", T[:ni], v @ A.T + t)
         + np.einsum("nfij,fj->ni", K[:ni], cage.normals @ sigma.T))
    assert_allclose(y, inside @ A.T + t, rtol=0, atol=tol.REFERENCE_CONVERGED * size)


def test_green_identities(big_cube):
    v, _, cage, inside, outside, size, _, phi, psi = big_cube
    ni = len(inside)
    assert_allclose(phi.sum(axis=1), [1.0] * ni + [0.0] * len(outside), rtol=0,
                    atol=tol.REFERENCE_CONVERGED)
    assert_allclose(phi[:ni] @ v + psi[:ni] @ cage.normals, inside, rtol=0,
                    atol=tol.REFERENCE_CONVERGED * size)
    assert (psi > 0).all()


@pytest.mark.parametrize("nu", NUS)
def test_trace_identities_with_green(big_cube, nu):
    # tr(T_i)/3 = phi_i and tr(K_f) = (5 - 6 nu)/(2 (1 - nu)) psi_f hold for every point (the
    # same quadrature points), so they check the assembly of the two functions
    _, _, _, _, _, _, res, phi, psi = big_cube
    T, K = res[nu]
    assert_allclose(np.trace(T, axis1=2, axis2=3) / 3.0, phi, rtol=0,
                    atol=tol.REFERENCE_CONVERGED)
    assert_allclose(np.trace(K, axis1=2, axis2=3), (5 - 6 * nu) / (2 * (1 - nu)) * psi,
                    rtol=tol.REFERENCE_CONVERGED)
    assert_allclose(K, np.swapaxes(K, 2, 3), rtol=0, atol=0)


def test_identities_hold_on_a_non_convex_cage():
    v, f = cages.l_prism()
    cage = validate_cage(v, f)
    x = np.array([[0.5, 0.5, 0.5], [1.5, 0.5, 0.5], [0.5, 1.5, 0.5]])  # 0.5 from the walls
    nu = 0.3
    T, K = reference_somigliana(v, f, x, nu, n=32)
    c = 2.0 * (1.0 + nu) / (1.0 - 2.0 * nu)
    assert_allclose(T.sum(axis=1), np.broadcast_to(np.eye(3), (3, 3, 3)), rtol=0,
                    atol=tol.REFERENCE_CONVERGED)
    y = np.einsum("nvij,vj->ni", T, v) + np.einsum("nfij,fj->ni", K, c * cage.normals)
    assert_allclose(y, x, rtol=0, atol=tol.REFERENCE_CONVERGED * cage.size)


# --- an exact integral ---------------------------------------------------------------------

def _exact_single_layer(P, x):
    """int_T 1/|y - x| dA in closed form: sum_e t_e f2_e - |h| |Omega| (docs/theory.md sec. 4)."""
    n = np.cross(P[1] - P[0], P[2] - P[0])
    n /= np.linalg.norm(n)
    h = (x - P[0]) @ n
    e = P - x
    r = np.linalg.norm(e, axis=1)
    omega = 2 * np.arctan2(e[0] @ np.cross(e[1], e[2]),
                           r[0] * r[1] * r[2] + (e[0] @ e[1]) * r[2] + (e[0] @ e[2]) * r[1]
                           + (e[1] @ e[2]) * r[0])
    total = -abs(h) * abs(omega)
    for k in range(3):
        a, b = P[k], P[(k + 1) % 3]
        tau = (b - a) / np.linalg.norm(b - a)
        m = np.cross(tau, n)                        # in-plane outward edge normal
        t = (a - x) @ m                             # signed distance of the foot to the line
        sa, sb = (a - x) @ tau, (b - x) @ tau
        ra, rb = np.linalg.norm(a - x), np.linalg.norm(b - x)
        total += t * np.log((rb + sb) / (ra + sa))
    return total


def test_single_layer_matches_its_closed_form():
    v, f = cages.cube(10.0)
    x = np.array([[5.0, 4.0, 6.5], [20.0, -3.0, 8.0]])
    _, psi = reference_green(v, f, x, n=32)
    exact = np.array([[_exact_single_layer(v[t], p) for t in f] for p in x]) / (4 * np.pi)
    assert_allclose(psi, exact, rtol=tol.REFERENCE_CONVERGED)


# --- input checks --------------------------------------------------------------------------

def test_rejects_bad_inputs():
    v, f = cages.cube()
    x = [[0.5, 0.5, 0.5]]
    with pytest.raises(ValueError, match="poisson_ratio"):
        reference_somigliana(v, f, x, 0.5)
    with pytest.raises(ValueError, match="n must be a positive integer"):
        reference_somigliana(v, f, x, 0.3, n=0)
    with pytest.raises(ValueError, match="n must be a positive integer"):
        reference_green(v, f, x, n=1.5)
    with pytest.raises(ValueError, match="points must be"):
        reference_green(v, f, [0.5, 0.5, 0.5])
    with pytest.raises(ValueError, match="not closed"):
        reference_green(v, f[:-1], x)
