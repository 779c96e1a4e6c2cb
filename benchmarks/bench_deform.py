"""Per-frame cost of the Somigliana deformer at the paper's scene size (prints, never asserts).

Scene: 39,000 points inside a closed 94-vertex, 184-face cage (benchmarks/scene.py, shared with
bench_bind.py), the size of Chen et al. 2023. Measured, in one run:

- the floor: one float32 (N x B) @ (B x 12) product with B = 10 V + 7 F, i.e. one read of
  the float32 binding (docs/theory.md section 6, "Per-frame cost");
- ``deform`` for one frame, local variant with bulge (the paper's 156 ms case), on a float32
  binding (as USD stores them) and on a float64 one, and the global variant;
- the first frame of a fresh float64 binding: in its own precision (the default, which
  follows numpy's convention) against a float32 product, which first converts the binding;
- frames per second over a 100-frame batch (one call, frames batched into wide products).

Run: ``python benchmarks/bench_deform.py [--points N] [--random-binding]``. Binding the real
coordinates takes a few seconds; ``--random-binding`` fills the binding with random numbers
instead (the timing does not depend on the values) and says so.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from scene import N_POINTS, paper_cage, paper_points

from usd_somigliana import deform, somigliana_coordinates, validate_cage
from usd_somigliana.binding.objects import SomiglianaBinding
from usd_somigliana.deformation.cage_motion import frame_quantities
from usd_somigliana.deformation.evaluation import coefficient_matrix
from usd_somigliana.geometry.rotations import exp_rotation


def animated_cage(v: np.ndarray, n_frames: int) -> np.ndarray:
    """A bend plus twist that grows over the frames (up to 90 and 60 degrees)."""
    frames = np.empty((n_frames,) + v.shape)
    z = (v[:, 2] - v[:, 2].min()) / np.ptp(v[:, 2])
    for j in range(n_frames):
        t = (j + 1) / n_frames
        bend = exp_rotation(np.outer(z, [0.5 * np.pi * t, 0.0, 0.0]))
        twist = exp_rotation(np.outer(z, [0.0, 0.0, np.pi / 3 * t]))
        frames[j] = np.einsum("vab,vbc,vc->va", bend, twist, v)
    return frames


def best_of(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def best_of_pair(fn_a, fn_b, repeat: int) -> tuple[float, float]:
    best_a = best_b = np.inf
    for _ in range(repeat):
        best_a = min(best_a, best_of(fn_a, 1))
        best_b = min(best_b, best_of(fn_b, 1))
    return best_a, best_b


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=N_POINTS)
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--random-binding", action="store_true",
                    help="fill the binding with random numbers instead of binding")
    args = ap.parse_args(argv)

    rng = np.random.default_rng(0)
    v, f = paper_cage()
    cage = validate_cage(v, f)
    pts = paper_points(v, f, args.points)
    V, F, N = cage.n_vertices, cage.n_faces, len(pts)
    B = 10 * V + 7 * F
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores "
          "(timings of a shared machine vary; the floor is measured alongside)")
    print(f"scene: {N} points, cage {V} vertices / {F} faces, B = 10V + 7F = {B}, "
          f"float32 binding {N * B * 4 / 2**20:.0f} MB")

    if args.random_binding:
        binding64 = SomiglianaBinding(cage=cage, points=pts, data=rng.standard_normal((N, B)))
        binding = SomiglianaBinding(cage=cage, points=pts,
                                    data=binding64.data.astype(np.float32))
        print("binding: RANDOM numbers (--random-binding); timings only, results meaningless")
    else:
        somigliana_coordinates(v, f, pts[:100])           # compile / load the kernels
        t0 = time.perf_counter()
        binding64 = somigliana_coordinates(v, f, pts)
        t_bind = time.perf_counter() - t0
        t0 = time.perf_counter()
        binding = somigliana_coordinates(v, f, pts, dtype=np.float32)
        print(f"binding: somigliana_coordinates {t_bind:.2f} s (float64), "
              f"{time.perf_counter() - t0:.2f} s (float32)")

    frames = animated_cage(v, args.frames)
    one = frames[-1]
    kw = {"poisson_ratio": 0.3, "bulge": 1.0, "blend": 1.0}
    deform(binding, one, **kw)                           # compile / load the solve kernel

    # The first frame of a fresh float64 binding (each call on a new binding object, so that
    # no converted copy is cached): in its own precision, and as a float32 product.
    def fresh():
        return SomiglianaBinding(cage=cage, points=pts, data=binding64.data)

    t_first64 = best_of(lambda: deform(fresh(), one, **kw), 2)
    t_first32 = best_of(lambda: deform(fresh(), one, dtype=np.float32, **kw), 2)
    print(f"first frame of a fresh float64 binding, default (float64)  {t_first64 * 1e3:8.1f} ms")
    print(f"first frame of a fresh float64 binding, dtype=float32      {t_first32 * 1e3:8.1f} ms "
          f"({t_first32 / t_first64:.1f} x: converts the binding first)")

    data32 = binding.data
    C = np.ascontiguousarray(rng.standard_normal((B, 12)), dtype=np.float32)
    # Interleaved, best of each: the machine may be shared, and load hits both alike.
    floor, t_local = best_of_pair(lambda: data32 @ C, lambda: deform(binding, one, **kw),
                                  args.repeat)
    print(f"floor: float32 ({N} x {B}) @ ({B} x 12) product       {floor * 1e3:8.2f} ms")
    print(f"deform, 1 frame, local + bulge, float32 binding   {t_local * 1e3:8.2f} ms "
          f"({t_local / floor:.2f} x floor)")
    fq_time = best_of(lambda: coefficient_matrix(
        cage, one[None], frame_quantities(cage, one[None], **kw), 0.3), args.repeat)
    print(f"  of which frame quantities + coefficient matrix  {fq_time * 1e3:8.2f} ms")
    t_glob = best_of(lambda: deform(binding, one, poisson_ratio=0.3, bulge=1.0, blend=0.0),
                     args.repeat)
    print(f"deform, 1 frame, global + bulge, float32 binding  {t_glob * 1e3:8.2f} ms")
    t64 = best_of(lambda: deform(binding64, one, **kw), max(1, args.repeat // 2))
    print(f"deform, 1 frame, local + bulge, float64 binding   {t64 * 1e3:8.2f} ms "
          f"({t64 / t_local:.2f} x float32)")
    binding64 = None                                      # free it before the batches

    t_batch = best_of(lambda: deform(binding, frames, **kw), 1)
    print(f"deform, {args.frames}-frame batch, local + bulge, float32  {t_batch:8.2f} s = "
          f"{t_batch / args.frames * 1e3:.2f} ms/frame, {args.frames / t_batch:.1f} frames/s "
          f"({t_batch / args.frames / floor:.2f} x floor per frame)")
    t_gbatch = best_of(lambda: deform(binding, frames, poisson_ratio=0.3, bulge=1.0,
                                      blend=0.0), 1)
    print(f"deform, {args.frames}-frame batch, global + bulge, float32 {t_gbatch:8.2f} s = "
          f"{args.frames / t_gbatch:.1f} frames/s")
    wide = np.ascontiguousarray(rng.standard_normal((B, 12 * 34)), dtype=np.float32)
    t_floor_wide = best_of(lambda: data32 @ wide, 2)
    print(f"for comparison: one float32 product with 34 frames' columns   "
          f"{t_floor_wide / 34 * 1e3:.2f} ms/frame")
    print("reference (docs/theory.md 5): the authors' CPU code, 57 ms/frame global, 156 ms local "
          "with bulge, on a comparable 2-core machine")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
