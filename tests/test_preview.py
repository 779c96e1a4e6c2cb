"""The live preview behind the usdview menu, headless on real stages with their real session
layers: the points it shows are deform_stage's, its parameter overrides are the bake's, and
stopping it leaves the stage as it was. The usdview glue itself is tested where usdview's
Python modules import (the usd-core wheel has none)."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom

import usd_somigliana.usd as su
from usd_somigliana import demo
from usd_somigliana.parameters import parameter
from usd_somigliana.usd.preview import LivePreview, check_lines


@pytest.fixture(scope="module")
def bind_layer(small_demo_scene):
    path = small_demo_scene.parent / "preview.bind.usdc"
    su.bind_file(small_demo_scene, path, demo.CAGE_PATH, [demo.LIMB_PATH], tolerance=None)
    return path


def _points(stage, time):
    return np.asarray(UsdGeom.Mesh(stage.GetPrimAtPath(demo.LIMB_PATH)).GetPointsAttr()
                      .Get(time))


def _baked(bind_layer, frame, **parameters):
    """The limb's points at ``frame`` as deform_stage writes them into a layer of its own,
    with ``parameters`` authored on the prim as a user would (float attributes)."""
    stage = Usd.Stage.Open(str(bind_layer))
    prim = stage.GetPrimAtPath(demo.LIMB_PATH)
    with Usd.EditContext(stage, stage.GetSessionLayer()):
        for name, value in parameters.items():
            prim.GetAttribute(parameter(name).attribute).Set(value)
    layer = Sdf.Layer.CreateAnonymous(".usda")
    su.deform_stage(stage, f"{frame:g}", layer)
    stage.GetSessionLayer().subLayerPaths.insert(0, layer.identifier)
    return _points(stage, frame)


def test_the_preview_shows_deform_stages_points_at_every_frame_asked(bind_layer):
    stage = Usd.Stage.Open(str(bind_layer))
    rest = _points(stage, 3.0)
    preview = LivePreview(stage)
    assert preview.prims == [Sdf.Path(demo.LIMB_PATH)]
    for frame in (3.0, 5.0, 3.0):
        preview.update(frame)
        assert np.array_equal(_points(stage, frame), _baked(bind_layer, frame))
    assert not np.allclose(_points(stage, 5.0), rest)
    assert not stage.GetRootLayer().dirty                   # only the session layer moved
    preview.stop()
    assert list(stage.GetSessionLayer().subLayerPaths) == []
    assert np.array_equal(_points(stage, 3.0), rest)


def test_parameter_overrides_are_the_bakes_overrides(bind_layer):
    stage = Usd.Stage.Open(str(bind_layer))
    preview = LivePreview(stage, [demo.LIMB_PATH])
    preview.set_parameters(poisson_ratio=0.3, bulge=1.5, blend=0.5)
    preview.update(4.0)
    want = _baked(bind_layer, 4.0, poisson_ratio=0.3, bulge=1.5, blend=0.5)
    assert np.array_equal(_points(stage, 4.0), want)
    preview.set_parameters(poisson_ratio=None, bulge=None, blend=None)
    preview.update(4.0)
    assert np.array_equal(_points(stage, 4.0), _baked(bind_layer, 4.0))
    with pytest.raises(ValueError, match=r"bulge"):
        preview.set_parameters(bulge=-1.0)
    with pytest.raises(ValueError, match="overrides poisson_ratio, bulge, blend; got mode"):
        preview.set_parameters(mode="additive")
    preview.stop()


def test_inspection_colours_show_in_the_session_layer_and_go_with_the_preview(bind_layer):
    stage = Usd.Stage.Open(str(bind_layer))
    preview = LivePreview(stage)
    prim = stage.GetPrimAtPath(demo.LIMB_PATH)
    values = su.inspect_influence(prim, [3])
    colors = np.tile([0.1, 0.2, 0.3], (len(values), 1))
    preview.show(demo.LIMB_PATH, values, colors)
    shown = UsdGeom.PrimvarsAPI(prim).GetPrimvar("displayColor")
    assert np.allclose(np.asarray(shown.Get()), colors)
    preview.stop()
    assert not UsdGeom.PrimvarsAPI(stage.GetPrimAtPath(demo.LIMB_PATH)).HasPrimvar(
        "somigliana:inspect")


def test_check_lines_report_problems_or_say_all_is_well(bind_layer):
    stage = Usd.Stage.Open(str(bind_layer))
    assert check_lines(stage) == ["1 binding(s) checked: no problem"]
    UsdGeom.Mesh(stage.GetPrimAtPath(demo.LIMB_PATH)).GetPointsAttr().Set(
        np.zeros((5, 3), dtype=np.float32))                 # the point count changed
    lines = check_lines(stage, [demo.LIMB_PATH])
    assert lines and all(line.startswith(demo.LIMB_PATH) for line in lines)
    assert check_lines(stage, ["/World/Nope"]) == ["/World/Nope: no such prim"]


@pytest.mark.skipif(importlib.util.find_spec("pxr.Usdviewq") is None,
                    reason="usdview's Python modules are not installed (usd-core has none)")
def test_the_usdview_menu_registers_its_commands():
    from usd_somigliana import usdview

    registered = []

    class Registry:
        def registerCommandPlugin(self, name, label, fn):  # the documented signature
            registered.append((name, label, fn))
            return name

    usdview.SomiglianaPluginContainer().registerPlugins(Registry(), None)
    assert next(label for _, label, _ in registered) == "Live preview (toggle)"
    assert all(name.startswith("SomiglianaPluginContainer.") for name, _, _ in registered)
