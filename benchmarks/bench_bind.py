"""Bind benchmark at the paper's scene size (issue "Exact Somigliana coordinates").

Prints, for 39,000 points inside a 94-vertex, 184-face cage:
- the closed-form bind wall time, first call (numba compilation included: the kernels are
  compiled into a fresh cache directory) and warm, point-face pairs per second, and the largest
  partition-of-unity error |sum_i T_i - I|;
- in the same run, the paper's 3n^2 quadrature with n = 50 (7,500 points per face) on a subset
  of points, scaled up to the full point count, with its own partition-of-unity error;
- Green and mean value coordinates on the same scene, and the peak memory;
- the kernels alone, warm: the lanes kernel (what binds use) writing float64 and float32
  rows, against the one-point-at-a-time kernel in the same run, in ns per (point, face) pair
  on all cores (the goal: 35 ns), and the winding-number pass every bind makes first;
- the float32 bind of the scene in a fresh process (the kernels loaded from the on-disk
  cache, as a command line's first bind), the bind call alone and the whole process (the
  goal: a bind call under 0.4 s).
Never asserts anything. Run: python benchmarks/bench_bind.py [--points N] [--subset M]
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

if "--warm-cache" not in sys.argv:
    # a fresh cache, so the first call pays the compilation; removed when the run ends
    _CACHE = tempfile.TemporaryDirectory(prefix="somigliana-bench-cache-")
    os.environ["NUMBA_CACHE_DIR"] = _CACHE.name

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from scene import N_POINTS, paper_cage, paper_points

import usd_somigliana as us


def rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def warm_best(fn, *args, repeat: int = 2):
    """(result, best wall time) of ``repeat`` calls after one untimed warm-up call."""
    fn(*args)
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn(*args)
        best = min(best, time.perf_counter() - t)
    return out, best


def pu_error(T: np.ndarray) -> float:
    return float(np.abs(T.sum(axis=1) - np.eye(3)).max())


FRESH = """
import sys, time
sys.path.insert(0, {here!r})
import numpy as np
from scene import paper_cage, paper_points
import usd_somigliana as us
v, f = paper_cage()
x = paper_points(v, f, {n})
t = time.perf_counter()
us.somigliana_coordinates(v, f, x, dtype=np.float32)
print(time.perf_counter() - t)
"""


def fresh_bind(n: int) -> tuple[float, float]:
    """(bind call, whole process) seconds of a float32 bind in a new process."""
    code = FRESH.format(here=str(Path(__file__).resolve().parent), n=n)
    start = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    return float(out.stdout.split()[-1]), time.perf_counter() - start


def kernel_lines(v, f, x) -> None:
    """Print the kernels' warm ns per pair: lanes (float64, float32), one point at a time,
    and the winding numbers."""
    from usd_somigliana.geometry.cage import validate_cage
    from usd_somigliana.kernels import lanes3d, rows3d

    cage = validate_cage(v, f)
    geo = rows3d.face_geometry(cage)
    pairs = len(x) * len(f)
    width = 10 * len(v) + 7 * len(f)
    out64, out32 = np.empty((len(x), width)), np.empty((len(x), width), np.float32)
    times = {}
    for name, fn, out in (("lanes, float64 rows", lanes3d.somigliana_chunk, out64),
                          ("lanes, float32 rows", lanes3d.somigliana_chunk, out32),
                          ("one point at a time", rows3d.somigliana_rows_scalar, out64)):
        _, times[name] = warm_best(fn, cage, geo, x, out, repeat=3)
    _, times["winding numbers"] = warm_best(rows3d.classify, cage, geo, x, repeat=3)
    base = times["one point at a time"]
    for name, t in times.items():
        print(f"kernel       {name:20s} {t:6.3f} s, {t / pairs * 1e9:6.1f} ns per pair "
              f"({base / t:4.1f}x the one-point kernel)")
    best = min(times["lanes, float64 rows"], times["lanes, float32 rows"]) / pairs * 1e9
    print(f"goal         kernel <= 35 ns per pair: {'met' if best <= 35 else 'NOT met'} "
          f"({best:.1f} ns)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=N_POINTS)
    ap.add_argument("--subset", type=int, default=40, help="points for the quadrature run")
    ap.add_argument("--order", type=int, default=50, help="Gauss order n (3 n^2 per face)")
    ap.add_argument("--warm-cache", action="store_true", help="reuse the on-disk numba cache")
    args = ap.parse_args()

    import numba

    v, f = paper_cage()
    x = paper_points(v, f, args.points)
    n, F = len(x), len(f)
    pairs = n * F
    print(f"scene: {n} points, cage {len(v)} vertices / {F} faces; "
          f"numba threads: {numba.config.NUMBA_NUM_THREADS}")
    rss0 = rss_mb()

    t = time.perf_counter()
    b = us.somigliana_coordinates(v, f, x)
    first = time.perf_counter() - t
    warm = []
    for _ in range(3):
        del b
        t = time.perf_counter()
        b = us.somigliana_coordinates(v, f, x)
        warm.append(time.perf_counter() - t)
    best = min(warm)
    T = b.vertex_matrices(0.3)
    err_cf = pu_error(T)
    print(f"closed form  first call {first:7.3f} s (incl. compilation), warm {best:6.3f} s "
          f"(runs {', '.join(f'{w:.3f}' for w in warm)})")
    print(f"             {pairs / best / 1e6:7.2f} M point-face pairs/s, "
          f"{best / pairs * 1e9:6.1f} ns per pair; max |sum T - I| = {err_cf:.2e}")
    print(f"             binding {b.nbytes / 2**20:.0f} MiB float64 "
          f"(10V + 7F = {10 * len(v) + 7 * F} numbers per point)")
    del T

    kernel_lines(v, f, x)

    g, tg = warm_best(us.green_coordinates, v, f, x)
    m, tm = warm_best(us.mean_value_coordinates, v, f, x)
    print(f"green        warm {tg:6.3f} s; max |sum phi - 1| = "
          f"{np.abs(g.vertex_weights.sum(1) - 1).max():.2e}")
    print(f"mean value   warm {tm:6.3f} s; max |sum w - 1| = "
          f"{np.abs(m.vertex_weights.sum(1) - 1).max():.2e}")
    del g, m

    from usd_somigliana.reference import reference_somigliana

    sub = x[np.linspace(0, n - 1, args.subset).astype(int)]
    reference_somigliana(v, f, sub[:2], 0.3, n=4)          # compile outside the timing
    t = time.perf_counter()
    Tq, _ = reference_somigliana(v, f, sub, 0.3, n=args.order)
    tq = time.perf_counter() - t
    scaled = tq * n / len(sub)
    bs = us.somigliana_coordinates(v, f, sub)
    dev = np.abs(bs.vertex_matrices(0.3) - Tq).max() / np.abs(Tq).max()
    print(f"quadrature   {3 * args.order ** 2} points/face: {tq:.2f} s for {len(sub)} points "
          f"-> {scaled:.1f} s scaled to {n}; max |sum T - I| = {pu_error(Tq):.2e}; "
          f"max |T_quad - T_closed| / max|T| = {dev:.2e}")
    print(f"ratio        quadrature (scaled) / closed form warm = {scaled / best:.0f}x")
    print(f"goal         bind <= 1.5 s with |sum T - I| <= 1e-10: "
          f"{'met' if best <= 1.5 and err_cf <= 1e-10 else 'NOT met'} "
          f"({best:.3f} s, {err_cf:.1e})")
    print(f"memory       peak RSS {rss_mb():.0f} MiB (at start {rss0:.0f} MiB)")
    fresh = [fresh_bind(n) for _ in range(3)]
    print("fresh process float32 bind (kernels from the cache): bind call "
          + ", ".join(f"{b:.2f}" for b, _ in fresh) + " s; whole process "
          + ", ".join(f"{w:.2f}" for _, w in fresh) + " s")
    quickest = min(b for b, _ in fresh)
    print(f"goal         fresh float32 bind call < 0.4 s: "
          f"{'met' if quickest < 0.4 else 'NOT met'} ({quickest:.2f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
