"""Farm runs: chunk bakes stitched as value clips equal one bake; Dask clusters, reruns, a
worker killed with SIGKILL, plans that run as printed, distributed bind, refusals.

The reference is always a single-process bake of the whole range (``deform_file``), read
through a composed stage at every frame, between frames and outside the range, and
compared to float32 rounding (``tolerances.CHUNK_ROUNDING``: a chunk multiplies its frames
in batches of other shapes, and workers use other BLAS thread counts).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import tolerances as tol
from helpers import cli_env, run_cli
from numpy.testing import assert_allclose
from pxr import Sdf, Usd, UsdGeom, Vt
from scenes import BODY, CAGE, shot

import usd_somigliana as us
import usd_somigliana.usd as su

DOTS = "/World/Rig/Dots"
FRAMES = "1:16"          # the cage is animated from 1 to 10: frames past 10 hold its pose
CHUNKS = ("1:5", "6:11", "12:16")
ATTRIBUTES = ("points", "extent", "normals", "velocities", "accelerations", "widths")
# frames, frames between them (value clips interpolate across chunk edges), outside
READ_TIMES = [0.0, 1.0, 4.5, 5.0, 5.5, 6.0, 10.0, 11.0, 11.25, 12.0, 16.0, 20.0]
ROOT = Path(__file__).resolve().parents[1]


def _scene(folder: Path, n_dots: int = 200, seed: int = 3) -> Path:
    """The evaluate tests' shot plus normals, accelerations (blocked by a bake) and a Points
    prim with widths under the rig, bound to the cage with Somigliana coordinates."""
    path = folder / "shot.usda"
    stage = Usd.Stage.CreateNew(str(path))
    shot(stage)
    body = UsdGeom.Mesh(stage.GetPrimAtPath(BODY))
    n = len(body.GetPointsAttr().Get())
    body.GetNormalsAttr().Set([(0, 0, 1)] * n)
    body.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    body.GetAccelerationsAttr().Set([(0, 0, 1)] * n)
    dots = UsdGeom.Points.Define(stage, DOTS)
    rng = np.random.default_rng(seed)
    dots.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(
        rng.uniform(-0.6, 0.6, (n_dots, 3)).astype(np.float32)))
    dots.GetWidthsAttr().Set(Vt.FloatArray.FromNumpy(
        rng.uniform(0.01, 0.05, n_dots).astype(np.float32)))
    stage.GetRootLayer().Save()
    bind_path = folder / "bind.usdc"
    su.bind_file(path, bind_path, CAGE, [BODY, DOTS], time=1, bulge=0.5)
    return bind_path


def _values(path, times=READ_TIMES) -> dict:
    stage = Usd.Stage.Open(str(path))
    out = {}
    for prim_path in (BODY, DOTS):
        prim = stage.GetPrimAtPath(prim_path)
        for name in ATTRIBUTES:
            attr = prim.GetAttribute(name)
            for t in times:
                value = attr.Get(t) if attr else None
                out[prim_path, name, t] = None if value is None else np.asarray(value)
    return out


def _assert_same(got: dict, want: dict, atol: float = tol.CHUNK_ROUNDING) -> None:
    """Equal values, to ``atol`` of max(1, |value|); velocities are differences of points
    over one frame times 24 time codes per second, so their rounding is 2 x 24 times the
    points' (of the largest point coordinate)."""
    assert got.keys() == want.keys()
    for key, value in want.items():
        if value is None:
            assert got[key] is None, key
        else:
            assert got[key] is not None, key
            scale = max(1.0, float(np.abs(value).max()))
            if key[1] == "velocities":
                points = want[key[0], "points", key[2]]
                scale = 2 * 24 * max(1.0, float(np.abs(points).max()))
            assert_allclose(got[key], value, rtol=0, atol=atol * scale, err_msg=str(key))


@pytest.fixture(scope="module")
def bound(tmp_path_factory):
    folder = tmp_path_factory.mktemp("farm")
    bind_path = _scene(folder)
    whole = folder / "whole.usdc"
    su.deform_file(bind_path, whole, FRAMES)
    return bind_path, _values(whole)


def _leftovers(folder: Path) -> list:
    return sorted(p.name for p in folder.rglob(".*") if ".tmp-" in p.name
                  or p.name.endswith(".lock"))


# --- stitch (no cluster) ----------------------------------------------------------------

def test_chunks_baked_within_the_range_stitch_into_one_bake(bound, tmp_path):
    bind_path, want = bound
    chunks = []
    for spec in CHUNKS:
        chunk = tmp_path / f"c.{spec.replace(':', '-')}.usdc"
        su.deform_file(bind_path, chunk, spec, within=FRAMES)
        chunks.append(chunk)
    report = su.stitch_files(chunks[::-1], tmp_path / "stitched.usda")
    assert [Path(c).name for c in report.chunks] == [c.name for c in chunks]
    assert report.frames == su.parse_frames(FRAMES)
    _assert_same(_values(tmp_path / "stitched.usda"), want)
    # the stitched values come from the clips, the blocks from the stitching layer itself
    stage = Usd.Stage.Open(str(tmp_path / "stitched.usda"))
    points = stage.GetPrimAtPath(BODY).GetAttribute("points")
    assert points.GetResolveInfo(3).GetSource() == Usd.ResolveInfoSourceValueClips
    assert stage.GetPrimAtPath(BODY).GetAttribute("accelerations").Get(3) is None
    assert _leftovers(tmp_path) == []


def test_plain_chunk_bakes_take_their_end_velocities_from_the_neighbours(bound, tmp_path):
    bind_path, want = bound
    chunks, reports = [], []
    for spec in CHUNKS:  # separate farm jobs that know only their own frames
        chunk = tmp_path / f"plain.{spec.replace(':', '-')}.usdc"
        reports.append(su.deform_file(bind_path, chunk, spec))
        chunks.append(chunk)
    # the animation spans frames 1 to 10: neighbours beyond it are not needed (nothing moves)
    assert [r.neighbours for r in reports] == [(None, 6.0), (5.0, None), (None, None)]
    su.stitch_files(chunks, tmp_path / "stitched.usda")
    _assert_same(_values(tmp_path / "stitched.usda"), want)


def test_stitch_refuses_chunks_of_another_binding_overlaps_and_other_files(tmp_path):
    bind_path = _scene(tmp_path, n_dots=20)
    first, second = tmp_path / "a.usdc", tmp_path / "b.usdc"
    su.deform_file(bind_path, first, "1:5", within=FRAMES)
    # the same file bound again, with other coordinates: chunks of it do not mix
    su.bind_file(tmp_path / "shot.usda", bind_path, CAGE, [BODY, DOTS], time=1,
                 coordinates="green")
    su.deform_file(bind_path, second, "6:11", within=FRAMES)
    out = tmp_path / "stitched.usda"
    with pytest.raises(ValueError, match=f"another binding .*prim {BODY}"):
        su.stitch_files([first, second], out)
    overlap = tmp_path / "overlap.usdc"
    su.deform_file(bind_path, overlap, "4:8", within=FRAMES)
    with pytest.raises(ValueError, match="overlap"):
        su.stitch_files([second, overlap], out)
    with pytest.raises(ValueError, match="not written by usdsomigliana deform"):
        su.stitch_files([second, bind_path], out)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    other = _scene(elsewhere, n_dots=20)
    su.deform_file(other, elsewhere / "c.usdc", "12:16", within=FRAMES)
    with pytest.raises(ValueError, match="stitch the chunks of one input"):
        su.stitch_files([second, elsewhere / "c.usdc"], out)
    # a chunk missing between two others, or chunks of two different whole ranges
    late = tmp_path / "late.usdc"
    su.deform_file(bind_path, late, "14:16", within=FRAMES)
    with pytest.raises(ValueError, match="no chunk holds the frames between 11 .* and 14"):
        su.stitch_files([second, late], out)
    other_range = tmp_path / "other_range.usdc"
    su.deform_file(bind_path, other_range, "12:16", within="1:20")
    with pytest.raises(ValueError, match="baked as part of frames 1 to 20 .*one range"):
        su.stitch_files([second, other_range], out)
    tail = tmp_path / "tail.usdc"
    su.deform_file(bind_path, tail, "12:13", within=FRAMES)
    with pytest.raises(ValueError, match=r"8 of those frames are in no chunk \(first 1, last 16\)"):
        su.stitch_files([second, tail], out)
    # the manifest never replaces the output, the input, a chunk or another file
    keep = tmp_path / "notes.usda"
    keep.write_text("#usda 1.0\n")
    plain = tmp_path / "plain.usdc"
    su.deform_file(bind_path, plain, "1:4")
    for manifest, match in ((plain, "is a chunk"), (out, "is the output"),
                            (bind_path, "is the input"), (keep, "not a clip manifest")):
        with pytest.raises(ValueError, match=match):
            su.stitch_files([plain], out, manifest_path=manifest)
    assert keep.read_text() == "#usda 1.0\n"
    assert not out.exists() and not (tmp_path / "stitched.manifest.usda").exists()


# --- Dask clusters ----------------------------------------------------------------------

try:
    import distributed
except ImportError:
    distributed = None
needs_dask = pytest.mark.skipif(distributed is None, reason="needs the farm extra (Dask)")


@pytest.fixture(scope="module")
def scheduler():
    """A local cluster of two worker processes, one thread each."""
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as local:
        yield local.scheduler_address


@needs_dask
def test_chunked_deform_equals_one_bake_and_a_rerun_redoes_only_what_changed(
        bound, tmp_path, scheduler):
    from usd_somigliana.farm import deform_chunked

    bind_path, want = bound
    out = tmp_path / "farm.usda"
    lines = []
    report = deform_chunked(bind_path, out, FRAMES, 6, scheduler=scheduler, log=lines.append)
    assert [c.spec for c in report.chunks] == ["1:6", "7:12", "13:16"]
    assert [c.status for c in report.chunks] == ["baked"] * 3
    assert sum(line.startswith("chunk ") for line in lines) == 3
    _assert_same(_values(out), want, atol=tol.CHUNK_ROUNDING)
    assert _leftovers(tmp_path) == []

    again = deform_chunked(bind_path, out, FRAMES, 6, scheduler=scheduler)
    assert [c.status for c in again.chunks] == ["reused"] * 3
    # delete one chunk and make another stale: only those two are baked again
    first, second, _ = (Path(c.path) for c in report.chunks)
    first.unlink()
    layer = Sdf.Layer.FindOrOpen(str(second))
    data = dict(layer.customLayerData)
    data["usdSomigliana"] = dict(data["usdSomigliana"], fingerprint="stale")
    layer.customLayerData = data
    layer.Save()
    third = deform_chunked(bind_path, out, FRAMES, 6, scheduler=scheduler)
    assert [c.status for c in third.chunks] == ["baked", "baked", "reused"]
    _assert_same(_values(out), want, atol=tol.CHUNK_ROUNDING)
    # other parameters: every chunk is stale
    fourth = deform_chunked(bind_path, out, FRAMES, 6, scheduler=scheduler, bulge=2.0)
    assert [c.status for c in fourth.chunks] == ["baked"] * 3


@needs_dask
def test_distributed_bind_equals_the_local_bind(bound, tmp_path, scheduler, monkeypatch):
    from usd_somigliana import farm

    bind_path, _ = bound
    shot_path = bind_path.parent / "shot.usda"
    monkeypatch.setattr(farm, "BIND_BLOCK_BYTES", 4096)  # many blocks per prim
    spread = tmp_path / "spread.usdc"
    farm.bind_distributed(shot_path, spread, CAGE, [BODY, DOTS], scheduler=scheduler,
                          time=1, bulge=0.5)
    a, b = Usd.Stage.Open(str(bind_path)), Usd.Stage.Open(str(spread))
    for prim in (BODY, DOTS):
        for name in ("somigliana:vertexCoordinates", "somigliana:faceCoordinates",
                     "somigliana:restPoints", "somigliana:extendedPoints"):
            x = a.GetPrimAtPath(prim).GetAttribute(name).Get()
            y = b.GetPrimAtPath(prim).GetAttribute(name).Get()
            if x is None:
                assert y is None
                continue
            assert np.array_equal(np.asarray(x), np.asarray(y)), (prim, name)


@needs_dask
def test_distributed_compressed_bind_has_the_local_blocks_within_the_tolerance(
        bound, tmp_path, scheduler, monkeypatch):
    """Batches of leaves compressed on workers (many: small leaves, two per batch) give the
    single-process bind's structure, and deformed points within the tolerance of it."""
    from usd_somigliana import compression, farm
    from usd_somigliana.usd import schema

    bind_path, _ = bound
    shot_path = bind_path.parent / "shot.usda"
    monkeypatch.setattr(compression.leaves, "LEAF_POINTS", 32)
    monkeypatch.setattr(compression.build, "LEAF_BATCH", 2)
    options = {"time": 1, "bulge": 0.5, "tolerance": 1e-5, "min_ratio": None}
    spread, local = tmp_path / "spread.usdc", tmp_path / "local.usdc"
    farm.bind_distributed(shot_path, spread, CAGE, [BODY, DOTS], scheduler=scheduler,
                          **options)
    su.bind_file(shot_path, local, CAGE, [BODY, DOTS], **options)
    a, b = Usd.Stage.Open(str(local)), Usd.Stage.Open(str(spread))
    for prim in (BODY, DOTS):
        pa, pb = a.GetPrimAtPath(prim), b.GetPrimAtPath(prim)
        assert pb.GetAttribute(schema.FORMAT_VERSION_ATTR).Get() == schema.COMPRESSED_FORMAT
        for name in ("rowOrder", "leafStarts", "columnOrder", "groupStarts", "blockGroups"):
            attr = schema.COMPRESSED_ARRAYS[name]
            assert np.array_equal(pa.GetAttribute(attr).Get(), pb.GetAttribute(attr).Get())
        leaves = len(pa.GetAttribute(schema.COMPRESSED_ARRAYS["leafStarts"]).Get()) - 1
        assert leaves > 4 if prim == DOTS else leaves == 1     # 200 and 9 points
        x, info = su.read_binding(pa)
        y, _ = su.read_binding(pb)
        moved = info.cage_rest_points * [1.0, 1.2, 0.9]
        extent = float(np.ptp(info.cage_rest_points, axis=0).max())
        assert np.abs(us.deform(x, moved) - us.deform(y, moved)).max() <= 1e-5 * extent


@needs_dask
def test_a_distributed_nested_bind_equals_the_local_one(bound, tmp_path, scheduler):
    """bind --layout nested on a cluster: each task builds a subtree (build_subtree), the
    client the levels above; every stored array equals the single-process bind's."""
    from usd_somigliana import farm
    from usd_somigliana.usd import schema

    bind_path, _ = bound
    shot_path = bind_path.parent / "shot.usda"
    options = {"time": 1, "tolerance": 1e-5, "min_ratio": None, "layout": "nested"}
    spread, local = tmp_path / "spread.usdc", tmp_path / "local.usdc"
    farm.bind_distributed(shot_path, spread, CAGE, [DOTS], scheduler=scheduler, **options)
    su.bind_file(shot_path, local, CAGE, [DOTS], **options)
    a, b = Usd.Stage.Open(str(local)), Usd.Stage.Open(str(spread))
    pa, pb = a.GetPrimAtPath(DOTS), b.GetPrimAtPath(DOTS)
    assert pb.GetAttribute(schema.FORMAT_VERSION_ATTR).Get() == schema.NESTED_FORMAT
    for name, attr in schema.NESTED_ATTRIBUTES.items():
        assert np.array_equal(np.asarray(pa.GetAttribute(attr).Get()),
                              np.asarray(pb.GetAttribute(attr).Get())), name
    assert su.binding_status(pb) == []


@needs_dask
def test_a_chunked_bake_of_compressed_bindings_equals_their_single_bake(tmp_path, scheduler):
    """Compressed bindings (formatVersion 2) deform on workers as on the client: the chunks
    stitched equal one bake of the same binding file."""
    from usd_somigliana.farm import deform_chunked

    _scene(tmp_path, n_dots=3000)               # writes shot.usda (and a dense binding)
    bind_path = tmp_path / "compressed.usdc"
    su.bind_file(tmp_path / "shot.usda", bind_path, CAGE, [BODY, DOTS], time=1,
                 tolerance=1e-5, min_ratio=None)
    stage = Usd.Stage.Open(str(bind_path))
    assert su.read_binding_info(stage.GetPrimAtPath(DOTS)).compressed
    whole = tmp_path / "whole.usdc"
    su.deform_file(bind_path, whole, FRAMES)
    out = tmp_path / "farm.usda"
    report = deform_chunked(bind_path, out, FRAMES, 6, scheduler=scheduler)
    assert [c.status for c in report.chunks] == ["baked"] * 3
    _assert_same(_values(out), _values(whole), atol=tol.CHUNK_ROUNDING)


# --- command line -----------------------------------------------------------------------

def test_plan_commands_run_as_printed_and_stitch_into_one_bake(bound, tmp_path):
    bind_path, want = bound
    out = tmp_path / "planned.usda"
    result = run_cli("deform", bind_path, "--frames", FRAMES, "--chunk", "5", "--plan", "-o", out)
    assert result.returncode == 0, result.stderr
    plan = json.loads(result.stdout)
    assert [c["frames"] for c in plan["chunks"]] == ["1:5", "6:10", "11:15", "16"]
    for job in plan["chunks"] + [plan["stitch"]]:  # as a farm manager runs them
        ran = subprocess.run(job["command"], env=cli_env(), capture_output=True, text=True,
                             timeout=600, check=False)
        assert ran.returncode == 0, ran.stderr
    _assert_same(_values(out), want)


@needs_dask
def test_cli_chunked_run_on_local_workers_reports_each_chunk(bound, tmp_path):
    bind_path, want = bound
    out = tmp_path / "deformed.usdc"
    result = run_cli("deform", bind_path, "--frames", FRAMES, "--chunk", "8", "--workers", "1",
                  "-o", out)
    assert result.returncode == 0, result.stderr
    lines = result.stderr.splitlines()
    assert sum(line.startswith("chunk ") and " baked on " in line for line in lines) == 2
    assert "2 chunks (2 baked)" in lines[-1]
    _assert_same(_values(out), want, atol=tol.CHUNK_ROUNDING)
    again = run_cli("deform", bind_path, "--frames", FRAMES, "--chunk", "8", "--workers", "1",
                 "-o", out)
    assert again.returncode == 0 and "2 chunks (2 reused)" in again.stderr


@needs_dask
def test_cli_refuses_bad_farm_input_with_one_line_and_leaves_nothing(bound, tmp_path):
    bind_path, _ = bound
    out = tmp_path / "x.usda"
    zero = run_cli("deform", bind_path, "--frames", FRAMES, "--chunk", "0", "-o", out)
    assert zero.returncode == 2 and "argument --chunk: must be an integer >= 1" in zero.stderr
    alone = run_cli("deform", bind_path, "--frames", FRAMES, "--workers", "2", "-o", out)
    assert alone.returncode == 2 and "--workers needs --chunk" in alone.stderr
    unreachable = run_cli("deform", bind_path, "--frames", FRAMES, "--chunk", "4",
                       "--scheduler", "tcp://127.0.0.1:9", "-o", out)
    assert unreachable.returncode == 1
    assert unreachable.stderr.strip().count("\n") == 0
    assert "cannot reach the Dask scheduler at tcp://127.0.0.1:9" in unreachable.stderr
    chunk = tmp_path / "chunk.usdc"
    su.deform_file(bind_path, chunk, "1:4")
    stitched = run_cli("stitch", chunk, bind_path, "-o", out)
    assert stitched.returncode == 1 and "not written by usdsomigliana deform" in stitched.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["chunk.usdc"]


# --- a real scheduler, real workers, one killed -----------------------------------------

def _scheduler_address(file: Path, deadline: float) -> str:
    """The address a dask scheduler writes to its scheduler file, once the file holds the
    whole document: the scheduler creates the file before it writes it, and a read in
    between found it empty (a CI run failed so)."""
    while time.monotonic() < deadline:
        try:
            return json.loads(file.read_text())["address"]
        except (FileNotFoundError, json.JSONDecodeError, KeyError):
            time.sleep(0.1)
    raise AssertionError(f"the dask scheduler wrote no address to {file} in time")


def _start(args, folder: Path) -> subprocess.Popen:
    return subprocess.Popen(args, env=cli_env(), cwd=folder, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)


@needs_dask
def test_a_worker_killed_mid_chunk_costs_only_its_chunk(tmp_path):
    bind_path = _scene(tmp_path, n_dots=60_000)
    frames = "1:48"
    whole = tmp_path / "whole.usdc"
    su.deform_file(bind_path, whole, frames)
    times = [1.0, 12.0, 24.0, 24.5, 25.0, 48.0]
    want = _values(whole, times)
    dask = os.path.join(os.path.dirname(sys.executable), "dask")
    file = tmp_path / "scheduler.json"
    procs = [_start([dask, "scheduler", "--host", "127.0.0.1", "--port", "0",
                     "--no-dashboard", "--scheduler-file", str(file)], tmp_path)]
    try:
        address = _scheduler_address(file, time.monotonic() + 60)
        for _ in range(2):
            procs.append(_start([dask, "worker", address, "--nthreads", "1", "--no-nanny",
                                 "--no-dashboard"], tmp_path))
        out = tmp_path / "farm.usda"
        run = subprocess.Popen([sys.executable, "-m", "usd_somigliana.cli", "deform",
                                str(bind_path), "--frames", frames, "--chunk", "24",
                                "--scheduler", address, "-o", str(out)], env=cli_env(),
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        folder = tmp_path / "farm.chunks"
        killed = None
        deadline = time.monotonic() + 300
        while killed is None and run.poll() is None and time.monotonic() < deadline:
            for lock in folder.glob(".*.lock") if folder.exists() else []:
                try:
                    holder = lock.read_text()
                except FileNotFoundError:
                    continue
                if "pid " in holder:
                    killed = int(holder.split("pid ")[1].split()[0])
                    os.kill(killed, signal.SIGKILL)
                    break
            time.sleep(0.005)
        _stdout, stderr = run.communicate(timeout=600)
        assert killed is not None, "no chunk was seen in progress"
        assert run.returncode == 0, stderr
        assert "retried" in stderr
        _assert_same(_values(out, times), want, atol=tol.CHUNK_ROUNDING)
        assert _leftovers(tmp_path) == []
    finally:
        for proc in procs:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
        for proc in procs:
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)


def test_the_core_the_usd_layer_and_the_cli_import_nothing_of_dask():
    code = ("import sys, usd_somigliana, usd_somigliana.usd, usd_somigliana.cli; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in "
            "('dask', 'distributed')))")
    result = subprocess.run([sys.executable, "-c", code], env=cli_env(), capture_output=True,
                            text=True, timeout=120, check=True)
    assert result.stdout.strip() == "[]"


@needs_dask
def test_cli_bind_on_local_workers_equals_the_local_bind(bound, tmp_path):
    bind_path, _ = bound
    out = tmp_path / "spread.usdc"
    result = run_cli("bind", bind_path.parent / "shot.usda", "--cage", CAGE, "--meshes",
                  f"{BODY},{DOTS}", "--time", "1", "--bulge", "0.5", "--workers", "1",
                  "-o", out)
    assert result.returncode == 0, result.stderr
    a, b = Usd.Stage.Open(str(bind_path)), Usd.Stage.Open(str(out))
    for prim in (BODY, DOTS):
        for name in ("somigliana:vertexCoordinates", "somigliana:faceCoordinates"):
            x = np.asarray(a.GetPrimAtPath(prim).GetAttribute(name).Get())
            y = np.asarray(b.GetPrimAtPath(prim).GetAttribute(name).Get())
            assert np.array_equal(x, y), (prim, name)


@needs_dask
def test_a_terminated_farm_run_leaves_no_partial_file_and_a_rerun_finishes_it(tmp_path):
    bind_path = _scene(tmp_path, n_dots=60_000)
    out = tmp_path / "farm.usda"
    args = [sys.executable, "-m", "usd_somigliana.cli", "deform", str(bind_path), "--frames",
            "1:96", "--chunk", "8", "--workers", "1", "-o", str(out)]
    run = subprocess.Popen(args, env=cli_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           text=True)
    lines = []
    for line in run.stderr:  # one line per chunk in logs: stop after the first
        lines.append(line)
        if line.startswith("chunk "):
            run.send_signal(signal.SIGTERM)
            break
    _, rest = run.communicate(timeout=300)
    assert run.returncode == 143, "".join(lines) + rest
    assert "terminated by SIGTERM" in rest
    assert not out.exists()
    assert _leftovers(tmp_path) == []
    done = sorted(p.name for p in (tmp_path / "farm.chunks").glob("*.usdc"))
    assert 1 <= len(done) < 12
    again = subprocess.run(args, env=cli_env(), capture_output=True, text=True, timeout=600,
                           check=False)
    assert again.returncode == 0, again.stderr
    assert f"{len(done)} reused" in again.stderr.splitlines()[-1]
    assert out.exists() and _leftovers(tmp_path) == []


@needs_dask
def test_ctrl_c_on_the_process_group_gives_one_error_line(tmp_path):
    bind_path = _scene(tmp_path, n_dots=60_000)
    out = tmp_path / "farm.usda"
    run = subprocess.Popen([sys.executable, "-m", "usd_somigliana.cli", "deform",
                            str(bind_path), "--frames", "1:400", "--chunk", "4", "--workers",
                            "2", "-o", str(out)], env=cli_env(), stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True, start_new_session=True)
    for line in run.stderr:  # a terminal's Ctrl-C reaches the client and every worker
        if line.startswith("chunk "):
            os.killpg(run.pid, signal.SIGINT)
            break
    _, rest = run.communicate(timeout=300)
    assert run.returncode == 130
    others = [line for line in rest.splitlines() if not line.startswith("chunk ")]
    assert others == ["error: interrupted"]
    assert not out.exists() and _leftovers(tmp_path) == []


def test_check_reports_a_stale_bake_and_a_missing_chunk(tmp_path):
    from usd_somigliana.usd.validation import validate

    bind_path = _scene(tmp_path, n_dots=20)
    chunks = [tmp_path / "a.usdc", tmp_path / "b.usdc"]
    su.deform_file(bind_path, chunks[0], "1:8", within=FRAMES)
    su.deform_file(bind_path, chunks[1], "9:16", within=FRAMES)
    stitched = tmp_path / "stitched.usda"
    su.stitch_files(chunks, stitched)
    single = tmp_path / "single.usdc"
    su.deform_file(bind_path, single, FRAMES)

    def found(path):
        return sorted({e.GetName() for e in validate(Usd.Stage.Open(str(path)))
                       if e.GetName() in ("BakeStale", "ChunkMissing")})

    assert found(stitched) == [] and found(single) == []
    chunks[1].unlink()
    assert found(stitched) == ["ChunkMissing"]
    # rebinding the file the bakes sublayer makes them stale
    su.bind_file(tmp_path / "shot.usda", bind_path, CAGE, [BODY, DOTS], time=1,
                 coordinates="green")
    assert found(single) == ["BakeStale"]
    result = run_cli("check", single, "--strict")
    assert result.returncode == 1 and "BakeStale" in result.stdout
