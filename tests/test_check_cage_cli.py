"""``usdsomigliana check FILE --cage PRIM``: a cage checked before any bind, end to end."""

from __future__ import annotations

import shutil

import numpy as np
from pxr import Usd, UsdGeom

from usd_somigliana import demo

CAGE = demo.CAGE_PATH


def _edited_cage(scene, folder, edit):
    """A copy of the scene whose cage topology is edited: edit(counts, indices) -> both."""
    path = folder / "scene.usda"
    shutil.copy(scene, path)
    stage = Usd.Stage.Open(str(path))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(CAGE))
    counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get())
    indices = np.asarray(mesh.GetFaceVertexIndicesAttr().Get())
    counts, indices = edit(counts, indices)
    mesh.GetFaceVertexCountsAttr().Set(counts.tolist())
    mesh.GetFaceVertexIndicesAttr().Set(indices.tolist())
    stage.GetRootLayer().Save()
    return path


def test_a_good_cage_passes(small_demo_scene, run_cli):
    result = run_cli("check", small_demo_scene, "--cage", CAGE)
    assert result.returncode == 0, result.stdout + result.stderr
    assert result.stdout.strip().endswith(f"cage {CAGE}: 0 errors, 0 warnings")


def test_an_open_cage_fails_before_any_bind(tmp_path, small_demo_scene, run_cli):
    def drop_last_face(counts, indices):
        return counts[:-1], indices[:-counts[-1]]

    scene = _edited_cage(small_demo_scene, tmp_path, drop_last_face)
    result = run_cli("check", scene, "--cage", CAGE)
    assert result.returncode == 1, result.stdout + result.stderr
    assert "(usdSomigliana:cage:notClosed)" in result.stdout and CAGE in result.stdout
    assert "Failed!" in result.stdout
    bound = run_cli("bind", scene, "--cage", CAGE, "--meshes", demo.LIMB_PATH, "-o",
                    tmp_path / "bind.usdc")
    assert bound.returncode == 1 and "not closed" in bound.stderr


def test_an_inward_cage_and_a_missing_prim_are_errors(tmp_path, small_demo_scene, run_cli):
    def flip(counts, indices):
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        flipped = np.concatenate([indices[s:s + c][::-1] for s, c in zip(starts, counts)])
        return counts, flipped

    scene = _edited_cage(small_demo_scene, tmp_path, flip)
    result = run_cli("check", scene, "--cage", CAGE)
    assert result.returncode == 1 and "(usdSomigliana:cage:inward)" in result.stdout
    result = run_cli("check", scene, "--cage", "/World/Nothing")
    assert result.returncode == 1 and "(usdSomigliana:cage:missing)" in result.stdout


def test_time_without_cage_and_all_validators_with_cage_are_usage_errors(small_demo_scene,
                                                                         run_cli):
    assert run_cli("check", small_demo_scene, "--time", "2").returncode == 2
    result = run_cli("check", small_demo_scene, "--cage", CAGE, "--allValidators")
    assert result.returncode == 2
