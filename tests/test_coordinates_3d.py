"""3D Somigliana and Green coordinates: identities of docs/theory.md section 3, agreement with the
reference quadrature, the trace identities, and refusal of bad cages and points."""

import cages
import numpy as np
import pytest
import tolerances as tol
from numpy.testing import assert_allclose

from usd_somigliana import green_coordinates, somigliana_coordinates, validate_cage

NUS = (-0.5, 0.0, 0.3, 0.45, 0.499)


def _lame_sigma(A, nu):
    eps = 0.5 * (A + A.T)
    lam = 2.0 * nu / (1.0 - 2.0 * nu)
    return lam * np.trace(eps) * np.eye(3) + 2.0 * eps


@pytest.fixture(scope="module", params=sorted(cages.CAGES_3D))
def bound(request):
    v, f = cages.CAGES_3D[request.param]()
    x = cages.inside_points_3d(v, f, 30, np.random.default_rng(0))
    if request.param == "dented_cube":
        x = np.vstack([x, cages.dented_cube_edge_line_points()])
    return v, f, x, somigliana_coordinates(v, f, x)


def test_binding_shapes_and_layout(bound):
    v, f, x, b = bound
    n, V, F = len(x), len(v), len(f)
    assert b.data.shape == (n, 10 * V + 7 * F)
    assert b.vertex_matrices(0.3).shape == (n, V, 3, 3)
    assert b.face_matrices(0.3).shape == (n, F, 3, 3)
    assert np.isfinite(b.data).all()


@pytest.mark.parametrize("nu", NUS)
def test_partition_of_unity(bound, nu):
    _, _, x, b = bound
    T = b.vertex_matrices(nu)
    assert_allclose(T.sum(axis=1), np.broadcast_to(np.eye(3), (len(x), 3, 3)),
                    rtol=0, atol=tol.IDENTITY_RTOL)


@pytest.mark.parametrize("nu", NUS)
def test_linear_precision(bound, nu):
    v, _, x, b = bound
    cage = b.cage
    c = 2.0 * (1.0 + nu) / (1.0 - 2.0 * nu)
    y = (np.einsum("nvij,vj->ni", b.vertex_matrices(nu), v)
         + np.einsum("nfij,fj->ni", b.face_matrices(nu), c * cage.normals))
    assert_allclose(y, x, rtol=0, atol=tol.IDENTITY_RTOL * cage.size)


@pytest.mark.parametrize("nu", (0.0, 0.3, 0.45))
def test_affine_precision(bound, nu):
    v, _, x, b = bound
    rng = np.random.default_rng(1)
    A = np.eye(3) + 0.5 * rng.standard_normal((3, 3))
    t = rng.standard_normal(3)
    tr = b.cage.normals @ _lame_sigma(A, nu).T          # sigma(A) n_k (sigma symmetric)
    y = (np.einsum("nvij,vj->ni", b.vertex_matrices(nu), v @ A.T + t)
         + np.einsum("nfij,fj->ni", b.face_matrices(nu), tr))
    scale = b.cage.size * np.linalg.norm(A, 2) + np.linalg.norm(t)
    assert_allclose(y, x @ A.T + t, rtol=0, atol=tol.IDENTITY_RTOL * scale)


def test_trace_identities_with_green(bound):
    v, f, x, b = bound
    g = green_coordinates(v, f, x)
    nu = 0.27
    T = b.vertex_matrices(nu)
    K = b.face_matrices(nu)
    # vertex-summed form of tr(T^f_i)/3 = phi_{f,i} (the identity is linear in the faces)
    assert_allclose(np.trace(T, axis1=2, axis2=3) / 3.0, g.vertex_weights, rtol=0,
                    atol=tol.IDENTITY_RTOL)
    assert_allclose(np.trace(K, axis1=2, axis2=3),
                    (5 - 6 * nu) / (2 * (1 - nu)) * g.face_weights, rtol=0,
                    atol=tol.IDENTITY_RTOL * b.cage.size)
    # the Green kernel is independent code; the SC binding carries the same phi and psi
    assert_allclose(b.green().vertex_weights, g.vertex_weights, rtol=0, atol=1e-14)
    assert_allclose(b.green().face_weights, g.face_weights, rtol=0, atol=1e-14 * b.cage.size)


def test_face_matrices_are_symmetric(bound):
    K = bound[3].face_matrices(0.3)
    assert_allclose(K, np.swapaxes(K, -1, -2), rtol=0, atol=1e-15 * bound[3].cage.size)


def test_green_coordinates_reproduce_linear_functions(bound):
    v, f, x, _ = bound
    g = green_coordinates(v, f, x)
    assert_allclose(g.vertex_weights.sum(axis=1), 1.0, rtol=0, atol=tol.IDENTITY_RTOL)
    y = g.vertex_weights @ v + g.face_weights @ g.cage.normals
    assert_allclose(y, x, rtol=0, atol=tol.IDENTITY_RTOL * g.cage.size)
    assert (g.face_weights > 0).all()        # (1/4pi) int 1/|r| is positive


def test_outside_points_sum_to_zero():
    """Outside the cage sum_i T_i = 0 (the kernel itself, without the inside check)."""
    from usd_somigliana.kernels import lanes3d
    from usd_somigliana.kernels import rows3d as k3

    v, f = cages.icosphere(1)
    cage = validate_cage(v, f)
    rng = np.random.default_rng(2)
    d = rng.standard_normal((40, 3))
    x = d / np.linalg.norm(d, axis=1)[:, None] * rng.uniform(1.05, 4.0, (40, 1))
    out = np.empty((len(x), 10 * len(v) + 7 * len(f)))
    lanes3d.somigliana_chunk(cage, k3.face_geometry(cage), x, out)
    from usd_somigliana.binding.objects import SomiglianaBinding

    T = SomiglianaBinding(cage=cage, points=x, data=out).vertex_matrices(0.3)
    assert_allclose(T.sum(axis=1), 0.0, rtol=0, atol=tol.IDENTITY_RTOL)


def test_no_jumps_approaching_an_edge():
    """Values along a path that approaches a reflex edge's interior from 1e-2 to 1e-7 of the
    cage size stay finite, keep the identities and vary continuously."""
    v, f = cages.dented_cube()
    cage = validate_cage(v, f)
    mid = 0.5 * (v[5] + v[8])                  # the dented (reflex) edge 5-8
    adjacent = [k for k, tri in enumerate(f) if 5 in tri and 8 in tri]
    dirn = -cage.normals[adjacent].sum(axis=0)  # inward bisector of the two faces
    dirn /= np.linalg.norm(dirn)
    ds = np.geomspace(1e-2, 1e-7, 40)
    x = mid + ds[:, None] * dirn
    b = somigliana_coordinates(v, f, x)
    assert np.isfinite(b.data).all()
    T = b.vertex_matrices(0.3)
    assert_allclose(T.sum(axis=1), np.broadcast_to(np.eye(3), T.shape[:1] + (3, 3)), rtol=0,
                    atol=tol.IDENTITY_RTOL)
    # log-singular at worst: consecutive points (a factor 1.5 closer) change by O(log ratio)
    step = np.abs(np.diff(b.vertex_data, axis=0)).max()
    assert step < 1.0


def test_agreement_with_reference_quadrature_far_from_cage():
    from usd_somigliana.reference import reference_somigliana

    v, f = cages.icosphere(1)
    rng = np.random.default_rng(3)
    d = rng.standard_normal((6, 3))
    x = 0.5 * d / np.linalg.norm(d, axis=1)[:, None] * rng.uniform(0.0, 1.0, (6, 1))
    b = somigliana_coordinates(v, f, x)
    for nu in (0.0, 0.35):
        T_ref, K_ref = reference_somigliana(v, f, x, nu, n=32)
        assert_allclose(b.vertex_matrices(nu), T_ref, rtol=0,
                        atol=tol.QUADRATURE_FAR_RTOL * np.abs(T_ref).max())
        assert_allclose(b.face_matrices(nu), K_ref, rtol=0,
                        atol=tol.QUADRATURE_FAR_RTOL * np.abs(K_ref).max())


def test_chunking_and_progress_do_not_change_results():
    v, f = cages.l_prism()
    x = cages.inside_points_3d(v, f, 25, np.random.default_rng(4), near=False)
    calls = []
    b1 = somigliana_coordinates(v, f, x)
    b2 = somigliana_coordinates(v, f, x, chunk_size=7, progress=lambda d, n: calls.append((d, n)))
    assert np.array_equal(b1.data, b2.data)
    assert calls[-1] == (len(x), len(x)) and len(calls) == -(-len(x) // 7)


def test_clothing_asset_identities(garment):
    cv, cf, _, mv, _ = garment
    x = mv[::25]
    b = somigliana_coordinates(cv, cf, x)
    nu = 0.3
    T = b.vertex_matrices(nu)
    assert_allclose(T.sum(axis=1), np.broadcast_to(np.eye(3), T.shape[:1] + (3, 3)), rtol=0,
                    atol=tol.IDENTITY_RTOL)
    c = 2.0 * (1.0 + nu) / (1.0 - 2.0 * nu)
    y = np.einsum("nvij,vj->ni", T, cv) + np.einsum("nfij,fj->ni", b.face_matrices(nu),
                                                    c * b.cage.normals)
    assert_allclose(y, x, rtol=0, atol=tol.IDENTITY_RTOL * b.cage.size)


def test_real_meshes_hugging_their_cages_are_reproduced(hugging):
    """The shared real meshes in their hand-made cages: the vertex matrices sum to the
    identity and the rest cage gives every sampled point back."""
    _, v, f, x = hugging
    pts = x[::10]
    b = somigliana_coordinates(v, f, pts)
    for nu in (0.0, 0.45):
        T = b.vertex_matrices(nu)
        assert_allclose(T.sum(axis=1), np.broadcast_to(np.eye(3), T.shape[:1] + (3, 3)),
                        rtol=0, atol=tol.IDENTITY_RTOL)
        c = 2.0 * (1.0 + nu) / (1.0 - 2.0 * nu)
        y = np.einsum("nvij,vj->ni", T, v) + np.einsum("nfij,fj->ni", b.face_matrices(nu),
                                                        c * b.cage.normals)
        assert_allclose(y, pts, rtol=0, atol=tol.IDENTITY_RTOL * b.cage.size)


# --- refusals -----------------------------------------------------------------------------

def test_rejects_points_outside_and_on_the_cage():
    v, f = cages.cube()
    x = np.array([[0.5, 0.5, 0.5], [1.5, 0.5, 0.5], [0.5, 0.5, 1.0], [0.2, 0.2, 0.2],
                  [0.5, -0.1, 0.5]])
    with pytest.raises(ValueError, match=r"3 of 5 points are not strictly inside the cage "
                                         r"\(1 on it, 2 outside\); farthest 0.29 of the cage "
                                         r"size from it; first indices: \[1, 2, 4\]"):
        somigliana_coordinates(v, f, x, outside="error")
    with pytest.raises(ValueError, match="not strictly inside"):
        green_coordinates(v, f, x, outside="error")


def test_rejects_bad_shapes():
    v, f = cages.cube()
    with pytest.raises(ValueError, match=r"cage_points must be \(V, 3\)"):
        somigliana_coordinates(v[:, :2], f, [[0.5, 0.5, 0.5]])
    with pytest.raises(ValueError, match=r"cage_faces must be \(F, 3\) integers; got shape"):
        somigliana_coordinates(v, f[:, :2], [[0.5, 0.5, 0.5]])
    with pytest.raises(ValueError, match=r"cage_faces must be \(F, 3\) integers; got dtype"):
        somigliana_coordinates(v, f.astype(float), [[0.5, 0.5, 0.5]])
    with pytest.raises(ValueError, match=r"points must be \(N, 3\)"):
        somigliana_coordinates(v, f, [0.5, 0.5, 0.5])
    with pytest.raises(ValueError, match="points must be finite"):
        somigliana_coordinates(v, f, [[0.5, np.nan, 0.5]])
    with pytest.raises(ValueError, match="chunk_size"):
        somigliana_coordinates(v, f, [[0.5, 0.5, 0.5]], chunk_size=0)


def test_rejects_index_out_of_range():
    v, f = cages.cube()
    g = f.copy()
    g[3, 1] = 8
    with pytest.raises(ValueError, match=r"index out of range \[0, 8\): face 3"):
        validate_cage(v, g)


def test_rejects_repeated_vertex_and_zero_area():
    v, f = cages.cube()
    g = f.copy()
    g[2] = [4, 4, 5]
    with pytest.raises(ValueError, match="cage face 2 repeats a vertex"):
        validate_cage(v, g)
    w = np.vstack([v, 0.5 * (v[0] + v[1])])  # vertex 8 on edge (0, 1): face 12 is a sliver
    g = np.vstack([f, [[0, 1, 8]]])
    with pytest.raises(ValueError, match=r"cage face 12 \[0, 1, 8\] has zero area"):
        validate_cage(w, g)


def test_rejects_open_cage():
    v, f = cages.cube()
    with pytest.raises(ValueError, match=r"cage is not closed: edge \(\d+, \d+\) has 1 adjacent"):
        validate_cage(v, f[:-1])


def test_rejects_non_manifold_edge():
    v, f = cages.tetrahedron()
    # a second tetrahedron glued on edge (0, 1) only: that edge gets four faces
    w = np.vstack([v, [[0.5, -1.0, 0.0], [0.5, -0.5, -1.0]]])
    g = np.vstack([f, [[0, 1, 4], [0, 5, 1], [1, 5, 4], [0, 4, 5]]])
    with pytest.raises(ValueError, match=r"not a 2-manifold: edge \(0, 1\) has 4 adjacent"):
        validate_cage(w, g)


def test_rejects_inconsistent_orientation():
    v, f = cages.cube()
    g = f.copy()
    g[5] = g[5][::-1]
    with pytest.raises(ValueError, match="not consistently oriented: faces"):
        validate_cage(v, g)


def test_rejects_inward_cage():
    v, f = cages.cube()
    with pytest.raises(ValueError, match=r"oriented inward \(signed volume -1\)"):
        validate_cage(v, f[:, ::-1])


def test_rejects_unused_vertex_and_non_finite():
    v, f = cages.cube()
    with pytest.raises(ValueError, match="cage vertex 8 is not used by any face"):
        validate_cage(np.vstack([v, [[2, 2, 2]]]), f)
    w = v.copy()
    w[2, 1] = np.inf
    with pytest.raises(ValueError, match="cage_points must be finite"):
        validate_cage(w, f)


def test_float32_storage_is_the_rounded_float64_binding():
    v, f = cages.l_prism()
    x = cages.inside_points_3d(v, f, 20, np.random.default_rng(5))
    b64 = somigliana_coordinates(v, f, x)
    b32 = somigliana_coordinates(v, f, x, dtype=np.float32, chunk_size=16)
    assert b32.data.dtype == np.float32 and b32.nbytes * 2 == b64.nbytes
    assert np.array_equal(b32.data, b64.data.astype(np.float32))
    g64, g32 = green_coordinates(v, f, x), green_coordinates(v, f, x, dtype="float32")
    assert np.array_equal(g32.face_weights, g64.face_weights.astype(np.float32))
    from usd_somigliana import mean_value_coordinates

    m64 = mean_value_coordinates(v, f, x)
    m32 = mean_value_coordinates(v, f, x, dtype=np.float32, chunk_size=7)
    assert np.array_equal(m32.vertex_weights, m64.vertex_weights.astype(np.float32))
    with pytest.raises(ValueError, match="dtype must be numpy.float32 or numpy.float64"):
        somigliana_coordinates(v, f, x, dtype=np.int32)


@pytest.mark.parametrize("name", ["somigliana", "green"])
def test_face_terms_sum_to_the_rows_and_subsets_are_exact(name):
    """Each face's own kernel terms (per corner, then per face) summed into the corners'
    vertices are the full rows, and a subset of the faces gives the same numbers bit for bit
    (what a compressed bind computes for only the faces it needs)."""
    from usd_somigliana.kernels import lanes3d
    from usd_somigliana.kernels import rows3d as k3
    from usd_somigliana.kinds import kind

    v, f = cages.icosphere(1)
    cage = validate_cage(v, f)
    geo = k3.face_geometry(cage)
    x = cages.inside_points_3d(v, f, 40, np.random.default_rng(3))
    V, F = cage.n_vertices, cage.n_faces
    nv, nf = kind(name).field_counts(3)
    rows = np.empty((len(x), nv * V + nf * F))
    kind(name).rows(cage, geo, x, rows)

    def terms(faces):
        if name == "somigliana":
            out = np.empty((len(x), 37 * len(faces)))
            lanes3d.somigliana_face_terms(cage, geo, x, faces, out)
            return out
        phi, psi = np.empty((len(x), 3 * len(faces))), np.empty((len(x), len(faces)))
        k3.green_face_terms(cage, geo, x, faces, phi, psi)
        return np.hstack([phi, psi])

    every = terms(np.arange(F))
    summed = np.zeros_like(rows)
    for j in range(3):
        for c in range(nv):
            np.add.at(summed.T, nv * cage.faces[:, j] + c,
                      every[:, nv * (3 * np.arange(F) + j) + c].T)
    summed[:, nv * V:] = every[:, 3 * nv * F:]
    assert np.abs(summed - rows).max() <= tol.IDENTITY_RTOL * np.abs(rows).max()
    some = np.array([1, 4, 6])
    part = terms(some)
    corner = (nv * (3 * some[:, None] + np.arange(3)))[..., None] + np.arange(nv)
    face = 3 * nv * F + nf * some[:, None] + np.arange(nf)
    assert np.array_equal(part, every[:, np.concatenate([corner.ravel(), face.ravel()])])
