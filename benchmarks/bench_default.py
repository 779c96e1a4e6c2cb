"""The default bind against the dense one, timed through ``bind_file`` in the same run (prints,
never asserts): what issue 19 calls "never slower than dense".

Scenes: the real meshes of ../shared/data/hugging in their hand-made cages, each
midpoint-subdivided (``asset:mesh_subdivisions:cage_subdivisions``; by default every asset
in its own cage and subdivided once with its cage, 15,002-193,934 points in 98-864
faces). Per scene and bind, a child process writes the scene to a .usdc file, binds a few
hundred of its points once (the kernels load from numba's cache), then times
``usd_somigliana.usd.bind_file`` of all of them:

- ``dense``: tolerance 0 (formatVersion 1);
- ``default``: what ``usdsomigliana bind`` does without options (its default tolerance,
  1e-5): the estimate picks dense, flat blocks or the nested layout, and the storage note
  says which;
- ``nested`` (in ``--modes``): ``layout="nested"``, whatever it costs.

Printed per bind: wall seconds, peak RSS above the start, the file's MiB and what was
stored; per scene the default's time and size over the dense bind's. Then, with
``--calibrate``, one ``compress_nested`` per scene with its timings: the set up, the leaf
level (seconds per point, measured and as the budget's judgement predicts it from its first
tenth), the whole after the set up over the judged leaf level (the factor the build's
budget extrapolates by) against the model of estimate.py
(``estimate.nested_build_seconds``, ``compression.level_factor``).

The machine is shared and noisy: compare within a run, run it twice.
Run: python benchmarks/bench_default.py [--scenes beast:1:1,horse:0:0]
     [--modes dense,default,nested] [--calibrate] [--repeat 1]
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
from scene import HUGGING, hugging_asset

SCENES = ("beast:0:0", "horse:0:0", "armadilloman:0:0", "beast:1:1", "horse:1:1",
          "armadilloman:1:1")


def _rss() -> int:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def _peak() -> int:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def _write(path: Path, v, f, x) -> None:
    from pxr import Usd, UsdGeom, Vt

    stage = Usd.Stage.CreateNew(str(path))
    mesh = UsdGeom.Mesh.Define(stage, "/Cage")
    mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(v.astype(np.float32)))
    mesh.GetFaceVertexCountsAttr().Set([3] * len(f))
    mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(f.ravel().astype(np.int32)))
    UsdGeom.Points.Define(stage, "/Body").GetPointsAttr().Set(
        Vt.Vec3fArray.FromNumpy(x.astype(np.float32)))
    stage.GetRootLayer().Save()


def child(scene: str, mode: str) -> dict:
    """One timed bind in this process (see the module docstring)."""
    import usd_somigliana.usd as su
    from usd_somigliana.compression import DEFAULT_TOLERANCE
    from usd_somigliana.util.memory import release_free_memory

    asset, ms, cs = scene.split(":")
    v, f, x, _ = hugging_asset(asset, int(ms), int(cs))
    # the command line's defaults: bind_file's own tolerance is None (dense)
    options = {"dense": {"tolerance": None}, "default": {"tolerance": DEFAULT_TOLERANCE},
               "nested": {"tolerance": DEFAULT_TOLERANCE, "layout": "nested"}}[mode]
    with tempfile.TemporaryDirectory(prefix="somigliana-bench-default-") as folder:
        d = Path(folder)
        _write(d / "warm.usdc", v, f, x[:300])
        _write(d / "shot.usdc", v, f, x)
        su.bind_file(d / "warm.usdc", d / "warm-bind.usdc", "/Cage", "/Body",
                     **{**options, "min_ratio": None})
        release_free_memory()
        start_rss = _rss()
        start = time.perf_counter()
        bound = su.bind_file(d / "shot.usdc", d / "bind.usdc", "/Cage", "/Body", **options)
        seconds = time.perf_counter() - start
        peak = _peak() - start_rss
        size = os.path.getsize(d / "bind.usdc")
    return {"scene": scene, "mode": mode, "points": len(x), "faces": len(f),
            "seconds": seconds, "peak": peak, "file": size,
            "storage": " ".join(bound.storage.values()),
            "estimate": bound.estimate.describe()}


def calibrate(scene: str) -> dict:
    """One nested build and check of the scene, with its timings and the model's."""
    import usd_somigliana as us
    from usd_somigliana import compression
    from usd_somigliana.coordinates import prepare_points
    from usd_somigliana.estimate import NESTED_SETUP_SECONDS, nested_build_seconds
    from usd_somigliana.kinds import kind

    asset, ms, cs = scene.split(":")
    v, f, x, _ = hugging_asset(asset, int(ms), int(cs))
    us.somigliana_coordinates(v, f, x[:2000], tolerance=1e-5, layout="nested")   # load
    timings: dict = {}
    binding = compression.compress_nested(kind("somigliana"), prepare_points(v, f, x), 1e-5,
                                          timings=timings)
    n = len(x)
    after = timings["total"] - timings["setup"]
    return {"scene": scene, "points": n, "faces": len(f), "total": timings["total"],
            "setup_per_point": timings["setup"] / n, "leaf_per_point": timings["leaves"] / n,
            "judged_per_point": timings["judged_leaves"] / n,
            "factor": after / timings["judged_leaves"], "model_factor":
            compression.level_factor(n, len(f)), "model_total":
            n * NESTED_SETUP_SECONDS + nested_build_seconds(n, len(f)),
            "ratio": binding.ratio if binding is not None else None}


def _run_child(args: list) -> dict:
    out = subprocess.run([sys.executable, __file__, *args], capture_output=True, text=True,
                         check=False)
    if out.returncode != 0:
        raise SystemExit(f"child {args} failed:\n{out.stderr}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", default=",".join(SCENES))
    ap.add_argument("--modes", default="dense,default",
                    help="the binds timed per scene, of dense, default and nested ('' none)")
    ap.add_argument("--calibrate", action="store_true",
                    help="also time one nested build per scene against the estimate's model")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        scene, mode = args.child.rsplit(":", 1)
        print(json.dumps(calibrate(scene) if mode == "calibrate" else child(scene, mode)))
        return 0
    if not HUGGING.is_dir():
        print(f"skipped: {HUGGING} is absent")
        return 0
    modes = [m for m in args.modes.split(",") if m]
    mib = 2.0 ** 20
    for _ in range(args.repeat):
        for scene in args.scenes.split(","):
            got = {}
            for mode in modes:
                r = got[mode] = _run_child(["--child", f"{scene}:{mode}"])
                print(f"{scene:20s} {r['points']:>8,} pts {r['faces']:>5} faces {mode:8s} "
                      f"{r['seconds']:7.2f} s  peak {r['peak'] / mib:8.1f} MiB  file "
                      f"{r['file'] / mib:8.1f} MiB", flush=True)
                if mode != "dense":
                    print(f"    {r['storage']}", flush=True)
            if "dense" not in got or "default" not in got:
                continue
            d, a = got["dense"], got["default"]
            print(f"{scene:20s} default / dense: time x{a['seconds'] / d['seconds']:.2f}, "
                  f"file {d['file'] / a['file']:.2f}x smaller", flush=True)
        if args.calibrate:
            for scene in args.scenes.split(","):
                c = _run_child(["--child", f"{scene}:calibrate"])
                print(f"{scene:20s} nested build {c['total']:6.2f} s (model "
                      f"{c['model_total']:6.2f} s): set up {c['setup_per_point'] * 1e6:5.1f} "
                      f"us/point, leaves {c['leaf_per_point'] * 1e6:5.1f} us/point (judged "
                      f"{c['judged_per_point'] * 1e6:5.1f}), factor "
                      f"{c['factor']:4.2f} (model {c['model_factor']:4.2f}), ratio "
                      f"{c['ratio'] or 0:.2f}x", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
