"""Compressed bindings in USD: formatVersion 2 written by bind --tolerance, read, checked and
deformed like dense ones; formatVersion 1 still written for dense bindings and read; damaged
compressed bindings refused by deform and reported by check, with nothing written.

The scene is the demo limb (3,138 points in a 42-point cage), small enough for a test and
large enough that compression saves between 1.5x and 2x: with the default --min-ratio 2 the
CLI stores it dense, with --min-ratio 1.2 compressed, so both sides of the policy are run.
"""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
import tolerances as tol
from helpers import one_error_line, override_layer
from helpers import run_cli as run
from pxr import Sdf, Usd, UsdGeom, Vt

import usd_somigliana as us
import usd_somigliana.usd as su
from usd_somigliana import compression, demo
from usd_somigliana.usd import schema

LIMB, CAGE = demo.LIMB_PATH, demo.CAGE_PATH
TOLERANCE = 1e-5
FRAMES = "1:48x6"
#: Between the demo limb's measured saving (1.6x) and the default --min-ratio (2).
RATIO_BELOW = "1.2"


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return demo.write_demo_scene(tmp_path_factory.mktemp("scene") / "scene.usda")


#: What the compressed bind printed, by output path (its note is compared with info's).
_BIND_NOTES = {}


@pytest.fixture(scope="module")
def binds(scene, tmp_path_factory):
    """(dense bind layer, compressed bind layer) of the demo limb, by the CLI."""
    folder = tmp_path_factory.mktemp("binds")
    dense, packed = folder / "dense.usdc", folder / "compressed.usdc"
    common = [scene, "--cage", CAGE, "--meshes", LIMB]
    result = run("bind", *common, "--tolerance", "0", "-o", dense)
    assert result.returncode == 0, result.stderr
    result = run("bind", *common, "--tolerance", "1e-5", "--min-ratio", RATIO_BELOW,
                 "-o", packed)
    assert result.returncode == 0, result.stderr
    assert "compressed within 1e-05" in result.stderr and "formatVersion 2" in result.stderr
    _BIND_NOTES[packed] = result.stderr
    return dense, packed


def _limb(path):
    stage = Usd.Stage.Open(str(path))
    return stage, stage.GetPrimAtPath(LIMB)


def test_the_cli_default_stores_dense_where_compression_saves_less_than_2x(scene, tmp_path):
    out = tmp_path / "bind.usdc"
    result = run("bind", scene, "--cage", CAGE, "--meshes", LIMB, "-o", out)
    assert result.returncode == 0 and result.stderr == ""     # the default: quiet
    result = run("bind", scene, "--cage", CAGE, "--meshes", LIMB, "--tolerance", "1e-5",
                 "-o", out)
    assert result.returncode == 0, result.stderr
    assert re.search(r"would not be 2x smaller .* stored dense and exact \(formatVersion 1\)",
                     result.stderr), result.stderr
    _stage, prim = _limb(out)
    assert prim.GetAttribute(schema.FORMAT_VERSION_ATTR).Get() == schema.DENSE_FORMAT
    assert not prim.GetAttribute(schema.TOLERANCE).HasAuthoredValue()
    binding, _ = su.read_binding(prim)
    assert isinstance(binding, us.SomiglianaBinding)


def test_a_compressed_bind_is_formatversion_2_of_plain_arrays(binds):
    dense_path, packed_path = binds
    _stage, prim = _limb(packed_path)
    assert prim.GetAttribute(schema.FORMAT_VERSION_ATTR).Get() == schema.COMPRESSED_FORMAT
    assert prim.GetAttribute(schema.TOLERANCE).Get() == TOLERANCE
    assert len(prim.GetAttribute(schema.VERTEX_COORDINATES).Get()) == 0
    assert list(prim.GetAttribute(schema.VERTEX_COORDINATES_SHAPE).Get()) == [3138, 42, 10]
    assert su.binding_status(prim) == []
    binding, info = su.read_binding(prim, dtype=np.float32)
    assert isinstance(binding, us.CompressedBinding) and info.tolerance == TOLERANCE
    assert binding.dtype == np.float32 and 1.2 <= binding.ratio < 2.0
    # the factors are the file's arrays, viewed, not copied
    left = np.asarray(prim.GetAttribute(schema.COMPRESSED_ARRAYS["leftFactors"]).Get())
    assert sum(u.size for u in binding.leaf_u) == left.size
    assert info.stored_bytes == pytest.approx(binding.nbytes, rel=0.01)
    # a plain reader rebuilds the dense rows from the documented layout alone
    layout = {name: np.asarray(prim.GetAttribute(attr).Get())
              for name, attr in schema.COMPRESSED_ARRAYS.items()}
    rows = compression.CompressedBinding.from_layout(
        "somigliana", binding.cage, info.rest_points, TOLERANCE, layout).dense_rows()
    _dense_stage, dense_prim = _limb(dense_path)
    dense, _ = su.read_binding(dense_prim)
    exact = np.hstack([x.reshape(len(rows), -1) for x in dense.fields()])
    assert np.abs(rows - exact).max() <= 0.1 * np.abs(exact).max()   # blocks, not noise
    probe = us.deform(dense, binding.cage.points * [1.0, 1.3, 1.0])
    extent = float(np.ptp(binding.cage.points, axis=0).max())
    assert np.abs(us.deform(binding, binding.cage.points * [1.0, 1.3, 1.0]) - probe).max() \
        <= TOLERANCE * extent + tol.CHUNK_ROUNDING * np.abs(probe).max()


def test_a_compressed_binding_read_from_its_file_multiplies_with_the_bind_s_compiled_product(
        binds):
    """A file's factors are read-only, a bind's are not: both go to the compiled product
    as read-only views, so the product compiled for a bind is the one a deform of its file
    runs (numba compiles once per type; a first deform after a bind compiled it again)."""
    from usd_somigliana.kernels.compressed import leaf_products

    _dense, packed_path = binds
    _stage, prim = _limb(packed_path)
    read, info = su.read_binding(prim, dtype=np.float32)
    assert not read.leaf_u[0].flags.writeable
    built = us.somigliana_coordinates(read.cage.points, read.cage.faces, info.rest_points,
                                      tolerance=TOLERANCE, dtype=np.float32)
    assert isinstance(built, us.CompressedBinding) and built.leaf_u[0].flags.writeable
    c = np.random.default_rng(2).standard_normal((read.n_columns, 3))
    built.product(c, np.float32)
    compiled = set(leaf_products.signatures)
    got = read.product(c, np.float32)
    assert set(leaf_products.signatures) == compiled
    assert got.shape == (read.n_points, 3)


def test_info_reports_the_stored_and_dense_sizes_the_tolerance_and_the_ratio(binds):
    dense_path, packed_path = binds
    result = run("info", "--json", packed_path)
    assert result.returncode == 0, result.stderr
    (summary,) = json.loads(result.stdout)["boundPrims"]
    assert summary["storage"] == "compressed" and summary["tolerance"] == TOLERANCE
    assert 1.2 <= summary["denseMB"] / summary["MB"] < 2.0
    assert summary["denseMB"] == pytest.approx(4 * 3138 * (10 * 42 + 7 * 80) / 1e6)
    text = run("info", packed_path).stdout
    found = re.search(r"([\d.,]+ MiB) compressed within 1e-05 \(([\d.,]+ MiB) dense, "
                      r"(1\.\dx smaller)\)", text)
    assert found, text
    # bind's note says the same sizes and ratio as info (one formatter, one byte count)
    stored, dense, ratio = found.groups()
    assert f"{stored} instead of {dense} dense ({ratio};" in _BIND_NOTES[packed_path], _BIND_NOTES[packed_path]
    (summary,) = json.loads(run("info", "--json", dense_path).stdout)["boundPrims"]
    assert summary["storage"] == "dense" and summary["tolerance"] is None
    assert summary["MB"] == summary["denseMB"]


def test_compressed_and_dense_bakes_agree_within_the_tolerance(binds, tmp_path):
    """The CLI bakes of both bindings (float32 points, the local variant with the demo's
    bulge) differ by at most tolerance x the cage's extent, plus float32 evaluation."""
    dense_path, packed_path = binds
    outs = []
    for name, source in (("dense", dense_path), ("compressed", packed_path)):
        out = tmp_path / f"{name}.usdc"
        result = run("deform", source, "--frames", FRAMES, "-o", out)
        assert result.returncode == 0, result.stderr
        outs.append(out)
    stage_d, limb_d = _limb(outs[0])
    _stage_c, limb_c = _limb(outs[1])
    cage = UsdGeom.Mesh(stage_d.GetPrimAtPath(CAGE)).GetPointsAttr()
    points_d = UsdGeom.Mesh(limb_d).GetPointsAttr()
    points_c = UsdGeom.Mesh(limb_c).GetPointsAttr()
    times = points_d.GetTimeSamples()
    assert times == points_c.GetTimeSamples() and len(times) == 8
    worst = 0.0
    for t in times:
        extent = float(np.ptp(np.asarray(cage.Get(t)), axis=0).max())
        a, b = np.asarray(points_d.Get(t)), np.asarray(points_c.Get(t))
        worst = max(worst, np.abs(a - b).max() / extent)
        assert np.abs(a - b).max() <= TOLERANCE * extent + tol.CHUNK_ROUNDING * np.abs(a).max()
    assert worst > 0.0      # two different bindings, not one file twice


def test_formatversion_1_is_written_for_dense_binds_and_a_rebind_drops_compressed_data(scene):
    stage = Usd.Stage.Open(str(scene))
    layer = Sdf.Layer.CreateAnonymous(".usda")
    stage.GetSessionLayer().subLayerPaths.append(layer.identifier)
    su.bind(stage, CAGE, LIMB, layer=layer, tolerance=TOLERANCE, min_ratio=None)
    spec = layer.GetPrimAtPath(LIMB)
    assert schema.COMPRESSED_ARRAYS["leftFactors"] in spec.properties
    su.bind(stage, CAGE, LIMB, layer=layer)                       # dense, exact
    assert spec.GetAttributeAtPath(spec.path.AppendProperty(
        schema.FORMAT_VERSION_ATTR)).default == schema.DENSE_FORMAT
    assert not any(name in spec.properties for name in schema.COMPRESSED_DATA)
    prim = stage.GetPrimAtPath(LIMB)
    assert su.binding_status(prim) == []
    binding, info = su.read_binding(prim)
    assert info.format_version == 1 and info.tolerance is None
    assert isinstance(binding, us.SomiglianaBinding)


def test_bind_refuses_bad_tolerances_naming_the_option(scene, tmp_path):
    out = tmp_path / "bind.usdc"
    common = ["bind", scene, "--cage", CAGE, "--meshes", LIMB, "-o", out]
    for bad in ("0.1", "nan", "=-1e-3", "inf", "lots"):
        args = common[:-2] + [f"--tolerance{bad}" if bad.startswith("=") else "--tolerance"]
        args += [] if bad.startswith("=") else [bad]
        result = run(*args, "-o", out)
        assert result.returncode == 2, (bad, result.stderr)
        assert "argument --tolerance: must be a number in [0, 0.1)" in result.stderr
    result = run(*common[:-2], "--min-ratio", "0.5", "-o", out)
    assert result.returncode == 2 and "argument --min-ratio" in result.stderr
    assert list(tmp_path.iterdir()) == []
    stage = Usd.Stage.Open(str(scene))
    for bad in (-1e-3, float("nan"), 0.1, True, "1e-5"):
        with pytest.raises(us.ParameterError, match="^tolerance "):
            su.bind(stage, CAGE, LIMB, tolerance=bad, layer=Sdf.Layer.CreateAnonymous())


def _damage(name, change):
    """A function for _override: apply ``change`` to the numpy copy of a compressed array."""
    def edit(stage):
        attr = stage.GetPrimAtPath(LIMB).GetAttribute(schema.COMPRESSED_ARRAYS[name])
        values = change(np.array(attr.Get()))
        kind = Vt.FloatArray if values.dtype.kind == "f" else Vt.IntArray
        attr.Set(kind.FromNumpy(values))
    return edit


def _nan(values):
    values[len(values) // 2] = np.nan
    return values


DAMAGE = {
    "short factors": ("leftFactors", lambda v: v[:-5], "CompressedStructure",
                      r"leftFactors has \d+ values; the blocks need \d+"),
    "index out of range": ("rowOrder", lambda v: np.where(v == 0, len(v), v),
                           "CompressedStructure", r"rowOrder indexes 3138, outside 0..3137"),
    "repeated column": ("columnOrder", lambda v: np.where(v == 1, 0, v), "CompressedStructure",
                        r"columnOrder is not a permutation"),
    "bad rank": ("blockRanks", lambda v: v + 10_000, "CompressedStructure",
                 r"blockRanks entry 0 is \d+: a rank from 0 to"),
    "NaN": ("rightFactors", _nan, "NonFiniteCoordinates",
            r"rightFactors holds 1 non-finite values"),
}


@pytest.mark.parametrize("damage", list(DAMAGE))
def test_a_damaged_compressed_binding_is_reported_by_check_and_refused_by_deform(
        binds, tmp_path, damage):
    name, change, kind, pattern = DAMAGE[damage]
    broken = override_layer(binds[1], tmp_path / "broken.usdc", _damage(name, change))
    result = run("check", broken)
    assert result.returncode == 1
    assert f"BindingValidator.{kind})" in result.stdout and re.search(pattern, result.stdout), \
        result.stdout
    result = run("deform", broken, "--frames", "1:3", "-o", tmp_path / "out.usdc")
    assert result.returncode == 1
    if kind == "NonFiniteCoordinates":
        one_error_line(result, f"the binding of {LIMB} holds non-finite numbers in "
                                f"somigliana:compressed:rightFactors")
    else:
        one_error_line(result, re.escape(LIMB), pattern)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["broken.usdc"]


def test_points_bound_outside_the_cage_keep_their_anchors_in_a_compressed_binding(scene):
    """Points outside the cage are anchored (somigliana:extended*) as in dense bindings, and
    the compressed binding read back deforms them within the tolerance of the dense one."""
    stage = Usd.Stage.Open(str(scene))
    cage = np.asarray(UsdGeom.Mesh(stage.GetPrimAtPath(CAGE)).GetPointsAttr().Get(), float)
    rng = np.random.default_rng(5)
    lo, hi = cage.min(axis=0), cage.max(axis=0)
    points = lo + (hi - lo) * rng.uniform(-0.1, 1.1, size=(1500, 3))   # some outside
    UsdGeom.Points.Define(stage, "/World/Dust").CreatePointsAttr(
        Vt.Vec3fArray.FromNumpy(points.astype(np.float32)))
    dense_layer, packed_layer = Sdf.Layer.CreateAnonymous(), Sdf.Layer.CreateAnonymous()
    su.bind(stage, CAGE, "/World/Dust", layer=dense_layer)
    result = su.bind(stage, CAGE, "/World/Dust", layer=packed_layer, tolerance=TOLERANCE,
                     min_ratio=None)
    assert any("not strictly inside" in note for note in result.notes)
    bindings = []
    for layer in (dense_layer, packed_layer):
        view = Usd.Stage.Open(layer)
        view.GetRootLayer().subLayerPaths.append(str(scene))
        binding, _ = su.read_binding(view.GetPrimAtPath("/World/Dust"))
        bindings.append(binding)
    dense, packed = bindings
    assert isinstance(packed, us.CompressedBinding)
    assert packed.extension is not None
    assert np.array_equal(packed.extension.index, dense.extension.index)
    moved = cage * [1.0, 1.4, 1.0] + [0.0, 0.0, 0.2]
    extent = float(np.ptp(cage, axis=0).max())
    want = us.deform(dense, moved)
    assert np.abs(us.deform(packed, moved) - want).max() <= \
        TOLERANCE * extent + tol.CHUNK_ROUNDING * np.abs(want).max()


@pytest.mark.parametrize("coordinates", ["green", "meanValue"])
def test_green_and_mean_value_bindings_compress_in_usd_too(scene, coordinates):
    stage = Usd.Stage.Open(str(scene))
    dense_layer, packed_layer = Sdf.Layer.CreateAnonymous(), Sdf.Layer.CreateAnonymous()
    su.bind(stage, CAGE, LIMB, layer=dense_layer, coordinates=coordinates)
    su.bind(stage, CAGE, LIMB, layer=packed_layer, coordinates=coordinates,
            tolerance=TOLERANCE, min_ratio=None)
    bindings = []
    for layer in (dense_layer, packed_layer):
        view = Usd.Stage.Open(layer)
        view.GetRootLayer().subLayerPaths.append(str(scene))
        prim = view.GetPrimAtPath(LIMB)
        assert su.binding_status(prim) == []
        bindings.append(su.read_binding(prim)[0])
    dense, packed = bindings
    assert isinstance(packed, us.CompressedBinding) and packed.kind == coordinates
    cage = dense.cage.points
    moved = cage * [1.0, 1.5, 1.0]
    extent = float(np.ptp(cage, axis=0).max())
    want = us.deform(dense, moved)
    assert np.abs(us.deform(packed, moved) - want).max() <= \
        TOLERANCE * extent + tol.CHUNK_ROUNDING * np.abs(want).max()


def test_a_compressed_binding_missing_an_array_is_reported_by_name(binds, tmp_path):
    name = schema.COMPRESSED_ARRAYS["rightFactors"]
    broken = override_layer(binds[1], tmp_path / "broken.usdc",
                       lambda stage: stage.GetPrimAtPath(LIMB).GetAttribute(name).Block())
    result = run("check", broken)
    assert result.returncode == 1
    assert f"BindingValidator.BindDataMissing) {LIMB}.{name} is not authored" in result.stdout
    result = run("deform", broken, "--frames", "1:3", "-o", tmp_path / "out.usdc")
    assert result.returncode == 1
    one_error_line(result, re.escape(f"{LIMB}.{name} is not authored"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["broken.usdc"]
