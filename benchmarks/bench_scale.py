"""Scale benchmark: compressed bindings (``tolerance=``) against dense ones, in one run.

Scenes: ``big`` (by default 300,000 points on the closed bumpy surface of bench_memory.py
inside the hull cage of 502 vertices / 1,000 faces), ``paper`` (39,000 points filling
the paper-size 184-face cage) and ``hugging``: a real mesh of ../shared/data/hugging in its
hand-made cage (``--asset``), which it hugs as every real asset does, the mesh and the cage
midpoint-subdivided ``--mesh-subdivide`` and ``--cage-subdivide`` times for more points and
faces (the same surfaces; by default the beast with 1 and 1: 113,552 points in 416 faces,
near the 140,000 points in 500 faces of issue 19's first target). For the chosen
scene it prints:

- the compressed bind's time and peak memory (the process's peak RSS right after it);
- the dense bind's time, estimated from a subset and scaled by the point count;
- how many leaves were built from samples (only the cage faces they need computed);
- the compressed size against the dense size (computed, not allocated) and the ratio;
- the largest deformed-point error against dense coordinates on --sample points (dense
  rows for those only), relative to the cage's largest extent, for the global variant and
  the local variant with bulge, on a twisted, bent and stretched cage;
- deform time per frame: compressed on all points against dense (float32, as USD stores
  it) on a --subset of points, scaled by the point count; the best of three batches of
  --frames frames each.

The machine is shared and noisy: compare the ratios within one run. Never asserts.
Run: python benchmarks/bench_scale.py [--scene big|paper|hugging] [--points N]
     [--tolerance 1e-5] [--asset beast] [--mesh-subdivide K] [--cage-subdivide K]
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_memory import bumpy_surface
from bench_usd import posed
from scene import HUGGING, hugging_asset, hull_cage, paper_cage, paper_points


def _peak_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


class _count_sampled_leaves:
    """Counts the leaves the compressor builds from samples (a spy on the private
    ``_sampled.SampledLeaves.leaf``, which returns None for a leaf it leaves whole)."""

    def __init__(self):
        from usd_somigliana.compression import sampled as _sampled

        self.count, self._cls, self._original = 0, _sampled.SampledLeaves, \
            _sampled.SampledLeaves.leaf
        original, counter = self._original, self

        def leaf(self_, *args, **kwargs):
            out = original(self_, *args, **kwargs)
            counter.count += out is not None
            return out

        self._cls.leaf = leaf

    def stop(self) -> None:
        self._cls.leaf = self._original


def _best_per_frame(deform, binding, frames, runs: int = 3) -> float:
    """The best of ``runs`` timed deformations of all ``frames``, per frame, after one
    untimed frame: this VM hands back memory idle for a few seconds, and the first pass
    over a binding left alone while another is computed pays its page faults again."""
    deform(binding, frames[:1])
    best = np.inf
    for _ in range(runs):
        t = time.perf_counter()
        deform(binding, frames)
        best = min(best, time.perf_counter() - t)
    return best / len(frames)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", choices=("big", "paper", "hugging"), default="big")
    ap.add_argument("--asset", default="beast", help="hugging: the shared asset")
    ap.add_argument("--mesh-subdivide", type=int, default=1)
    ap.add_argument("--cage-subdivide", type=int, default=1)
    ap.add_argument("--points", type=int, default=None)
    ap.add_argument("--cage-vertices", type=int, default=502)
    ap.add_argument("--tolerance", type=float, default=1e-5)
    ap.add_argument("--sample", type=int, default=2000)
    ap.add_argument("--subset", type=int, default=30000)
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--layout", choices=("auto", "nested"), default="auto",
                    help="the compressed layout: auto (flat blocks) or nested")
    args = ap.parse_args()
    import usd_somigliana as us

    if args.scene == "big":
        v, f = hull_cage(args.cage_vertices)
        x = bumpy_surface(args.points or 300_000)
    elif args.scene == "hugging":
        if not HUGGING.is_dir():
            print(f"skipped: {HUGGING} is absent")
            return 0
        v, f, x, _ = hugging_asset(args.asset, args.mesh_subdivide, args.cage_subdivide)
        if args.points:
            x = x[np.random.default_rng(1).choice(len(x), min(len(x), args.points),
                                                  replace=False)]
    else:
        v, f = paper_cage()
        x = paper_points(v, f, args.points or 39_000)
    n = len(x)
    extent = float(np.ptp(v, axis=0).max())
    us.somigliana_coordinates(v, f, x[:3000], tolerance=args.tolerance,   # compile, warm
                              layout=args.layout)
    us.somigliana_coordinates(v, f, x[:300], dtype=np.float32)   # the dense kernels too
    base = _peak_mib()

    built = _count_sampled_leaves()
    t = time.perf_counter()
    compressed = us.somigliana_coordinates(v, f, x, tolerance=args.tolerance,
                                           dtype=np.float32, layout=args.layout)
    t_bind = time.perf_counter() - t
    built.stop()
    peak_bind = _peak_mib()

    sub = min(n, 10_000)
    t = time.perf_counter()
    us.somigliana_coordinates(v, f, x[:sub], dtype=np.float32)
    t_dense = (time.perf_counter() - t) * n / sub

    rng = np.random.default_rng(0)
    sample = np.sort(rng.choice(n, size=min(n, args.sample), replace=False))
    dense_sample = us.somigliana_coordinates(v, f, x[sample])
    frames = np.stack([posed(v, (k + 1) / args.frames) * [1.0, 1.0, 1.0 + 0.8 * k / args.frames]
                       for k in range(args.frames)])
    errors = {}
    for name, options in (("global", {"blend": 0.0}),
                          ("local + bulge 1", {"blend": 1.0, "bulge": 1.0})):
        got = us.deform(compressed, frames[-1:], **options)[0][sample]
        want = us.deform(dense_sample, frames[-1:], **options)[0]
        errors[name] = float(np.abs(got - want).max() / extent)

    part = x[: min(n, args.subset)]
    dense_part = us.somigliana_coordinates(v, f, part, dtype=np.float32)
    per_frame = _best_per_frame(us.deform, compressed, frames)
    dense_per_frame = _best_per_frame(us.deform, dense_part, frames) * n / len(part)

    label = args.scene if args.scene != "hugging" else (
        f"hugging {args.asset} (mesh x{4 ** args.mesh_subdivide}, cage x"
        f"{4 ** args.cage_subdivide})")
    print(f"scene {label}: {n} points, cage {len(v)} vertices / {len(f)} faces, "
          f"tolerance {args.tolerance:g}, layout {args.layout}")
    print(f"compressed bind {t_bind:8.1f} s, peak RSS {peak_bind:6.0f} MiB "
          f"({peak_bind - base:+.0f} over the warm process); dense bind (estimated from "
          f"{sub} points) {t_dense:6.1f} s: x{t_bind / t_dense:.2f}")
    if hasattr(compressed, "leaf_starts"):
        leaves = len(compressed.leaf_starts) - 1
        print(f"leaves built from samples: {built.count} of {leaves} (the rest computed "
              f"whole)")
    elif hasattr(compressed, "depth"):
        shares = compressed.shares
        print(f"nested: a tree of depth {compressed.depth}, its factors {shares['near']:.0%} "
              f"near, {shares['far']:.0%} far; the bind's check measured "
              f"{compressed.checked_error:.2e} of the extent on its own points")
    else:
        print("stored dense (the nested layout's check failed)")
    if hasattr(compressed, "ratio"):
        print(f"size: compressed {compressed.nbytes / 2**20:8.0f} MiB, dense "
              f"{compressed.dense_nbytes / 2**20:8.0f} MiB (float32): "
              f"{compressed.ratio:.2f}x smaller")
    for name, err in errors.items():
        print(f"largest deformed error / extent on {len(sample)} points, {name}: {err:.2e} "
              f"({'within' if err <= args.tolerance else 'OVER'} the tolerance)")
    print(f"deform per frame: compressed {per_frame * 1e3:8.1f} ms, dense (from {len(part)} "
          f"points, scaled) {dense_per_frame * 1e3:8.1f} ms: x{dense_per_frame / per_frame:.2f} "
          f"faster")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
