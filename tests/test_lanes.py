"""The lanes kernel (kernels/lanes3d.py), what binds use, against the one-point-at-a-time
kernel (kernels/rows3d.py): the same rows within round-off wherever the point is, through its
polynomial arctangent, its selects, its partial blocks and its scalar path for faces next to
a split edge (docs/theory.md section 4, "Evaluation")."""

from __future__ import annotations

import cages
import numpy as np
import pytest
import tolerances as tol
from numpy.testing import assert_array_equal

from usd_somigliana.geometry.cage import validate_cage
from usd_somigliana.kernels import lanes3d, rows3d


def _rows(cage, x, kernel, dtype=np.float64):
    out = np.empty((len(x), 10 * cage.n_vertices + 7 * cage.n_faces), dtype=dtype)
    kernel(cage, rows3d.face_geometry(cage), np.ascontiguousarray(x, float), out)
    return out


def _magnitudes(cage, x):
    """(n, B): the scale of each stored number's round-off, the sum over the faces it adds
    up of that face's largest term at the point (a face's numbers are rotated from its own
    frame, which mixes them; outside the cage and next to it the faces' terms cancel)."""
    F, V = cage.n_faces, cage.n_vertices
    terms = np.empty((len(x), 37 * F))
    lanes3d.somigliana_face_terms(cage, rows3d.face_geometry(cage), x, np.arange(F), terms)
    corners = np.abs(terms[:, :30 * F]).reshape(len(x), F, 30).max(axis=2)
    own = np.abs(terms[:, 30 * F:]).reshape(len(x), F, 7).max(axis=2)
    largest = np.maximum(corners, own)                                  # (n, F)
    out = np.zeros((len(x), 10 * V + 7 * F))
    for j in range(3):
        for c in range(10):
            np.add.at(out.T, 10 * cage.faces[:, j] + c, largest.T)
    out[:, 10 * V:] = np.repeat(largest, 7, axis=1)
    return out


def _assert_rows_agree(cage, x):
    x = np.ascontiguousarray(x, float)
    lanes = _rows(cage, x, lanes3d.somigliana_chunk)
    scalar = _rows(cage, x, rows3d.somigliana_rows_scalar)
    assert np.isfinite(lanes).all() and np.isfinite(scalar).all()
    worst = (np.abs(lanes - scalar) / np.maximum(_magnitudes(cage, x), 1e-300)).max()
    assert worst <= tol.LANES_RTOL, worst


def _edge_points(cage, rng, offset):
    """Points just inside the cage next to the interior of its edges: each edge's point at a
    random fraction, moved inwards by ``offset`` times the edge's length."""
    p, e = cage.points, cage.edges
    a, b = p[e[:, 0]], p[e[:, 1]]
    s = rng.uniform(0.2, 0.8, (len(e), 1))
    length = np.linalg.norm(b - a, axis=1, keepdims=True)
    inward = cage.points.mean(axis=0) - (a + s * (b - a))
    inward /= np.linalg.norm(inward, axis=1, keepdims=True)
    return a + s * (b - a) + offset * length * inward


def test_atan2_poly_is_the_c_librarys_within_a_few_ulps():
    rng = np.random.default_rng(0)
    y = rng.standard_normal(400_000) * np.exp(rng.standard_normal(400_000) * 10)
    x = rng.standard_normal(400_000) * np.exp(rng.standard_normal(400_000) * 10)
    special = np.array([0.0, -0.0, 1.0, -1.0, 1e-300, 1e300])
    y = np.concatenate([y, np.repeat(special, len(special))])
    x = np.concatenate([x, np.tile(special, len(special))])
    out = np.empty_like(x)
    rows3d.atan2_array(y, x, out)
    ref = np.arctan2(y, x)
    ulps = np.abs(out - ref) / np.spacing(np.maximum(np.abs(ref), np.finfo(float).tiny))
    assert ulps.max() <= tol.ATAN2_ULPS
    assert_array_equal(np.signbit(out), np.signbit(ref))


@pytest.mark.parametrize("n", [1, 31, 32, 33, 100])
def test_rows_equal_the_scalar_kernel_in_partial_and_full_blocks(n):
    v, f = cages.icosphere(2)
    cage = validate_cage(v, f)
    _assert_rows_agree(cage, cages.inside_points_3d(v, f, n, np.random.default_rng(n)))


@pytest.mark.parametrize("offset", [0.05, 1e-3, 1e-6])
def test_rows_equal_the_scalar_kernel_next_to_edges(offset):
    """Points a fraction ``offset`` of an edge's length from its interior: below 1% they all
    take the split treatment on that edge (its two faces from the scalar path), at 5% only
    some do, and their neighbours in the block do not."""
    v, f = cages.dented_cube()
    cage = validate_cage(v, f)
    rng = np.random.default_rng(7)
    near = _edge_points(cage, rng, offset)
    a, b = cage.points[cage.edges[:, 0]], cage.points[cage.edges[:, 1]]
    rho = np.linalg.norm(np.cross(near - a, b - a), axis=1) / np.linalg.norm(b - a, axis=1)
    ends = np.minimum(np.linalg.norm(near - a, axis=1), np.linalg.norm(near - b, axis=1))
    split = rho ** 2 < rows3d.SPLIT_RATIO2 * ends ** 2
    assert split.all() if offset < 0.01 else not split.all()
    inside = cages.inside_points_3d(v, f, 40, rng)
    x = np.concatenate([inside[:20], near, inside[20:]])
    _assert_rows_agree(cage, x)


def test_rows_equal_the_scalar_kernel_near_vertices_faces_and_outside():
    v, f = cages.l_prism()
    cage = validate_cage(v, f)
    rng = np.random.default_rng(3)
    size = np.ptp(v, axis=0).max()
    centroid = v.mean(axis=0)
    inward = centroid - v + 0.2 * size * rng.standard_normal(v.shape)
    at_vertices = v + 1e-4 * size * inward / np.linalg.norm(inward, axis=1)[:, None]
    tri = v[f]
    at_faces = tri.mean(axis=1) - 1e-5 * size * cage.normals
    outside = centroid + rng.standard_normal((30, 3)) * 3 * size
    _assert_rows_agree(cage, np.concatenate([at_vertices, at_faces, outside]))


def test_float32_rows_are_the_float64_rows_rounded_once():
    v, f = cages.icosphere(1)
    cage = validate_cage(v, f)
    x = cages.inside_points_3d(v, f, 70, np.random.default_rng(5))
    rows64 = _rows(cage, x, lanes3d.somigliana_chunk)
    rows32 = _rows(cage, x, lanes3d.somigliana_chunk, np.float32)
    assert_array_equal(rows32, rows64.astype(np.float32))


def test_face_terms_equal_the_full_rows_terms_for_a_subset():
    """A subset's face terms (sub-mesh kernels, what compressed binds compute) are the same
    numbers as the terms of those faces in the whole cage's evaluation."""
    v, f = cages.icosphere(1)
    cage = validate_cage(v, f)
    geo = rows3d.face_geometry(cage)
    x = cages.inside_points_3d(v, f, 45, np.random.default_rng(9))
    every = np.empty((len(x), 37 * cage.n_faces))
    lanes3d.somigliana_face_terms(cage, geo, x, np.arange(cage.n_faces), every)
    subset = np.array([0, 3, 4, 17, 30])
    part = np.empty((len(x), 37 * len(subset)))
    lanes3d.somigliana_face_terms(cage, geo, x, subset, part)
    F = cage.n_faces
    columns = np.concatenate([np.arange(30 * i, 30 * i + 30) for i in subset]
                             + [30 * F + np.arange(7 * i, 7 * i + 7) for i in subset])
    assert_array_equal(part, every[:, columns])


def test_winding_numbers_and_on_cage_flags_equal_a_numpy_evaluation():
    """The winding-number pass (in lanes, polynomial arctangent) against numpy's arctan2 face
    by face away from the cage; 1 just inside it; and its on-cage flags on faces, edges and
    vertices and nowhere else."""
    v, f = cages.dented_cube()
    cage = validate_cage(v, f)
    geo = rows3d.face_geometry(cage)
    rng = np.random.default_rng(11)
    tri = v[f]
    direction = rng.standard_normal((60, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    away = np.concatenate([0.5 + 0.25 * direction[:30],          # inside but in the dent
                           0.5 + rng.uniform(1.5, 4.0, (30, 1)) * direction[30:]])
    near = cages.inside_points_3d(v, f, 60, rng)                      # down to 1e-6 of the size
    bary = rng.dirichlet(np.ones(3), len(f))
    on = np.concatenate([np.einsum("fk,fkc->fc", bary, tri), v, tri[:, :2].mean(axis=1)])
    x = np.concatenate([away, near, on])
    winding, on_cage = rows3d.classify(cage, geo, x)

    d = tri[None] - away[:, None, None]                               # (n, F, 3, 3)
    r = np.linalg.norm(d, axis=3)
    det = np.einsum("nfc,nfc->nf", d[:, :, 0], np.cross(d[:, :, 1], d[:, :, 2]))
    dot = lambda i, j: np.einsum("nfc,nfc->nf", d[:, :, i], d[:, :, j])
    den = r.prod(axis=2) + dot(0, 1) * r[..., 2] + dot(0, 2) * r[..., 1] + dot(1, 2) * r[..., 0]
    reference = 2 * np.arctan2(det, den).sum(axis=1) / (4 * np.pi)
    np.testing.assert_allclose(winding[:60], reference, rtol=0, atol=tol.MVC_ROUNDOFF)
    assert (np.abs(winding[:30] - 1.0) <= tol.MVC_ROUNDOFF).sum() >= 20    # the dent aside
    off = 60 + len(near)
    np.testing.assert_allclose(winding[60:off], 1.0, rtol=0, atol=tol.WINDING_NEAR)
    assert on_cage[off:].all() and not on_cage[:off].any()
