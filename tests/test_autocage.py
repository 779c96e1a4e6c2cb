"""Automatic cages: closed, outward, uncrossed, thick enough, every point inside at least the
margin from them, about the face count asked for, for closed, open and multi-piece input;
and the command line's cage binds with no point bound outside."""

from __future__ import annotations

import numpy as np
import pytest
import tolerances as tol
from cages import icosphere
from numpy.testing import assert_allclose
from pxr import Usd

import usd_somigliana as us
import usd_somigliana.usd as su
from usd_somigliana import demo
from usd_somigliana.binding.extension import closest_points
from usd_somigliana.geometry.cage_checks import cage_problems
from usd_somigliana.kernels.rows3d import winding_numbers

pytest.importorskip("skimage")
pytest.importorskip("fast_simplification")

#: The face count a cage may miss the one asked for by (the issue's figure).
FACE_SLACK = 0.15

#: A made cage's median point-to-cage distance over the hand-made cage's at the same face
#: count, at most (the issue's figure; measured 1.32-1.37 on the shared assets).
MEDIAN_OVER_HAND_MADE = 1.5

KINDS = [us.somigliana_coordinates, us.green_coordinates, us.mean_value_coordinates]


def _holds(v, f, points, margin):
    """Every point strictly inside the cage (winding number 1) and at least ``margin``
    (less the float64 round-off of the distances) from it."""
    assert not cage_problems(v, f)
    assert np.all(winding_numbers(v, f, points) > 0.5)
    near, _ = closest_points(points, v[f])
    assert np.linalg.norm(near - points, axis=1).min() >= margin * (1 - 1e-9)


def _sphere(center, radius, subdivisions=3):
    v, f = icosphere(subdivisions)
    return radius * v + center, f


@pytest.mark.parametrize("target", [80, 300])
def test_a_closed_mesh_gets_a_cage_that_holds_it(target):
    v, f = _sphere([0.0, 0.0, 0.0], 1.0)
    cv, cf = us.make_cage(v, f, target_faces=target, margin=0.05)
    assert abs(len(cf) - target) <= FACE_SLACK * target
    _holds(cv, cf, v, 0.05)


def test_an_open_mesh_and_two_pieces_get_cages_that_hold_them():
    v, f = _sphere([0.0, 0.0, 0.0], 1.0)
    upper = f[(v[f][:, :, 2] > 0).all(axis=1)]              # a dome: open along its rim
    cv, cf = us.make_cage(v, upper, target_faces=120)
    _holds(cv, cf, v[np.unique(upper)], 0.02)
    a, fa = _sphere([-2.0, 0.0, 0.0], 0.7, 2)
    b, fb = _sphere([2.0, 0.0, 0.0], 0.7, 2)
    points, faces = np.vstack([a, b]), np.vstack([fa, fb + len(a)])
    cv, cf = us.make_cage(points, faces, target_faces=200, margin=0.03)
    _holds(cv, cf, points, 0.03)


def test_progress_counts_up_to_its_total_and_a_bad_callback_is_refused():
    v, f = _sphere([0.0, 0.0, 0.0], 1.0, 2)
    seen = []
    us.make_cage(v, f, target_faces=80, progress=lambda done, total: seen.append((done, total)))
    assert seen and all(t == seen[0][1] for _, t in seen)
    assert [d for d, _ in seen] == sorted(d for d, _ in seen) and seen[-1][0] == seen[-1][1]
    with pytest.raises(us.ParameterError, match="progress"):
        us.make_cage(v, f, target_faces=80, progress="yes")


@pytest.mark.parametrize("kwargs, name", [({"target_faces": 5}, "target_faces"),
                                          ({"margin": -1.0}, "margin"),
                                          ({"resolution": 4}, "resolution")])
def test_bad_arguments_are_refused_naming_them(kwargs, name):
    v, f = _sphere([0.0, 0.0, 0.0], 1.0, 1)
    with pytest.raises(us.ParameterError) as err:
        us.make_cage(v, f, **kwargs)
    assert err.value.parameter == name
    with pytest.raises(us.ParameterError, match="points"):
        us.make_cage(np.zeros((3, 3)))


def test_the_command_lines_cage_binds_every_point_inside(small_demo_scene, run_cli, tmp_path):
    out = tmp_path / "caged.usda"
    result = run_cli("cage", small_demo_scene, "--meshes", demo.LIMB_PATH, "--faces", "100",
                     "-o", out)
    assert result.returncode == 0, result.stderr
    assert "/World/SomiglianaCage: a cage of" in result.stdout
    checked = run_cli("check", out, "--cage", "/World/SomiglianaCage")
    assert checked.returncode == 0, checked.stdout + checked.stderr
    bound = su.bind_file(out, tmp_path / "bind.usdc", "/World/SomiglianaCage",
                         [demo.LIMB_PATH], tolerance=None)
    assert not any("not strictly inside" in note for note in bound.notes)
    stage = Usd.Stage.Open(str(tmp_path / "bind.usdc"))
    binding, _ = su.read_binding(stage.GetPrimAtPath(demo.LIMB_PATH))
    assert binding.extension is None                       # no point outside or on it
    again = run_cli("cage", out, "--meshes", demo.LIMB_PATH, "-o", tmp_path / "x.usda")
    assert again.returncode == 1 and "exists already" in again.stderr


def test_a_real_mesh_gets_a_cage_near_its_hand_made_one_that_binds_with_every_kind(hugging):
    """Each shared asset (points only, skips without ../shared): a cage of its hand-made
    cage's face count holds every point, its median distance is within
    MEDIAN_OVER_HAND_MADE of the hand-made cage's, and the three kinds bind a sample of the
    points with none bound by extension, reproduce them at rest and stay finite bent."""
    _, hv, hf, mv = hugging
    cv, cf = us.make_cage(mv, target_faces=len(hf))
    assert abs(len(cf) - len(hf)) <= FACE_SLACK * len(hf)
    extent = float(np.ptp(mv, axis=0).max())
    _holds(cv, cf, mv, 0.01 * extent)

    def median(v, f):
        near, _ = closest_points(mv, v[f])
        return float(np.median(np.linalg.norm(near - mv, axis=1)))

    assert median(cv, cf) <= MEDIAN_OVER_HAND_MADE * median(hv, hf)
    pick = mv[np.random.default_rng(0).choice(len(mv), 1500, replace=False)]
    bent = cv.copy()
    bent[:, 0] += 0.2 * (cv[:, 2] - cv[:, 2].min()) ** 2 / extent
    for compute in KINDS:
        b = compute(cv, cf, pick)
        assert b.extension is None, compute.__name__
        assert_allclose(us.deform(b, cv), pick, rtol=0, atol=tol.FLOAT64_EVAL * extent)
        assert np.isfinite(us.deform(b, bent)).all()
