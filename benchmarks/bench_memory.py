"""Peak memory of the dense bind and deform against the binding's size (prints, never asserts).

The production-size case of the scale issue: by default 200,000 points on a closed, bumpy
surface inside a 252-vertex, 500-face cage (the convex hull of a Fibonacci lattice on an
ellipsoid), a 4.8 GB float32 binding. Runs ``usdsomigliana bind`` and ``usdsomigliana deform``
(--frames frames) in subprocesses, as a farm task would, and prints for each the wall time and
the peak RSS of the child, the same above the process floor (``usdsomigliana info`` of the
shot), and that as a multiple of the binding's size. Before the chunked bind and the
two-array read, this scene peaked at 14.4 GB (bind) and 9.9 GB (deform, 10 frames).

Run: python benchmarks/bench_memory.py [--points 200000] [--cage-vertices 252] [--frames 10]
[--tolerance 0]
(``--points 30000`` for a quick look; the default needs about 6 GB of memory and of disk).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_usd import run, write_shot
from scene import fibonacci_directions, hull_cage


def bumpy_surface(n: int) -> np.ndarray:
    """(n, 3) points on a closed bumpy surface well inside the hull cage."""
    d = fibonacci_directions(n)
    polar, azim = np.arccos(d[:, 2]), np.arctan2(d[:, 1], d[:, 0])
    r = 0.8 * (1.0 + 0.05 * np.sin(5.0 * polar) * np.sin(3.0 * azim))
    return r[:, None] * d * [1.0, 0.7, 1.3]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=200_000)
    ap.add_argument("--cage-vertices", type=int, default=252)
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--tolerance", default="0",
                    help="bind --tolerance (default 0: the dense binding; 1e-5 for the "
                         "compressed one, stored where it saves 2x)")
    args = ap.parse_args(argv)
    exe = [sys.executable, "-m", "usd_somigliana.cli"]
    with tempfile.TemporaryDirectory(prefix="somigliana-bench-memory-") as tmp:
        d = Path(tmp)
        v, f = hull_cage(args.cage_vertices)
        write_shot(d / "shot.usdc", args.points, args.frames, cage=(v, f),
                   points=bumpy_surface(args.points))
        V, F = len(v), len(f)
        binding = 4 * args.points * (10 * V + 7 * F) / 2**20
        print(f"scene: {args.points} points on a bumpy surface, cage {V} vertices / {F} faces, "
              f"{args.frames} frames; dense float32 binding {binding:.0f} MiB")
        _, floor = run(exe + ["info", str(d / "shot.usdc")])
        t_bind, rss_bind = run(exe + ["bind", str(d / "shot.usdc"), "--cage", "/World/Cage",
                                      "--meshes", "/World/Body", "--time", "1",
                                      "--tolerance", args.tolerance,
                                      "-o", str(d / "bind.usdc")])
        stored = os.path.getsize(d / "bind.usdc") / 2**20
        t_def, rss_def = run(exe + ["deform", str(d / "bind.usdc"), "--frames",
                                    f"1:{args.frames}", "-o", str(d / "deformed.usdc")])
    print(f"process floor (info of the shot)  {floor:7.0f} MiB")
    print(f"bind --tolerance {args.tolerance}: bind.usdc {stored:.0f} MiB "
          f"({binding / stored:.1f}x smaller than the dense binding)")
    for what, t, rss in (("bind  ", t_bind, rss_bind), ("deform", t_def, rss_def)):
        print(f"{what} {t:7.1f} s, peak RSS {rss:7.0f} MiB = floor + {rss - floor:7.0f} MiB "
              f"= floor + {(rss - floor) / binding:.2f} x the dense binding "
              f"= floor + {(rss - floor) / stored:.2f} x bind.usdc")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
