"""Binding read/write on USD stages: round trips, layers, validation and a golden file."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import tolerances as tol
from cages import cube
from numpy.testing import assert_allclose, assert_array_equal
from pxr import Gf, Sdf, Usd, UsdGeom, Vt

import usd_somigliana
import usd_somigliana.usd as su
from usd_somigliana import green_coordinates, mean_value_coordinates, somigliana_coordinates

BASELINES = Path(__file__).parent / "baselines"
IMPORT_ROOT = str(Path(usd_somigliana.__file__).resolve().parents[1])
COMPUTE = {"somigliana": somigliana_coordinates, "green": green_coordinates,
           "meanValue": mean_value_coordinates}


# --- scenes -----------------------------------------------------------------------------

def _mesh(stage, path, points, faces=None, counts=None):
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(np.asarray(points, np.float32)))
    if faces is not None:
        faces = np.asarray(faces)
        if counts is None:
            counts = [faces.shape[1]] * len(faces)
        mesh.GetFaceVertexCountsAttr().Set(list(counts))
        mesh.GetFaceVertexIndicesAttr().Set(faces.ravel().tolist())
    return mesh


def cube_scene(body_points=((0.1, 0.2, -0.3), (-0.5, 0.4, 0.25), (0.0, 0.0, 0.0)),
               animate=True):
    """/World/Cage: a cube [-1, 1]^3 (triangles), translated, rotated and scaled over time
    1..10 when ``animate``; /World/Body: a Mesh of points inside it, with its own transform
    (a parent Xform /World/Rig moved along with the cage at time 10)."""
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.Xform.Define(stage, "/World")
    v, f = cube(2.0)
    cage = _mesh(stage, "/World/Cage", v - 1.0, f)
    if animate:
        cage.AddTranslateOp().Set(Gf.Vec3d(0, 0, 0), 1)
        cage.GetPrim().GetAttribute("xformOp:translate").Set(Gf.Vec3d(3, -1, 0.5), 10)
        rot = cage.AddRotateXYZOp()
        rot.Set(Gf.Vec3f(0, 0, 0), 1)
        rot.Set(Gf.Vec3f(10, 25, -40), 10)
        scale = cage.AddScaleOp()
        scale.Set(Gf.Vec3f(1, 1, 1), 1)
        scale.Set(Gf.Vec3f(1.5, 0.8, 1.2), 10)
    rig = UsdGeom.Xform.Define(stage, "/World/Rig")
    body = UsdGeom.Mesh.Define(stage, "/World/Rig/Body")
    body.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(np.asarray(body_points, np.float32)))
    if animate:
        # The body follows the cage: same transform at time 10, via parent and own ops.
        for op, rest, pose in ((rig.AddTranslateOp(), Gf.Vec3d(0, 0, 0), Gf.Vec3d(3, -1, 0.5)),
                               (body.AddRotateXYZOp(), Gf.Vec3f(0, 0, 0), Gf.Vec3f(10, 25, -40)),
                               (body.AddScaleOp(), Gf.Vec3f(1, 1, 1), Gf.Vec3f(1.5, 0.8, 1.2))):
            op.Set(rest, 1)
            op.Set(pose, 10)
    return stage


def _gf_world(prim, points, time):
    """World points through Gf (independent of the library's numpy transform)."""
    m = UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(time)
    return np.array([list(m.Transform(Gf.Vec3d(*map(float, p)))) for p in points])


def _float32_close(got, want):
    # Stored float32: a float64 value x comes back within |x| 2^-24.
    assert_allclose(got, want, rtol=tol.FLOAT32_STORAGE, atol=0.0)


# --- round trips ------------------------------------------------------------------------

@pytest.mark.parametrize("kind", ["somigliana", "green", "meanValue"])
def test_round_trip_matches_numpy_coordinates_in_world_space(kind):
    stage = cube_scene()
    t = Usd.TimeCode(10)
    result = su.bind(stage, "/World/Cage", ["/World/Rig/Body"], time=10, coordinates=kind)
    body = stage.GetPrimAtPath("/World/Rig/Body")
    cage = stage.GetPrimAtPath("/World/Cage")

    # Reference: the numpy function on world-space points computed through Gf.
    v, f = cube(2.0)
    cage_world = _gf_world(cage, v - 1.0, t)
    body_world = _gf_world(body, np.asarray(UsdGeom.Mesh(body).GetPointsAttr().Get()), t)
    ref = COMPUTE[kind](cage_world, f, body_world)

    binding, info = su.read_binding(body)
    assert binding.kind == kind == info.coordinates
    assert isinstance(binding, type(ref))
    assert_allclose(binding.cage_points, cage_world,
                    atol=tol.FLOAT32_STORAGE * np.abs(cage_world).max())
    assert_allclose(binding.points, body_world,
                    atol=tol.FLOAT32_STORAGE * np.abs(body_world).max())
    np.testing.assert_array_equal(binding.cage_faces, f)
    if kind == "somigliana":
        _float32_close(binding.vertex_data, ref.vertex_data)
        _float32_close(binding.face_data, ref.face_data)
        assert binding.data.dtype == np.float64
    else:
        _float32_close(binding.vertex_weights, ref.vertex_weights)
        if kind == "green":
            _float32_close(binding.face_weights, ref.face_weights)
    # bind() returns the float64 binding it stored.
    returned = result[Sdf.Path("/World/Rig/Body")]
    assert_allclose(returned.points, body_world, rtol=tol.FLOAT64_EVAL)

    assert info.bind_time == t
    assert info.cage_path == Sdf.Path("/World/Cage")
    assert info.cage_face_count == 12
    assert info.cage_topology_hash == su.topology_hash(f)
    assert_allclose(info.cage_bind_transform,
                    np.array(UsdGeom.Xformable(cage).ComputeLocalToWorldTransform(t)))
    assert_allclose(info.geom_bind_transform,
                    np.array(UsdGeom.Xformable(body).ComputeLocalToWorldTransform(t)))
    assert su.binding_status(body) == []


def test_mean_value_binding_reproduces_the_rest_points():
    # A real property of what was stored: sum_i w_i v_i = x with the stored float32 weights.
    stage = cube_scene()
    su.bind(stage, "/World/Cage", "/World/Rig/Body", time=10, coordinates="meanValue")
    binding, info = su.read_binding(stage.GetPrimAtPath("/World/Rig/Body"))
    assert_allclose(binding.vertex_weights.sum(axis=1), 1.0, atol=tol.FLOAT32_EVAL)
    assert_allclose(binding.vertex_weights @ info.cage_rest_points, info.rest_points,
                    atol=tol.FLOAT32_EVAL * binding.cage.size)


def test_bind_time_selects_the_cage_pose():
    stage = cube_scene()
    body = stage.GetPrimAtPath("/World/Rig/Body")
    su.bind(stage, "/World/Cage", body.GetPath(), time=1, coordinates="meanValue")
    _, at1 = su.read_binding(body)
    su.bind(stage, "/World/Cage", body.GetPath(), time=10, coordinates="meanValue")
    _, at10 = su.read_binding(body)
    v, _ = cube(2.0)
    assert_allclose(at1.cage_rest_points, v - 1.0, atol=tol.FLOAT64_EVAL)
    assert np.abs(at10.cage_rest_points - at1.cage_rest_points).max() > 1.0
    assert at1.bind_time == Usd.TimeCode(1)


def test_default_time_is_stored_as_nan_and_read_back_as_default():
    stage = cube_scene(animate=False)
    su.bind(stage, "/World/Cage", "/World/Rig/Body", coordinates="green")
    body = stage.GetPrimAtPath("/World/Rig/Body")
    assert np.isnan(body.GetAttribute("somigliana:bindTime").Get())
    _, info = su.read_binding(body)
    assert info.bind_time.IsDefault()


def test_several_meshes_and_progress_over_all_points():
    rng = np.random.default_rng(0)
    stage = cube_scene(animate=False)
    pts = rng.uniform(-0.9, 0.9, size=(50, 3))
    UsdGeom.Points.Define(stage, "/World/Spray").GetPointsAttr().Set(
        Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)))
    calls = []
    out = su.bind(stage, "/World/Cage", ["/World/Rig/Body", "/World/Spray"],
                  coordinates="meanValue", chunk_size=16,
                  progress=lambda done, total: calls.append((done, total)))
    assert list(out) == [Sdf.Path("/World/Rig/Body"), Sdf.Path("/World/Spray")]
    assert calls[-1] == (53, 53)
    assert all(total == 53 for _, total in calls)
    assert [d for d, _ in calls] == sorted(d for d, _ in calls)
    assert su.bound_prims(stage) == [stage.GetPrimAtPath("/World/Rig/Body"),
                                     stage.GetPrimAtPath("/World/Spray")]
    binding, _ = su.read_binding(stage.GetPrimAtPath("/World/Spray"))
    assert binding.vertex_weights.shape == (50, 8)


# --- cage orientation -------------------------------------------------------------------

def test_left_handed_cage_is_read_with_reversed_winding():
    stage = cube_scene(animate=False)
    _, f = cube(2.0)
    cage = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Cage"))
    cage.GetFaceVertexIndicesAttr().Set(f[:, ::-1].ravel().tolist())
    # Inward as a right-handed mesh, so refused ...
    with pytest.raises(ValueError, match="/World/Cage.*inward"):
        su.bind(stage, "/World/Cage", "/World/Rig/Body", coordinates="meanValue")
    # ... and outward once declared left-handed.
    cage.GetOrientationAttr().Set(UsdGeom.Tokens.leftHanded)
    su.bind(stage, "/World/Cage", "/World/Rig/Body", coordinates="meanValue")
    _, info = su.read_binding(stage.GetPrimAtPath("/World/Rig/Body"))
    np.testing.assert_array_equal(info.cage_faces, f)
    assert info.cage_topology_hash == su.topology_hash(f)


def test_mirroring_cage_transform_keeps_the_cage_outward():
    stage = cube_scene(animate=False)
    cage = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Cage"))
    cage.AddScaleOp().Set(Gf.Vec3f(-1, 1, 1))
    su.bind(stage, "/World/Cage", "/World/Rig/Body", coordinates="green")
    binding, info = su.read_binding(stage.GetPrimAtPath("/World/Rig/Body"))
    _, f = cube(2.0)
    np.testing.assert_array_equal(info.cage_faces, f[:, ::-1])
    assert binding.cage.volume > 0


# --- layers -----------------------------------------------------------------------------

def test_bind_into_a_sublayer_writes_overs_and_leaves_the_root_alone():
    stage = cube_scene()
    root = stage.GetRootLayer()
    bind_layer = Sdf.Layer.CreateAnonymous("bind.usda")
    root.subLayerPaths.append(bind_layer.identifier)
    before = root.ExportToString()
    su.bind(stage, "/World/Cage", "/World/Rig/Body", time=10, coordinates="meanValue",
            layer=bind_layer)
    assert root.ExportToString() == before
    for path in ("/World", "/World/Rig", "/World/Rig/Body"):
        spec = bind_layer.GetPrimAtPath(path)
        assert spec.specifier == Sdf.SpecifierOver, path
        assert spec.typeName == "", path
    assert bind_layer.GetPrimAtPath("/World/Cage") is None
    body = stage.GetPrimAtPath("/World/Rig/Body")
    assert body.HasAPI(su.SCHEMA_NAME)
    assert su.binding_status(body) == []


def test_bind_defaults_to_the_edit_target():
    stage = cube_scene(animate=False)
    stage.SetEditTarget(stage.GetSessionLayer())
    su.bind(stage, "/World/Cage", "/World/Rig/Body", coordinates="meanValue")
    assert stage.GetSessionLayer().GetAttributeAtPath(
        "/World/Rig/Body.somigliana:vertexCoordinates") is not None
    assert stage.GetRootLayer().GetAttributeAtPath(
        "/World/Rig/Body.somigliana:vertexCoordinates") is None


def test_bind_refuses_a_layer_that_a_stronger_binding_would_hide():
    stage = cube_scene(animate=False)
    su.bind(stage, "/World/Cage", "/World/Rig/Body", coordinates="meanValue")
    weaker = Sdf.Layer.CreateAnonymous("weak.usda")
    stage.GetRootLayer().subLayerPaths.append(weaker.identifier)
    with pytest.raises(ValueError, match="stronger layer"):
        su.bind(stage, "/World/Cage", "/World/Rig/Body", coordinates="green", layer=weaker)


def test_bind_into_a_layer_outside_the_stage():
    stage = cube_scene(animate=False)
    out = Sdf.Layer.CreateAnonymous("out.usda")
    su.bind(stage, "/World/Cage", "/World/Rig/Body", coordinates="meanValue", layer=out)
    assert not stage.GetPrimAtPath("/World/Rig/Body").HasAPI(su.SCHEMA_NAME)
    composed = Usd.Stage.CreateInMemory()
    composed.GetRootLayer().subLayerPaths = [out.identifier, stage.GetRootLayer().identifier]
    assert su.binding_status(composed.GetPrimAtPath("/World/Rig/Body")) == []


# --- parameters -------------------------------------------------------------------------

def test_every_evaluation_parameter_is_authored():
    stage = cube_scene(animate=False)
    su.bind(stage, "/World/Cage", "/World/Rig/Body", coordinates="somigliana",
            poisson_ratio=0.45, bulge=0.5, blend=0.25)
    body = stage.GetPrimAtPath("/World/Rig/Body")
    for name in su.PARAMETER_FALLBACKS:
        assert body.GetAttribute(name).HasAuthoredValue(), name
    p = su.read_parameters(body)
    assert (p.poisson_ratio, p.bulge, p.blend) == pytest.approx((0.45, 0.5, 0.25), rel=1e-7)
    assert (p.bulge_type, p.force_balance, p.face_rotation, p.rotation_blend, p.envelope,
            p.weight_primvar, p.mode) == ("solidAngle", True, "polar", "log", 1.0, "",
                                          "replace")


def test_rebind_keeps_animated_parameters_unless_given():
    stage = cube_scene(animate=False)
    body = stage.GetPrimAtPath("/World/Rig/Body")
    su.bind(stage, "/World/Cage", body.GetPath(), coordinates="somigliana")
    nu = body.GetAttribute("somigliana:poissonRatio")
    nu.Set(0.1, 1)
    nu.Set(0.4, 11)
    su.bind(stage, "/World/Cage", body.GetPath(), coordinates="somigliana")
    _, info = su.read_binding(body)
    assert info.parameters(6).poisson_ratio == pytest.approx(0.25, rel=1e-6)
    su.bind(stage, "/World/Cage", body.GetPath(), coordinates="somigliana", poisson_ratio=0.2)
    assert nu.GetTimeSamples() == []
    assert info.parameters(6).poisson_ratio == pytest.approx(0.2, rel=1e-7)


def test_out_of_range_parameter_is_reported_with_its_attribute_and_time():
    stage = cube_scene(animate=False)
    body = stage.GetPrimAtPath("/World/Rig/Body")
    su.bind(stage, "/World/Cage", body.GetPath(), coordinates="somigliana")
    body.GetAttribute("somigliana:blend").Set(1.5, 4)
    body.GetAttribute("somigliana:mode").Set("multiply")
    _, info = su.read_binding(body)   # the bind data are fine
    with pytest.raises(ValueError, match=r"/World/Rig/Body.somigliana:blend at time 4"):
        info.parameters(4)
    problems = su.binding_status(body)
    assert any("somigliana:blend at time 4" in p for p in problems)
    assert any("somigliana:mode" in p and "multiply" in p for p in problems)


def test_weight_primvar_is_read_and_checked():
    stage = cube_scene(animate=False)
    body = stage.GetPrimAtPath("/World/Rig/Body")
    su.bind(stage, "/World/Cage", body.GetPath(), coordinates="meanValue")
    body.GetAttribute("somigliana:weightPrimvar").Set("mask")
    assert any("primvars:mask" in p for p in su.binding_status(body))
    primvar = UsdGeom.PrimvarsAPI(body).CreatePrimvar("mask", Sdf.ValueTypeNames.FloatArray,
                                                      UsdGeom.Tokens.vertex)
    primvar.Set([0.0, 0.5, 1.0])
    assert su.binding_status(body) == []
    _, info = su.read_binding(body)
    assert_allclose(info.weights(), [0.0, 0.5, 1.0])
    primvar.Set([0.0, 0.5, 2.0])
    with pytest.raises(ValueError, match="outside \\[0, 1\\]"):
        info.weights()


# --- bad input --------------------------------------------------------------------------

def _unchanged(stage):
    return stage.GetRootLayer().ExportToString()


@pytest.mark.parametrize("edit, args, match", [
    (None, ("/World/Nope", "/World/Rig/Body"), "cage /World/Nope does not exist"),
    (None, ("/World/Rig", "/World/Rig/Body"), "cage /World/Rig is not a Mesh"),
    (None, ("/World/Cage", "/World/Ghost"), "mesh /World/Ghost does not exist"),
    (None, ("/World/Cage", "/World/Rig"), "cannot be applied to /World/Rig.*PointBased"),
    (None, ("/World/Cage", ["/World/Rig/Body", "/World/Rig/Body"]), "/World/Rig/Body more"),
    (None, ("/World/Cage", "/World/Cage"), "the cage /World/Cage itself"),
    ("quads", ("/World/Cage", "/World/Rig/Body"),
     "cage /World/Cage face 5 cannot be triangulated: it repeats a vertex"),
    ("open", ("/World/Cage", "/World/Rig/Body"), "cage /World/Cage.*not closed"),
    ("outside", ("/World/Cage", "/World/Rig/Body"),
     (r"/World/Rig/Body \(bound to cage /World/Cage\): 1 of 3 points are not strictly "
      r"inside")),
])
def test_bad_input_raises_naming_the_prim_and_authors_nothing(edit, args, match):
    stage = cube_scene(animate=False)
    if edit == "quads":
        quads = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4],
                 [1, 5, 1, 3]]       # quads bind (fan-triangulated); a self-touching one not
        _mesh(stage, "/World/Cage", cube(2.0)[0] - 1.0, quads)
    elif edit == "open":
        _mesh(stage, "/World/Cage", cube(2.0)[0] - 1.0, cube(2.0)[1][:-1])
    elif edit == "outside":
        UsdGeom.Mesh(stage.GetPrimAtPath("/World/Rig/Body")).GetPointsAttr().Set(
            [(0, 0, 0), (0.5, 0.5, 0.5), (1.5, 0, 0)])
    before = _unchanged(stage)
    with pytest.raises(ValueError, match=match):
        su.bind(stage, *args, coordinates="meanValue", outside="error")
    assert _unchanged(stage) == before


@pytest.mark.parametrize("kwargs, match", [
    ({"coordinates": "harmonic"}, "coordinates must be one of"),
    ({"poisson_ratio": 0.5}, "poisson_ratio"),
    ({"bulge": -1.0}, "bulge"),
    ({"blend": 2.0}, "blend"),
    ({"time": float("nan")}, "time"),
    ({"chunk_size": 0}, "chunk_size"),
    ({"layer": "bind.usda"}, "layer"),
])
def test_bad_arguments_raise_naming_the_parameter(kwargs, match):
    stage = cube_scene(animate=False)
    with pytest.raises(ValueError, match=match):
        su.bind(stage, "/World/Cage", "/World/Rig/Body", **kwargs)


# --- status of stored bindings ----------------------------------------------------------

def _bound():
    stage = cube_scene(animate=False)
    su.bind(stage, "/World/Cage", "/World/Rig/Body", coordinates="green")
    return stage, stage.GetPrimAtPath("/World/Rig/Body"), stage.GetPrimAtPath("/World/Cage")


def _change_topology(stage, body, cage):
    f = cube(2.0)[1].copy()
    f[[0, 1]] = f[[1, 0]]       # same faces, different order
    UsdGeom.Mesh(cage).GetFaceVertexIndicesAttr().Set(f.ravel().tolist())


def _drop_faces(stage, body, cage):
    f = cube(2.0)[1][:10]
    UsdGeom.Mesh(cage).GetFaceVertexCountsAttr().Set([3] * 10)
    UsdGeom.Mesh(cage).GetFaceVertexIndicesAttr().Set(f.ravel().tolist())


def _add_cage_point(stage, body, cage):
    pts = list(UsdGeom.Mesh(cage).GetPointsAttr().Get()) + [Gf.Vec3f(0, 0, 0)]
    UsdGeom.Mesh(cage).GetPointsAttr().Set(pts)


def _add_body_point(stage, body, cage):
    pts = list(UsdGeom.Mesh(body).GetPointsAttr().Get()) + [Gf.Vec3f(0, 0, 0)]
    UsdGeom.Mesh(body).GetPointsAttr().Set(pts)


def _bad_shape(stage, body, cage):
    body.GetAttribute("somigliana:vertexCoordinatesShape").Set([3, 8, 2])


def _short_array(stage, body, cage):
    attr = body.GetAttribute("somigliana:faceCoordinates")
    attr.Set(Vt.FloatArray(list(attr.Get())[:-1]))


def _no_target(stage, body, cage):
    body.GetRelationship("somigliana:cage").ClearTargets(True)


def _cage_removed(stage, body, cage):
    stage.RemovePrim(cage.GetPath())


def _quad_cage(stage, body, cage):
    UsdGeom.Mesh(cage).GetFaceVertexCountsAttr().Set([4, 2] + [3] * 10)


def _missing_data(stage, body, cage):
    body.RemoveProperty("somigliana:restPoints")


@pytest.mark.parametrize("damage, match", [
    (_change_topology, "/World/Cage topology changed.*cageTopologyHash"),
    (_drop_faces, "/World/Cage topology changed since bind: it has 10 triangles, the binding 12"),
    (_add_cage_point, "/World/Cage has 9 points.*the binding 8"),
    (_add_body_point, "/World/Rig/Body has 4 points.*the binding 3"),
    (_bad_shape, "vertexCoordinatesShape.*needs 48"),
    (_short_array, "faceCoordinates has 35 values"),
    (_no_target, "somigliana:cage has 0 targets"),
    (_cage_removed, "cage /World/Cage does not exist"),
    (_quad_cage, "/World/Cage has 1 faces with fewer than 3 vertices \\(face 1 has 2\\)"),
    (_missing_data, "somigliana:restPoints is not authored"),
])
def test_status_reports_each_problem_and_read_refuses(damage, match):
    stage, body, cage = _bound()
    assert su.binding_status(body) == []
    damage(stage, body, cage)
    problems = su.binding_status(body)
    assert any(re.search(match, p) for p in problems), problems
    with pytest.raises(ValueError, match="cannot read the binding of /World/Rig/Body"):
        su.read_binding(body)


def test_status_of_an_unbound_prim():
    stage = cube_scene(animate=False)
    assert su.binding_status(stage.GetPrimAtPath("/World/Rig/Body")) == [
        f"/World/Rig/Body does not have {su.SCHEMA_NAME} applied"]


def test_newer_format_version_is_refused():
    _stage, body, _cage = _bound()   # keep the stage alive
    body.GetAttribute("somigliana:formatVersion").Set(4)
    assert "reads versions 1, 2, 3" in su.binding_status(body)[0]


# --- files --------------------------------------------------------------------------------

def test_file_reads_and_evaluates_without_the_plugin(tmp_path):
    stage = cube_scene()
    su.bind(stage, "/World/Cage", "/World/Rig/Body", time=10, coordinates="somigliana",
            poisson_ratio=0.4)
    path = tmp_path / "bound.usdc"
    stage.GetRootLayer().Export(str(path))
    binding, _ = su.read_binding(stage.GetPrimAtPath("/World/Rig/Body"))
    np.save(tmp_path / "data.npy", binding.data)
    # A process whose schema registry was built before the plugin could be registered.
    code = f"""
        import warnings
        import numpy as np
        from pxr import Usd
        stage = Usd.Stage.Open({str(path)!r})
        body = stage.GetPrimAtPath("/World/Rig/Body")
        assert body.GetAttribute("somigliana:poissonRatio").Get() is not None
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            import usd_somigliana.usd as su
        assert not su.schema_is_registered()
        assert not body.HasAPI("SomiglianaBindingAPI")
        binding, info = su.read_binding(body)
        assert np.array_equal(binding.data, np.load({str(tmp_path / "data.npy")!r}))
        p = info.parameters(10)
        print(p.poisson_ratio, p.blend, p.mode, su.binding_status(body))
    """
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PXR_PLUGINPATH_NAME")}
    env["PYTHONPATH"] = IMPORT_ROOT + os.pathsep + str(Path(__file__).parent)
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], check=False,
                         capture_output=True, text=True, env=env, timeout=600)
    assert out.returncode == 0, out.stderr
    nu, blend, mode, status = out.stdout.split(maxsplit=3)
    assert float(nu) == pytest.approx(0.4, rel=1e-7)
    assert (float(blend), mode, status.strip()) == (1.0, "replace", "[]")


_NUMBER = re.compile(r"(?<![\w.])[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?(?![\w.])")


def _split_numbers(text: str):
    """(text with every number replaced by '#', the numbers as floats)."""
    return _NUMBER.sub("#", text), np.array([float(x) for x in _NUMBER.findall(text)])


def test_golden_baseline_of_a_tiny_bound_scene():
    """Mean value coordinates of three points in a cube cage, exported as .usda.

    Set USD_SOMIGLIANA_UPDATE_BASELINES=1 to rewrite the baseline after a deliberate change.
    """
    stage = Usd.Stage.CreateInMemory()
    stage.GetRootLayer().comment = "usd_somigliana golden baseline: meanValue binding"
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.Xform.Define(stage, "/World")
    v, f = cube(2.0)
    cage = _mesh(stage, "/World/Cage", v - 1.0, f)
    cage.AddTranslateOp().Set(Gf.Vec3d(0, 1, 0))
    body = UsdGeom.Points.Define(stage, "/World/Body")
    body.GetPointsAttr().Set([(0.25, 0.5, -0.5), (-0.5, 0.25, 0.75), (0.0, 0.0, 0.0)])
    body.AddTranslateOp().Set(Gf.Vec3d(0, 1, 0))
    su.bind(stage, "/World/Cage", "/World/Body", coordinates="meanValue", time=1)
    text = stage.GetRootLayer().ExportToString()

    baseline = BASELINES / "bind_mean_value.usda"
    if os.environ.get("USD_SOMIGLIANA_UPDATE_BASELINES") == "1":
        baseline.parent.mkdir(exist_ok=True)
        baseline.write_text(text)
    got_text, got_numbers = _split_numbers(text)
    want_text, want_numbers = _split_numbers(baseline.read_text())
    assert got_text == want_text
    assert_allclose(got_numbers, want_numbers, rtol=tol.GOLDEN_RTOL, atol=tol.GOLDEN_ATOL)
    # The baseline is a valid file that reads back as the same binding.
    reopened = Usd.Stage.Open(str(baseline))
    binding, info = su.read_binding(reopened.GetPrimAtPath("/World/Body"))
    ref = mean_value_coordinates(v - 1.0 + [0, 1, 0], f, info.rest_points)
    _float32_close(binding.vertex_weights, ref.vertex_weights)


def test_clothing_asset_round_trip_through_a_crate_file(tmp_path, garment):
    cage_points, cage_faces, _, garment, garment_faces = garment
    stage = Usd.Stage.CreateInMemory()
    _mesh(stage, "/Cage", cage_points, cage_faces)
    body = _mesh(stage, "/Garment", garment, np.concatenate(garment_faces),
                 counts=[len(face) for face in garment_faces])
    body.AddTranslateOp().Set(Gf.Vec3d(0.0, 0.0, 0.0))
    su.bind(stage, "/Cage", "/Garment", coordinates="somigliana")
    path = tmp_path / "garment.usdc"
    stage.GetRootLayer().Export(str(path))
    reopened = Usd.Stage.Open(str(path))
    prim = reopened.GetPrimAtPath("/Garment")
    assert su.binding_status(prim) == []
    binding, info = su.read_binding(prim)
    # The points the bind saw are the float32 points of the file.
    world = np.asarray(UsdGeom.Mesh(prim).GetPointsAttr().Get(), dtype=np.float64)
    cage_world = np.asarray(UsdGeom.Mesh(reopened.GetPrimAtPath("/Cage")).GetPointsAttr().Get(),
                            dtype=np.float64)
    ref = somigliana_coordinates(cage_world, cage_faces, world)
    assert binding.data.shape == (len(garment), 10 * len(cage_points) + 7 * len(cage_faces))
    _float32_close(binding.data, ref.data)
    assert_allclose(info.rest_points, world, rtol=0, atol=0)


def _sliver_cage_stage():
    """A unit cube whose face (0, 1, 3) is split at a vertex 1.4e-7 off the edge (0, 1),
    adding a sliver face (0, 1, 8): closed, consistently oriented, of nonzero area in
    float64, and degenerate at float32 precision."""
    from cages import cube

    v, f = cube()
    v = np.vstack([v, [[-1e-7, -1e-7, 0.5]]])
    keep = [tuple(x) != (0, 1, 3) for x in f.tolist()]
    f = np.vstack([f[keep], [[0, 8, 3], [8, 1, 3], [0, 1, 8]]])
    us = usd_somigliana
    us.validate_cage(v, f)                          # float64 checks accept it
    stage = Usd.Stage.CreateInMemory()
    cage = UsdGeom.Mesh.Define(stage, "/Cage")
    cage.CreatePointsAttr(v.tolist())
    cage.CreateFaceVertexCountsAttr([3] * len(f))
    cage.CreateFaceVertexIndicesAttr(f.ravel().tolist())
    UsdGeom.Points.Define(stage, "/Body").CreatePointsAttr([(0.5, 0.5, 0.5)])
    return stage, len(f) - 1


def test_bind_refuses_a_face_too_thin_for_float32_and_check_reports_it(monkeypatch):
    stage, sliver = _sliver_cage_stage()
    with pytest.raises(ValueError, match=rf"1 faces too thin for float32 points \(face {sliver} "
                                         r"\[0, 1, 8\]"):
        su.bind(stage, "/Cage", "/Body")
    assert not stage.GetPrimAtPath("/Body").HasAPI(su.SCHEMA_NAME)   # nothing authored
    # A binding made before the check (threshold off) reads and deforms, and check says why
    # it should be rebound.
    from usd_somigliana.util import tolerances

    monkeypatch.setattr(tolerances, "THIN_FACE", 0.0)
    su.bind(stage, "/Cage", "/Body")
    monkeypatch.undo()
    problems = su.binding_status(stage.GetPrimAtPath("/Body"))
    assert [p.kind for p in problems] == ["CageThinFaces"]
    assert f"(face {sliver}: height" in problems[0]
    su.read_binding(stage.GetPrimAtPath("/Body"))                   # not a structural problem


def _sampled_cage_stage(start=None, x=7.5):
    """A cube cage whose points exist only as time samples at frames 5 to 10 (as DCCs export
    them), translated by the frame along x, and a point at ``x`` (inside at frame x - 0.5)."""
    from cages import cube

    v, f = cube()
    stage = Usd.Stage.CreateInMemory()
    if start is not None:
        stage.SetStartTimeCode(start)
        stage.SetEndTimeCode(10)
    cage = UsdGeom.Mesh.Define(stage, "/Cage")
    cage.CreateFaceVertexCountsAttr([3] * len(f))
    cage.CreateFaceVertexIndicesAttr(f.ravel().tolist())
    for t in range(5, 11):
        cage.GetPointsAttr().Set((v + [t, 0, 0]).tolist(), t)
    UsdGeom.Points.Define(stage, "/Body").CreatePointsAttr([(x, 0.5, 0.5)])
    return stage


@pytest.mark.parametrize("start, expected, why", [(7, 7.0, "the stage's start time code"),
                                                   (None, 5.0, "the cage's first sample")])
def test_a_time_sampled_cage_binds_at_the_start_and_says_so(start, expected, why):
    stage = _sampled_cage_stage(start, x=expected + 0.5)
    result = su.bind(stage, "/Cage", "/Body")
    assert result.time == Usd.TimeCode(expected)
    assert len(result.notes) == 1 and why in result.notes[0] and "--time" in result.notes[0]
    prim = stage.GetPrimAtPath("/Body")
    assert prim.GetAttribute("somigliana:bindTime").Get() == expected
    _, info = su.read_binding(prim)
    assert_allclose(info.cage_rest_points.min(axis=0), [expected, 0, 0])   # the cage then


def test_binding_outside_the_cage_samples_notes_the_held_pose():
    stage = _sampled_cage_stage(5, x=10.5)
    result = su.bind(stage, "/Cage", "/Body", time=9999)
    assert result.notes and "outside the samples" in result.notes[0]
    assert "holds the sample at 10" in result.notes[0]
    assert su.bind(stage, "/Cage", "/Body", time=10).notes == []


_CUBE_QUADS = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4],
               [1, 5, 7, 3]]


def _quad_cube_stage(v, quads, points=((0.3, 0.4, 0.5), (0.7, 0.6, 0.2))):
    stage = Usd.Stage.CreateInMemory()
    cage = UsdGeom.Mesh.Define(stage, "/Cage")
    cage.CreatePointsAttr(np.asarray(v, float).tolist())
    cage.CreateFaceVertexCountsAttr([len(q) for q in quads])
    cage.CreateFaceVertexIndicesAttr([i for q in quads for i in q])
    UsdGeom.Points.Define(stage, "/Body").CreatePointsAttr(list(points))
    return stage


def test_a_quad_cage_binds_and_deforms_like_its_triangulated_copy():
    from cages import cube

    v, _ = cube()
    quads = _quad_cube_stage(v, _CUBE_QUADS)
    fans = [[q[0], q[j], q[j + 1]] for q in _CUBE_QUADS for j in (1, 2)]
    tris = _quad_cube_stage(v, fans)
    result = su.bind(quads, "/Cage", "/Body")
    assert any("triangulated by fans" in n for n in result.notes)
    su.bind(tris, "/Cage", "/Body")
    a, _ = su.read_binding(quads.GetPrimAtPath("/Body"))
    b, _ = su.read_binding(tris.GetPrimAtPath("/Body"))
    assert_array_equal(a.cage.faces, b.cage.faces)
    assert_array_equal(a.data, b.data)
    frames = Sdf.Layer.CreateAnonymous()
    moved = (v * [1.3, 0.8, 1.0]).tolist()
    for stage in (quads, tris):
        UsdGeom.Mesh(stage.GetPrimAtPath("/Cage")).GetPointsAttr().Set(moved, 1.0)
    out_q, out_t = Sdf.Layer.CreateAnonymous(), Sdf.Layer.CreateAnonymous()
    su.deform_stage(quads, [1.0], out_q)
    su.deform_stage(tris, [1.0], out_t)
    path = Sdf.Path("/Body.points")
    assert_array_equal(np.asarray(out_q.QueryTimeSample(path, 1.0)),
                       np.asarray(out_t.QueryTimeSample(path, 1.0)))
    del frames


def test_concave_and_self_touching_cage_polygons_are_refused_with_their_index():
    from cages import cube

    v, _ = cube()
    bent = v.copy()
    bent[3] = [0.0, 0.3, 0.3]        # vertex 3 pushed into face 0 (0, 1, 3, 2): concave there
    with pytest.raises(ValueError, match=r"face 0 cannot be triangulated: it is not convex "
                                         r"\(at vertex 3\)"):
        su.bind(_quad_cube_stage(bent, _CUBE_QUADS), "/Cage", "/Body")
    touching = [list(q) for q in _CUBE_QUADS]
    touching[5] = [1, 5, 1, 3]
    with pytest.raises(ValueError, match="face 5 cannot be triangulated: it repeats a vertex"):
        su.bind(_quad_cube_stage(v, touching), "/Cage", "/Body")


def test_a_non_planar_cage_quad_gets_a_note():
    from cages import cube

    v, _ = cube()
    twisted = v.copy()
    twisted[7] += [0.0, 0.0, 0.3]    # the top-right corner lifted: faces 1, 3, 5 bend
    result = su.bind(_quad_cube_stage(twisted, _CUBE_QUADS), "/Cage", "/Body")
    assert any("non-planar faces" in n for n in result.notes)
