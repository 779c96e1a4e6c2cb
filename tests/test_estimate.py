"""The estimate of a bind's cost (usd_somigliana.estimate): its exact dense sizes, how it
grows with the points and the cage, the refusal of binds that would not fit in the free
memory (nothing computed, no file left), the dense default where compression cannot pay,
and the compressed path's bounded working set in a wide cage.

Wall-clock times are never asserted: benchmarks/bench_estimate.py compares the estimate
with measured binds.
"""

from __future__ import annotations

import dataclasses
import sys
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from cages import icosphere
from pxr import Sdf, Usd, UsdGeom, Vt

import usd_somigliana.usd as su
from usd_somigliana import compression, estimate
from usd_somigliana.estimate import ESTIMATE_SLACK, estimate_bind
from usd_somigliana.geometry.cage import validate_cage
from usd_somigliana.kinds import KINDS
from usd_somigliana.usd import schema
from usd_somigliana.util import memory

CAGE, BODY = "/Cage", "/Body"


def _grid(n_side: int, half: float = 0.5) -> np.ndarray:
    """(n_side^3, 3) points on a grid filling [-half, half]^3 (inside the unit icosphere)."""
    g = np.linspace(-half, half, n_side)
    return np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)


def _stage(cage_points, cage_faces, points, path=None) -> Usd.Stage:
    """A stage (in memory, or saved at ``path``) of a triangle cage Mesh and a Points prim."""
    stage = Usd.Stage.CreateNew(str(path)) if path else Usd.Stage.CreateInMemory()
    cage = UsdGeom.Mesh.Define(stage, CAGE)
    cage.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(cage_points.astype(np.float32)))
    cage.GetFaceVertexCountsAttr().Set([3] * len(cage_faces))
    cage.GetFaceVertexIndicesAttr().Set(
        Vt.IntArray.FromNumpy(cage_faces.ravel().astype(np.int32)))
    UsdGeom.Points.Define(stage, BODY).GetPointsAttr().Set(
        Vt.Vec3fArray.FromNumpy(points.astype(np.float32)))
    if path:
        stage.GetRootLayer().Save()
    return stage


@pytest.mark.parametrize("entry", KINDS, ids=lambda k: k.name)
def test_dense_bytes_are_the_kinds_float32_arrays_exactly(entry):
    nv, nf = entry.field_counts(3)
    for n, V, F in ((1, 4, 4), (1728, 642, 1280), (300_000, 502, 1000)):
        for tolerance in (None, 1e-5):
            e = estimate_bind(n, V, F, entry.name, tolerance)
            assert e.dense_bytes == n * (V * nv + F * nf) * 4
        assert e.stored_bytes == e.dense_bytes if not e.compressed else True


@pytest.mark.parametrize("kind", ["somigliana", "green", "meanValue"])
@pytest.mark.parametrize("tolerance", [None, 1e-5])
def test_the_estimate_grows_with_the_points_and_the_cage(kind, tolerance):
    sizes = [(n, F // 2 + 2, F) for F in (500, 1000, 4000) for n in (1000, 20_000, 200_000)]
    estimates = {(n, F): estimate_bind(n, V, F, kind, tolerance, min_ratio=None)
                 for n, V, F in sizes}
    for (n, F), e in estimates.items():
        for (n2, F2), e2 in estimates.items():
            if n2 >= n and F2 >= F:
                assert e2.seconds >= e.seconds and e2.peak_bytes >= e.peak_bytes
                assert e2.stored_bytes >= e.stored_bytes and e2.dense_bytes >= e.dense_bytes
        assert e.peak_bytes > e.stored_bytes > 0


def test_dense_time_is_linear_in_the_points_and_several_prims_add_up():
    one = estimate_bind(10_000, 252, 500)
    two = estimate_bind(20_000, 252, 500)
    assert two.dense_seconds == pytest.approx(2 * one.dense_seconds)
    both = estimate_bind([10_000, 20_000], 252, 500)
    assert [p.n_points for p in both.parts] == [10_000, 20_000]
    assert both.n_points == 30_000 and both.stored_bytes == one.stored_bytes + two.stored_bytes
    assert both.seconds == pytest.approx(one.seconds + two.seconds)
    # every prim's arrays are held until they are authored, the working set once
    assert both.peak_bytes == one.stored_bytes + two.peak_bytes


def test_describe_is_one_line_in_mib_and_seconds():
    line = estimate_bind(1728, 10242, 20480, tolerance=1e-5).describe()
    assert "\n" not in line and "MiB" in line and " s," in line
    assert line.startswith("somigliana bind of 1,728 points to a 10,242-vertex, 20,480-face")


@pytest.mark.parametrize("bad, name", [({"n_points": -1}, "n_points"),
                                       ({"n_points": 2.5}, "n_points"),
                                       ({"n_cage_faces": 0}, "n_cage_faces"),
                                       ({"kind": "harmonic"}, "kind"),
                                       ({"tolerance": 0.5}, "tolerance")])
def test_bad_arguments_are_refused_naming_them(bad, name):
    args = {"n_points": 10, "n_cage_vertices": 4, "n_cage_faces": 4, **bad}
    with pytest.raises(ValueError, match=name):
        estimate_bind(**args)


def test_free_memory_reads_memavailable(tmp_path, monkeypatch):
    info = tmp_path / "meminfo"
    info.write_text("MemTotal:       24000000 kB\nMemAvailable:    1234 kB\n")
    monkeypatch.setattr(memory, "MEMINFO", str(info))
    assert memory.free_memory() == 1234 * 1024
    info.write_text("MemTotal:       24000000 kB\n")
    assert memory.free_memory() is None
    monkeypatch.setattr(memory, "MEMINFO", str(tmp_path / "absent"))
    assert memory.free_memory() is None


@pytest.fixture(scope="module")
def small_scene(tmp_path_factory):
    """A saved scene: 216 grid points in a 2-times subdivided icosphere (320 faces)."""
    path = tmp_path_factory.mktemp("scene") / "scene.usdc"
    v, f = icosphere(2)
    _stage(v, f, _grid(6), path)
    return path


def test_a_bind_that_would_not_fit_is_refused_before_it_starts(small_scene, tmp_path,
                                                               monkeypatch):
    monkeypatch.setattr(estimate, "free_memory", lambda: 1 << 20)
    out = tmp_path / "bind.usdc"
    with pytest.raises(ValueError, match=r"more than the 1\.0 MiB of free memory.*"
                                         r"force=True \(--force\)") as refused:
        su.bind_file(small_scene, out, CAGE, BODY)
    assert "\n" not in str(refused.value) and "at its peak" in str(refused.value)
    assert list(tmp_path.iterdir()) == []                        # no file, no temporary
    stage = Usd.Stage.Open(str(small_scene))
    layer = Sdf.Layer.CreateAnonymous()
    with pytest.raises(ValueError, match="--force"):
        su.bind(stage, CAGE, BODY, layer=layer)
    assert not layer.rootPrims                                   # nothing authored
    bound = su.bind_file(small_scene, out, CAGE, BODY, force=True)
    assert out.exists() and bound.estimate.peak_bytes > 1 << 20
    assert bound.estimate.n_points == 216 and not bound.estimate.compressed


def test_the_estimate_rides_on_the_result(small_scene):
    stage = Usd.Stage.Open(str(small_scene))
    result = su.bind(stage, CAGE, BODY, layer=Sdf.Layer.CreateAnonymous(), tolerance=1e-5,
                     min_ratio=None)
    e = result.estimate
    assert e.compressed and e.tolerance == 1e-5 and e.n_cage_faces == 320
    assert e.dense_bytes == 216 * (10 * 162 + 7 * 320) * 4 and len(e.parts) == 1


def test_the_default_stores_dense_where_compression_cannot_pay():
    """A wide cage around few points (1,000 grid points in a 5,120-face icosphere): the
    leaves are small and near most of the cage, so compression would save little and
    take longer than the dense bind. With the default ratio the bind stores it dense and
    says why; min_ratio=None still compresses it."""
    v, f = icosphere(4)
    x = _grid(10)
    plan = compression.leaf_plan("somigliana", validate_cage(v, f), x)
    e = estimate_bind(len(x), len(v), len(f), tolerance=1e-5, leaves=plan)
    assert not e.compressed
    assert e.compressed_seconds > e.dense_seconds and "slower" in e.reason
    assert estimate_bind(len(x), len(v), len(f), tolerance=1e-5, leaves=plan,
                         min_ratio=None).compressed
    stage = _stage(v, f, x)
    layer = Sdf.Layer.CreateAnonymous()
    result = su.bind(stage, CAGE, BODY, layer=layer, tolerance=1e-5)
    note = result.storage[Sdf.Path(BODY)]
    assert "slower" in note and note.endswith("stored dense and exact (formatVersion 1)")
    assert not isinstance(result[Sdf.Path(BODY)], compression.CompressedBinding)
    spec = layer.GetAttributeAtPath(Sdf.Path(BODY).AppendProperty(schema.FORMAT_VERSION_ATTR))
    assert spec.default == schema.DENSE_FORMAT


def test_the_default_never_binds_slower_than_dense_unless_dense_cannot_fit():
    """40,000 points in a 1,000-face cage (measured 6.4x smaller compressed and 2.7x slower
    to bind): estimated slower than dense, but by less than the estimate's error, so the
    bind is to time its first leaves (speed_check) rather than trust the estimate; where
    the dense bind would not fit in the free memory and the compressed one would,
    compression is the only way and needs no check; --min-ratio 1 (below the default)
    compresses whenever it is smaller, unchecked. Beyond the estimate's error the default
    stores dense at once (the wide cage of the test above)."""
    e = _flat(estimate_bind(40_000, 502, 1000, tolerance=1e-5))
    assert e.dense_seconds < e.compressed_seconds < ESTIMATE_SLACK * e.dense_seconds
    assert e.compressed and e.speed_check and e.compressed_bytes * 4 < e.dense_bytes
    tight = (e.dense_peak_bytes + e.compressed_peak_bytes) // 2
    cramped = _flat(estimate_bind(40_000, 502, 1000, tolerance=1e-5, free_bytes=tight))
    assert cramped.compressed and not cramped.speed_check
    roomy = _flat(estimate_bind(40_000, 502, 1000, tolerance=1e-5,
                                free_bytes=2 * e.dense_peak_bytes))
    assert roomy.compressed and roomy.speed_check
    anyway = _flat(estimate_bind(40_000, 502, 1000, tolerance=1e-5, min_ratio=1.0))
    assert anyway.compressed and not anyway.speed_check


def _flat(e):
    """The flat-block decision of an estimate: its fallback where it tries nested first."""
    return e.fallback if e.nested else e


def test_the_estimate_compresses_where_compression_pays():
    """bench_scale.py's scene: 300,000 points on a bumpy surface in a 1,000-face cage
    (measured 14x smaller, and faster than dense)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from bench_memory import bumpy_surface
    from scene import hull_cage

    v, f = hull_cage(502)
    x = bumpy_surface(300_000)
    plan = compression.leaf_plan("somigliana", validate_cage(v, f), x)
    nested = estimate_bind(len(x), len(v), len(f), tolerance=1e-5, leaves=plan)
    # the nested layout first (measured 42x smaller), within the dense bind's time
    assert nested.nested and nested.compressed and nested.seconds == nested.nested_seconds
    assert nested.nested_seconds < nested.nested_budget == nested.dense_seconds
    e = nested.fallback
    assert e.compressed and not e.reason and e.peak_bytes < e.dense_peak_bytes
    # estimated slower than dense by less than the estimate's error: the bind times its
    # first leaves against the dense kernel before it goes on
    assert e.compressed_seconds < ESTIMATE_SLACK * e.dense_seconds
    assert e.speed_check == (e.compressed_seconds > e.dense_seconds)


def test_a_bind_whose_first_leaves_are_slower_than_dense_stores_dense(monkeypatch):
    """The path of a compression estimated slower within the estimate's error: the bind
    asks its first leaves (timed against the dense kernel, here replaced by a verdict so
    that the test does not depend on the machine's speed) and stores dense with the
    reason; a verdict of faster keeps the compression."""
    from usd_somigliana.compression import build

    v, f = icosphere(2)
    x = _grid(20) * 0.8                          # 8,000 points: several leaves
    stage = _stage(v, f, x)
    asked = []

    def verdict(*args):
        asked.append(args[-1])
        return "would bind about 3.0x slower than dense (timed on its first 4 leaves)"

    monkeypatch.setattr(build, "_slower_than_dense", verdict)
    slow = estimate_bind(len(x), len(v), len(f), tolerance=1e-5)
    monkeypatch.setattr("usd_somigliana.usd.author.estimate_bind",
                        lambda *a, **k: dataclasses.replace(
                            slow, speed_check=True, compressed=True, reason="",
                            parts=(dataclasses.replace(slow, speed_check=True,
                                                       compressed=True, reason=""),)))
    layer = Sdf.Layer.CreateAnonymous()
    result = su.bind(stage, CAGE, BODY, layer=layer, tolerance=1e-5)
    note = result.storage[Sdf.Path(BODY)]
    assert asked and "3.0x slower than dense" in note and "stored dense" in note
    assert not isinstance(result[Sdf.Path(BODY)], compression.CompressedBinding)
    monkeypatch.setattr(build, "_slower_than_dense", lambda *args: None)
    layer = Sdf.Layer.CreateAnonymous()
    result = su.bind(stage, CAGE, BODY, layer=layer, tolerance=1e-5, min_ratio=1.0)
    assert isinstance(result[Sdf.Path(BODY)], compression.CompressedBinding)


def test_a_compressed_bind_in_a_wide_cage_has_a_bounded_working_set():
    """512 grid points in a 5,120-face icosphere, compressed however little it saves: the
    traced peak stays within twice the stored binding plus 0.5 GB (before leaves were
    bounded by LEAF_BYTES, a leaf's float64 rows were 250 MB on each thread, and the probe
    coefficients' np.unique several copies of 147 MB)."""
    import usd_somigliana as us

    v, f = icosphere(4)
    x = _grid(8)
    us.somigliana_coordinates(v, f, x[:4])                       # kernels loaded
    tracemalloc.start()
    try:
        binding = us.somigliana_coordinates(v, f, x, tolerance=1e-5, dtype=np.float32)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert isinstance(binding, compression.CompressedBinding)
    assert peak <= 2 * binding.nbytes + 0.5e9, (peak, binding.nbytes)


def test_the_default_tries_the_nested_layout_where_it_may_bind_no_slower_than_dense():
    """Somigliana coordinates of many points in a large cage (the shared horse subdivided
    once, 193,934 points in 392 faces: measured 13x smaller nested, in 0.63x the dense
    bind's time) try the nested layout first, its build given the dense estimate as its
    budget; a mesh in its own small cage (the beast: 28,388 points in 104 faces, measured
    3x slower nested) does not, nor do few points or other kinds."""
    big = estimate_bind(193_934, 198, 392, tolerance=1e-5)
    assert big.nested and big.compressed and big.nested_budget == big.dense_seconds
    assert big.seconds == big.nested_seconds < estimate.NESTED_SLACK * big.dense_seconds
    assert "nested" in big.describe() and "first leaves" in big.describe()
    small = estimate_bind(28_388, 54, 104, tolerance=1e-5)
    assert not small.nested and small.fallback is None
    assert small.nested_seconds > estimate.NESTED_SLACK * small.dense_seconds
    assert estimate_bind(estimate.NESTED_MIN_POINTS - 1, 198, 392,
                         tolerance=1e-5).nested_seconds is None
    assert estimate_bind(193_934, 198, 392, "green", tolerance=1e-5).nested_seconds is None
    assert estimate_bind(193_934, 198, 392).nested_seconds is None         # dense: no tolerance
    # several prims: each decides; the sum says whether any is nested
    both = estimate_bind([193_934, 5_000], 198, 392, tolerance=1e-5)
    assert both.nested and [p.nested for p in both.parts] == [True, False]
    assert both.nested_budget is None                 # not every prim has one
    one = estimate_bind([193_934], 198, 392, tolerance=1e-5)       # what a bind passes
    assert one.nested_budget == big.nested_budget and "first leaves" in one.describe()
