"""Several cages per mesh (issue "Several cages per mesh", items 1, 2, 4 and 5): named
bindings (SomiglianaNamedBindingAPI:<name>, properties somigliana:<name>:*) beside the
unnamed one, blended per point by their weight primvars (docs/theory.md, "Several
bindings"), through the command line and the API; a named binding's cage may itself ride on
a cage; check warns where the weights of a prim's bindings add up to zero."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import tolerances as tol
from cages import icosphere
from helpers import one_error_line
from numpy.testing import assert_allclose
from pxr import Sdf, Usd, UsdGeom, Vt

import usd_somigliana.usd as su
from usd_somigliana import deform, demo

FACE = "/World/FaceCage"
FRAMES = "1:5"
WEIGHT = "faceWeight"


def _face_pose(v: np.ndarray, centre: np.ndarray, t: float) -> np.ndarray:
    """The face cage at phase t: a turn about z and a lift, growing with t."""
    a = 0.6 * t
    c, s = np.cos(a), np.sin(a)
    w = v - centre
    return centre + np.c_[c * w[:, 0] - s * w[:, 1], s * w[:, 0] + c * w[:, 1], w[:, 2]] \
        + [0.0, 0.0, 0.2 * t]


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> dict:
    """The demo limb in its cage, a finer icosphere cage around its upper half (320 faces,
    animated on its own) and a smooth weight primvar that rises from 0 to 1 along the
    limb inside it; the limb bound to the body cage (unnamed) and to the face cage
    (binding ``face``), both through the command line."""
    folder = tmp_path_factory.mktemp("named")
    path = demo.write_demo_scene(folder / "scene.usda", n_around=12, n_rows=10, n_rings=4,
                                 frames=5)
    stage = Usd.Stage.Open(str(path))
    limb = UsdGeom.Mesh(stage.GetPrimAtPath(demo.LIMB_PATH))
    x = np.asarray(limb.GetPointsAttr().Get(), dtype=np.float64)
    lo, hi = x.min(axis=0), x.max(axis=0)
    axis = int(np.argmax(hi - lo))
    centre = 0.5 * (lo + hi)
    centre[axis] = lo[axis] + 0.75 * (hi[axis] - lo[axis])
    radius = 0.45 * float(np.ptp(x[:, axis]))
    v, f = icosphere(2)
    v = centre + radius * v
    face = UsdGeom.Mesh.Define(stage, FACE)
    face.CreateFaceVertexCountsAttr([3] * len(f))
    face.CreateFaceVertexIndicesAttr(f.reshape(-1).tolist())
    points = face.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(v.astype(np.float32)))
    for k in range(1, 6):
        points.Set(Vt.Vec3fArray.FromNumpy(_face_pose(v, centre, (k - 1) / 4)
                                           .astype(np.float32)), k)
    r = np.linalg.norm(x - centre, axis=1) / radius
    weight = np.clip(1.0 - r, 0.0, 1.0) ** 2               # smooth, 0 outside the face cage
    primvar = UsdGeom.PrimvarsAPI(limb.GetPrim()).CreatePrimvar(
        WEIGHT, Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.vertex)
    primvar.Set(Vt.FloatArray.FromNumpy(weight.astype(np.float32)))
    stage.GetRootLayer().Save()
    return {"folder": folder, "scene": path, "weight": weight, "x": x}


@pytest.fixture(scope="module")
def bound(scene, run_cli_module) -> Path:
    folder = scene["folder"]
    body = folder / "body.usdc"
    result = run_cli_module("bind", scene["scene"], "--cage", demo.CAGE_PATH, "--meshes",
                            demo.LIMB_PATH, "--tolerance", "0", "-o", body)
    assert result.returncode == 0, result.stderr
    both = folder / "both.usdc"
    result = run_cli_module("bind", body, "--cage", FACE, "--meshes", demo.LIMB_PATH,
                            "--name", "face", "--weightPrimvar", f"primvars:{WEIGHT}",
                            "--tolerance", "0", "-o", both)
    assert result.returncode == 0, result.stderr
    return both


@pytest.fixture(scope="module")
def run_cli_module():
    from helpers import run_cli

    return run_cli


def _points(path: Path, prim: str, frame: float) -> np.ndarray:
    stage = Usd.Stage.Open(str(path))
    value = UsdGeom.PointBased(stage.GetPrimAtPath(prim)).GetPointsAttr().Get(frame)
    return np.asarray(value, dtype=np.float64)


def test_a_prim_holds_its_bindings_side_by_side(bound):
    stage = Usd.Stage.Open(str(bound))
    prim = stage.GetPrimAtPath(demo.LIMB_PATH)
    assert set(prim.GetAppliedSchemas()) == {su.SCHEMA_NAME, f"{su.NAMED_SCHEMA_NAME}:face"}
    assert su.binding_names(prim) == [None, "face"]
    assert prim.GetRelationship("somigliana:face:cage").GetTargets() == [Sdf.Path(FACE)]
    assert prim.GetRelationship("somigliana:cage").GetTargets() == [Sdf.Path(demo.CAGE_PATH)]
    assert prim.GetAttribute("somigliana:face:weightPrimvar").Get() == WEIGHT
    assert not prim.GetAttribute("somigliana:weightPrimvar").Get()
    body, info = su.read_binding(prim)
    face, face_info = su.read_binding(prim, name="face")
    assert (info.name, face_info.name) == (None, "face")
    assert face_info.cage_path == Sdf.Path(FACE) and len(face.cage.faces) == 320
    assert body.cage.n_faces != face.cage.n_faces
    assert su.binding_status(prim) == [] and su.binding_status(prim, "face") == []
    assert [p.GetPath() for p in su.bound_prims(stage, name="face")] == \
        [Sdf.Path(demo.LIMB_PATH)]
    assert su.bound_prims(stage, name="hand") == []
    # the check of cages sees the named binding's cage too
    assert [p.GetPath() for p in su.named_cages(stage)] == sorted(
        [Sdf.Path(demo.CAGE_PATH), Sdf.Path(FACE)])
    with pytest.raises(ValueError, match=r"\[binding hand\].*SomiglianaNamedBindingAPI:hand"):
        su.read_binding(prim, name="hand")


def test_the_blend_equals_the_weighted_blend_of_the_two_single_cage_bakes(scene, bound,
                                                                          run_cli_module):
    folder, weight = scene["folder"], scene["weight"]
    out = folder / "both.deformed.usdc"
    result = run_cli_module("deform", bound, "--frames", FRAMES, "-o", out)
    assert result.returncode == 0, result.stderr
    # the two single-cage bakes: the body binding alone, and the face cage as the limb's
    # only (unnamed) binding with the same weight primvar (a mask when alone)
    body_bake = folder / "body.deformed.usdc"
    assert run_cli_module("deform", folder / "body.usdc", "--frames", FRAMES, "-o",
                          body_bake).returncode == 0
    face_only = folder / "face.usdc"
    assert run_cli_module("bind", scene["scene"], "--cage", FACE, "--meshes",
                          demo.LIMB_PATH, "--weightPrimvar", WEIGHT, "--tolerance", "0",
                          "-o", face_only).returncode == 0
    face_bake = folder / "face.deformed.usdc"
    assert run_cli_module("deform", face_only, "--frames", FRAMES, "-o",
                          face_bake).returncode == 0
    x = scene["x"]
    size = float(np.ptp(x, axis=0).max())
    share = (1.0 / (1.0 + weight))[:, None]      # the weights 1 and w add up to 1 + w > 1
    moved = 0.0
    for frame in range(1, 6):
        body = _points(body_bake, demo.LIMB_PATH, frame)
        face = _points(face_bake, demo.LIMB_PATH, frame)   # x + w (F - x)
        expected = x + ((body - x) + (face - x)) * share
        got = _points(out, demo.LIMB_PATH, frame)
        assert_allclose(got, expected, rtol=0, atol=2 * tol.FLOAT32_EVAL * size)
        moved = max(moved, float(np.abs(got - body).max()))
    assert moved > 0.02 * size                  # the face cage pulled the points it weighs


def test_points_no_binding_weighs_keep_their_input_and_check_warns(scene, bound,
                                                                    run_cli_module):
    folder = scene["folder"]
    # give the body binding the face weights' complement: where the face weight is 0 the
    # sum is 1, where it is 1 the sum is 1 ... and zero nowhere; then zero it on a point
    stage = Usd.Stage.Open(str(bound))
    layer = Sdf.Layer.CreateNew(str(folder / "zero.usda"))
    layer.subLayerPaths.append(str(bound))
    stage = Usd.Stage.Open(layer)
    prim = stage.GetPrimAtPath(demo.LIMB_PATH)
    n = len(scene["x"])
    body_w = np.ones(n)
    face_w = scene["weight"].copy()
    body_w[:3] = 0.0
    face_w[:3] = 0.0
    for name, values in (("bodyWeight", body_w), (WEIGHT, face_w)):
        UsdGeom.PrimvarsAPI(prim).CreatePrimvar(
            name, Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.vertex).Set(
            Vt.FloatArray.FromNumpy(values.astype(np.float32)))
    prim.GetAttribute("somigliana:weightPrimvar").Set("bodyWeight")
    layer.Save()
    result = run_cli_module("check", folder / "zero.usda")
    assert "BlendWeightsZero" in result.stdout + result.stderr
    assert "3 points" in result.stdout + result.stderr
    out = folder / "zero.deformed.usdc"
    assert run_cli_module("deform", folder / "zero.usda", "--frames", "3", "-o",
                          out).returncode == 0
    got = _points(out, demo.LIMB_PATH, 3)
    own = _points(folder / "zero.usda", demo.LIMB_PATH, 3)
    assert_allclose(got[:3], own[:3], rtol=0, atol=0)
    assert np.abs(got[3:] - own[3:]).max() > 0


def test_info_lists_every_binding_and_inspect_shows_one(scene, bound, run_cli_module):
    result = run_cli_module("info", bound)
    assert result.returncode == 0, result.stderr
    assert "1 bound prim" in result.stdout and "2 bindings" in result.stdout
    assert f"{demo.LIMB_PATH}\n  cage         {demo.CAGE_PATH}" in result.stdout
    assert f"{demo.LIMB_PATH} [binding face]\n  cage         {FACE}" in result.stdout
    js = run_cli_module("info", bound, "--json")
    import json

    names = [b["name"] for b in json.loads(js.stdout)["boundPrims"]]
    assert names == [None, "face"]
    out = scene["folder"] / "inspect.usda"
    result = run_cli_module("inspect", bound, "--prim", demo.LIMB_PATH, "--binding", "face",
                            "--face-influence", "300", "-o", out)
    assert result.returncode == 0, result.stderr
    result = run_cli_module("inspect", bound, "--prim", demo.LIMB_PATH,
                            "--face-influence", "300", "-o", out)
    assert result.returncode == 1 and "triangle index" in result.stderr   # body: fewer faces


def test_a_named_binding_is_replaced_not_added_and_bad_names_are_refused(scene, bound,
                                                                        run_cli_module):
    folder = scene["folder"]
    again = folder / "again.usda"
    result = run_cli_module("bind", bound, "--cage", FACE, "--meshes", demo.LIMB_PATH,
                            "--name", "face", "--coordinates", "green", "-o", again)
    assert result.returncode == 0, result.stderr
    stage = Usd.Stage.Open(str(again))
    prim = stage.GetPrimAtPath(demo.LIMB_PATH)
    assert su.binding_names(prim) == [None, "face"]
    assert su.read_binding_info(prim, "face").coordinates == "green"
    assert su.read_binding_info(prim).coordinates == "somigliana"
    for bad in ("cage", "2face", "a:b"):
        result = run_cli_module("bind", bound, "--cage", FACE, "--meshes", demo.LIMB_PATH,
                                "--name", bad, "-o", folder / "bad.usda")
        assert result.returncode == 2, result.stderr
        assert "--name" in result.stderr
    assert not (folder / "bad.usda").exists()


def test_a_named_binding_out_of_range_is_reported_with_its_name(scene, bound,
                                                                 run_cli_module):
    folder = scene["folder"]
    layer = Sdf.Layer.CreateNew(str(folder / "range.usda"))
    layer.subLayerPaths.append(str(bound))
    stage = Usd.Stage.Open(layer)
    stage.GetPrimAtPath(demo.LIMB_PATH).GetAttribute("somigliana:face:envelope").Set(1.5)
    layer.Save()
    result = run_cli_module("check", folder / "range.usda")
    assert result.returncode != 0
    assert "somigliana:face:envelope" in result.stdout + result.stderr
    result = run_cli_module("deform", folder / "range.usda", "--frames", "1", "-o",
                            folder / "range.out.usda")
    assert result.returncode == 1
    one_error_line(result, r"somigliana:face:envelope")
    assert not (folder / "range.out.usda").exists()


def test_a_named_binding_whose_cage_rides_on_the_body_cage(scene, run_cli_module):
    """The face cage bound to the body cage; the limb bound to both: one bake evaluates the
    face cage first and blends the limb's bindings over its baked points."""
    folder = scene["folder"]
    chain = folder / "chain.usdc"
    su.bind_file(scene["scene"], folder / "facecage.usdc", demo.CAGE_PATH, [FACE],
                 tolerance=None, outside="extend")
    su.bind_file(folder / "facecage.usdc", folder / "chain1.usdc", demo.CAGE_PATH,
                 [demo.LIMB_PATH], tolerance=None)
    su.bind_file(folder / "chain1.usdc", chain, FACE, [demo.LIMB_PATH], tolerance=None,
                 name="face", weight_primvar=WEIGHT)
    out = folder / "chain.deformed.usdc"
    report = su.deform_file(chain, out, FRAMES)
    assert set(report.prims) == {Sdf.Path(FACE), Sdf.Path(demo.LIMB_PATH)}
    stage = Usd.Stage.Open(str(chain))
    prim = stage.GetPrimAtPath(demo.LIMB_PATH)
    body, _ = su.read_binding(prim)
    face, _ = su.read_binding(prim, name="face")
    cage_prim = stage.GetPrimAtPath(demo.CAGE_PATH)
    x, w = scene["x"], scene["weight"]
    size = float(np.ptp(x, axis=0).max())
    for frame in (1, 3, 5):
        cage = su.world_points(cage_prim, frame)
        face_cage = _points(out, FACE, frame)                  # the face cage's own bake
        expected = x + ((deform(body, cage) - x)
                        + w[:, None] * (deform(face, face_cage) - x)) / (1.0 + w)[:, None]
        assert_allclose(_points(out, demo.LIMB_PATH, frame), expected, rtol=0,
                        atol=4 * tol.FLOAT32_EVAL * size)
    # a cycle through a named binding is refused, naming its prims, with nothing written
    su.bind_file(chain, folder / "cycle.usdc", demo.LIMB_PATH, [demo.CAGE_PATH],
                 tolerance=None, name="back", outside="extend")
    result = run_cli_module("deform", folder / "cycle.usdc", "--frames", "1", "-o",
                            folder / "cycle.out.usdc")
    assert result.returncode == 1 and "the cages form a cycle" in result.stderr
    assert demo.LIMB_PATH in result.stderr and demo.CAGE_PATH in result.stderr
    assert not (folder / "cycle.out.usdc").exists()
