"""A bind's estimate against its measurement: time, peak memory and stored size (prints, never
asserts).

For each case (a scene, a coordinate kind, a tolerance and a min_ratio) a child process
writes the scene to a .usdc file, binds a few hundred of its points once (the kernels load
from numba's cache), then times ``usd_somigliana.usd.bind_file`` of all of them and measures
its peak RSS above the RSS it started from. The estimate is the one the bind made before it
started (``bound.estimate``, from the points' leaf plan). Printed per case: estimated and
measured seconds, peak and stored MiB, each with the ratio estimate / measured, and what
was stored (dense or compressed, and the note of a dense default).

Scenes:

- ``wide``: 1,728 points on a 12^3 grid filling [-0.5, 0.5]^3 inside the unit icosphere
  subdivided 5 times (10,242 vertices, 20,480 faces): the case of issue 17;
- ``wide4``: the same points in the icosphere subdivided 4 times (5,120 faces);
- ``surface``: --points points (default 40,000) on the bumpy surface of bench_memory.py
  inside the 502-vertex, 1,000-face hull cage of bench_scale.py; ``surface120k`` 120,000;
- ``paper``: 39,000 points filling the paper-size 184-face cage (scene.py);
- ``limb``: the demo limb (3,138 points, 80-face cage);
- ``hugging``: the armadillo of ../shared/data/hugging (15,002 points hugging a 216-face
  cage), where that folder exists.

The machine is shared and noisy: run it twice and compare the ratios.
Run: python benchmarks/bench_estimate.py [--cases wide,surface] [--repeat 2] [--points N]
(one case: ``--cases wide:somigliana:1e-5`` for the default bind of ``wide``, or
``wide:somigliana:1e-5:none`` for a compressed one whatever it saves).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent / "tests"))

HUGGING = HERE.parents[1] / "shared" / "data" / "hugging" / "armadilloman"

#: (scene, kind, tolerance, min_ratio) run by default; min_ratio "none" compresses
#: whatever it saves, "default" is the bind's own (2).
CASES = (
    ("wide", "somigliana", "0", "default"),
    ("wide", "somigliana", "1e-5", "default"),
    ("wide", "somigliana", "1e-5", "none"),
    ("wide", "green", "1e-5", "none"),
    ("wide", "meanValue", "0", "default"),
    ("wide4", "somigliana", "1e-5", "none"),
    ("surface", "somigliana", "0", "default"),
    ("surface", "somigliana", "1e-5", "default"),
    ("surface", "green", "1e-5", "none"),
    ("surface120k", "somigliana", "1e-5", "default"),
    ("surface120k", "meanValue", "1e-5", "none"),
    ("paper", "somigliana", "1e-5", "none"),
    ("paper", "meanValue", "0", "default"),
    ("limb", "somigliana", "1e-5", "none"),
    ("hugging", "somigliana", "1e-5", "default"),
    ("hugging", "somigliana", "1e-5", "none"),
)


def scene(name: str, points: int):
    """(cage points, cage triangles, points) of a scene, or None where it is absent."""
    if name in ("wide", "wide4"):
        from cages import icosphere

        v, f = icosphere(5 if name == "wide" else 4)
        g = np.linspace(-0.5, 0.5, 12)
        return v, f, np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    if name in ("surface", "surface120k"):
        from bench_memory import bumpy_surface
        from scene import hull_cage

        v, f = hull_cage(502)
        return v, f, bumpy_surface(120_000 if name == "surface120k" else points)
    if name == "paper":
        from scene import paper_cage, paper_points

        v, f = paper_cage()
        return v, f, paper_points(v, f)
    if name == "hugging":
        if not (HUGGING / "cage.obj").exists():
            return None
        from cages import load_obj

        cv, cf = load_obj(HUGGING / "cage.obj")
        mv, _ = load_obj(HUGGING / "mesh.obj")
        return cv, np.array(cf), mv
    raise ValueError(f"unknown scene {name!r}")


def _rss() -> int:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def _peak() -> int:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def child(case: str, points: int) -> dict:
    """Measure one case in this process (see the module docstring)."""
    from pxr import Usd, UsdGeom, Vt

    import usd_somigliana.usd as su
    from usd_somigliana import demo
    from usd_somigliana.util.memory import release_free_memory

    name, kind, tolerance, ratio = case.split(":")
    options = {"coordinates": kind, "tolerance": float(tolerance) or None}
    if ratio != "default":
        options["min_ratio"] = None if ratio == "none" else float(ratio)
    with tempfile.TemporaryDirectory(prefix="somigliana-bench-estimate-") as folder:
        d = Path(folder)
        if name == "limb":
            shot, cage, body = demo.write_demo_scene(d / "shot.usda"), demo.CAGE_PATH, \
                demo.LIMB_PATH
            warm = shot
        else:
            v, f, x = scene(name, points)
            cage, body = "/Cage", "/Body"
            for path, some in ((d / "warm.usdc", x[:300]), (d / "shot.usdc", x)):
                stage = Usd.Stage.CreateNew(str(path))
                mesh = UsdGeom.Mesh.Define(stage, cage)
                mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(v.astype(np.float32)))
                mesh.GetFaceVertexCountsAttr().Set([3] * len(f))
                mesh.GetFaceVertexIndicesAttr().Set(
                    Vt.IntArray.FromNumpy(f.ravel().astype(np.int32)))
                UsdGeom.Points.Define(stage, body).GetPointsAttr().Set(
                    Vt.Vec3fArray.FromNumpy(some.astype(np.float32)))
                stage.GetRootLayer().Save()
                del stage
            warm, shot = d / "warm.usdc", d / "shot.usdc"
        su.bind_file(warm, d / "warm-bind.usdc", cage, body,
                     **{**options, "min_ratio": None})
        release_free_memory()
        start_rss, before = _rss(), _peak()
        start = time.perf_counter()
        bound = su.bind_file(shot, d / "bind.usdc", cage, body, **options)
        seconds = time.perf_counter() - start
        peak = _peak()
        stored = os.path.getsize(d / "bind.usdc")
    e = bound.estimate
    return {"case": case, "seconds": seconds, "peak": peak - start_rss,
            "peak_hidden": peak <= before, "file": stored, "storage": list(bound.storage.values()),
            "estimate": {"seconds": e.seconds, "peak": e.peak_bytes, "stored": e.stored_bytes,
                         "compressed": e.compressed, "describe": e.describe()},
            "sizes": [e.n_points, e.n_cage_vertices, e.n_cage_faces]}


def _row(result: dict) -> str:
    e = result["estimate"]
    mib = 2.0 ** 20
    cells = []
    for what, est, got, unit in (("time", e["seconds"], result["seconds"], "s"),
                                 ("peak", e["peak"] / mib, result["peak"] / mib, "MiB"),
                                 ("stored", e["stored"] / mib, result["file"] / mib, "MiB")):
        cells.append(f"{what} {est:8.1f} / {got:8.1f} {unit:3s} x{est / max(got, 1e-9):4.2f}")
    how = "compressed" if e["compressed"] else "dense"
    return f"{result['case']:32s} {'  '.join(cells)}  {how}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=None,
                    help="comma-separated scenes (all their default cases) or "
                         "scene:kind:tolerance[:min_ratio] cases")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--points", type=int, default=40_000, help="points of the surface scene")
    ap.add_argument("--json", default=None, help="append each result to this file as JSON")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(child(args.child, args.points)))
        return 0
    cases = [":".join(c) for c in CASES]
    if args.cases:
        chosen = []
        for item in args.cases.split(","):
            if ":" in item:
                chosen.append(item if item.count(":") == 3 else f"{item}:default")
            else:
                chosen += [c for c in cases if c.split(":")[0] == item]
        cases = chosen
    print(f"{'case (scene:kind:tolerance:min_ratio)':32s} estimate / measured, "
          f"estimate over measured")
    for case in cases:
        if case.startswith("hugging") and not (HUGGING / "cage.obj").exists():
            print(f"{case:32s} skipped: {HUGGING} is absent")
            continue
        for _ in range(args.repeat):
            run = subprocess.run([sys.executable, __file__, "--child", case,
                                  "--points", str(args.points)],
                                 check=False, capture_output=True, text=True)
            if run.returncode:
                print(f"{case:32s} failed: {run.stderr.strip().splitlines()[-1]}")
                continue
            result = json.loads(run.stdout.strip().splitlines()[-1])
            print(_row(result), flush=True)
            if args.json:
                with open(args.json, "a") as out:
                    out.write(json.dumps(result) + "\n")
            for note in result["storage"]:
                if "stored dense" in note:
                    print(f"{'':32s} note: {note}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
