"""Per-frame cost of the Somigliana deformer at the paper's scene size (prints, never asserts).

Scene: 39,000 points inside a closed 94-vertex, 184-face cage (benchmarks/scene.py, shared with
bench_bind.py), the size of Chen et al. 2023. Measured, in one run:

- the product of the rows with one frame's coefficients (3 columns global, 12 local; B =
  10 V + 7 F; and a local frame's own shape, whose face rows meet 3 of its 12 columns),
  float32 and float64, streamed by the compiled kernel, against the floor (a
  matrix-vector product over the same array, one read at the memory's rate) and BLAS's gemm,
  in GB/s of the binding read (docs/theory.md section 6, "Per-frame cost"); the kernel's
  12 columns on rows in cache (its arithmetic alone), and a local frame's two ranges in one pass
  against a pass per range;
- the cage analysis and coefficient matrix of one frame, against the product;
- ``deform`` for one frame, local variant with bulge (the paper's 156 ms case), on a float32
  binding (as USD stores them) and on a float64 one, and the global variant;
- the first frame of a fresh float64 binding: in its own precision (the default, which
  follows numpy's convention) against a float32 product, which first converts the binding;
- frames per second over a 100-frame batch (one call, frames batched into wide products);
- the memory at the product's peak beyond its result (tracemalloc), for one local frame and
  a batch of eight, dense and compressed;
- the scene compressed at tolerance 1e-5 (flat blocks in float32 and float64, and the nested
  layout in float32): the product of its factors with one frame's coefficients, in GB/s of
  the factors read, against the floor over the same bytes and the dense product
  (``--no-compressed`` skips it).

Run: ``python benchmarks/bench_deform.py [--points N] [--random-binding]``. Binding the real
coordinates takes a few seconds; ``--random-binding`` fills the binding with random numbers
instead (the timing does not depend on the values) and says so.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import tracemalloc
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
from usd_somigliana.kernels.product import rows_times, rows_times_two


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


#: A pause that lets BLAS's spinning threads go to sleep before the compiled kernel is timed.
BLAS_SPIN_SECONDS = 1.0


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


def frame_columns(rng, n_columns: int, n_vertices: int, k, dtype) -> np.ndarray:
    """Random coefficients of one frame: k = 3 or 12 columns, or "local", a local frame's
    shape (12 columns; the face rows, after the 10 V vertex rows, meet only the last 3)."""
    C = np.ascontiguousarray(rng.standard_normal((n_columns, 3 if k == 3 else 12)), dtype=dtype)
    if k == "local":
        C[10 * n_vertices:, :9] = 0.0
    return C


def memory_beyond_result(fn) -> tuple[float, float]:
    """(MiB at the peak of ``fn()`` beyond the array it returns, that array's MiB), as
    tracemalloc counts numpy's allocations (a compiled kernel's own scratch, a few MB, is
    not counted)."""
    tracemalloc.start()
    try:
        out = fn()
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return (peak - out.nbytes) / 2**20, out.nbytes / 2**20


def memory_line(rng, n_columns: int, n_vertices: int, product) -> str:
    """The memory at the peak of ``product(C)`` beyond its result, for one local frame's
    coefficients C and a batch of eight side by side (:func:`memory_beyond_result`)."""
    line = []
    for frames in (1, 8):
        C = np.hstack([frame_columns(rng, n_columns, n_vertices, "local", np.float64)
                       for _ in range(frames)])
        extra, result = memory_beyond_result(lambda c=C: product(c))
        line.append(f"{frames} local frame{'s' * (frames > 1)} {extra:5.1f} MiB over a "
                    f"{result:5.1f} MiB result")
    return ", ".join(line)


def one_pass_or_two(data, C, width: int, repeat: int) -> tuple[float, float]:
    """Best times of a local frame's product (the vertex fields, columns ``:width``, against
    12 coefficient columns; the face fields against the last 3) in one pass, and in a pass
    per range."""
    zero = data.dtype.type(0)
    ct_v, ct_f = np.ascontiguousarray(C[:width].T), np.ascontiguousarray(C[width:, 9:].T)
    cols_v, cols_f = np.arange(12), np.arange(9, 12)
    out = np.zeros((len(data), 12), data.dtype)

    def one():
        rows_times_two(data, 0, ct_v, cols_v, data, width, ct_f, cols_f, out, zero)

    def two():
        rows_times(data, 0, ct_v, cols_v, out, zero)
        rows_times(data, width, ct_f, cols_f, out, zero)

    return best_of_pair(one, two, repeat)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=N_POINTS)
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--random-binding", action="store_true",
                    help="fill the binding with random numbers instead of binding")
    ap.add_argument("--no-compressed", action="store_true",
                    help="skip the compressed bindings (two compressed binds, about 20 s)")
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

    # The product: rows times a frame's coefficients, against the streaming floor (one
    # matrix-vector product over the same array reads it once at the memory's rate) and
    # BLAS's gemm, for each storage precision and frame width (3 global, 12 local).
    print("product of the rows with one frame's coefficients (GB/s of the binding read):")
    products = {}
    for name, b in (("float32", binding), ("float64", binding64)):
        data = b.data
        x = np.ascontiguousarray(rng.standard_normal(B), dtype=data.dtype)
        gb = data.nbytes / 1e9
        for k in (3, 12, "local"):
            C = frame_columns(rng, B, len(v), k, data.dtype)
            # the kernel first, a pause after any BLAS call: BLAS's threads spin for a while
            # after each call, and slowed the kernel's threads right after them by 1.7x
            time.sleep(BLAS_SPIN_SECONDS)
            # interleaved, so that a slow spell of the shared machine meets both
            t_prod, t_floor = best_of_pair(lambda b=b, c=C: b.product(c, c.dtype),
                                           lambda d=data, v=x: d @ v, args.repeat)
            t_blas = best_of(lambda d=data, c=C: d @ c, args.repeat)
            products[name, k] = t_prod
            label = "local" if k == "local" else f"k={k:2d}"
            print(f"  {name} {label}: streamed {gb / t_prod:5.1f} GB/s ({t_prod * 1e3:6.2f} ms)"
                  f"  floor A@x {gb / t_floor:5.1f} GB/s ({t_floor * 1e3:6.2f} ms)  ratio "
                  f"{t_prod / t_floor:4.2f}  BLAS gemm {gb / t_blas:5.1f} GB/s "
                  f"({t_blas * 1e3:6.2f} ms, {t_blas / t_prod:4.2f} x streamed)")
        # the arithmetic alone: the kernel's 12 columns over rows that stay in cache (1,024
        # rows, a few MB, the product repeated), against the floor's rate from memory
        hot = np.ascontiguousarray(data[:1024])
        ct12 = np.ascontiguousarray(rng.standard_normal((12, B)), dtype=data.dtype)
        out12 = np.zeros((len(hot), 12), data.dtype)
        zero = data.dtype.type(0)
        t_hot = best_of(lambda h=hot, c=ct12, o=out12, z=zero: [
            rows_times(h, 0, c, np.arange(12), o, z) for _ in range(50)], args.repeat) / 50
        hot_rate, floor_rate = hot.nbytes / 1e9 / t_hot, gb / t_floor
        print(f"  {name} k=12 on rows in cache: {hot_rate:5.1f} GB/s, {hot_rate / floor_rate:.2f} x "
              f"the floor's rate from memory ({floor_rate:5.1f} GB/s)")
        # the local frame's two ranges (vertex fields x 12 columns, face fields x 3) in one
        # pass against a pass per range, interleaved in the same run
        t_one, t_two = one_pass_or_two(data, C, 10 * len(v), args.repeat)
        print(f"  {name} local, both ranges in one pass {t_one * 1e3:6.2f} ms, a pass per range "
              f"{t_two * 1e3:6.2f} ms ({t_two / t_one:.2f} x)")
    floor = products["float32", "local"]
    local, glob = dict(kw), dict(kw, blend=0.0)
    time.sleep(BLAS_SPIN_SECONDS)
    for name, b in (("float32", binding), ("float64", binding64)):
        t_local, t_glob = best_of_pair(lambda b=b: deform(b, one, **local),
                                       lambda b=b: deform(b, one, **glob), args.repeat)
        print(f"deform, 1 frame, {name} binding: global + bulge {t_glob * 1e3:7.2f} ms, "
              f"local + bulge {t_local * 1e3:7.2f} ms ({t_local / t_glob:.2f} x global)")
    for name, opts, k in (("local", local, "local"), ("global", glob, 3)):
        fq_time = best_of(lambda o=opts: coefficient_matrix(
            cage, one[None], frame_quantities(cage, one[None], **o), 0.3), args.repeat)
        print(f"  cage analysis + coefficients per frame, {name}: {fq_time * 1e3:6.2f} ms "
              f"({fq_time / products['float32', k]:.2f} x the float32 product)")
    binding64 = None                                      # free it before the batches

    print("memory at the float32 product's peak: "
          + memory_line(rng, B, len(v), lambda c: binding.product(c, np.float32)))
    t_batch = best_of(lambda: deform(binding, frames, **kw), 1)
    print(f"deform, {args.frames}-frame batch, local + bulge, float32  {t_batch:8.2f} s = "
          f"{t_batch / args.frames * 1e3:.2f} ms/frame, {args.frames / t_batch:.1f} frames/s "
          f"({t_batch / args.frames / floor:.2f} x one streamed local product)")
    t_gbatch = best_of(lambda: deform(binding, frames, poisson_ratio=0.3, bulge=1.0,
                                      blend=0.0), 1)
    print(f"deform, {args.frames}-frame batch, global + bulge, float32 {t_gbatch:8.2f} s = "
          f"{args.frames / t_gbatch:.1f} frames/s")
    wide = np.ascontiguousarray(rng.standard_normal((B, 12 * 34)), dtype=np.float32)
    t_floor_wide = best_of(lambda: binding.data @ wide, 2)
    print(f"for comparison: one float32 product with 34 frames' columns   "
          f"{t_floor_wide / 34 * 1e3:.2f} ms/frame")
    print("reference (docs/theory.md 5): the authors' CPU code, 57 ms/frame global, 156 ms local "
          "with bulge, on a comparable 2-core machine")
    if not args.no_compressed:
        compressed_lines(v, f, pts, products, args.repeat)
    return 0


def compressed_lines(v, f, pts, dense: dict, repeat: int) -> None:
    """The compressed product (the scene bound at tolerance 1e-5): GB/s of its factors read
    once per frame, against A@x over an array of the same bytes, and the dense product."""
    from usd_somigliana import somigliana_coordinates

    rng = np.random.default_rng(1)
    print("compressed product, tolerance 1e-5 (GB/s of the factors read; the floor is A@x "
          "over an array of the same bytes):")
    for name, dtype, layout in (("float32", np.float32, "auto"),
                                ("float64", np.float64, "auto"),
                                ("float32 nested", np.float32, "nested")):
        t = time.perf_counter()
        b = somigliana_coordinates(v, f, pts, tolerance=1e-5, dtype=dtype, layout=layout)
        t_bind = time.perf_counter() - t
        if not getattr(type(b), "is_compressed", False):
            print(f"  {name}: stored dense (not compressed), skipped")
            continue
        # the factors (the nested layout's interpolations are float64: the floor reads an
        # array of as many bytes)
        size = (sum(u.nbytes for u in b.leaf_u) + sum(w.nbytes for w in b.block_vt)
                if layout == "auto" else sum(getattr(b.layout, p).nbytes
                                             for p in ("near", "interpolation", "couplings")))
        flat = np.ones((size // np.dtype(dtype).itemsize // b.n_columns, b.n_columns), dtype)
        x = np.ones(b.n_columns, dtype)
        print(f"  {name}: bound in {t_bind:.1f} s, {b.ratio:.1f}x smaller than dense, "
              f"factors {size / 1e6:.0f} MB")
        for k in (3, 12, "local"):
            C = frame_columns(rng, b.n_columns, len(v), k, np.float64)
            time.sleep(BLAS_SPIN_SECONDS)
            t_prod, t_floor = best_of_pair(lambda c=C, b=b, d=dtype: b.product(c, d),
                                           lambda a=flat, y=x: a @ y, repeat)
            dense_key = name.split()[0], k
            label = "local" if k == "local" else f"k={k:2d}"
            print(f"    {label}: {size / 1e9 / t_prod:5.1f} GB/s ({t_prod * 1e3:6.2f} ms)  floor "
                  f"{size / 1e9 / t_floor:5.1f} GB/s ({t_floor * 1e3:6.2f} ms)  ratio "
                  f"{t_prod / t_floor:4.2f}  ({t_prod / dense[dense_key]:.2f} x the dense "
                  f"{dense_key[0]} product)")
        print("    memory at the product's peak: "
              + memory_line(rng, b.n_columns, len(v), lambda c, b=b, d=dtype: b.product(c, d)))
        b = flat = None                                  # free both before the next


if __name__ == "__main__":
    raise SystemExit(main())
