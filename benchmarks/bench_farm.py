"""Farm benchmark: a 240-frame bake of the paper-size shot, one process against chunked runs
on a local Dask cluster of one and of two workers.

Builds the shot of bench_usd.py (39,000 points in the 94-vertex, 184-face benchmark cage,
the cage twisting and bending over --frames frames) and binds it once, then in the same
run bakes the whole range

- with ``usdsomigliana deform`` in one subprocess (the baseline), and
- with ``usd_somigliana.farm.deform_chunked`` (``deform --chunk``) on a local cluster of
  --workers 1 and 2 processes, chunks of --chunk frames,

and prints wall time, the speed-up over the baseline, the peak memory of the baseline
process and of each worker, the cluster's start-up and the stitching time. The machine is
shared and noisy: compare ratios within one run. Never asserts.
Run: python benchmarks/bench_farm.py [--frames 240] [--chunk 24] [--points 39000]
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import usd_somigliana.usd  # noqa: F401  (registers the schema before any stage is opened)

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_usd import run, write_shot
from scene import N_POINTS


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=N_POINTS)
    ap.add_argument("--frames", type=int, default=240)
    ap.add_argument("--chunk", type=int, default=24)
    args = ap.parse_args()
    from usd_somigliana.farm import chunk_folder, deform_chunked

    exe = [sys.executable, "-m", "usd_somigliana.cli"]
    frames = f"1:{args.frames}"
    with tempfile.TemporaryDirectory(prefix="somigliana-bench-farm-") as tmp:
        d = Path(tmp)
        write_shot(d / "shot.usdc", args.points, args.frames)
        subprocess.run(exe + ["demo", str(d / "warm")], check=True, capture_output=True)
        subprocess.run(exe + ["bind", str(d / "shot.usdc"), "--cage", "/World/Cage",
                              "--meshes", "/World/Body", "--time", "1", "--tolerance", "0",
                              "-o", str(d / "bind.usdc")], check=True)
        t_one, rss_one = run(exe + ["deform", str(d / "bind.usdc"), "--frames", frames,
                                    "-o", str(d / "single.usdc")])
        print(f"shot: {args.points} points, {args.frames} frames, chunks of {args.chunk}; "
              f"bind.usdc {(d / 'bind.usdc').stat().st_size / 2**20:.0f} MiB")
        print(f"single process   {t_one:7.2f} s                 peak {rss_one:6.0f} MiB")
        for workers in (1, 2):
            out = d / f"farm{workers}.usda"
            t = time.perf_counter()
            report = deform_chunked(d / "bind.usdc", out, frames, args.chunk,
                                    workers=workers)
            wall = time.perf_counter() - t
            peaks: dict = {}
            for c in report.chunks:
                peaks[c.worker] = max(peaks.get(c.worker, 0.0), c.peak_mib)
            print(f"--chunk {args.chunk} --workers {workers} {wall:7.2f} s "
                  f"(x{t_one / wall:.2f} of single; of it planning {report.planning:.2f} s, "
                  f"cluster start-up {report.startup:.2f} s, baking {report.baking:.2f} s), "
                  f"worker peaks "
                  f"{', '.join(f'{p:.0f}' for p in peaks.values())} MiB, stitch "
                  f"{report.stitching * 1e3:.0f} ms, {len(report.chunks)} chunks baked")
            shutil.rmtree(chunk_folder(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
