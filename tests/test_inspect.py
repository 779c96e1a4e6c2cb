"""Inspection layers: the values against independent computations, the layer's colours and
primvars, the command line end to end, and a real client (Blender's bpy) reading them."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import tolerances as tol
from numpy.testing import assert_allclose
from pxr import Sdf, Usd, UsdGeom

import usd_somigliana as us
import usd_somigliana.usd as su
from usd_somigliana import demo
from usd_somigliana.util.colors import ramp

#: The compression tolerance of the compressed binds here.
TOLERANCE = 1e-5


@pytest.fixture(scope="module")
def bound(tmp_path_factory, small_demo_scene):
    """(folder, scene, dense bind layer, compressed bind layer) of the small demo scene."""
    folder = small_demo_scene.parent
    dense, compressed = folder / "bind.usdc", folder / "compressed.usdc"
    su.bind_file(small_demo_scene, dense, demo.CAGE_PATH, [demo.LIMB_PATH], tolerance=None)
    su.bind_file(small_demo_scene, compressed, demo.CAGE_PATH, [demo.LIMB_PATH],
                 tolerance=TOLERANCE, min_ratio=None)
    return folder, small_demo_scene, dense, compressed


_STAGES: list = []        # the stages whose prims the tests hold (a prim needs its stage)


def _limb(path):
    stage = Usd.Stage.Open(str(path))
    _STAGES.append(stage)
    return stage.GetPrimAtPath(demo.LIMB_PATH)


def _numpy_binding(path):
    """The limb's binding computed again by the numpy API from the stored rest data."""
    binding, _ = su.read_binding(_limb(path))
    return us.somigliana_coordinates(binding.cage.points, binding.cage.faces, binding.points)


def test_influence_is_the_norm_of_the_vertices_coordinates(bound):
    _, _, dense, compressed = bound
    fresh = _numpy_binding(dense)
    vertex, _ = fresh.fields()                               # (N, V, 10)
    want = np.linalg.norm(vertex[:, [3, 7]], axis=2).sum(axis=1)
    got = su.inspect_influence(_limb(dense), [7, 3])
    # the file holds float32 numbers: each norm within float32 storage of the exact one
    assert_allclose(got, want, rtol=4 * tol.FLOAT32_STORAGE, atol=4 * tol.FLOAT32_STORAGE)
    # compressed: within what the compression stores (a share of the tolerance of the
    # largest entry, per block)
    scale = float(np.abs(vertex).max())
    assert_allclose(su.inspect_influence(_limb(compressed), [3, 7]), want, rtol=0,
                    atol=TOLERANCE * scale)


def test_face_influence_and_its_refusals(bound):
    _, scene, dense, _ = bound
    _, face = _numpy_binding(dense).fields()                 # (N, F, 7)
    got = su.inspect_face_influence(_limb(dense), 5)
    assert_allclose(got, np.linalg.norm(face[:, 5], axis=1), rtol=4 * tol.FLOAT32_STORAGE,
                    atol=4 * tol.FLOAT32_STORAGE)
    with pytest.raises(ValueError, match=r"/World/Limb: the cage face must be a triangle "
                                         r"index in 0\.\.\d+; got 100000"):
        su.inspect_face_influence(_limb(dense), 100000)
    with pytest.raises(ValueError, match=r"cage vertices must be indices in 0\.\.\d+"):
        su.inspect_influence(_limb(dense), [-1])
    mvc = scene.parent / "mvc.usdc"
    su.bind_file(scene, mvc, demo.CAGE_PATH, [demo.LIMB_PATH], coordinates="meanValue",
                 tolerance=None)
    with pytest.raises(ValueError, match="meanValue coordinates have no face coordinates"):
        su.inspect_face_influence(_limb(mvc), 0)


def test_outside_names_every_point_the_binding_extended(bound, tmp_path):
    _, scene, _, _ = bound
    stage = Usd.Stage.Open(str(scene))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(demo.LIMB_PATH))
    points = np.asarray(mesh.GetPointsAttr().Get(), dtype=np.float64)
    points[:5] *= 40.0                                       # far outside the cage
    moved = tmp_path / "moved.usda"
    stage.GetRootLayer().Export(str(moved))
    moved_stage = Usd.Stage.Open(str(moved))
    UsdGeom.Mesh(moved_stage.GetPrimAtPath(demo.LIMB_PATH)).GetPointsAttr().Set(
        points.astype(np.float32))
    moved_stage.GetRootLayer().Save()
    bind = tmp_path / "bind.usdc"
    su.bind_file(moved, bind, demo.CAGE_PATH, [demo.LIMB_PATH], tolerance=None)
    binding, _ = su.read_binding(_limb(bind))
    category, distance = su.inspect_outside(_limb(bind))
    assert np.array_equal(np.flatnonzero(category), np.sort(binding.extension.index))
    assert set(category[:5]) == {1} and np.all(distance[:5] > 0) and not distance[5:].any()


def test_error_is_within_the_tolerance_and_refused_for_dense_bindings(bound):
    _, _, dense, compressed = bound
    error = su.inspect_error(_limb(compressed))
    assert error.shape == (_numpy_binding(compressed).n_points,)
    assert 0.0 < error.max() <= TOLERANCE
    with pytest.raises(ValueError, match="stored dense and exact"):
        su.inspect_error(_limb(dense))


def test_stretch_is_what_the_bake_writes_at_that_frame(bound, tmp_path):
    _, _, dense, _ = bound
    baked = tmp_path / "baked.usdc"
    su.deform_file(dense, baked, "4", stretch_primvars=True)
    want = np.asarray(_limb(baked).GetAttribute("primvars:somigliana:stretch").Get(4.0))
    stage = Usd.Stage.Open(str(dense))
    got = su.inspect_stretch(stage, stage.GetPrimAtPath(demo.LIMB_PATH), 4)
    assert_allclose(got, want, rtol=0, atol=0)
    assert not stage.GetRootLayer().dirty                 # nothing written to the stage


def test_the_layer_holds_the_values_and_their_colours(bound, tmp_path):
    _, _, dense, _ = bound
    out = tmp_path / "influence.usda"
    before = dense.read_bytes()
    found = su.inspect_file(dense, out, demo.LIMB_PATH, influence=[3])
    assert dense.read_bytes() == before                    # the input is untouched
    layer = Sdf.Layer.FindOrOpen(str(out))
    assert list(layer.subLayerPaths) == [str(dense)]         # absolute: another folder
    assert f"from {found.low:.6g} (dark blue) to {found.high:.6g} (yellow)" in layer.comment
    prim = _limb(out)
    values = np.asarray(prim.GetAttribute(su.INSPECT_PRIMVAR).Get())
    colors = np.asarray(prim.GetAttribute("primvars:displayColor").Get())
    assert_allclose(values, found.values.astype(np.float32), rtol=0, atol=0)
    assert_allclose(colors, ramp(found.values, found.low, found.high).astype(np.float32),
                    rtol=0, atol=0)
    primvar = UsdGeom.PrimvarsAPI(prim).GetPrimvar("displayColor")
    assert primvar.GetInterpolation() == UsdGeom.Tokens.vertex
    assert len(colors) == len(UsdGeom.Mesh(prim).GetPointsAttr().Get())
    with pytest.raises(ValueError, match="exactly one of"):
        su.inspect_file(dense, tmp_path / "x.usda", demo.LIMB_PATH, influence=[3],
                        outside=True)


def test_the_ramp_runs_dark_to_light_and_clamps():
    colors = ramp(np.array([-1.0, 0.0, 0.5, 1.0, 2.0, np.nan]), 0.0, 1.0)
    lightness = colors @ [0.2126, 0.7152, 0.0722]            # relative luminance (linear)
    assert np.all(np.diff(lightness[1:4]) > 0)
    assert_allclose(colors[0], colors[1]) and assert_allclose(colors[4], colors[3])
    assert_allclose(colors[5], colors[1])
    assert_allclose(ramp(np.array([3.0]), 3.0, 3.0), ramp(np.array([0.5]), 0.0, 1.0))


def test_the_command_line_writes_the_layer_and_refuses_what_it_must(bound, run_cli, tmp_path):
    _, scene, dense, compressed = bound
    out = tmp_path / "error.usda"
    result = run_cli("inspect", compressed, "--prim", demo.LIMB_PATH, "--error", "-o", out)
    assert result.returncode == 0, result.stderr
    assert "compressed binding's error per point" in result.stdout and out.is_file()
    result = run_cli("inspect", dense, "--prim", demo.LIMB_PATH, "--error", "-o",
                     tmp_path / "no.usda")
    assert result.returncode == 1 and "stored dense and exact" in result.stderr
    assert not (tmp_path / "no.usda").exists()
    # an output the input composes is refused, naming both
    result = run_cli("inspect", dense, "--prim", demo.LIMB_PATH, "--outside", "-o", scene)
    assert result.returncode == 1 and str(scene) in result.stderr
    result = run_cli("inspect", dense, "--prim", demo.LIMB_PATH, "-o", tmp_path / "u.usda")
    assert result.returncode == 2 and "one of the arguments" in result.stderr
    result = run_cli("inspect", dense, "--prim", demo.LIMB_PATH, "--influence", "x",
                     "-o", tmp_path / "u.usda")
    assert result.returncode == 2 and "cage vertex indices" in result.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["error.usda"]   # no temp left


def _bpy_python() -> str | None:
    """A Python that imports Blender's bpy: USD_SOMIGLIANA_BPY_PYTHON, or this one."""
    given = os.environ.get("USD_SOMIGLIANA_BPY_PYTHON")
    if given:
        return given
    return sys.executable if importlib.util.find_spec("bpy") is not None else None


@pytest.mark.skipif(_bpy_python() is None, reason="Blender's bpy is not installed (set "
                                                  "USD_SOMIGLIANA_BPY_PYTHON to a Python "
                                                  "that has it)")
def test_blender_shows_the_colours_and_values_of_the_layer(bound, tmp_path):
    _, _, dense, _ = bound
    out = tmp_path / "influence.usda"
    found = su.inspect_file(dense, out, demo.LIMB_PATH, influence=[3, 4])
    script = textwrap.dedent(f"""
        import json, bpy
        bpy.ops.wm.read_factory_settings(use_empty=True)
        bpy.ops.wm.usd_import(filepath={str(out)!r})
        mesh = next(o.data for o in bpy.data.objects if o.type == "MESH")
        colors = mesh.color_attributes["displayColor"]
        values = mesh.attributes["somigliana:inspect"]
        print(json.dumps({{"domain": colors.domain,
                          "colors": [list(c.color)[:3] for c in colors.data],
                          "values": [v.value for v in values.data]}}))
        """)
    result = subprocess.run([_bpy_python(), "-c", script], capture_output=True, text=True,
                            timeout=600, check=False)
    assert result.returncode == 0, result.stderr
    shown = json.loads(result.stdout.strip().splitlines()[-1])
    assert shown["domain"] == "POINT"
    assert_allclose(np.array(shown["colors"]), found.colors, rtol=0,
                    atol=tol.FLOAT32_STORAGE * 2)
    assert_allclose(np.array(shown["values"]), found.values, rtol=2 * tol.FLOAT32_STORAGE)
