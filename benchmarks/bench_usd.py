"""USD pipeline benchmark: bind and bake a shot at the paper's scene size through the CLI.

Builds a shot in a temporary folder (a 39,000-point Points prim inside the 94-vertex,
184-face benchmark cage, the cage twisting and bending over --frames frames), then runs
``usdsomigliana bind`` and ``usdsomigliana deform`` in subprocesses, as a farm task would,
and prints wall time, peak memory (RSS of the child) and file sizes. In the same run it times
the bare numpy ``deform`` of the same frames, the floor the USD layer adds to.
Never asserts. Run: python benchmarks/bench_usd.py [--frames 100] [--points 39000]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from scene import N_POINTS, paper_cage, paper_points


def posed(v: np.ndarray, t: float) -> np.ndarray:
    """The cage at animation phase t in [0, 1]: a twist about z and a bend about x."""
    z = (v[:, 2] - v[:, 2].min()) / np.ptp(v[:, 2])
    a = 0.8 * t * z
    c, s = np.cos(a), np.sin(a)
    out = np.c_[c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1], v[:, 2]]
    b = 0.6 * t * z
    cb, sb = np.cos(b), np.sin(b)
    return np.c_[out[:, 0], cb * out[:, 1] - sb * out[:, 2], sb * out[:, 1] + cb * out[:, 2]]


def write_shot(path: Path, n_points: int, n_frames: int, cage=None, points=None) -> None:
    """A shot: the cage (default: the paper-size benchmark cage) animated by :func:`posed`
    over ``n_frames`` frames (time samples only, as DCCs export cages) and a Points prim
    (default: ``n_points`` points inside the cage)."""
    from pxr import Usd, UsdGeom, Vt

    v, f = paper_cage() if cage is None else cage
    x = paper_points(v, f, n_points) if points is None else points
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(n_frames)
    UsdGeom.Xform.Define(stage, "/World")
    mesh = UsdGeom.Mesh.Define(stage, "/World/Cage")
    mesh.GetFaceVertexCountsAttr().Set([3] * len(f))
    mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(f.ravel().astype(np.int32)))
    pts = mesh.GetPointsAttr()
    for k in range(1, n_frames + 1):
        pts.Set(Vt.Vec3fArray.FromNumpy(posed(v, (k - 1) / max(n_frames - 1, 1))
                                        .astype(np.float32)), k)
    body = UsdGeom.Points.Define(stage, "/World/Body")
    body.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(x.astype(np.float32)))
    body.GetWidthsAttr().Set(Vt.FloatArray([0.01] * len(x)))
    stage.GetRootLayer().Save()


def run(cmd: list[str]) -> tuple[float, float]:
    """(wall seconds, peak RSS MiB of that child alone) of a subprocess; raises on failure."""
    t = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode:
        raise subprocess.CalledProcessError(proc.returncode, cmd)
    return wall, usage.ru_maxrss / 1024.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=N_POINTS)
    ap.add_argument("--frames", type=int, default=100)
    args = ap.parse_args()
    exe = [sys.executable, "-m", "usd_somigliana.cli"]
    with tempfile.TemporaryDirectory(prefix="somigliana-bench-usd-") as tmp:
        d = Path(tmp)
        write_shot(d / "shot.usdc", args.points, args.frames)
        # warm the numba cache so the figures are the steady state of a farm task
        subprocess.run(exe + ["demo", str(d / "warm")], check=True, capture_output=True)
        # the process floor: the CLI with USD and the package imported, reading the shot
        _, rss_floor = run(exe + ["info", str(d / "shot.usdc")])
        t_bind, rss_bind = run(exe + ["bind", str(d / "shot.usdc"), "--cage", "/World/Cage",
                                      "--meshes", "/World/Body", "--time", "1", "--tolerance", "0",
                                      "-o", str(d / "bind.usdc")])
        t_def, rss_def = run(exe + ["deform", str(d / "bind.usdc"), "--frames",
                                    f"1:{args.frames}", "-o", str(d / "deformed.usdc")])
        size = {n: os.path.getsize(d / n) / 2**20 for n in ("shot.usdc", "bind.usdc",
                                                             "deformed.usdc")}

        import usd_somigliana as us

        v, f = paper_cage()
        x = paper_points(v, f, args.points)
        # float32 storage, as the bind layer stores it: deform then evaluates in float32,
        # like the CLI
        b = us.somigliana_coordinates(v, f, x, dtype=np.float32)
        frames = np.stack([posed(v, (k - 1) / max(args.frames - 1, 1))
                           for k in range(1, args.frames + 1)])
        us.deform(b, frames[:2])
        t = time.perf_counter()
        us.deform(b, frames)
        t_np = time.perf_counter() - t
    print(f"shot: {args.points} points, cage {len(v)} vertices / {len(f)} faces, "
          f"{args.frames} frames")
    print(f"bind   (CLI, subprocess) {t_bind:7.2f} s, peak RSS {rss_bind:6.0f} MiB, "
          f"bind.usdc {size['bind.usdc']:.0f} MiB")
    binding = size["bind.usdc"]
    print(f"memory: process floor {rss_floor:.0f} MiB (info); above it, bind "
          f"{(rss_bind - rss_floor) / binding:.2f} x and deform "
          f"{(rss_def - rss_floor) / binding:.2f} x the binding")
    print(f"deform (CLI, subprocess) {t_def:7.2f} s = {t_def / args.frames * 1e3:.1f} ms/frame "
          f"incl. start-up and file I/O, peak RSS {rss_def:6.0f} MiB, "
          f"deformed.usdc {size['deformed.usdc']:.0f} MiB")
    print(f"numpy deform of the same frames {t_np:7.2f} s = "
          f"{t_np / args.frames * 1e3:.1f} ms/frame (in process, float32 binding)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
