"""usd_somigliana.deform against an independent implementation of SCIENCE.md section 6.

The reference, tests/_section6.py, was written from SCIENCE.md sections 2, 3 and 6 without
reading deform.py (only its public docstring): per point, an einsum over the 3x3 weights T_i and
K_k of ``binding.vertex_matrices(nu)`` / ``binding.face_matrices(nu)``, with every per-face and
per-vertex quantity (Umeyama similarity, face and vertex rotations, tangent stretches, bulge
measures, tractions, force balance) an explicit loop. Three kinds of checks:

- the reference itself: its rotation log / exp against scipy, the rest pose, a similarity of the
  cage, and the paper's similarity invariance x~(sRx + t) = s R x~(x) + t (bind in a similar
  frame, deform the similar cage) for the local variant with bulge;
- the comparisons are not vacuous: on the test cages every option moves the points visibly;
- deform(..., dtype=float64) equals the reference for every combination of blend, bulge,
  bulge_type, face_rotation, rotation_blend, force_balance and nu on three cages and five
  deformed cages each (two random smooth maps, a bend, a twist, a rigid motion with scale).
"""

from __future__ import annotations

import itertools
from functools import cache

import _section6 as ref
import numpy as np
import pytest
from cages import CAGES_3D, inside_points_3d
from numpy.testing import assert_allclose

from usd_somigliana import deform, somigliana_coordinates
from usd_somigliana import tolerances as tol

CAGE_NAMES = ("cube", "icosphere", "l_prism")
FRAME_NAMES = ("smooth_a", "smooth_b", "bend", "twist", "similarity")
NUS = (0.0, 0.3, 0.45)
FACE_OPTIONS = list(itertools.product(("polar", "first_edge"), ("log", "cayley")))
FRAME_OPTIONS = list(itertools.product(
    (0.0, 0.4, 1.0),                   # blend
    (0.0, 1.5),                        # bulge
    ("solid_angle", "swept_volume"),   # bulge_type
    (True, False),                     # force_balance
    NUS,                               # poisson_ratio
))


def _random_rotation(rng):
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _smooth(v, rng, amplitude):
    """v + a L sin(W v + phase): a random smooth map, displacement up to a L."""
    size = np.linalg.norm(v.max(0) - v.min(0))
    W = rng.normal(size=(3, 3)) * 2.0 / size
    phase = rng.uniform(0.0, 2.0 * np.pi, 3)
    return v + amplitude * size * np.sin(v @ W.T + phase)


def _bend(v, angle):
    """Bend the cage about the y axis: the x extent becomes an arc of the given angle."""
    lo, hi = v.min(0), v.max(0)
    zmid = 0.5 * (lo[2] + hi[2])
    radius = (hi[0] - lo[0]) / angle
    theta = (v[:, 0] - lo[0]) / radius
    r = radius - (v[:, 2] - zmid)
    return np.c_[lo[0] + r * np.sin(theta), v[:, 1], zmid + radius - r * np.cos(theta)]


def _twist(v, angle):
    """Twist about the vertical axis through the centre: +-angle/2 at the top and bottom."""
    lo, hi = v.min(0), v.max(0)
    c = 0.5 * (lo + hi)
    t = angle * ((v[:, 2] - c[2]) / (hi[2] - lo[2]))
    x, y = v[:, 0] - c[0], v[:, 1] - c[1]
    return np.c_[c[0] + np.cos(t) * x - np.sin(t) * y, c[1] + np.sin(t) * x + np.cos(t) * y,
                 v[:, 2]]


@cache
def _scene(name):
    """Binding (8 random interior points and 8 within 1e-6..1e-2 of the cage), the five
    deformed cages, and T_i, K_k for each nu of NUS."""
    rng = np.random.default_rng(20230806 + CAGE_NAMES.index(name))
    v, f = CAGES_3D[name]()
    pts = inside_points_3d(v, f, 8, rng, near=True)
    pts = np.vstack([pts[:8], pts[8:][rng.choice(len(pts) - 8, 8, replace=False)]])
    binding = somigliana_coordinates(v, f, pts)
    R = _random_rotation(rng)
    frames = np.stack([_smooth(v, rng, 0.06), _smooth(v, rng, 0.1), _bend(v, 1.5),
                       _twist(v, 2.0), 1.7 * v @ R.T + rng.normal(size=3)])
    matrices = {nu: (binding.vertex_matrices(nu), binding.face_matrices(nu)) for nu in NUS}
    return binding, frames, matrices


def _options(face_rotation, rotation_blend, blend, bulge, bulge_type, force_balance, nu):
    return dict(poisson_ratio=nu, bulge=bulge, blend=blend, bulge_type=bulge_type,
                force_balance=force_balance, face_rotation=face_rotation,
                rotation_blend=rotation_blend)


# --- the reference on its own ------------------------------------------------------------

def test_reference_rotation_maps_match_scipy():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(1)
    axes = rng.normal(size=(200, 3))
    axes /= np.linalg.norm(axes, axis=1)[:, None]
    angles = np.r_[rng.uniform(0.0, np.pi, 194), 0.0, 1e-9, 1e-5, np.pi - 1e-5, np.pi - 1e-3,
                   np.pi - 1e-7]
    for w in axes * angles[:, None]:
        R = ref.exp_so3(w)
        assert_allclose(R, Rotation.from_rotvec(w).as_matrix(), atol=tol.IDENTITY_RTOL)
        assert_allclose(ref.log_so3(R), w, atol=1e-9)  # 1e-9: acos-like conditioning at pi
        if np.linalg.norm(w) < 3.0:
            assert_allclose(ref.cayley(ref.cayley(R)), R, atol=tol.IDENTITY_RTOL)
            skew = ref.cayley(R)
            assert_allclose(skew, -skew.T, atol=tol.IDENTITY_RTOL)


@pytest.mark.parametrize("name", CAGE_NAMES)
def test_reference_rest_pose_and_similar_cage(name):
    """Rest cage -> rest points; a similarity of the cage -> the same similarity of the
    points, for every option (a check of the reference, independent of deform)."""
    binding, frames, matrices = _scene(name)
    v, p = binding.cage_points, binding.points
    R_g, s_g, t_g = ref.umeyama(v, frames[-1])
    assert_allclose(s_g * v @ R_g.T + t_g, frames[-1], atol=tol.FLOAT64_EVAL)
    size = binding.cage.size
    rest_cache, moved_cache = {}, {}
    for fr, rb in FACE_OPTIONS:
        for blend, bulge, bulge_type, fb, nu in FRAME_OPTIONS[::5]:
            kw = _options(fr, rb, blend, bulge, bulge_type, fb, nu)
            x0 = ref.reference_deform(binding, v, matrices=matrices[nu], cache=rest_cache, **kw)
            assert_allclose(x0, p, atol=tol.FLOAT64_EVAL * size, err_msg=str(kw))
            x1 = ref.reference_deform(binding, frames[-1], matrices=matrices[nu],
                                      cache=moved_cache, **kw)
            assert_allclose(x1, s_g * p @ R_g.T + t_g, atol=tol.FLOAT64_EVAL * size,
                            err_msg=str(kw))


@pytest.mark.parametrize("bulge_type", ["solid_angle", "swept_volume"])
@pytest.mark.parametrize("face_rotation, rotation_blend", FACE_OPTIONS)
def test_reference_similarity_invariance_of_the_local_variant(face_rotation, rotation_blend,
                                                              bulge_type):
    """The paper: x~(sRx + t) = s R x~(x) + t. Bind sRv + t and sRx + t, deform with
    sR v~ + t, and compare with s R x~ + t, for the local and a blended variant with bulge."""
    binding, frames, matrices = _scene("l_prism")
    rng = np.random.default_rng(7)
    R, s, t = _random_rotation(rng), 2.3, rng.normal(size=3) * 3.0
    moved = somigliana_coordinates(s * binding.cage_points @ R.T + t, binding.cage_faces,
                                   s * binding.points @ R.T + t)
    size = moved.cage.size
    for blend in (1.0, 0.4):
        kw = _options(face_rotation, rotation_blend, blend, 1.5, bulge_type, True, 0.3)
        for frame in frames[:4]:
            x = ref.reference_deform(binding, frame, matrices=matrices[0.3], **kw)
            xm = ref.reference_deform(moved, s * frame @ R.T + t, **kw)
            assert_allclose(xm, s * x @ R.T + t, atol=tol.FLOAT64_EVAL * size,
                            err_msg=str(kw))


@pytest.mark.parametrize("name", CAGE_NAMES)
def test_every_option_changes_the_result_visibly(name):
    """The comparison below is informative: on each cage, for the smooth and the bent frame,
    each option (and each change of nu, blend, bulge) moves some point by more than
    VISIBLE_EFFECT of the cage size in the reference."""
    binding, frames, matrices = _scene(name)
    base = dict(face_rotation="polar", rotation_blend="log", blend=0.4, bulge=1.5,
                bulge_type="solid_angle", force_balance=True, nu=0.3)
    changes = [("face_rotation", "first_edge"), ("rotation_blend", "cayley"), ("blend", 1.0),
               ("blend", 0.0), ("bulge", 0.0), ("bulge_type", "swept_volume"),
               ("force_balance", False), ("nu", 0.0), ("nu", 0.45)]
    size = binding.cage.size
    caches = [{} for _ in frames[:4]]

    def run(opts):
        """Largest displacement over the four non-similar frames."""
        kw = _options(**opts)
        return np.stack([ref.reference_deform(binding, frame, matrices=matrices[opts["nu"]],
                                              cache=c, **kw)
                         for frame, c in zip(frames[:4], caches)])

    x = run(base)
    for key, value in changes:
        y = run({**base, key: value})
        assert np.abs(y - x).max() > tol.VISIBLE_EFFECT * size, (key, value)
    # at blend = 1 the Cayley and log face rotations coincide, the vertex averages do not
    x1 = run({**base, "blend": 1.0})
    y1 = run({**base, "blend": 1.0, "rotation_blend": "cayley"})
    assert np.abs(y1 - x1).max() > tol.VISIBLE_EFFECT * size


# --- deform against the reference ---------------------------------------------------------

@pytest.mark.parametrize("face_rotation, rotation_blend", FACE_OPTIONS)
@pytest.mark.parametrize("name", CAGE_NAMES)
def test_deform_matches_the_independent_reference(name, face_rotation, rotation_blend):
    """deform(float64) on a batch of the five frames against the reference, for every
    combination of blend, bulge, bulge_type, force_balance and nu."""
    binding, frames, matrices = _scene(name)
    size = binding.cage.size
    caches = [{} for _ in frames]
    worst, failures = 0.0, []
    for blend, bulge, bulge_type, fb, nu in FRAME_OPTIONS:
        kw = _options(face_rotation, rotation_blend, blend, bulge, bulge_type, fb, nu)
        got = deform(binding, frames, dtype=np.float64, **kw)
        for j, frame in enumerate(frames):
            want = ref.reference_deform(binding, frame, matrices=matrices[nu],
                                        cache=caches[j], **kw)
            err = np.abs(got[j] - want).max() / size
            worst = max(worst, err)
            if not err <= tol.DEFORM_INDEPENDENT:
                failures.append(f"{FRAME_NAMES[j]} {kw}: {err:.2e}")
    assert not failures, f"{len(failures)} mismatches, e.g. " + "; ".join(failures[:5])
    assert worst <= tol.DEFORM_INDEPENDENT
