"""bind's evaluation-parameter options from the parameter table: --envelope, --mode,
--weightPrimvar (with or without its namespace), and the note on a mesh whose own points are
animated. End to end through ``usdsomigliana`` on files in tmp_path."""

from __future__ import annotations

import re

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom, Vt

import usd_somigliana.usd  # noqa: F401  (registers the schema before any stage opens)
from usd_somigliana import demo
from usd_somigliana.parameters import BIND_OPTIONS, OVERRIDABLE, PARAMETERS

LIMB, CAGE = demo.LIMB_PATH, demo.CAGE_PATH


def _animated_scene(scene, folder):
    """A layer over the scene in which the limb's own points move (a rising offset)."""
    path = folder / "animated.usda"
    layer = Sdf.Layer.CreateNew(str(path))
    layer.subLayerPaths.append(str(scene))
    stage = Usd.Stage.Open(layer)
    stage.SetEditTarget(layer)
    attr = UsdGeom.Mesh(stage.GetPrimAtPath(LIMB)).GetPointsAttr()
    rest = np.asarray(attr.Get(), dtype=np.float32)
    for t in range(1, 7):
        attr.Set(Vt.Vec3fArray.FromNumpy(rest + np.float32(0.01 * t)), t)
    primvar = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath(LIMB)).CreatePrimvar(
        "mask", Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.vertex)
    primvar.Set(Vt.FloatArray.FromNumpy(np.linspace(0, 1, len(rest)).astype(np.float32)))
    layer.Save()
    return path


def test_every_bind_option_comes_from_the_parameter_table():
    assert {p.name for p in BIND_OPTIONS} == {p.name for p in PARAMETERS if p.flag}
    assert {"envelope", "weight_primvar", "mode"} <= {p.name for p in BIND_OPTIONS}
    assert not {"envelope", "weight_primvar", "mode"} & {p.name for p in OVERRIDABLE}


def test_bind_authors_envelope_mode_and_weight_primvar(tmp_path, small_demo_scene, run_cli):
    scene = _animated_scene(small_demo_scene, tmp_path)
    result = run_cli("bind", scene, "--cage", CAGE, "--meshes", LIMB, "--tolerance", "0",
                     "--envelope", "0.5", "--mode", "additive", "--weightPrimvar",
                     "primvars:mask", "-o", tmp_path / "bind.usda")
    assert result.returncode == 0, result.stderr
    assert "animated" not in result.stderr  # additive keeps the animation: no note
    stage = Usd.Stage.Open(str(tmp_path / "bind.usda"))
    prim = stage.GetPrimAtPath(LIMB)
    assert prim.GetAttribute("somigliana:envelope").Get() == pytest.approx(0.5)
    assert prim.GetAttribute("somigliana:mode").Get() == "additive"
    assert prim.GetAttribute("somigliana:weightPrimvar").Get() == "mask"
    baked = run_cli("deform", tmp_path / "bind.usda", "--frames", "1:3",
                    "-o", tmp_path / "deformed.usdc")
    assert baked.returncode == 0, baked.stderr


def test_bind_notes_that_replace_drops_the_meshes_own_animation(tmp_path, small_demo_scene,
                                                                run_cli):
    scene = _animated_scene(small_demo_scene, tmp_path)
    result = run_cli("bind", scene, "--cage", CAGE, "--meshes", LIMB, "--tolerance", "0",
                     "--time", "1", "-o", tmp_path / "bind.usdc")
    assert result.returncode == 0, result.stderr
    notes = [ln for ln in result.stderr.splitlines() if "animated" in ln]
    assert len(notes) == 1 and "--mode additive" in notes[0] and LIMB in notes[0], \
        result.stderr


@pytest.mark.parametrize("args, message", [
    (["--mode", "blend"], "invalid choice: 'blend'"),
    (["--envelope", "1.5"], r"argument --envelope: envelope must be in \[0, 1\]"),
    (["--weightPrimvar", "primvars:"], "must be a primvar name"),
])
def test_bad_bind_options_are_usage_errors(tmp_path, run_cli, args, message):
    result = run_cli("bind", "x.usda", "--cage", CAGE, "--meshes", LIMB, *args, "-o",
                     "o.usdc", cwd=tmp_path)
    assert result.returncode == 2, result.stderr
    assert re.search(message, result.stderr), result.stderr


def test_a_weight_primvar_the_mesh_lacks_is_a_data_error(tmp_path, small_demo_scene, run_cli):
    result = run_cli("bind", small_demo_scene, "--cage", CAGE, "--meshes", LIMB,
                     "--weightPrimvar", "nothere", "-o", tmp_path / "bind.usdc")
    assert result.returncode == 1, result.stderr
    assert "primvars:nothere" in result.stderr and LIMB in result.stderr
    assert not (tmp_path / "bind.usdc").exists()


def test_deform_has_no_bind_only_options(run_cli, tmp_path):
    result = run_cli("deform", "x.usda", "--frames", "1:2", "--mode", "additive", "-o",
                     "o.usdc", cwd=tmp_path)
    assert result.returncode == 2 and "unrecognized arguments: --mode" in result.stderr


def test_bind_refuses_an_estimate_over_the_free_memory_unless_forced(
        tmp_path, small_demo_scene, monkeypatch, capsys):
    """In process (the free memory is patched): exit 1 naming --force, no output; --force
    binds; -v prints the estimate before the bind."""
    from usd_somigliana import estimate
    from usd_somigliana.cli import main

    monkeypatch.setattr(estimate, "free_memory", lambda: 1024)
    out = tmp_path / "bind.usdc"
    args = ["bind", str(small_demo_scene), "--cage", CAGE, "--meshes", LIMB, "-o", str(out)]
    assert main(args) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "--force" in err and "free memory" in err, err
    assert not out.exists()
    assert main([*args, "--force", "-v"]) == 0
    err = capsys.readouterr().err
    assert err.index("note: estimated: somigliana bind of 86 points") < err.index("bound ")
    assert out.exists()
