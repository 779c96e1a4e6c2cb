"""Nothing lost: no command writes over a layer that its input composes, an input whose
arcs do not resolve is an error naming them, and frame specs read as OpenUSD's tools read
them. End to end, through ``usdsomigliana`` in a subprocess, on files in tmp_path.
"""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path

import pytest
from pxr import Sdf, Usd, UsdGeom

import usd_somigliana.usd as su
from usd_somigliana import demo
from usd_somigliana.usd.composition import composed_layer_paths, unresolved_arcs

LIMB, CAGE = demo.LIMB_PATH, demo.CAGE_PATH


def _refused(result, output, *patterns):
    """Exit 1 with one line ``error: ...`` that names the output and matches patterns."""
    assert result.returncode == 1, result.stderr
    lines = [ln for ln in result.stderr.strip().splitlines() if ln.startswith("error: ")]
    assert len(lines) == 1, result.stderr
    assert str(output) in lines[0], lines[0]
    for pattern in patterns:
        assert re.search(pattern, lines[0]), lines[0]


def _snapshot(folder: Path) -> dict:
    """Every file under folder with its bytes (what must survive a refused run)."""
    return {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()}


@pytest.fixture()
def shot(tmp_path, small_demo_scene, run_cli):
    """A folder with scene.usda, bind.usdc (sublayers it) and deformed.usdc (sublayers
    bind.usdc), made by the command line as the README does."""
    scene = tmp_path / "scene.usda"
    shutil.copy(small_demo_scene, scene)
    bound = run_cli("bind", scene, "--cage", CAGE, "--meshes", LIMB, "--tolerance", "0",
                    "-o", tmp_path / "bind.usdc")
    assert bound.returncode == 0, bound.stderr
    baked = run_cli("deform", tmp_path / "bind.usdc", "--frames", "1:4",
                    "-o", tmp_path / "deformed.usdc")
    assert baked.returncode == 0, baked.stderr
    return tmp_path


def test_deform_refuses_an_output_that_is_a_sublayer_of_a_sublayer(shot, run_cli):
    before = _snapshot(shot)
    result = run_cli("deform", "bind.usdc", "--frames", "1:4", "-o", "scene.usda", cwd=shot)
    _refused(result, shot / "scene.usda", "a layer that .*bind.usdc composes")
    assert _snapshot(shot) == before


def test_bind_refuses_an_output_that_its_input_sublayers(shot, run_cli):
    before = _snapshot(shot)
    result = run_cli("bind", "deformed.usdc", "--cage", CAGE, "--meshes", LIMB, "-o",
                     "bind.usdc", cwd=shot)
    _refused(result, shot / "bind.usdc", "deformed.usdc composes")
    assert _snapshot(shot) == before


def test_the_input_itself_is_refused_with_exit_1(shot, run_cli):
    result = run_cli("deform", "bind.usdc", "--frames", "1:4", "-o", "./bind.usdc", cwd=shot)
    _refused(result, shot / "bind.usdc", "is the input")


@pytest.mark.parametrize("link", ["symlink", "hardlink"])
def test_an_output_that_links_to_a_composed_layer_is_refused(shot, run_cli, link):
    alias = shot / "alias.usda"
    (os.symlink if link == "symlink" else os.link)(shot / "scene.usda", alias)
    before = _snapshot(shot)
    result = run_cli("deform", "bind.usdc", "--frames", "1:4", "-o", alias, cwd=shot)
    _refused(result, alias, "composes")
    assert _snapshot(shot) == before


def _chunks(shot, run_cli) -> list[Path]:
    paths = []
    for spec in ("1:2", "3:4"):
        out = shot / f"c{spec.replace(':', '-')}.usdc"
        result = run_cli("deform", "bind.usdc", "--frames", spec, "--within", "1:4", "-o",
                         out, cwd=shot)
        assert result.returncode == 0, result.stderr
        paths.append(out)
    return paths


def test_stitch_refuses_a_layer_of_the_chunks_input_as_output_or_manifest(shot, run_cli):
    chunks = _chunks(shot, run_cli)
    before = _snapshot(shot)
    result = run_cli("stitch", *chunks, "-o", "scene.usda", cwd=shot)
    _refused(result, shot / "scene.usda", "composes")
    result = run_cli("stitch", *chunks, "--manifest", "scene.usda", "-o", "shot.usda",
                     cwd=shot)
    _refused(result, shot / "scene.usda", "manifest")
    result = run_cli("stitch", *chunks, "-o", chunks[0], cwd=shot)
    _refused(result, chunks[0], "chunk")
    assert _snapshot(shot) == before


def test_value_clips_and_their_manifest_are_layers_of_a_stitched_stage(shot, run_cli):
    chunks = _chunks(shot, run_cli)
    result = run_cli("stitch", *chunks, "-o", "shot.usda", cwd=shot)
    assert result.returncode == 0, result.stderr
    stage = Usd.Stage.Open(str(shot / "shot.usda"))
    layers = composed_layer_paths(stage)
    for path in (*chunks, shot / "shot.manifest.usda", shot / "scene.usda"):
        assert os.path.realpath(path) in layers
    before = _snapshot(shot)
    for target in (chunks[1], shot / "shot.manifest.usda"):
        result = run_cli("deform", "shot.usda", "--frames", "1:4", "-o", target, cwd=shot)
        _refused(result, target, "composes")
    assert _snapshot(shot) == before


def test_a_chunked_bake_refuses_a_chunk_folder_that_holds_a_layer_of_the_input(
        tmp_path, small_demo_scene, run_cli):
    folder = tmp_path / "shot.chunks"
    folder.mkdir()
    shutil.copy(small_demo_scene, folder / "scene.usda")
    bound = run_cli("bind", folder / "scene.usda", "--cage", CAGE, "--meshes", LIMB,
                    "--tolerance", "0", "-o", tmp_path / "bind.usdc")
    assert bound.returncode == 0, bound.stderr
    before = _snapshot(tmp_path)
    for extra in (["--plan"], ["--workers", "1"]):
        result = run_cli("deform", "bind.usdc", "--frames", "1:4", "--chunk", "2", *extra,
                         "-o", "shot.usda", cwd=tmp_path)
        _refused(result, folder, "chunk folder", "holds")
    assert _snapshot(tmp_path) == before


@pytest.mark.parametrize("arc", ["reference", "payload"])
def test_referenced_and_payloaded_layers_are_never_replaced(tmp_path, small_demo_scene,
                                                            run_cli, arc):
    asset = tmp_path / "asset.usda"
    shutil.copy(small_demo_scene, asset)
    stage = Usd.Stage.CreateNew(str(tmp_path / "shot.usda"))
    world = stage.DefinePrim("/World")
    arcs = world.GetReferences() if arc == "reference" else world.GetPayloads()
    (arcs.AddReference if arc == "reference" else arcs.AddPayload)("./asset.usda", "/World")
    stage.GetRootLayer().Save()
    before = _snapshot(tmp_path)
    result = run_cli("bind", "shot.usda", "--cage", CAGE, "--meshes", LIMB, "-o",
                     "asset.usda", cwd=tmp_path)
    _refused(result, asset, "shot.usda composes")
    assert _snapshot(tmp_path) == before
    result = run_cli("bind", "shot.usda", "--cage", CAGE, "--meshes", LIMB, "--tolerance",
                     "0", "-o", "bind.usdc", cwd=tmp_path)
    assert result.returncode == 0, result.stderr


def test_a_moved_binding_names_the_sublayer_it_cannot_find(shot, tmp_path_factory, run_cli):
    elsewhere = tmp_path_factory.mktemp("elsewhere")
    for name in ("bind.usdc", "deformed.usdc"):
        shutil.copy(shot / name, elsewhere / name)
    missing = str(elsewhere / "scene.usda")
    for args in (["deform", "bind.usdc", "--frames", "1:4", "-o", "out.usdc"],
                 ["deform", "bind.usdc", "--frames", "1:4", "--mask", LIMB, "-o", "out.usdc"],
                 ["info", "bind.usdc"], ["info", "deformed.usdc"]):
        result = run_cli(*args, cwd=elsewhere)
        assert result.returncode == 1, (args, result.stderr)
        error = [ln for ln in result.stderr.splitlines() if ln.startswith("error: ")]
        assert len(error) == 1 and "does not compose" in error[0], result.stderr
        assert missing in error[0] and "bind.usdc" in error[0], error[0]
        assert not (elsewhere / "out.usdc").exists()


def test_stitch_of_chunks_whose_input_does_not_compose_is_an_error(shot, run_cli):
    chunks = _chunks(shot, run_cli)
    os.rename(shot / "scene.usda", shot / "renamed.usda")
    result = run_cli("stitch", *chunks, "-o", "shot.usda", cwd=shot)
    assert result.returncode == 1, result.stderr
    assert "does not compose" in result.stderr and "scene.usda" in result.stderr
    assert not (shot / "shot.usda").exists()


def test_unresolved_arcs_lists_each_missing_sublayer_reference_and_payload(tmp_path):
    stage = Usd.Stage.CreateNew(str(tmp_path / "root.usda"))
    stage.GetRootLayer().subLayerPaths.append("./gone.usda")
    stage.DefinePrim("/R").GetReferences().AddReference("./no_ref.usda", "/R")
    stage.DefinePrim("/P").GetPayloads().AddPayload("./no_payload.usda", "/P")
    stage.GetRootLayer().Save()
    found = unresolved_arcs(Usd.Stage.Open(str(tmp_path / "root.usda")))
    for name in ("gone.usda", "no_ref.usda", "no_payload.usda"):
        assert sum(name in text for text in found) == 1, found


def test_a_binding_names_a_scene_in_its_folder_relatively_and_elsewhere_absolutely(
        tmp_path, small_demo_scene):
    shutil.copy(small_demo_scene, tmp_path / "scene.usda")
    (tmp_path / "publish").mkdir()
    su.bind_file(tmp_path / "scene.usda", tmp_path / "bind.usdc", CAGE, [LIMB])
    su.bind_file(tmp_path / "scene.usda", tmp_path / "publish" / "bind.usdc", CAGE, [LIMB])
    near = Sdf.Layer.OpenAsAnonymous(str(tmp_path / "bind.usdc"))
    far = Sdf.Layer.OpenAsAnonymous(str(tmp_path / "publish" / "bind.usdc"))
    assert list(near.subLayerPaths) == ["./scene.usda"]
    assert list(far.subLayerPaths) == [str(tmp_path / "scene.usda").replace(os.sep, "/")]
    # the published binding keeps composing when copied on its own
    (tmp_path / "copy").mkdir()
    shutil.copy(tmp_path / "publish" / "bind.usdc", tmp_path / "copy" / "bind.usdc")
    stage = Usd.Stage.Open(str(tmp_path / "copy" / "bind.usdc"))
    assert unresolved_arcs(stage) == []
    assert su.bound_prims(stage)


def test_negative_frames_after_a_space_and_reversed_ranges(shot, run_cli):
    result = run_cli("deform", "bind.usdc", "--frames", "-2:1", "-o", "neg.usdc", cwd=shot)
    assert result.returncode == 0, result.stderr
    stage = Usd.Stage.Open(str(shot / "neg.usdc"))
    attr = UsdGeom.Mesh(stage.GetPrimAtPath(LIMB)).GetPointsAttr()
    assert attr.GetTimeSamples() == [-2.0, -1.0, 0.0, 1.0]
    result = run_cli("deform", "bind.usdc", "--frames", "-2:1", "--within", "-3:2", "-o",
                     "neg2.usdc", cwd=shot)
    assert result.returncode == 0, result.stderr
    result = run_cli("deform", "bind.usdc", "--frames", "4:1", "-o", "rev.usdc", cwd=shot)
    assert result.returncode == 2 and "runs backwards" in result.stderr, result.stderr
    assert "4:1x-1" in result.stderr
    result = run_cli("deform", "bind.usdc", "--frames", "4:1x-1", "-o", "rev.usdc", cwd=shot)
    assert result.returncode == 0, result.stderr
