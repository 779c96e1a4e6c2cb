"""Cages that ride on cages (issue "Several cages per mesh", item 3): when a bound prim's
cage is itself bound, one bake evaluates the cage first at every frame and the prims it
drives from its baked points, equal to baking the cage in a pass of its own and the mesh in
a second over it; masking the mesh evaluates the cage without writing it; a cycle of cages
is refused with nothing written."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import tolerances as tol
from numpy.testing import assert_allclose
from pxr import Sdf, Usd, UsdGeom, Vt

import usd_somigliana.usd as su
from usd_somigliana import demo

OUTER = "/World/Outer"
FRAMES = "1:6"


def _outer_pose(v: np.ndarray, t: float) -> np.ndarray:
    """The outer cage at phase t: a bend about x growing along y, and a swelling."""
    y = (v[:, 1] - v[:, 1].min()) / np.ptp(v[:, 1])
    a = 0.5 * t * y
    c, s = np.cos(a), np.sin(a)
    out = np.c_[v[:, 0], c * v[:, 1] - s * v[:, 2], s * v[:, 1] + c * v[:, 2]]
    return out * (1.0 + 0.1 * t)


@pytest.fixture(scope="module")
def chain(tmp_path_factory) -> Path:
    """The demo limb bound to the demo cage, which is bound to an outer cage (the demo cage
    grown by 1.4 about its centre, animated over 6 frames)."""
    folder = tmp_path_factory.mktemp("chain")
    scene = demo.write_demo_scene(folder / "scene.usda", n_around=12, n_rows=8, n_rings=4,
                                  frames=6)
    stage = Usd.Stage.Open(str(scene))
    inner = UsdGeom.Mesh(stage.GetPrimAtPath(demo.CAGE_PATH))
    rest = np.asarray(inner.GetPointsAttr().Get(), dtype=np.float64)
    centre = rest.mean(axis=0)
    grown = centre + 1.4 * (rest - centre)
    outer = UsdGeom.Mesh.Define(stage, OUTER)
    outer.GetFaceVertexCountsAttr().Set(inner.GetFaceVertexCountsAttr().Get())
    outer.GetFaceVertexIndicesAttr().Set(inner.GetFaceVertexIndicesAttr().Get())
    points = outer.GetPointsAttr()
    points.Set(Vt.Vec3fArray.FromNumpy(grown.astype(np.float32)))
    for k in range(1, 7):
        posed = centre + _outer_pose(grown - centre, (k - 1) / 5)
        points.Set(Vt.Vec3fArray.FromNumpy(posed.astype(np.float32)), k)
    stage.GetRootLayer().Save()
    su.bind_file(scene, folder / "cage.bind.usdc", OUTER, [demo.CAGE_PATH], tolerance=None)
    su.bind_file(folder / "cage.bind.usdc", folder / "bind.usdc", demo.CAGE_PATH,
                 [demo.LIMB_PATH], tolerance=None)
    return folder / "bind.usdc"


def _points(path: Path, prim: str, frame: float) -> np.ndarray:
    stage = Usd.Stage.Open(str(path))
    value = UsdGeom.PointBased(stage.GetPrimAtPath(prim)).GetPointsAttr().Get(frame)
    return np.asarray(value, dtype=np.float64)


def test_one_bake_of_a_chain_equals_the_cage_baked_first_and_the_mesh_over_it(chain):
    folder = chain.parent
    report = su.deform_file(chain, folder / "one.usdc", FRAMES)
    assert set(report.prims) == {Sdf.Path(demo.CAGE_PATH), Sdf.Path(demo.LIMB_PATH)}
    # two passes: the cage alone, then the limb on a stage where the cage's bake is stronger
    # and the cage's binding is taken away (deleted from its apiSchemas), so that the limb's
    # bake reads the baked points as any animated cage's
    su.deform_file(chain, folder / "cage.usdc", FRAMES, prims=[demo.CAGE_PATH])
    over = Sdf.Layer.CreateNew(str(folder / "over.usda"))
    over.subLayerPaths = ["./cage.usdc", "./bind.usdc"]
    spec = Sdf.CreatePrimInLayer(over, demo.CAGE_PATH)
    spec.specifier = Sdf.SpecifierOver
    spec.SetInfo("apiSchemas", Sdf.TokenListOp.Create(deletedItems=[su.SCHEMA_NAME]))
    over.Save()
    assert Sdf.Path(demo.CAGE_PATH) not in [p.GetPath() for p in
                                            su.bound_prims(Usd.Stage.Open(over))]
    su.deform_file(folder / "over.usda", folder / "two.usdc", FRAMES, prims=[demo.LIMB_PATH])
    size = float(np.ptp(_points(chain, demo.LIMB_PATH, 1), axis=0).max())
    moved = 0.0
    for frame in range(1, 7):
        one_limb = _points(folder / "one.usdc", demo.LIMB_PATH, frame)
        assert_allclose(one_limb, _points(folder / "two.usdc", demo.LIMB_PATH, frame),
                        rtol=0, atol=tol.FLOAT32_EVAL * size)
        assert_allclose(_points(folder / "one.usdc", demo.CAGE_PATH, frame),
                        _points(folder / "cage.usdc", demo.CAGE_PATH, frame), rtol=0,
                        atol=tol.FLOAT32_EVAL * size)
        moved = max(moved, float(np.abs(one_limb - _points(chain, demo.LIMB_PATH, 1)).max()))
    assert moved > 0.05 * size                      # the outer cage's motion reached the limb


def test_masking_the_mesh_evaluates_its_cage_without_writing_it(chain):
    folder = chain.parent
    full = folder / "full.usdc"
    su.deform_file(chain, full, FRAMES)
    masked = folder / "masked.usdc"
    report = su.deform_file(chain, masked, FRAMES, prims=[demo.LIMB_PATH])
    assert report.prims == [Sdf.Path(demo.LIMB_PATH)]
    layer = Sdf.Layer.FindOrOpen(str(masked))
    assert layer.GetPrimAtPath(demo.CAGE_PATH) is None
    for frame in (1, 4, 6):
        assert_allclose(_points(masked, demo.LIMB_PATH, frame),
                        _points(full, demo.LIMB_PATH, frame), rtol=0, atol=0)


def test_a_cycle_of_cages_is_refused_naming_its_prims_and_nothing_is_written(chain, run_cli):
    folder = chain.parent
    # the outer cage bound to the limb's cage, which is bound to the outer cage
    su.bind_file(chain, folder / "cycle.usdc", demo.CAGE_PATH, [OUTER], tolerance=None)
    out = folder / "cycle.deformed.usdc"
    result = run_cli("deform", folder / "cycle.usdc", "--frames", FRAMES, "-o", out)
    assert result.returncode == 1
    assert "the cages form a cycle" in result.stderr
    assert OUTER in result.stderr and demo.CAGE_PATH in result.stderr
    assert not out.exists()


def test_info_says_which_cages_ride_on_cages(chain, run_cli):
    result = run_cli("info", chain)
    assert result.returncode == 0, result.stderr
    assert (f"cage         {demo.CAGE_PATH} (itself bound to {OUTER}: deform bakes it first)"
            in result.stdout)
