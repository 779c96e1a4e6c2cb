"""Latency of the live preview behind the usdview menu (issue "See and shape", item 4).

Builds the paper-size shot of bench_usd.py (a 39,000-point Points prim in the 94-vertex,
184-face cage, animated over --frames frames), binds it, opens the bind layer as usdview
would, and times ``LivePreview.update(frame)``: from the frame change to the deformed points
in the session layer. Printed: the first update (which reads the binding), then the best and
median of the later ones stepping through the frames, against ``deform`` of the same frame
on the same binding in numpy (the evaluation's floor) timed in the same run, and the peak
memory. Never asserts. Run: python benchmarks/bench_preview.py [--points N] [--frames F]
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_usd import posed, write_shot
from scene import N_POINTS, paper_cage


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=N_POINTS)
    ap.add_argument("--frames", type=int, default=24)
    args = ap.parse_args(argv)

    from pxr import Usd

    import usd_somigliana as us
    import usd_somigliana.usd as su
    from usd_somigliana.usd.preview import LivePreview

    with tempfile.TemporaryDirectory(prefix="somigliana-preview-") as folder:
        shot, bind = Path(folder) / "shot.usdc", Path(folder) / "bind.usdc"
        write_shot(shot, args.points, args.frames)
        su.bind_file(shot, bind, "/World/Cage", ["/World/Body"], tolerance=None)
        stage = Usd.Stage.Open(str(bind))
        preview = LivePreview(stage)
        start = time.perf_counter()
        preview.update(1)
        first = time.perf_counter() - start
        times = []
        for frame in list(range(2, args.frames + 1)) * 2:
            start = time.perf_counter()
            preview.update(frame)
            times.append(time.perf_counter() - start)
        binding, _ = su.read_binding(stage.GetPrimAtPath("/World/Body"), dtype=np.float32)
        v, _ = paper_cage()
        frame_points = posed(v, 0.5)
        us.deform(binding, frame_points)
        floor = []
        for _ in range(5):
            start = time.perf_counter()
            us.deform(binding, frame_points)
            floor.append(time.perf_counter() - start)
        preview.stop()
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    best, median = min(times), float(np.median(times))
    print(f"scene: {args.points} points, cage 94 vertices / 184 faces, {args.frames} frames")
    print(f"preview update, first frame (reads the binding)  {first * 1e3:8.1f} ms")
    print(f"preview update, later frames: best {best * 1e3:.1f} ms, median {median * 1e3:.1f} ms "
          f"over {len(times)} frame changes")
    print(f"numpy deform of one frame on the float32 binding  {min(floor) * 1e3:8.1f} ms "
          f"(the preview takes {median / min(floor):.1f}x that)")
    print(f"peak memory {peak:.0f} MiB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
