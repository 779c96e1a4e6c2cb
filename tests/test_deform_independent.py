"""usd_somigliana.deform against an independent implementation of docs/theory.md section 6.

The reference, tests/_section6.py, was written from docs/theory.md sections 2, 3 and 6 without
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
import tolerances as tol
from cages import CAGES_3D, POLYGONS_2D, inside_points_3d
from numpy.testing import assert_allclose

from usd_somigliana import deform, somigliana_coordinates, somigliana_coordinates_2d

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


def _redundant(face_rotation, rotation_blend, blend, bulge, bulge_type, force_balance, nu):
    """Options that docs/theory.md makes ineffective: bulge_type when bulge = 0 (exp(0 beta) = 1),
    face_rotation and rotation_blend when blend = 0 (R_k = R_g, lambda_k = s_g)."""
    return ((bulge == 0 and bulge_type != "solid_angle")
            or (blend == 0 and (face_rotation, rotation_blend) != ("polar", "log")))


#: every combination of the seven options (288), split into the 162 distinct ones and the
#: 126 that equal one of them
ALL_OPTIONS = [fo + o for fo in FACE_OPTIONS for o in FRAME_OPTIONS]
DISTINCT_OPTIONS = [o for o in ALL_OPTIONS if not _redundant(*o)]
REDUNDANT_OPTIONS = [o for o in ALL_OPTIONS if _redundant(*o)]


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
    return {"poisson_ratio": nu, "bulge": bulge, "blend": blend, "bulge_type": bulge_type,
            "force_balance": force_balance, "face_rotation": face_rotation,
            "rotation_blend": rotation_blend}


# --- the reference on its own ------------------------------------------------------------

def test_reference_rotation_maps_match_scipy():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(1)
    axes = rng.normal(size=(60, 3))
    axes /= np.linalg.norm(axes, axis=1)[:, None]
    angles = np.r_[rng.uniform(0.0, np.pi, 54), 0.0, 1e-9, 1e-5, np.pi - 1e-5, np.pi - 1e-3,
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
        for blend, bulge, bulge_type, fb, nu in FRAME_OPTIONS[::7]:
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
    sR v~ + t, and compare with s R x~ + t, for the local and a blended variant with bulge
    (in 3D the kernels are homogeneous, so this holds with or without force balance)."""
    binding, frames, matrices = _scene("l_prism")
    rng = np.random.default_rng(7)
    R, s, t = _random_rotation(rng), 2.3, rng.normal(size=3) * 3.0
    moved = somigliana_coordinates(s * binding.cage_points @ R.T + t, binding.cage_faces,
                                   s * binding.points @ R.T + t)
    size = moved.cage.size
    for blend, fb in ((1.0, True), (0.4, True), (1.0, False)):
        kw = _options(face_rotation, rotation_blend, blend, 1.5, bulge_type, fb, 0.3)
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
    base = {"face_rotation": "polar", "rotation_blend": "log", "blend": 0.4, "bulge": 1.5,
            "bulge_type": "solid_angle", "force_balance": True, "nu": 0.3}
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

def _mismatches(binding, frames, matrices, options, reference, frame_names):
    """deform(float64) on the batch of frames against ``reference``, frame by frame, for
    each option tuple; returns the worst error over the cage size and the failures."""
    size = binding.cage.size
    caches = [{} for _ in frames]
    worst, failures = 0.0, []
    for opts in options:
        kw = _options(*opts)
        got = deform(binding, frames, dtype=np.float64, **kw)
        for j, frame in enumerate(frames):
            want = reference(binding, frame, matrices=matrices[kw["poisson_ratio"]],
                             cache=caches[j], **kw)
            err = np.abs(got[j] - want).max() / size
            worst = max(worst, err)
            if not err <= tol.DEFORM_INDEPENDENT:
                failures.append(f"{frame_names[j]} {kw}: {err:.2e}")
    return worst, failures


@pytest.mark.parametrize("face_rotation, rotation_blend", FACE_OPTIONS)
@pytest.mark.parametrize("name", CAGE_NAMES)
def test_deform_matches_the_independent_reference(name, face_rotation, rotation_blend):
    """deform(float64) on a batch of the five frames against the reference, for every
    distinct combination of blend, bulge, bulge_type, force_balance and nu."""
    binding, frames, matrices = _scene(name)
    options = [o for o in DISTINCT_OPTIONS if o[:2] == (face_rotation, rotation_blend)]
    worst, failures = _mismatches(binding, frames, matrices, options, ref.reference_deform,
                                  FRAME_NAMES)
    assert not failures, f"{len(failures)} mismatches, e.g. " + "; ".join(failures[:5])
    assert worst <= tol.DEFORM_INDEPENDENT


def test_options_without_effect_match_the_reference_too():
    """The 126 combinations left out above (bulge_type at bulge = 0, face_rotation and
    rotation_blend at blend = 0), on the L prism and the L polygon."""
    for scene, reference, names in ((_scene("l_prism"), ref.reference_deform, FRAME_NAMES),
                                    (_scene_2d("l_shape"), ref.reference_deform_2d,
                                     FRAME_NAMES_2D)):
        worst, failures = _mismatches(*scene, REDUNDANT_OPTIONS, reference, names)
        assert not failures, f"{len(failures)} mismatches, e.g. " + "; ".join(failures[:5])
        assert worst <= tol.DEFORM_INDEPENDENT


def test_log_blend_matches_the_reference_near_a_half_turn():
    """A cap of the icosphere turned by 179 degrees (faces at 179.6 degrees from the global
    rotation, where the log map's axis comes from the symmetric part): deform with
    rotation_blend="log" still equals the reference for every other option."""
    binding, _, matrices = _scene("icosphere")
    v = binding.cage_points
    c, s = np.cos(np.radians(179.0)), np.sin(np.radians(179.0))
    frame = v + 0.01 * np.sin(3.0 * v)
    cap = v[:, 2] > 0.8
    frame[cap, :2] = frame[cap, :2] @ np.array([[c, -s], [s, c]]).T
    cache_ = {}
    _, parts = ref.reference_deform(binding, frame, matrices=matrices[0.0], cache=cache_,
                                   return_parts=True)
    angles = [np.linalg.norm(ref.log_so3(parts["R_g"].T @ R)) for R in parts["R_faces"]]
    assert np.degrees(max(angles)) > 179.5
    for face_rotation in ("polar", "first_edge"):
        for blend, bulge, bulge_type, fb, nu in FRAME_OPTIONS:
            kw = _options(face_rotation, "log", blend, bulge, bulge_type, fb, nu)
            got = deform(binding, frame, dtype=np.float64, **kw)
            want = ref.reference_deform(binding, frame, matrices=matrices[nu], cache=cache_,
                                        **kw)
            assert_allclose(got, want, atol=tol.DEFORM_INDEPENDENT * binding.cage.size,
                            err_msg=str(kw))


# --- 2D -----------------------------------------------------------------------------------

POLYGON_NAMES = ("square", "l_shape", "star")
FRAME_NAMES_2D = ("smooth", "bend", "similarity")


def _inside_polygon(poly, pts):
    """Even-odd rule: a horizontal ray from each point crosses the boundary an odd number of
    times when the point is inside."""
    a, b = poly, np.roll(poly, -1, axis=0)
    x, y = pts[:, None, 0], pts[:, None, 1]
    straddle = (a[:, 1] > y) != (b[:, 1] > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xcross = a[:, 0] + (y - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    return ((straddle & (x < xcross)).sum(axis=1) % 2) == 1


@cache
def _scene_2d(name):
    rng = np.random.default_rng(2009 + POLYGON_NAMES.index(name))
    v = POLYGONS_2D[name]()
    lo, hi = v.min(0), v.max(0)
    size = np.linalg.norm(hi - lo)
    cand = rng.uniform(lo, hi, size=(400, 2))
    pts = cand[_inside_polygon(v, cand)][:12]
    # and 4 points 1e-6..1e-2 of the size inside from edge midpoints
    e = np.roll(v, -1, axis=0) - v
    inward = np.c_[-e[:, 1], e[:, 0]] / np.linalg.norm(e, axis=1)[:, None]
    near = [v[k] + 0.5 * e[k] + d * size * inward[k]
            for k, d in zip(rng.choice(len(v), 4, replace=False), (1e-6, 1e-4, 1e-3, 1e-2))]
    binding = somigliana_coordinates_2d(v, np.vstack([pts, near]))
    W = rng.normal(size=(2, 2)) * 2.0 / size
    smooth = v + 0.08 * size * np.sin(v @ W.T + rng.uniform(0.0, 2.0 * np.pi, 2))
    theta = 1.2 * (v[:, 0] - lo[0]) / (hi[0] - lo[0])
    bend = np.c_[v[:, 0] * np.cos(theta) - v[:, 1] * np.sin(theta),
                 v[:, 0] * np.sin(theta) + v[:, 1] * np.cos(theta)]
    similar = 1.3 * v @ ref._rot2(2.5).T + rng.normal(size=2)
    matrices = {nu: (binding.vertex_matrices(nu), binding.face_matrices(nu)) for nu in NUS}
    return binding, np.stack([smooth, bend, similar]), matrices


@pytest.mark.parametrize("name", POLYGON_NAMES)
def test_reference_2d_rest_pose_and_similarity_invariance(name):
    """The 2D reference: rest pose, a similarity of the cage, and binding in a similar frame.

    In 2D the Kelvin kernel's -log|r| makes K_k of the scaled scene s R (K_k - (a - b) log(s)
    L_k I) R^T, so scaling the scene adds -(a - b) log(s) s R sum_k L_k tau_k: zero only when
    the tractions are balanced. Without force balance only rigid motions are checked.
    """
    binding, frames, matrices = _scene_2d(name)
    v, p = binding.cage_points, binding.points
    size = binding.cage.size
    R_g, s_g, t_g = ref.umeyama_2d(v, frames[-1])
    R, t = ref._rot2(-1.1), np.array([2.0, -3.0])
    moved = {s: somigliana_coordinates_2d(s * v @ R.T + t, s * p @ R.T + t) for s in (1.0, 0.6)}
    caches = {key: {} for key in ("rest", "similar", "frame", 1.0, 0.6)}
    for fr, rb in FACE_OPTIONS:
        for blend, bulge, bulge_type, fb, nu in FRAME_OPTIONS[::3]:
            kw = _options(fr, rb, blend, bulge, bulge_type, fb, nu)
            x0 = ref.reference_deform_2d(binding, v, matrices=matrices[nu],
                                         cache=caches["rest"], **kw)
            assert_allclose(x0, p, atol=tol.FLOAT64_EVAL * size, err_msg=str(kw))
            x1 = ref.reference_deform_2d(binding, frames[-1], matrices=matrices[nu],
                                         cache=caches["similar"], **kw)
            assert_allclose(x1, s_g * p @ R_g.T + t_g, atol=tol.FLOAT64_EVAL * size,
                            err_msg=str(kw))
            s = 0.6 if fb else 1.0
            x2 = ref.reference_deform_2d(binding, frames[0], matrices=matrices[nu],
                                         cache=caches["frame"], **kw)
            x3 = ref.reference_deform_2d(moved[s], s * frames[0] @ R.T + t, cache=caches[s],
                                         **kw)
            assert_allclose(x3, s * x2 @ R.T + t, atol=tol.FLOAT64_EVAL * size,
                            err_msg=str(kw))


def test_2d_scaling_without_force_balance_is_not_invariant():
    """The counterpart of the note above (a property of the 2D kernel, not of either code):
    without force balance a scaled scene is off by the log(s) term, visibly."""
    binding, frames, _ = _scene_2d("l_shape")
    R, s, t = ref._rot2(-1.1), 0.6, np.array([2.0, -3.0])
    moved = somigliana_coordinates_2d(s * binding.cage_points @ R.T + t,
                                      s * binding.points @ R.T + t)
    kw = {"bulge": 1.5, "blend": 1.0, "force_balance": False, "poisson_ratio": 0.3}
    x = deform(binding, frames[0], dtype=np.float64, **kw)
    y = deform(moved, s * frames[0] @ R.T + t, dtype=np.float64, **kw)
    assert np.abs(y - (s * x @ R.T + t)).max() > tol.VISIBLE_EFFECT * moved.cage.size


@pytest.mark.parametrize("name", POLYGON_NAMES)
def test_deform_2d_matches_the_independent_reference(name):
    """deform(float64) on the three 2D frames against the 2D reference, every distinct
    combination of the seven options."""
    worst, failures = _mismatches(*_scene_2d(name), DISTINCT_OPTIONS, ref.reference_deform_2d,
                                  FRAME_NAMES_2D)
    assert not failures, f"{len(failures)} mismatches, e.g. " + "; ".join(failures[:5])
    assert worst <= tol.DEFORM_INDEPENDENT
