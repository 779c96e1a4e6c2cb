"""usdsomigliana end to end: each subcommand in a subprocess on files in tmp_path.

Exit codes (0 ok, 1 data error, 2 usage), one-line errors naming the prim, no output left
after a failure, check's usdchecker behaviour (--strict), and the demo.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import tolerances as tol
from helpers import one_error_line, override_layer
from helpers import run_cli as run
from numpy.testing import assert_allclose
from pxr import Gf, Sdf, Usd, UsdGeom, UsdUtils, Vt

import usd_somigliana
import usd_somigliana.usd as su
from usd_somigliana import demo
from usd_somigliana.usd import validation

LIMB, CAGE = demo.LIMB_PATH, demo.CAGE_PATH
FRAMES = 6


def points_samples(path) -> dict:
    """The limb's points time samples in a file, {time: (N, 3) array}."""
    stage = Usd.Stage.Open(str(path))
    attr = UsdGeom.Mesh(stage.GetPrimAtPath(LIMB)).GetPointsAttr()
    return {t: np.asarray(attr.Get(t)) for t in attr.GetTimeSamples()}


@pytest.fixture(scope="module")
def scene(small_demo_scene) -> Path:
    """The small demo scene (conftest): 86-point limb, 24-point cage, FRAMES frames."""
    return small_demo_scene


def _bind_in_process(scene: Path, out: Path, **kwargs) -> Path:
    """A binding layer over ``scene`` written with the library (no CLI)."""
    layer = Sdf.Layer.CreateAnonymous(".usda")
    UsdUtils.CopyLayerMetadata(Sdf.Layer.FindOrOpen(str(scene)), layer, skipSublayers=True)
    layer.subLayerPaths.append(str(scene))
    stage = Usd.Stage.Open(layer)
    su.bind(stage, CAGE, [LIMB], **kwargs)
    layer.Export(str(out))
    return out


@pytest.fixture(scope="module")
def bound(scene, tmp_path_factory) -> Path:
    return _bind_in_process(scene, tmp_path_factory.mktemp("bound") / "bind.usda",
                            coordinates="green")


# --- usage errors (exit 2) ---------------------------------------------------------------

@pytest.mark.parametrize("args, message", [
    ([], "required: COMMAND"),
    (["bind", "x.usda", "--meshes", "/A", "-o", "o.usdc"], "--cage"),
    (["bind", "x.usda", "--cage", "World", "--meshes", "/A", "-o", "o.usdc"],
     "'World' is not an absolute prim path"),
    (["bind", "x.usda", "--cage", "/C", "--meshes", "/A", "--coordinates", "harmonic",
      "-o", "o.usdc"], "invalid choice: 'harmonic'"),
    (["deform", "x.usda", "--frames", "1:10", "-o", "o.usdc", "--poissonRatio", "0.5"],
     (r"argument --poissonRatio: nu must be in \(-1, 0.5\) \(0.5, incompressible, is "
      r"singular\); got 0.5")),
    (["deform", "x.usda", "--frames", "1:10", "-o", "o.usdc", "--blend", "2"],
     r"argument --blend: blend must be in \[0, 1\]"),
    (["deform", "x.usda", "--frames", "1:10", "-o", "o.usdc", "--bulge", "1e9"],
     r"argument --bulge: gamma must be in \[0, 100\]"),
    (["deform", "x.usda", "--frames", "1:10", "-o", "o.usdc", "--saveEvery", "0"],
     "argument --saveEvery: must be an integer >= 1"),
    (["deform", "x.usda", "--frames", "10:1x", "-o", "o.usdc"], "--frames"),
    (["deform", "x.usda", "--frames", "10:5", "-o", "o.usdc"], "runs backwards"),
    (["check"], "required: FILE"),
])
def test_usage_errors_exit_2(tmp_path, args, message):
    result = run(*args, cwd=tmp_path)
    assert result.returncode == 2, result.stderr
    assert re.search(message, result.stderr), result.stderr
    assert list(tmp_path.iterdir()) == []


def test_help_and_version_exit_0():
    result = run("--help")
    assert result.returncode == 0
    for command in ("bind", "deform", "info", "check", "demo"):
        assert command in result.stdout
    assert "PXR_PLUGINPATH_NAME" in result.stdout
    result = run("--version")
    assert result.returncode == 0 and usd_somigliana.__version__ in result.stdout


# --- data errors (exit 1) ----------------------------------------------------------------

@pytest.mark.parametrize("command", [
    ["info"], ["check"], ["deform", "--frames", "1:3", "-o", "out.usdc"],
    ["bind", "--cage", CAGE, "--meshes", LIMB, "-o", "out.usdc"]])
def test_missing_input_file_is_a_data_error(tmp_path, command):
    result = run(command[0], "missing.usda", *command[1:], cwd=tmp_path)
    assert result.returncode == 1
    one_error_line(result, "missing.usda: no such file")
    assert list(tmp_path.iterdir()) == []


def test_unreadable_file_is_a_data_error(tmp_path):
    bad = tmp_path / "bad.usda"
    bad.write_text("#usda 1.0\nthis is not usd {\n")
    result = run("info", bad)
    assert result.returncode == 1
    one_error_line(result)


@pytest.mark.parametrize("cage, meshes, named", [
    ("/World/Nope", LIMB, "/World/Nope"),
    (CAGE, "/World/Missing", "/World/Missing"),
    (LIMB, CAGE, LIMB),                      # the limb is not a closed cage
])
def test_bind_failure_names_the_prim_and_leaves_no_output(tmp_path, scene, cage, meshes, named):
    out = tmp_path / "bind.usdc"
    result = run("bind", scene, "--cage", cage, "--meshes", meshes, "--outside", "error",
                 "-o", out, cwd=tmp_path)
    assert result.returncode == 1, result.stderr
    one_error_line(result, re.escape(named))
    assert list(tmp_path.iterdir()) == []


def test_deform_of_a_damaged_binding_fails_without_output(tmp_path, bound):
    broken = override_layer(bound, tmp_path / "broken.usda",
                       lambda stage: stage.GetPrimAtPath(LIMB).GetRelationship(
                           "somigliana:cage").SetTargets(["/World/Gone"]))
    result = run("deform", broken, "--frames", "1:3", "-o", tmp_path / "out.usdc")
    assert result.returncode == 1
    one_error_line(result, "/World/Gone")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["broken.usda"]


def test_nan_in_a_stored_binding_is_reported_and_blamed_on_the_binding(tmp_path, bound):
    """check and info report non-finite stored coordinates; deform names the binding, not
    the cage, and writes nothing."""
    def poison(stage):
        attr = stage.GetPrimAtPath(LIMB).GetAttribute("somigliana:vertexCoordinates")
        values = np.array(attr.Get(), dtype=np.float32)
        values[7] = np.nan
        attr.Set(Vt.FloatArray.FromNumpy(values))

    broken = override_layer(bound, tmp_path / "nan.usda", poison)
    result = run("check", broken)
    assert result.returncode == 1
    assert "BindingValidator.NonFiniteCoordinates)" in result.stdout
    assert "point 0, cage point 7" in result.stdout
    info = run("info", broken)
    assert info.returncode == 0 and "non-finite" in info.stdout
    result = run("deform", broken, "--frames", "1:3", "-o", tmp_path / "out.usdc")
    assert result.returncode == 1
    one_error_line(result, f"the binding of {LIMB} holds non-finite numbers")
    assert "cage" not in result.stderr.split("numbers")[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["nan.usda"]


def test_bind_of_a_time_sampled_cage_without_time_binds_at_the_start_and_notes_it(tmp_path):
    """Every cage a DCC exports is only time sampled: bind no longer fails without --time."""
    from cages import cube

    v, f = cube()
    stage = Usd.Stage.CreateNew(str(tmp_path / "shot.usda"))
    stage.SetStartTimeCode(3)
    stage.SetEndTimeCode(6)
    cage = UsdGeom.Mesh.Define(stage, "/Cage")
    cage.CreateFaceVertexCountsAttr([3] * len(f))
    cage.CreateFaceVertexIndicesAttr(f.ravel().tolist())
    for t in range(3, 7):
        cage.GetPointsAttr().Set((v * (1 + 0.1 * t)).tolist(), t)
    UsdGeom.Points.Define(stage, "/Body").CreatePointsAttr([(0.5, 0.5, 0.5)])
    stage.GetRootLayer().Save()
    out = tmp_path / "bind.usdc"
    result = run("bind", tmp_path / "shot.usda", "--cage", "/Cage", "--meshes", "/Body",
                 "-o", out)
    assert result.returncode == 0, result.stderr
    assert result.stderr.startswith("note: cage /Cage has no points at the default time")
    assert "bound at time 3, the stage's start time code" in result.stderr
    assert Usd.Stage.Open(str(out)).GetPrimAtPath("/Body").GetAttribute(
        "somigliana:bindTime").Get() == 3.0


# --- bind and deform ---------------------------------------------------------------------

def test_bind_then_deform_bakes_every_frame(tmp_path, scene):
    bind_out, deformed = tmp_path / "bind.usdc", tmp_path / "deformed.usdc"
    result = run("bind", scene, "--cage", CAGE, "--meshes", LIMB, "--coordinates", "green",
                 "--time", "1", "-o", bind_out)
    assert result.returncode == 0, result.stderr
    assert result.stdout == "" and result.stderr == ""       # quiet without -v
    stage = Usd.Stage.Open(str(bind_out))
    prim = stage.GetPrimAtPath(LIMB)
    assert su.binding_status(prim) == []
    assert prim.GetAttribute("somigliana:coordinates").Get() == "green"
    assert prim.GetAttribute("somigliana:bindTime").Get() == 1.0

    result = run("-v", "deform", bind_out, "--frames", f"1:{FRAMES}", "-o", deformed)
    assert result.returncode == 0, result.stderr
    assert "deformed" in result.stderr and str(deformed) in result.stderr
    stage = Usd.Stage.Open(str(deformed))
    points = UsdGeom.Mesh(stage.GetPrimAtPath(LIMB)).GetPointsAttr()
    assert points.GetTimeSamples() == [float(t) for t in range(1, FRAMES + 1)]
    # Frame 1 is the rest pose, the others follow the cage (Green coordinates reproduce
    # the bind pose exactly; float32 evaluation and storage round off).
    scene_stage = Usd.Stage.Open(str(scene))
    rest = np.asarray(UsdGeom.Mesh(scene_stage.GetPrimAtPath(LIMB)).GetPointsAttr().Get())
    size = np.linalg.norm(np.ptp(demo.limb_cage(4)[0], axis=0))
    assert_allclose(np.asarray(points.Get(1)), rest, atol=tol.FLOAT32_EVAL * size)
    assert np.abs(np.asarray(points.Get(3)) - rest).max() > 0.1


def test_deform_overrides_and_mask(tmp_path, scene):
    bind_out = _bind_in_process(scene, tmp_path / "bind.usda", bulge=0.0)
    plain, bulged = tmp_path / "plain.usdc", tmp_path / "bulged.usdc"
    assert run("deform", bind_out, "--frames", "2,4", "-o", plain).returncode == 0
    result = run("deform", bind_out, "--frames", "2,4", "--bulge", "4", "--poissonRatio",
                 "0.1", "--blend", "0.5", "--saveEvery", "1", "-o", bulged)
    assert result.returncode == 0, result.stderr
    a, b = points_samples(plain), points_samples(bulged)
    assert list(a) == list(b) == [2.0, 4.0]
    assert np.abs(a[4.0] - b[4.0]).max() > tol.VISIBLE_EFFECT

    # A mask selects the bound prims at or under its paths; one that selects none is refused.
    masked = tmp_path / "masked.usdc"
    result = run("deform", bind_out, "--frames", "2", "--mask", "/World", "-o", masked)
    assert result.returncode == 0, result.stderr
    assert list(points_samples(masked)) == [2.0]
    masked.unlink()
    for mask in ("/World/Cage", "/World/Nope"):
        result = run("deform", bind_out, "--frames", "2", "--mask", mask, "-o", masked)
        assert result.returncode == 1
        one_error_line(result, f"--mask: .*{mask}")
        assert not masked.exists()


def test_deform_stretch_primvars_flag(tmp_path, bound):
    out = tmp_path / "stretch.usdc"
    result = run("deform", bound, "--frames", "1:3", "--stretchPrimvars", "-o", out)
    assert result.returncode == 0, result.stderr
    stage = Usd.Stage.Open(str(out))
    stretch = stage.GetPrimAtPath(LIMB).GetAttribute("primvars:somigliana:stretch")
    assert stretch.GetTimeSamples() == [1.0, 2.0, 3.0]


def test_bind_outside_extend_end_to_end(tmp_path):
    """Points outside and on the cage bind with --outside extend: info counts them, deform
    bakes them (the rest pose comes back, a similarity of the cage moves them with it), and
    the default still refuses them."""
    from cages import cube

    v, f = cube()
    pts = np.array([[0.5, 0.5, 0.5], [0.5, 0.5, 1.3], [1.0, 0.5, 0.5], [-2.0, 0.4, 0.6]])
    stage = Usd.Stage.CreateNew(str(tmp_path / "shot.usda"))
    cage = UsdGeom.Mesh.Define(stage, "/Cage")
    cage.CreateFaceVertexCountsAttr([3] * len(f))
    cage.CreateFaceVertexIndicesAttr(f.ravel().tolist())
    cage.GetPointsAttr().Set(v.tolist())
    cage.GetPointsAttr().Set(v.tolist(), 1.0)
    cage.GetPointsAttr().Set((1.5 * v + [1.0, 0.0, 0.0]).tolist(), 2.0)
    UsdGeom.Points.Define(stage, "/Body").CreatePointsAttr(pts.tolist())
    stage.GetRootLayer().Save()
    bind_out = tmp_path / "bind.usdc"
    refused = run("bind", tmp_path / "shot.usda", "--cage", "/Cage", "--meshes", "/Body",
                  "--outside", "error", "-o", bind_out)
    assert refused.returncode == 1 and "not strictly inside" in refused.stderr
    result = run("bind", tmp_path / "shot.usda", "--cage", "/Cage", "--meshes", "/Body",
                 "-o", bind_out)                              # extend is the default
    assert result.returncode == 0, result.stderr
    assert "note: /Body: 3 of 4 points are not strictly inside cage /Cage (2 outside, 1 on it" \
        in result.stderr
    info = run("info", bind_out)
    assert "extended     2 outside, 1 on the cage, 0 in an overlap" in info.stdout, info.stdout
    check = run("check", bind_out)                # far points: a warning, so only --strict
    assert check.returncode == 0
    assert "(usdSomigliana:CageFitValidator.PointsOutsideCage)" in check.stdout
    assert "farthest 1.2 of the cage size" in check.stdout
    assert run("check", bind_out, "--strict").returncode == 1
    out = tmp_path / "deformed.usdc"
    result = run("deform", bind_out, "--frames", "1:2", "-o", out)
    assert result.returncode == 0, result.stderr
    baked_stage = Usd.Stage.Open(str(out))
    baked = UsdGeom.Points(baked_stage.GetPrimAtPath("/Body")).GetPointsAttr()
    size = np.linalg.norm(np.ptp(v, axis=0))
    assert_allclose(np.asarray(baked.Get(1.0)), pts, atol=tol.FLOAT32_EVAL * size)
    assert_allclose(np.asarray(baked.Get(2.0)), 1.5 * pts + [1.0, 0.0, 0.0],
                    atol=tol.FLOAT32_EVAL * size * 1.5)


# --- info --------------------------------------------------------------------------------

def test_info_lists_the_binding(bound, scene):
    result = run("info", bound)
    assert result.returncode == 0, result.stderr
    out = result.stdout
    assert f"{bound}: 1 bound prim, time codes 1-{FRAMES}" in out
    assert LIMB in out and f"cage         {CAGE}" in out
    n = len(demo.limb_mesh(12, 8).points)
    v, f = (len(a) for a in demo.limb_cage(4))
    mib = 4 * (n * v + n * f) / 2 ** 20                       # green: 1 + 1 numbers
    assert f"N={n} points, V={v} cage points, F={f} cage triangles, {mib:.2g} MiB" in out
    assert "coordinates  green, bound at the default time" in out
    # a green binding lists only the parameters green coordinates use
    assert "parameters   envelope=1 " in out and "poissonRatio" not in out
    assert "status       ok" in out

    data = json.loads(run("info", "--json", bound).stdout)
    (entry,) = data["boundPrims"]
    assert (entry["prim"], entry["cage"], entry["N"], entry["V"], entry["F"]) == (
        LIMB, CAGE, n, v, f)
    assert entry["problems"] == []
    assert set(entry["parameters"]) == {"envelope", "weightPrimvar", "mode", "stretchPrimvars"}

    result = run("info", scene)
    assert result.returncode == 0 and "0 bound prims" in result.stdout


# --- check -------------------------------------------------------------------------------

def _move_limb_points(stage):
    attr = UsdGeom.Mesh(stage.GetPrimAtPath(LIMB)).GetPointsAttr()
    points = np.asarray(attr.Get()) * 1.01
    attr.Set(points.astype(np.float32).tolist())


def _drop_cage_face(stage):
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(CAGE))
    mesh.GetFaceVertexCountsAttr().Set(list(mesh.GetFaceVertexCountsAttr().Get())[:-1])
    mesh.GetFaceVertexIndicesAttr().Set(list(mesh.GetFaceVertexIndicesAttr().Get())[:-3])


def _retarget_cage(stage):
    stage.GetPrimAtPath(LIMB).GetRelationship("somigliana:cage").SetTargets(["/World/Gone"])


def _cage_not_a_mesh(stage):
    stage.GetPrimAtPath(CAGE).SetTypeName("Xform")


def test_check_passes_a_good_binding(bound):
    for args in ([bound], ["--strict", bound]):
        result = run("check", *args)
        assert result.returncode == 0, result.stdout + result.stderr
        assert result.stdout.strip() == f"Success! {bound}: 0 errors, 0 warnings"


@pytest.mark.parametrize("damage, error", [
    (_drop_cage_face,
     r"BindingValidator\.(CageTopologyChanged|CageNotClosedTriangleMesh).*/World/Cage"),
    (_retarget_cage, r"BindingValidator\.CageMissing.*/World/Gone"),
    (_cage_not_a_mesh, r"BindingValidator\.CageNotClosedTriangleMesh.*/World/Cage is not a Mesh"),
])
def test_check_errors_fail(tmp_path, bound, damage, error):
    broken = override_layer(bound, tmp_path / "broken.usda", damage)
    result = run("check", broken)
    assert result.returncode == 1
    assert re.search(r"^Error: \(usdSomigliana:" + error, result.stdout, re.MULTILINE), result.stdout
    assert result.stdout.strip().splitlines()[-1].startswith(f"Failed! {broken}: ")


def test_check_strict_fails_on_warnings(tmp_path, bound):
    edited = override_layer(bound, tmp_path / "edited.usda", _move_limb_points)
    result = run("check", edited)
    assert result.returncode == 0, result.stdout
    assert re.search(r"^Warning: \(usdSomigliana:RestPoseValidator\.RestPointsEdited\) "
                     r"/World/Limb points at bind time", result.stdout, re.MULTILINE)
    assert "Success!" in result.stdout and "1 warning" in result.stdout
    result = run("check", "--strict", edited)
    assert result.returncode == 1
    assert "Failed!" in result.stdout


def test_check_reports_composition_errors(tmp_path, bound):
    layer = Sdf.Layer.CreateNew(str(tmp_path / "shot.usda"))
    layer.subLayerPaths[:] = ["missing_cage_anim.usda", str(bound)]
    layer.Save()
    result = run("check", tmp_path / "shot.usda")
    assert result.returncode == 1
    assert "missing_cage_anim.usda" in result.stdout


# --- validators (in process) -------------------------------------------------------------

def test_validators_are_registered_once_with_their_keyword():
    validation.register_validators()               # idempotent
    from pxr import UsdValidation

    registry = UsdValidation.ValidationRegistry()
    for name in validation.VALIDATOR_NAMES:
        assert registry.HasValidator(name)
        assert validation.KEYWORD in registry.GetValidatorMetadata(name).GetKeywords()
    assert [v.GetMetadata().name for v in validation.validators()] == list(
        validation.VALIDATOR_NAMES)


def test_cage_animation_validator_checks_every_time_sample(bound):
    stage = Usd.Stage.Open(str(bound))
    stage.SetEditTarget(stage.GetSessionLayer())
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(CAGE))
    points = mesh.GetPointsAttr()
    # The session layer's samples replace all of the cage's (samples do not merge).
    rest = list(points.Get(1))
    points.Set(rest, 1.0)
    points.Set(rest[:-1], 2.0)                                # one point fewer at frame 2
    points.Set([Gf.Vec3f(float("nan"))] * len(rest), 3.0)
    mesh.GetFaceVertexIndicesAttr().Set(mesh.GetFaceVertexIndicesAttr().Get(), 5.0)
    found = {(e.GetName(), str(e.GetType()).rsplit(".", 1)[-1]): e.GetMessage()
             for e in validation.validate(stage)}
    assert "at time 2" in found[("PointCountChanged", "Error")]
    assert "NaN" in found[("NonFinitePoints", "Error")]
    assert CAGE in found[("CageTopologyAnimated", "Warn")]


def test_schema_not_applied_validator(bound):
    stage = Usd.Stage.Open(str(bound))
    stage.SetEditTarget(stage.GetSessionLayer())
    stage.GetPrimAtPath(LIMB).RemoveAPI(su.SCHEMA_NAME)
    names = {e.GetName() for e in validation.validate(stage)}
    assert names == {"SchemaNotApplied"}


# --- demo --------------------------------------------------------------------------------

def test_demo_then_info_check_and_deform_again(tmp_path):
    outdir = tmp_path / "demo"
    result = run("demo", outdir)
    assert result.returncode == 0, result.stderr
    files = {p.name for p in outdir.iterdir()}
    assert files == {"scene.usda", "bind.usdc", "deformed.usdc"}
    assert "usdview" in result.stdout and "PXR_PLUGINPATH_NAME=" in result.stdout

    deformed = outdir / "deformed.usdc"
    stage = Usd.Stage.Open(str(deformed))
    assert [l.identifier for l in stage.GetLayerStack(includeSessionLayers=False)][1:] == [
        str(outdir / "bind.usdc"), str(outdir / "scene.usda")]
    limb = UsdGeom.Mesh(stage.GetPrimAtPath(LIMB))
    assert limb.GetPointsAttr().GetTimeSamples() == [float(t) for t in range(1, 49)]
    assert len(limb.GetPointsAttr().Get(1)) > 2000
    assert len(UsdGeom.Mesh(stage.GetPrimAtPath(CAGE)).GetFaceVertexCountsAttr().Get()) <= 100

    info = run("info", outdir / "bind.usdc")
    assert info.returncode == 0 and "coordinates  somigliana" in info.stdout
    assert "bulge=0.5" in info.stdout
    check = run("check", "--strict", deformed)
    assert check.returncode == 0, check.stdout

    again = outdir / "again.usdc"
    result = run("deform", outdir / "bind.usdc", "--frames", "1:48x4", "--poissonRatio", "0",
                 "--bulge", "0", "-o", again)
    assert result.returncode == 0, result.stderr
    samples = points_samples(again)
    assert list(samples) == [float(t) for t in range(1, 49, 4)]
    baked = np.asarray(limb.GetPointsAttr().Get(25))
    assert np.abs(samples[25.0] - baked).max() > tol.VISIBLE_EFFECT


def test_demo_into_a_file_path_fails_cleanly(tmp_path):
    target = tmp_path / "somefile"
    target.write_text("x")
    result = run("demo", target)
    assert result.returncode == 1
    one_error_line(result, "somefile")
    assert target.read_text() == "x" and sorted(tmp_path.iterdir()) == [target]


def test_error_lines_name_options_only_for_errors_about_a_parameter():
    """The library's errors carry the parameter they are about; the CLI names the option
    from that, and never rewrites message text (USD's sentences, or a word that happens to
    be a parameter name)."""
    from usd_somigliana import ParameterError
    from usd_somigliana.cli.main import one_line as _one_line

    assert _one_line(ParameterError("prims", "/World/X does not exist on the stage",
                                    sep=": ")) == "--mask: /World/X does not exist on the stage"
    usd = "API schema 'SomiglianaBindingAPI' can only be applied to prims that are of type"
    assert _one_line(ValueError(usd)) == usd
    plain = "prims: /World/X does not exist on the stage"
    assert _one_line(ValueError(plain)) == plain
    assert _one_line(ParameterError("poisson_ratio", "must be in (-1, 0.5); got 0.7")) == \
        "--poissonRatio must be in (-1, 0.5); got 0.7"
    assert _one_line(ParameterError("dtype", "must be numpy.float32")) == \
        "dtype must be numpy.float32"                      # no option: the library's name


def test_info_into_a_closed_pipe_is_quiet(tmp_path):
    """`usdsomigliana info FILE | head -1` must not end with a broken-pipe error."""
    scene = tmp_path / "demo"
    assert run("demo", scene).returncode == 0
    read_end, write_end = os.pipe()
    os.close(read_end)                       # the reader is gone before anything is written
    try:
        cmd = [sys.executable, "-m", "usd_somigliana.cli", "info", str(scene / "bind.usdc")]
        result = subprocess.run(cmd, stdout=write_end, stderr=subprocess.PIPE, text=True,
                                timeout=120, check=False)
    finally:
        os.close(write_end)
    assert result.returncode == 0, result.stderr
    assert "Broken pipe" not in result.stderr and "Traceback" not in result.stderr


@pytest.mark.parametrize("storage, tolerance", [(["--tolerance", "0"], 0.0),
                                                (["--tolerance", "1e-5", "--min-ratio", "1"],
                                                 1e-5)], ids=["dense", "compressed"])
def test_cli_bakes_the_real_garment_asset_like_the_numpy_deformer(tmp_path, storage,
                                                                   tolerance, garment):
    """End to end on the shared garment (5,021 points, 32-triangle cage posed by up to 39% of
    its size, points down to 0.4% of the size from it): the USD file built from the OBJ
    files, bound and baked by the CLI, gives the numpy deformation of the same inputs;
    bound compressed, within the tolerance of it."""
    from pxr import Vt

    cv, cf, dv, mv, mf = garment
    stage = Usd.Stage.CreateNew(str(tmp_path / "garment.usda"))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    cage = UsdGeom.Mesh.Define(stage, "/Garment/Cage")
    cage.GetFaceVertexCountsAttr().Set([3] * len(cf))
    cage.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(cf.ravel().astype(np.int32)))
    for t, pose in ((1.0, cv), (2.0, dv)):
        cage.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(pose.astype(np.float32)), t)
    dress = UsdGeom.Mesh.Define(stage, "/Garment/Dress")
    dress.GetFaceVertexCountsAttr().Set([len(f) for f in mf])
    dress.GetFaceVertexIndicesAttr().Set([i for f in mf for i in f])
    dress.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(mv.astype(np.float32)))
    stage.GetRootLayer().Save()

    bind = tmp_path / "bind.usdc"
    result = run("bind", tmp_path / "garment.usda", "--cage", "/Garment/Cage", "--meshes",
                 "/Garment/Dress", "--time", "1", *storage, "-o", bind)
    assert result.returncode == 0, result.stderr
    assert ("formatVersion 2" in result.stderr) == (tolerance > 0)
    out = tmp_path / "deformed.usdc"
    result = run("deform", bind, "--frames", "1:2", "--bulge", "0.5", "-o", out)
    assert result.returncode == 0, result.stderr
    assert run("check", out, "--strict").returncode == 0

    baked_stage = Usd.Stage.Open(str(out))           # keep the stage alive with its prim
    baked = UsdGeom.Mesh(baked_stage.GetPrimAtPath("/Garment/Dress"))
    b = usd_somigliana.somigliana_coordinates(cv.astype(np.float32), cf, mv.astype(np.float32))
    size = b.cage.size
    for t, pose in ((1.0, cv), (2.0, dv)):
        expect = usd_somigliana.deform(b, pose.astype(np.float32), bulge=0.5)
        got = np.asarray(baked.GetPointsAttr().Get(t), dtype=np.float64)
        extent = float(np.ptp(cv, axis=0).max())       # the rest cage: what it bounds
        assert_allclose(got, expect, rtol=0,
                        atol=tol.FLOAT32_EVAL * size + tolerance * extent)
    moved = np.abs(np.asarray(baked.GetPointsAttr().Get(2.0)) - mv).max()
    assert moved > 0.05 * size                      # the pose really moved the garment
