"""Automatic cages on the shared real assets against their hand-made cages (prints, never
asserts).

For each mesh of ../shared/data/hugging, ``usd_somigliana.make_cage`` makes a cage of the
hand-made cage's face count around the mesh (points and triangles); printed: the face count
made, the time, the share of points strictly inside (winding number 1), and the median and
least point-to-cage distances over the largest extent, with the hand-made cage's median and
the ratio of the two medians.
Run: python benchmarks/bench_cage.py [--assets armadilloman,beast,horse] [--faces N]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from cages import load_obj as read_obj

from usd_somigliana import make_cage
from usd_somigliana.binding.extension import closest_points
from usd_somigliana.geometry.mesh import fan_triangles
from usd_somigliana.kernels.rows3d import winding_numbers

HUGGING = Path(__file__).resolve().parents[2] / "shared" / "data" / "hugging"


def load_obj(path):
    """(points, triangles) of an OBJ file (polygons split into fans)."""
    points, polygons = read_obj(path)
    return points, fan_triangles([len(p) for p in polygons], [i for p in polygons for i in p])[0]


def distances(v, f, x):
    near, _ = closest_points(x, v[f])
    return np.linalg.norm(near - x, axis=1)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--assets", default="armadilloman,beast,horse")
    ap.add_argument("--faces", type=int, help="faces to make (default: the hand-made cage's)")
    args = ap.parse_args(argv)
    if not HUGGING.is_dir():
        print(f"skipped: {HUGGING} is absent")
        return 0
    make_cage(*load_obj(HUGGING / "armadilloman" / "mesh.obj"), target_faces=100)  # compile
    for name in args.assets.split(","):
        hv, hf = load_obj(HUGGING / name / "cage.obj")
        mv, mf = load_obj(HUGGING / name / "mesh.obj")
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
              f"({len(hf)} faces): {np.median(made) / np.median(hand):.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
