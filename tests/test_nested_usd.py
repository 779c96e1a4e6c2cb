"""Nested bindings in USD: formatVersion 3 written by bind --layout nested, read by a plain
reader from the documented arrays, reported by info, deformed within the tolerance of dense
bindings, dropped by a dense rebind, and damaged ones reported by check and refused by
deform with nothing written.

The scene is the demo limb (3,138 points in an 80-face cage): small, so its nested layout
is not much smaller than dense (``--min-ratio 1`` stores it anyway), but every part of the
layout is there (a tree of depth 7, skeletons, couplings, near blocks).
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
from usd_somigliana.usd.inspection import inspect_error
from usd_somigliana.util.text import seconds_text

LIMB, CAGE = demo.LIMB_PATH, demo.CAGE_PATH
TOLERANCE = 1e-5
FRAMES = "1:48x6"


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return demo.write_demo_scene(tmp_path_factory.mktemp("scene") / "scene.usda")


@pytest.fixture(scope="module")
def binds(scene, tmp_path_factory):
    """(dense bind layer, nested bind layer, the nested bind's stderr), by the CLI."""
    folder = tmp_path_factory.mktemp("binds")
    dense, nested = folder / "dense.usdc", folder / "nested.usdc"
    common = [scene, "--cage", CAGE, "--meshes", LIMB]
    result = run("bind", *common, "--tolerance", "0", "-o", dense)
    assert result.returncode == 0, result.stderr
    result = run("bind", *common, "--tolerance", "1e-5", "--layout", "nested", "--min-ratio", "1",
                 "-o", nested)
    assert result.returncode == 0, result.stderr
    return dense, nested, result.stderr


def _limb(path):
    stage = Usd.Stage.Open(str(path))
    return stage, stage.GetPrimAtPath(LIMB)


def test_a_nested_bind_is_formatversion_3_of_plain_arrays(binds):
    dense_path, nested_path, stderr = binds
    assert re.search(r"compressed within 1e-05 of the cage's extent in a nested layout of "
                     r"depth \d+: .*; formatVersion 3\)", stderr), stderr
    _stage, prim = _limb(nested_path)
    assert prim.GetAttribute(schema.FORMAT_VERSION_ATTR).Get() == schema.NESTED_FORMAT
    assert prim.GetAttribute(schema.TOLERANCE).Get() == TOLERANCE
    assert len(prim.GetAttribute(schema.VERTEX_COORDINATES).Get()) == 0
    assert not any(prim.GetAttribute(a).HasAuthoredValue()
                   for a in schema.COMPRESSED_ARRAYS.values())
    assert su.binding_status(prim) == []
    binding, info = su.read_binding(prim, dtype=np.float32)
    assert isinstance(binding, compression.NestedBinding) and info.tolerance == TOLERANCE
    assert binding.dtype == np.float32 and binding.depth >= 3
    couplings = np.asarray(prim.GetAttribute(
        schema.NESTED_ATTRIBUTES["couplingFactors"]).Get())
    assert binding.layout.couplings.size == couplings.size > 0
    # a plain reader rebuilds the rows from the documented arrays alone
    arrays = {name: np.asarray(prim.GetAttribute(attr).Get())
              for name, attr in schema.NESTED_ATTRIBUTES.items()}
    plain = compression.NestedBinding.from_arrays("somigliana", binding.cage,
                                                  info.rest_points, TOLERANCE, arrays)
    _dense_stage, dense_prim = _limb(dense_path)
    dense, _ = su.read_binding(dense_prim)
    exact = np.hstack([x.reshape(binding.n_points, -1) for x in dense.fields()])
    rows = plain.dense_rows()
    assert np.abs(rows - exact).max() <= 0.1 * np.abs(exact).max()
    moved = binding.cage.points * [1.0, 1.3, 1.0]
    probe = us.deform(dense, moved)
    extent = float(np.ptp(binding.cage.points, axis=0).max())
    for b in (binding, plain):
        assert np.abs(us.deform(b, moved) - probe).max() \
            <= TOLERANCE * extent + tol.CHUNK_ROUNDING * np.abs(probe).max()


def test_a_nested_binding_read_from_its_file_multiplies_with_the_bind_s_compiled_product(
        binds):
    """A layout read from a file holds its factors read-only (views of USD's arrays), a
    built one as read-only views too: the product compiled for the bind's check is the one
    a deform of the file runs (numba compiles once per array type; a first deform after a
    bind compiled it again, 15-17 s)."""
    from usd_somigliana.kernels.nested import nested_product

    _dense, nested_path, _stderr = binds
    _stage, prim = _limb(nested_path)
    read, info = su.read_binding(prim, dtype=np.float32)
    assert not read.layout.couplings.flags.writeable
    cage = read.cage
    built = us.somigliana_coordinates(cage.points, cage.faces, info.rest_points,
                                      tolerance=TOLERANCE, dtype=np.float32, layout="nested")
    c = np.random.default_rng(2).standard_normal((read.n_columns, 3))
    for dtype in (np.float64, np.float32):
        built.layout.product(c, dtype=dtype)
    compiled = set(nested_product.signatures)
    for dtype in (np.float64, np.float32):
        read.layout.product(c, dtype=dtype)
    assert set(nested_product.signatures) == compiled


def test_info_reports_the_nested_tree_and_its_shares(binds):
    _dense, nested_path, stderr = binds
    (summary,) = json.loads(run("info", "--json", nested_path).stdout)["boundPrims"]
    assert summary["storage"] == "compressed" and summary["layout"] == "nested"
    assert summary["tolerance"] == TOLERANCE and summary["treeDepth"] >= 3
    assert summary["nearShare"] + summary["farShare"] == pytest.approx(1.0)
    assert 0 < summary["nearShare"] < 1
    text = run("info", nested_path).stdout
    found = re.search(r"([\d.,]+ MiB) compressed within 1e-05 \(([\d.,]+ MiB) dense, "
                      r"([\d.]+x smaller)\); nested, a tree of depth (\d+), its factors "
                      r"(\d+)% near", text)
    assert found, text
    stored, dense, ratio, depth, _ = found.groups()
    assert f"depth {depth}: {stored} instead of {dense} dense ({ratio};" in stderr, stderr


def test_nested_and_dense_bakes_agree_within_the_tolerance(binds, tmp_path):
    dense_path, nested_path, _ = binds
    outs = []
    for name, source in (("dense", dense_path), ("nested", nested_path)):
        out = tmp_path / f"{name}.usdc"
        result = run("deform", source, "--frames", FRAMES, "-o", out)
        assert result.returncode == 0, result.stderr
        outs.append(out)
    stage_d, limb_d = _limb(outs[0])
    _stage_n, limb_n = _limb(outs[1])
    cage = UsdGeom.Mesh(stage_d.GetPrimAtPath(CAGE)).GetPointsAttr()
    points_d = UsdGeom.Mesh(limb_d).GetPointsAttr()
    points_n = UsdGeom.Mesh(limb_n).GetPointsAttr()
    times = points_d.GetTimeSamples()
    assert times == points_n.GetTimeSamples() and len(times) == 8
    worst = 0.0
    for t in times:
        extent = float(np.ptp(np.asarray(cage.Get(t)), axis=0).max())
        a, b = np.asarray(points_d.Get(t)), np.asarray(points_n.Get(t))
        worst = max(worst, np.abs(a - b).max() / extent)
        assert np.abs(a - b).max() <= TOLERANCE * extent + tol.CHUNK_ROUNDING * np.abs(a).max()
    assert worst > 0.0


def test_the_error_inspection_of_a_nested_binding_stays_within_its_tolerance(binds):
    _stage, prim = _limb(binds[1])
    error = inspect_error(prim)
    assert error.shape == (3138,) and 0 < error.max() <= TOLERANCE


def test_a_rebind_drops_nested_data_and_the_layout_is_checked(scene):
    stage = Usd.Stage.Open(str(scene))
    layer = Sdf.Layer.CreateAnonymous(".usda")
    stage.GetSessionLayer().subLayerPaths.append(layer.identifier)
    su.bind(stage, CAGE, LIMB, layer=layer, tolerance=TOLERANCE, min_ratio=None,
            layout="nested")
    spec = layer.GetPrimAtPath(LIMB)
    assert schema.NESTED_ATTRIBUTES["couplingFactors"] in spec.properties
    su.bind(stage, CAGE, LIMB, layer=layer)                       # dense, exact
    assert not any(name in spec.properties for name in schema.NESTED_DATA)
    assert su.read_binding(stage.GetPrimAtPath(LIMB))[1].format_version == 1
    with pytest.raises(us.ParameterError, match="^layout .*somigliana coordinates only"):
        su.bind(stage, CAGE, LIMB, layer=layer, tolerance=TOLERANCE, layout="nested",
                coordinates="green")
    with pytest.raises(us.ParameterError, match="^layout "):
        su.bind(stage, CAGE, LIMB, layer=layer, tolerance=TOLERANCE, layout="deep")


def test_the_default_min_ratio_stores_a_small_nested_bind_dense(scene, tmp_path):
    out = tmp_path / "bind.usdc"
    result = run("bind", scene, "--cage", CAGE, "--meshes", LIMB, "--layout", "nested",
                 "-o", out)                 # the note comes without -v: the layout was asked for
    assert result.returncode == 0, result.stderr
    assert re.search(r"in a nested layout, its coordinates would not be 2x smaller than "
                     r"dense .* stored dense and exact \(formatVersion 1\)", result.stderr), \
        result.stderr
    _stage, prim = _limb(out)
    assert prim.GetAttribute(schema.FORMAT_VERSION_ATTR).Get() == schema.DENSE_FORMAT


def _auto_bind(scene, monkeypatch, dense_seconds=None):
    """The default layout's bind of the limb as if it had 8,000 points' worth of time: the
    nested layout tried whatever its estimate (NESTED_SLACK), racing a dense bind timed as
    taking ``dense_seconds`` (None: timed for real, on a sample of the limb's points)."""
    from usd_somigliana import estimate
    from usd_somigliana.usd import author

    monkeypatch.setattr(estimate, "NESTED_MIN_POINTS", 1000)
    monkeypatch.setattr(estimate, "NESTED_SLACK", 1e9)
    if dense_seconds is not None:
        monkeypatch.setattr(author._CoordinateArrays, "timed_dense_seconds",
                            lambda self, chunk_size: (dense_seconds, 256))
    stage = Usd.Stage.Open(str(scene))
    layer = Sdf.Layer.CreateAnonymous(".usda")
    stage.GetSessionLayer().subLayerPaths.append(layer.identifier)
    result = su.bind(stage, CAGE, LIMB, layer=layer, tolerance=TOLERANCE, min_ratio=1.0)
    e = result.estimate.parts[0]
    assert e.nested and e.compressed and e.nested_budget == e.dense_seconds
    assert e.fallback is not None and not e.fallback.nested
    return result, stage


def _instant_nested_estimate(monkeypatch):
    """The nested build estimated at no time, so that the bind begins it whatever the
    dense bind's time (and its own first leaves judge it)."""
    from usd_somigliana import estimate

    for name in ("NESTED_LEAF_SECONDS", "NESTED_LEAF_FACE_SECONDS", "NESTED_SETUP_SECONDS",
                 "STORE_BYTE_SECONDS"):
        monkeypatch.setattr(estimate, name, 1e-18)
    monkeypatch.setitem(estimate.PROBE_COLUMN_SECONDS, "somigliana", 1e-18)


def test_the_default_layout_binds_nested_within_the_dense_bind_s_time(scene, monkeypatch):
    """Where the dense bind, timed in the same run, takes minutes (a slow machine), the
    nested build's first leaves predict less: the default bind stores formatVersion 3 and
    says so."""
    result, stage = _auto_bind(scene, monkeypatch, 600.0)
    prim = stage.GetPrimAtPath(LIMB)
    note = result.storage[Sdf.Path(LIMB)]
    assert re.search(r"in a nested layout of depth \d+: .*; formatVersion 3\)$", note), note
    assert prim.GetAttribute(schema.FORMAT_VERSION_ATTR).Get() == schema.NESTED_FORMAT
    assert isinstance(result[Sdf.Path(LIMB)], compression.NestedBinding)
    assert su.binding_status(prim) == []


def test_the_default_layout_gives_the_nested_build_up_past_the_dense_bind_s_time(
        scene, monkeypatch):
    """Where the dense bind, timed in the same run, takes a microsecond and the nested
    build's estimate is well inside it, the build gives up on its first leaves (or before
    them) and the prim is stored dense at once, the note saying why, flat blocks not tried
    (they bind slower still)."""
    from usd_somigliana.usd import author

    def flat(*args, **kwargs):
        raise AssertionError("flat blocks tried")

    monkeypatch.setattr(author, "compress", flat)
    _instant_nested_estimate(monkeypatch)
    result, stage = _auto_bind(scene, monkeypatch, 1e-6)
    prim = stage.GetPrimAtPath(LIMB)
    note = result.storage[Sdf.Path(LIMB)]
    assert re.search(r"in a nested layout its coordinates would take about .* to build and "
                     r"check, more than \d+% of the 1e-06 s a dense bind takes \(timed on 256 of "
                     r"its points\) \(judged on its first [\d,]+ leaves\) \(3138 points\): "
                     r"stored dense and exact \(formatVersion 1\)$", note), note
    assert prim.GetAttribute(schema.FORMAT_VERSION_ATTR).Get() == schema.DENSE_FORMAT


def test_the_default_layout_does_not_begin_a_nested_build_its_estimate_says_is_too_slow(
        scene, monkeypatch):
    """Where the nested build's estimate is not 20% inside the dense bind timed in the same
    run, the build is not begun (no set up, no first leaves to pay for): the prim is stored
    dense, the note giving both times."""
    from usd_somigliana.usd import author

    def build(*args, **kwargs):
        raise AssertionError("the nested build was begun")

    monkeypatch.setattr(author, "compress_nested", build)
    result, stage = _auto_bind(scene, monkeypatch, 1e-9)
    e = result.estimate.parts[0]
    note = result.storage[Sdf.Path(LIMB)]
    assert note.endswith(f"in a nested layout its coordinates would take about "
                         f"{seconds_text(e.nested_seconds)} to build (estimated), more than 83% "
                         f"of the 1e-09 s a dense bind takes (timed on 256 of its points) "
                         f"(3138 points): stored dense and exact (formatVersion 1)"), note
    prim = stage.GetPrimAtPath(LIMB)
    assert prim.GetAttribute(schema.FORMAT_VERSION_ATTR).Get() == schema.DENSE_FORMAT


def test_the_nested_build_races_a_dense_bind_timed_on_a_sample(scene, monkeypatch, tmp_path):
    """The nested try's budget is the prim's dense bind timed in the same run: its rows, the
    layer's arrays and a .usdc file, on an even sample of its points (2%, at least 256 of
    the limb's 3,138), scaled to all of them; the scratch file is gone after and the prim's
    own arrays are not filled by it."""
    import tempfile

    from usd_somigliana.usd import author

    timed, budgets = [], []
    timer = author._CoordinateArrays.timed_dense_seconds
    build = author.compress_nested

    def spy(self, chunk_size):
        out = timer(self, chunk_size)
        assert self.vertex is None and self.compressed is None
        assert list(tmp_path.iterdir()) == []
        timed.append(out)
        return out

    def spy_build(*args, budget=None, **kwargs):
        budgets.append(budget)
        return build(*args, budget=budget, **kwargs)

    monkeypatch.setattr(author._CoordinateArrays, "timed_dense_seconds", spy)
    monkeypatch.setattr(author, "compress_nested", spy_build)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    _instant_nested_estimate(monkeypatch)
    result, _stage = _auto_bind(scene, monkeypatch)
    [(seconds, sampled)] = timed
    assert sampled == author.DENSE_SAMPLE_POINTS == 256
    assert seconds > 0 and budgets == [seconds]
    note = result.storage[Sdf.Path(LIMB)]
    assert ("formatVersion 3)" in note
            or "a dense bind takes (timed on 256 of its points)" in note), note


def test_without_a_scratch_file_the_race_is_against_the_dense_estimate(
        scene, monkeypatch, tmp_path):
    """Where the dense bind cannot be timed (no folder for its scratch file), the nested
    build races the dense bind's estimate instead, and the note says so."""
    import tempfile

    from usd_somigliana import estimate

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "absent"))
    monkeypatch.setitem(estimate.PAIR_SECONDS, "somigliana", 1e-12)
    monkeypatch.setattr(estimate, "STORE_BYTE_SECONDS", 1e-15)
    result, _stage = _auto_bind(scene, monkeypatch)
    note = result.storage[Sdf.Path(LIMB)]
    assert re.search(r"to build \(estimated\), more than \d+% of the .* allowed \(the dense "
                     r"bind's estimate\) \(3138 points\): stored dense", note), note
    assert not (tmp_path / "absent").exists()


def test_a_nested_build_over_its_budget_gives_up_early():
    """compress_nested(budget=): a budget its set up alone exceeds gives up in the leaf level,
    after a tenth of it at least (the limb's 128 leaves are one kernel call: judged after
    it), before any level above; a budget of hours gives the same layout as none."""
    from usd_somigliana.compression import nested_build
    from usd_somigliana.coordinates import prepare_points
    from usd_somigliana.kinds import kind

    v, f = demo.limb_cage()
    x = demo.limb_mesh().points
    prepared = prepare_points(v, f, x)
    entry = kind("somigliana")
    free = compression.compress_nested(entry, prepared, TOLERANCE)
    leaves = len(free.layout.tree.leaves)
    why: list = []
    assert compression.compress_nested(entry, prepared, TOLERANCE, budget=1e-6, why=why) is None
    match = re.match(r"would take about .* to build and check, more than 83% of the 1e-06 s "
                     r"allowed \(judged on its first ([\d,]+) leaves\)$", why[0])
    assert match, why
    judged = int(match.group(1).replace(",", ""))
    assert nested_build.JUDGE_SHARE * leaves <= judged <= leaves
    roomy = compression.compress_nested(entry, prepared, TOLERANCE, budget=3600.0)
    for name, values in free.arrays().items():
        assert np.array_equal(values, roomy.arrays()[name]), name


def _damage(name, change):
    def edit(stage):
        attr = stage.GetPrimAtPath(LIMB).GetAttribute(schema.NESTED_ATTRIBUTES[name])
        values = change(np.array(attr.Get()))
        kind = Vt.FloatArray if values.dtype.kind == "f" else Vt.IntArray
        attr.Set(kind.FromNumpy(values))
    return edit


def _nan(values):
    values[len(values) // 2] = np.nan
    return values


def _repeat_first_pivot(values):
    values[1] = values[0]
    return values


DAMAGE = {
    "short couplings": ("couplingFactors", lambda v: v[:-5], "CompressedStructure",
                        r"couplingFactors has \d+ values; the nodes need \d+"),
    "repeated pivot": ("pivots", _repeat_first_pivot, "CompressedStructure",
                       r"pivots must give each node a permutation of its rows"),
    "orphan node": ("nodeChildren", lambda v: np.where(v == 2, 1, v), "CompressedStructure",
                    r"nodeChildren must list every node but the root once"),
    "row out of range": ("rowOrder", lambda v: np.where(v == 0, len(v), v),
                         "CompressedStructure", r"rowOrder is not a permutation of 0..3137"),
    "NaN": ("nearFactors", _nan, "NonFiniteCoordinates",
            r"nearFactors holds 1 non-finite values"),
}


@pytest.mark.parametrize("damage", list(DAMAGE))
def test_a_damaged_nested_binding_is_reported_by_check_and_refused_by_deform(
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
                                f"somigliana:nested:nearFactors")
    else:
        one_error_line(result, re.escape(LIMB), pattern)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["broken.usdc"]


def test_points_bound_outside_the_cage_keep_their_anchors_in_a_nested_binding(scene):
    stage = Usd.Stage.Open(str(scene))
    cage = np.asarray(UsdGeom.Mesh(stage.GetPrimAtPath(CAGE)).GetPointsAttr().Get(), float)
    rng = np.random.default_rng(5)
    lo, hi = cage.min(axis=0), cage.max(axis=0)
    points = lo + (hi - lo) * rng.uniform(-0.1, 1.1, size=(1500, 3))   # some outside
    UsdGeom.Points.Define(stage, "/World/Dust").CreatePointsAttr(
        Vt.Vec3fArray.FromNumpy(points.astype(np.float32)))
    dense_layer, nested_layer = Sdf.Layer.CreateAnonymous(), Sdf.Layer.CreateAnonymous()
    su.bind(stage, CAGE, "/World/Dust", layer=dense_layer)
    su.bind(stage, CAGE, "/World/Dust", layer=nested_layer, tolerance=TOLERANCE,
            min_ratio=None, layout="nested")
    bindings = []
    for layer in (dense_layer, nested_layer):
        view = Usd.Stage.Open(layer)
        view.GetRootLayer().subLayerPaths.append(str(scene))
        bindings.append(su.read_binding(view.GetPrimAtPath("/World/Dust"))[0])
    dense, nested = bindings
    assert isinstance(nested, compression.NestedBinding) and nested.extension is not None
    assert np.array_equal(nested.extension.index, dense.extension.index)
    moved = cage * [1.0, 1.4, 1.0] + [0.0, 0.0, 0.2]
    extent = float(np.ptp(cage, axis=0).max())
    want = us.deform(dense, moved)
    assert np.abs(us.deform(nested, moved) - want).max() <= \
        TOLERANCE * extent + tol.CHUNK_ROUNDING * np.abs(want).max()


def test_the_cli_refuses_a_nested_layout_it_cannot_store(scene, tmp_path):
    out = tmp_path / "bind.usdc"
    common = ["bind", scene, "--cage", CAGE, "--meshes", LIMB, "--layout", "nested"]
    result = run(*common, "--coordinates", "green", "-o", out)
    assert result.returncode == 2
    assert "--layout nested stores somigliana coordinates only" in result.stderr
    result = run(*common, "--tolerance", "0", "-o", out)
    assert result.returncode == 2 and "--tolerance 0 stores dense" in result.stderr
    assert list(tmp_path.iterdir()) == []
