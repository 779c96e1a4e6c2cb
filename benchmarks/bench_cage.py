"""Automatic cages on the shared real assets against their hand-made cages (prints, never
asserts).

For each mesh of ../shared/data/hugging, ``usd_somigliana.make_cage`` makes a cage of the
hand-made cage's face count around the mesh (points and triangles); printed: the face count
made, the time, the share of points strictly inside (winding number 1), and the median and
least point-to-cage distances over the largest extent, with the hand-made cage's median and
the ratio of the two medians, and the peak memory so far. Each made cage is then bound with
the three kinds (Somigliana, Green, mean value) on a subsample of the points and deformed by
a twist of the cage, and the points bound by extension (outside, on or in an overlap of the
cage: there should be none) are counted.
The alternative the method was chosen against is measured alongside: the points' convex hull
decimated to the same face count and pushed out by the same outward push (a convex cage is
far from a mesh with limbs; the issue's other alternatives need mesh booleans or keep the
mesh's holes, docs/guide.md).
``--subdivide K`` midpoint-subdivides each mesh K times first (armadilloman subdivided 3
times has 960,002 points: the 1M-point case).
Run: python benchmarks/bench_cage.py [--assets armadilloman,beast,horse] [--faces N]
     [--subdivide K] [--bind-points M]
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from scene import HUGGING, hugging_asset, obj_triangles

import usd_somigliana as us
from usd_somigliana import make_cage
from usd_somigliana.binding.extension import closest_points
from usd_somigliana.kernels.rows3d import winding_numbers


def distances(v, f, x):
    near, _ = closest_points(x, v[f])
    return np.linalg.norm(near - x, axis=1)


def peak_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def twisted(v: np.ndarray) -> np.ndarray:
    """The cage twisted by up to 60 degrees about its longest axis."""
    axis = int(np.argmax(np.ptp(v, axis=0)))
    s = (v[:, axis] - v[:, axis].min()) / np.ptp(v[:, axis])
    a, b = [i for i in range(3) if i != axis]
    c = v.mean(axis=0)
    angle = np.pi / 3 * s
    out = v.copy()
    out[:, a] = c[a] + np.cos(angle) * (v[:, a] - c[a]) - np.sin(angle) * (v[:, b] - c[b])
    out[:, b] = c[b] + np.sin(angle) * (v[:, a] - c[a]) + np.cos(angle) * (v[:, b] - c[b])
    return out


KINDS = {"somigliana": us.somigliana_coordinates, "green": us.green_coordinates,
         "mean value": us.mean_value_coordinates}


def bind_all_kinds(cv, cf, x) -> str:
    parts = []
    for name, compute in KINDS.items():
        start = time.perf_counter()
        b = compute(cv, cf, x)
        y = us.deform(b, twisted(cv))
        extended = 0 if b.extension is None else len(b.extension.index)
        finite = "finite" if np.isfinite(y).all() else "NOT FINITE"
        parts.append(f"{name} {time.perf_counter() - start:.1f} s, {extended} extended, {finite}")
    return "; ".join(parts)


def hull_cage(points, target: int, margin: float):
    """The convex hull decimated to ``target`` faces and pushed out to hold the points."""
    import fast_simplification
    from scipy.spatial import ConvexHull

    from usd_somigliana.autocage import _push

    hull = ConvexHull(points)
    v, f = points[hull.vertices], np.searchsorted(hull.vertices, hull.simplices)
    centre = v.mean(axis=0)       # orient outward: the hull's simplices are unordered
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    flip = np.einsum("ij,ij->i", n, v[f].mean(axis=1) - centre) < 0
    f[flip] = f[flip][:, ::-1]
    v, f = v.astype(np.float64), f.astype(np.int64)
    for _ in range(6):            # a hull's slivers stop one pass short of the count
        if len(f) <= target:
            break
        v, f = fast_simplification.simplify(v, f, target_count=target)
        v, f = np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64)
    return _push(v, f, points, margin), f


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--assets", default="armadilloman,beast,horse")
    ap.add_argument("--faces", type=int, help="faces to make (default: the hand-made cage's)")
    ap.add_argument("--subdivide", type=int, default=0, help="subdivide each mesh K times")
    ap.add_argument("--bind-points", type=int, default=5000,
                    help="points of each mesh bound with the three kinds (0: no binds)")
    args = ap.parse_args(argv)
    if not HUGGING.is_dir():
        print(f"skipped: {HUGGING} is absent")
        return 0
    make_cage(*obj_triangles(HUGGING / "armadilloman" / "mesh.obj"), target_faces=100)  # compile
    for name in args.assets.split(","):
        hv, hf, mv, mf = hugging_asset(name, args.subdivide)
        target = args.faces or len(hf)
        start = time.perf_counter()
        cv, cf = make_cage(mv, mf, target_faces=target)
        seconds = time.perf_counter() - start
        extent = float(np.ptp(mv, axis=0).max())
        inside = float(np.mean(winding_numbers(cv, cf, mv) > 0.5))
        made, hand = distances(cv, cf, mv) / extent, distances(hv, hf, mv) / extent
        print(f"{name}: {len(mv)} points; made {len(cf)} faces (asked {target}) in "
              f"{seconds:.1f} s; inside {inside:.4f}; median distance {np.median(made):.4f} "
              f"(least {made.min():.4f}) against the hand-made cage's {np.median(hand):.4f} "
              f"({len(hf)} faces): {np.median(made) / np.median(hand):.2f}x; largest "
              f"{made.max():.4f} against {hand.max():.4f}; peak {peak_mib():.0f} MiB")
        try:
            start = time.perf_counter()
            xv, xf = hull_cage(mv, target, 0.01 * extent)
            hull_median = np.median(distances(xv, xf, mv) / extent)
            print(f"  against the convex hull decimated to {len(xf)} faces and pushed: median "
                  f"{hull_median:.4f} ({hull_median / np.median(hand):.2f}x the hand-made "
                  f"cage's) in {time.perf_counter() - start:.1f} s")
        except ValueError as exc:
            print(f"  against the convex hull decimated and pushed: failed ({exc})")
        if args.bind_points:
            pick = np.random.default_rng(0).choice(len(mv), min(len(mv), args.bind_points),
                                                   replace=False)
            print(f"  {len(pick)} points bound and deformed: "
                  + bind_all_kinds(cv, cf, mv[pick]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
