"""Points outside, on, or in an overlap of the cage, bound with outside="extend".

For every coordinate kind and deformation variant: the rest pose comes back, similarities of
the cage move the points by the same similarity, points just inside and just outside at one
place (and points exactly on the cage) move together within a small multiple of their
distance, far points stay finite and follow their face; outside="error" names the
categories and the farthest distance.
"""

from __future__ import annotations

import numpy as np
import pytest
import tolerances as tol
from cages import CAGES_3D, cube
from numpy.testing import assert_allclose

import usd_somigliana as us
from usd_somigliana.geometry.rotations import exp_rotation

KINDS = [us.somigliana_coordinates, us.green_coordinates, us.mean_value_coordinates]
VARIANTS = [{"blend": 0.0}, {"blend": 1.0, "bulge": 1.0, "poisson_ratio": 0.3},
            {"blend": 0.5, "poisson_ratio": 0.45}]


def _shell_points(v, f, distances, rng, n=12):
    """Points at given signed distances along the normals of random face points (negative:
    inside), with the face points themselves for distance 0."""
    cage = us.validate_cage(v, f)
    k = rng.integers(0, len(f), n)
    bary = rng.dirichlet(np.ones(3), n)
    base = np.einsum("kj,kja->ka", bary, v[f[k]])
    return cage, np.vstack([base + d * cage.size * cage.normals[k] for d in distances])


def _bend(v):
    """A 60-degree bend about x growing along z, with a 1.3x stretch along y."""
    z = (v[:, 2] - v[:, 2].min()) / np.ptp(v[:, 2])
    w = np.zeros_like(v)
    w[:, 0] = np.radians(60) * z
    return np.einsum("vab,vb->va", exp_rotation(w), v * [1.0, 1.3, 1.0])


@pytest.mark.parametrize("compute", KINDS, ids=lambda c: c.__name__)
def test_rest_pose_and_similarities_come_back_for_extended_points(compute):
    v, f = CAGES_3D["dented_cube"]()
    rng = np.random.default_rng(0)
    _, pts = _shell_points(v, f, [0.0, 1e-5, 0.01, 2.0], rng)
    b = compute(v, f, pts, outside="extend")
    assert b.extension is not None and b.extension.index.size == pts.shape[0]
    size = b.cage.size
    R = exp_rotation(np.array([0.4, -0.2, 0.7]))
    moved = 1.6 * v @ R.T + [0.3, -2.0, 1.0]
    for kw in (VARIANTS if compute is us.somigliana_coordinates else [{}]):
        assert_allclose(us.deform(b, v, **kw), pts, rtol=0, atol=tol.FLOAT64_EVAL * size)
        assert_allclose(us.deform(b, moved, **kw), 1.6 * pts @ R.T + [0.3, -2.0, 1.0],
                        rtol=0, atol=tol.FLOAT64_EVAL * size)


@pytest.mark.parametrize("compute", KINDS, ids=lambda c: c.__name__)
def test_points_just_inside_and_just_outside_move_together(compute):
    v, f = CAGES_3D["icosphere"]()
    rng = np.random.default_rng(1)
    delta = 1e-4
    cage, pts = _shell_points(v, f, [-delta, 0.0, delta], rng)
    n = len(pts) // 3
    b = compute(v, f, pts, outside="extend")
    assert set(b.extension.index.tolist()) == set(range(n, 3 * n))     # on and outside
    for kw in (VARIANTS if compute is us.somigliana_coordinates else [{}]):
        y = us.deform(b, _bend(v), **kw)
        inner, on, outer = y[:n], y[n:2 * n], y[2 * n:]
        # within a small multiple of the distance between the points (2 delta x size)
        gap = 2 * delta * cage.size
        assert np.linalg.norm(outer - inner, axis=1).max() < 10 * gap
        assert np.linalg.norm(on - inner, axis=1).max() < 10 * gap


def test_far_points_are_finite_and_follow_their_face():
    v, f = cube()
    far = np.array([[0.5, 0.5, 4.0], [-3.0, 0.5, 0.5]])      # above the top, left of x = 0
    b = us.somigliana_coordinates(v, f, far, outside="extend")
    lifted = v + [0.0, 0.0, 1.0] * (v[:, 2:] > 0.5)          # the top face moves up by 1
    y = us.deform(b, lifted, blend=0.0)
    assert np.isfinite(y).all()
    assert y[0, 2] > 4.5                                      # follows the top face up


def test_overlap_points_are_named_and_extend():
    """Two overlapping cubes (one closed cage, two components): the points where both cover
    have winding number 2."""
    v1, f1 = cube()
    v2 = v1 + 0.5
    v = np.vstack([v1, v2])
    f = np.vstack([f1, f1 + 8])
    pts = np.array([[0.75, 0.75, 0.75], [0.25, 0.25, 0.25], [1.25, 1.25, 1.25]])
    with pytest.raises(ValueError, match=r"\(0 on it, 0 outside, 1 in an overlap of the cage "
                                         r"\(winding number 2"):
        us.mean_value_coordinates(v, f, pts, outside="error")
    b = us.mean_value_coordinates(v, f, pts)                   # extend is the default
    assert b.extension.summary(b.cage.size)["overlap"] == 1
    assert_allclose(us.deform(b, v), pts, rtol=0, atol=tol.FLOAT64_EVAL)


def test_error_mode_gives_categories_and_farthest_distance():
    v, f = cube()
    with pytest.raises(ValueError, match=r"2 of 3 points are not strictly inside the cage "
                                         r"\(0 on it, 2 outside\); farthest 1.2 of the cage "
                                         r"size"):
        us.green_coordinates(v, f, [[0.5, 0.5, 0.5], [0.5, 0.5, 1.2], [0.5, 0.5, 3.0]],
                             outside="error")
    with pytest.raises(us.ParameterError, match="outside must be one of"):
        us.green_coordinates(v, f, [[0.5, 0.5, 0.5]], outside="clamp")


def test_check_names_the_faces_of_a_cage_that_intersects_itself():
    from pxr import Usd, UsdGeom

    import usd_somigliana.usd as su
    from usd_somigliana.binding.extension import overlapping_faces
    from usd_somigliana.usd.validation import validate

    v1, f1 = cube()
    v, f = np.vstack([v1, v1 + 0.5]), np.vstack([f1, f1 + 8])
    faces = overlapping_faces(us.validate_cage(v, f))
    # the faces of each cube that lie inside the other: three of each (x, y, z = max of the
    # first, min of the second)
    assert faces.size == 12 and set(faces.tolist()) <= set(range(24))
    assert overlapping_faces(us.validate_cage(v1, f1)).size == 0
    stage = Usd.Stage.CreateInMemory()
    cage = UsdGeom.Mesh.Define(stage, "/Cage")
    cage.CreatePointsAttr(v.tolist())
    cage.CreateFaceVertexCountsAttr([3] * len(f))
    cage.CreateFaceVertexIndicesAttr(f.ravel().tolist())
    UsdGeom.Points.Define(stage, "/Body").CreatePointsAttr([(0.25, 0.25, 0.25)])
    su.bind(stage, "/Cage", "/Body")
    # the faces that cross are the same twelve (the cage validator's test, on the cage)
    errors = [e for e in validate(stage) if e.GetIdentifier().endswith("CageSelfIntersection")]
    assert len(errors) == 1 and str(errors[0].GetSites()[0].GetPrim().GetPath()) == "/Cage"
    assert "cage intersects itself: faces" in errors[0].GetMessage()
    assert "intersecting pairs of 12 faces" in errors[0].GetMessage()


def test_the_garment_with_points_pushed_out_binds_and_deforms(garment):
    """The shared garment asset (skips without ../shared): some of its points pushed outside
    its cage by small and large distances, and some put on the cage."""

    from usd_somigliana.binding.extension import closest_points

    cv, cf, dv, mv = garment[:4]
    cage = us.validate_cage(cv, cf)
    rng = np.random.default_rng(3)
    pick = rng.choice(len(mv), 30, replace=False)
    q, face = closest_points(mv[pick], cv[cf])
    n = cage.normals[face]
    d = np.repeat([0.0, 1e-4, 1e-2, 0.3, 2.0], 6) * cage.size
    moved = mv[::20].copy()
    pts = np.vstack([moved, q + d[:, None] * n, q - 1e-4 * cage.size * n])
    for compute in KINDS:
        b = compute(cv, cf, pts)
        e = b.extension.summary(cage.size)
        assert e["outside"] >= 24 and e["farthest"] > 1.0
        assert_allclose(us.deform(b, cv), pts, rtol=0, atol=tol.FLOAT64_EVAL * cage.size)
        y = us.deform(b, dv)
        assert np.isfinite(y).all()
        # just outside (1e-4) and just inside (1e-4) at the same place move together
        k = len(moved)
        outside_near, inside_near = y[k + 6:k + 12], y[k + 36:k + 42]
        assert np.linalg.norm(outside_near - inside_near, axis=1).max() < 20 * 2e-4 * cage.size
