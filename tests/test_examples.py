"""The scripts in examples/ run, in a subprocess, on small scenes in tmp_path."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import tolerances as tol
from cages import SHARED_DATA
from pxr import Sdf, Usd, UsdGeom

import usd_somigliana
import usd_somigliana.usd
from usd_somigliana import demo

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
IMPORT_ROOT = str(Path(usd_somigliana.__file__).resolve().parents[1])
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def run_example(name, *args, cwd, extra_path=()):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [*map(str, extra_path), IMPORT_ROOT]
        + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]))
    env["MPLBACKEND"] = "Agg"
    return subprocess.run([sys.executable, str(EXAMPLES / name), *map(str, args)], cwd=cwd,
                          env=env, capture_output=True, text=True, timeout=600, check=False)


def _has_matplotlib() -> bool:
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return False
    return True


def _png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


@pytest.mark.skipif(not _has_matplotlib(), reason="matplotlib is not installed")
def test_compare_renders_a_png_of_the_small_demo_limb(tmp_path):
    out = tmp_path / "compare.png"
    result = run_example("compare.py", "--small", "-o", out, cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    width, height = _png_size(out)
    assert width > height > 500
    assert "wrote" in result.stdout and str(out) in result.stdout
    assert sorted(p.name for p in tmp_path.iterdir()) == ["compare.png"]  # no temp file left


@pytest.mark.skipif(not _has_matplotlib(), reason="matplotlib is not installed")
def test_compare_on_the_garment_asset(tmp_path):
    if not (SHARED_DATA / "clothing" / "cage.obj").exists():
        pytest.skip("../shared/data/clothing is not available")
    out = tmp_path / "garment.png"
    result = run_example("compare.py", "--data", SHARED_DATA / "clothing", "-o", out,
                         cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "garment: bound 5,021 points" in result.stdout
    assert _png_size(out)[0] > 0


def test_compare_without_matplotlib_says_so_and_writes_nothing(tmp_path):
    blocker = tmp_path / "blocker" / "matplotlib"
    blocker.mkdir(parents=True)
    (blocker / "__init__.py").write_text("raise ImportError('blocked for the test')\n")
    out = tmp_path / "compare.png"
    result = run_example("compare.py", "--small", "-o", out, cwd=tmp_path,
                         extra_path=[blocker.parent])
    assert result.returncode == 0, result.stderr
    assert "needs matplotlib" in result.stdout
    assert not out.exists()


def test_compare_with_a_missing_data_folder_fails(tmp_path):
    result = run_example("compare.py", "--data", tmp_path / "nowhere", "-o",
                         tmp_path / "x.png", cwd=tmp_path)
    if "needs matplotlib" in result.stdout:
        pytest.skip("matplotlib is not installed")
    assert result.returncode == 1
    assert "nowhere" in result.stderr and "cage.obj" in result.stderr


def test_layer_processing_writes_override_layers(tmp_path):
    out = tmp_path / "out"
    result = run_example("layer_processing.py", "--frames", "1:48x8", "--out", out,
                         cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    shot = out / "shot_deformed.usda"
    stage = Usd.Stage.Open(str(shot))
    assert [layer.identifier for layer in stage.GetLayerStack(includeSessionLayers=False)] == [
        str(shot), str(out / "deformed.usdc"), str(out / "bind.usdc"), str(out / "scene.usda")]
    # The override layers hold only overs; the scene itself is untouched.
    for name in ("bind.usdc", "deformed.usdc"):
        specs = _prim_specs(Sdf.Layer.FindOrOpen(str(out / name)).pseudoRoot)
        assert specs and {s.specifier for s in specs} == {Sdf.SpecifierOver}, name
    limb = UsdGeom.Mesh(stage.GetPrimAtPath(demo.LIMB_PATH))
    assert limb.GetPointsAttr().GetTimeSamples() == [1.0, 9.0, 17.0, 25.0, 33.0, 41.0]
    scene = Usd.Stage.Open(str(out / "scene.usda"))
    assert not scene.GetPrimAtPath(demo.LIMB_PATH).HasAPI("SomiglianaBindingAPI")
    moved = np.abs(np.asarray(limb.GetPointsAttr().Get(25))
                   - np.asarray(limb.GetPointsAttr().Get(1))).max()
    assert moved > 0.5                              # the forearm rose at mid-animation


def _prim_specs(parent) -> list:
    out = []
    for child in parent.nameChildren:
        out += [child] + _prim_specs(child)
    return out


def test_pipeline_hook_walkthrough(tmp_path):
    out = tmp_path / "out"
    result = run_example("pipeline_hook.py", "--frames", "6", "--out", out, cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "actions: deformed, skipped, deformed, rebound"
    log = result.stderr
    assert "up to date (cage unchanged); skipping" in log
    assert "WARNING usd_somigliana.pipeline_hook: rebinding /World/Limb to /World/Cage" in log
    assert (out / "deformed.usdc.somigliana.json").is_file()


def test_pipeline_hook_rebind_keeps_every_binding_and_authored_parameter(tmp_path):
    """A rebind after a re-triangulated cage publish must not drop the other bound prims of
    the layer, nor reset their animated or non-default parameters."""
    import importlib.util

    from pxr import Vt

    import usd_somigliana.usd as su

    spec = importlib.util.spec_from_file_location("pipeline_hook", EXAMPLES / "pipeline_hook.py")
    hook = importlib.util.module_from_spec(spec)
    sys.modules["pipeline_hook"] = hook          # dataclasses look their module up there
    spec.loader.exec_module(hook)

    demo.write_demo_scene(tmp_path / "asset.usda", frames=4, n_around=12, n_rows=8)
    hook.publish_cage_animation(tmp_path / "cage_anim.usda", bend=40, twist=0, frames=4)
    shot = Sdf.Layer.CreateNew(str(tmp_path / "shot.usda"))
    shot.subLayerPaths[:] = ["./cage_anim.usda", "./asset.usda"]
    stage = Usd.Stage.Open(shot)
    dots = UsdGeom.Points.Define(stage, "/World/Dots")       # a second bound prim
    dots.GetPointsAttr().Set(Vt.Vec3fArray([(0.0, 0.0, 0.0), (0.1, 0.0, 0.0)]))
    shot.Save()
    bind = tmp_path / "bind.usdc"
    su.bind_file(tmp_path / "shot.usda", bind, demo.CAGE_PATH, [demo.LIMB_PATH, "/World/Dots"])
    layer = Sdf.Layer.FindOrOpen(str(bind))
    limb = Sdf.Path(demo.LIMB_PATH)
    env = layer.GetAttributeAtPath(limb.AppendProperty("somigliana:envelope"))
    layer.SetTimeSample(env.path, 1.0, 0.0)
    layer.SetTimeSample(env.path, 4.0, 1.0)
    layer.GetAttributeAtPath(limb.AppendProperty("somigliana:bulgeType")).default = \
        "sweptVolume"
    layer.Save()

    frames = su.parse_frames("1:4")
    assert hook.on_cage_publish(bind, tmp_path / "out.usdc", frames).action == "deformed"
    hook.publish_cage_animation(tmp_path / "cage_anim.usda", bend=40, twist=0, frames=4,
                                flip_diagonals=True)
    assert hook.on_cage_publish(bind, tmp_path / "out.usdc", frames).action == "rebound"

    stage = Usd.Stage.Open(str(bind))
    assert [str(p.GetPath()) for p in su.bound_prims(stage)] == [demo.LIMB_PATH, "/World/Dots"]
    prim = stage.GetPrimAtPath(demo.LIMB_PATH)
    assert su.binding_status(prim) == []
    assert prim.GetAttribute("somigliana:envelope").GetTimeSamples() == [1.0, 4.0]
    assert prim.GetAttribute("somigliana:bulgeType").Get() == "sweptVolume"


def test_farm_submit_runs_the_plan_as_farm_tasks(tmp_path):
    out = demo.run_demo(tmp_path / "demo")
    env_path = os.path.dirname(sys.executable) + os.pathsep + os.environ.get("PATH", "")
    target = tmp_path / "farm.usda"
    old = os.environ.get("PATH", "")
    os.environ["PATH"] = env_path  # the plan's commands name usdsomigliana, as farms run it
    try:
        result = run_example("farm_submit.py", out.bind, "--frames", "1:20", "--chunk", "8",
                             "-o", target, "--local", cwd=tmp_path)
    finally:
        os.environ["PATH"] = old
    assert result.returncode == 0, result.stderr
    assert "layer bake: 3 task(s)" in result.stdout
    assert "layer stitch (after bake): 1 task(s)" in result.stdout
    single = tmp_path / "single.usdc"
    usd_somigliana.usd.deform_file(out.bind, single, "1:20")
    a, b = Usd.Stage.Open(str(single)), Usd.Stage.Open(str(target))
    per_second = a.GetTimeCodesPerSecond()
    for t in (1.0, 8.0, 8.5, 9.0, 20.0):
        limb_a, limb_b = a.GetPrimAtPath("/World/Limb"), b.GetPrimAtPath("/World/Limb")
        size = max(1.0, float(np.abs(np.asarray(limb_a.GetAttribute("points").Get(t))).max()))
        for name, scale in (("points", size), ("velocities", 2 * per_second * size)):
            x = np.asarray(limb_a.GetAttribute(name).Get(t))
            y = np.asarray(limb_b.GetAttribute(name).Get(t))
            assert np.allclose(x, y, rtol=0, atol=tol.CHUNK_ROUNDING * scale), (name, t)
