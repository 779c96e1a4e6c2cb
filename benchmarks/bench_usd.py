"""USD pipeline benchmark: bind and bake a shot at the paper's scene size through the CLI.

Builds a shot in a temporary folder (a 39,000-point Points prim inside the 94-vertex,
184-face benchmark cage, the cage twisting and bending over --frames frames), then runs
``usdsomigliana bind`` and ``usdsomigliana deform`` in subprocesses, as a farm task would,
and prints wall time, peak memory (RSS of the child) and file sizes. In the same run it times
the bare numpy ``deform`` of the same frames, the floor the USD layer adds to.
With ``--chain``, the cage also rides on an outer cage (the cage grown by 1.3 about its
centre, swelling over the shot): one bake of the chain is timed against the two bakes it
replaces (the cage alone, then the body over the baked cage with the cage's binding
deleted from its apiSchemas), each a subprocess.
With ``--blend``, the body also gets a named binding ``face`` to a second, finer cage (the
cage midpoint-subdivided, grown by 1.15 and turning on its own) weighted by a primvar that
rises along z: one bake of the two bindings is timed against the two single-binding bakes
(the body's, and the finer cage as the body's only binding with the same primvar).
Never asserts. Run: python benchmarks/bench_usd.py [--frames 100] [--points 39000] [--chain]
[--blend]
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
from scene import N_POINTS, paper_cage, paper_points, subdivide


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


def chain_bakes(exe: list, d: Path, frames: int) -> tuple[float, float, float]:
    """(one bake of the chain, the cage's own bake, the body's bake over it) in seconds."""
    from pxr import Sdf, Usd, UsdGeom, Vt

    import usd_somigliana.usd as su

    stage = Usd.Stage.Open(str(d / "shot.usdc"))
    layer = Sdf.Layer.CreateNew(str(d / "outer.usda"))
    layer.subLayerPaths = ["./shot.usdc"]
    stage = Usd.Stage.Open(layer)
    inner = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Cage"))
    rest = np.asarray(inner.GetPointsAttr().Get(1), dtype=np.float64)
    centre = rest.mean(axis=0)
    grown = centre + 1.3 * (rest - centre)
    outer = UsdGeom.Mesh.Define(stage, "/World/Outer")
    outer.GetFaceVertexCountsAttr().Set(inner.GetFaceVertexCountsAttr().Get())
    outer.GetFaceVertexIndicesAttr().Set(inner.GetFaceVertexIndicesAttr().Get())
    for k in range(1, frames + 1):
        swell = 1.0 + 0.2 * np.sin(np.pi * (k - 1) / max(frames - 1, 1))
        outer.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(
            (centre + swell * (grown - centre)).astype(np.float32)), k)
    layer.Save()
    su.bind_file(d / "outer.usda", d / "cage.bind.usdc", "/World/Outer", ["/World/Cage"],
                 time=1, tolerance=None)
    su.bind_file(d / "cage.bind.usdc", d / "chain.usdc", "/World/Cage", ["/World/Body"],
                 time=1, tolerance=None)
    span = f"1:{frames}"
    one, _ = run(exe + ["deform", str(d / "chain.usdc"), "--frames", span, "-o",
                        str(d / "chain.deformed.usdc")])
    cage, _ = run(exe + ["deform", str(d / "chain.usdc"), "--frames", span, "--mask",
                         "/World/Cage", "-o", str(d / "cage.deformed.usdc")])
    over = Sdf.Layer.CreateNew(str(d / "over.usda"))
    over.subLayerPaths = ["./cage.deformed.usdc", "./chain.usdc"]
    spec = Sdf.CreatePrimInLayer(over, "/World/Cage")
    spec.specifier = Sdf.SpecifierOver
    spec.SetInfo("apiSchemas", Sdf.TokenListOp.Create(deletedItems=[su.SCHEMA_NAME]))
    over.Save()
    body, _ = run(exe + ["deform", str(d / "over.usda"), "--frames", span, "--mask",
                         "/World/Body", "-o", str(d / "body.deformed.usdc")])
    return one, cage, body


def blend_bakes(exe: list, d: Path, frames: int) -> tuple[float, float, float]:
    """(one bake of the body's two bindings, the body binding's bake, the finer cage's
    bake as the only binding) in seconds; the body binding is d / "bind.usdc"."""
    from pxr import Sdf, Usd, UsdGeom, Vt

    import usd_somigliana.usd as su

    layer = Sdf.Layer.CreateNew(str(d / "face.usda"))
    layer.subLayerPaths = ["./shot.usdc"]
    stage = Usd.Stage.Open(layer)
    v, f = subdivide(*paper_cage())
    centre = v.mean(axis=0)
    grown = centre + 1.15 * (v - centre)
    face = UsdGeom.Mesh.Define(stage, "/World/FaceCage")
    face.GetFaceVertexCountsAttr().Set([3] * len(f))
    face.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(f.ravel().astype(np.int32)))
    for k in range(1, frames + 1):
        face.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(
            (centre + posed(grown - centre, 0.5 * (k - 1) / max(frames - 1, 1)))
            .astype(np.float32)), k)
    body = stage.GetPrimAtPath("/World/Body")
    x = np.asarray(UsdGeom.Points(body).GetPointsAttr().Get(), dtype=np.float64)
    weight = np.clip((x[:, 2] - x[:, 2].min()) / np.ptp(x[:, 2]), 0.0, 1.0)
    UsdGeom.PrimvarsAPI(body).CreatePrimvar("faceWeight", Sdf.ValueTypeNames.FloatArray,
                                            UsdGeom.Tokens.vertex).Set(
        Vt.FloatArray.FromNumpy(weight.astype(np.float32)))
    layer.Save()
    over = Sdf.Layer.CreateNew(str(d / "body.usda"))
    over.subLayerPaths = ["./face.usda", "./bind.usdc"]
    over.Save()
    su.bind_file(d / "body.usda", d / "blend.usdc", "/World/FaceCage", ["/World/Body"],
                 time=1, tolerance=None, name="face", weight_primvar="faceWeight")
    su.bind_file(d / "face.usda", d / "face.bind.usdc", "/World/FaceCage", ["/World/Body"],
                 time=1, tolerance=None, weight_primvar="faceWeight")
    span = f"1:{frames}"
    one, _ = run(exe + ["deform", str(d / "blend.usdc"), "--frames", span, "-o",
                        str(d / "blend.deformed.usdc")])
    body_alone, _ = run(exe + ["deform", str(d / "body.usda"), "--frames", span, "-o",
                               str(d / "body.deformed.usdc")])
    face_alone, _ = run(exe + ["deform", str(d / "face.bind.usdc"), "--frames", span, "-o",
                               str(d / "face.deformed.usdc")])
    return one, body_alone, face_alone


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=N_POINTS)
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--chain", action="store_true", help="also time a cage riding a cage")
    ap.add_argument("--blend", action="store_true",
                    help="also time a bake of two bindings on one prim")
    args = ap.parse_args()
    exe = [sys.executable, "-m", "usd_somigliana.cli"]
    if args.chain or args.blend:
        import usd_somigliana.usd  # the schema registers before any stage opens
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
        chain = chain_bakes(exe, d, args.frames) if args.chain else None
        blend = blend_bakes(exe, d, args.frames) if args.blend else None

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
    if chain is not None:
        one, cage, body = chain
        print(f"chain: one bake of the cage and the body {one:6.2f} s; the two bakes it "
              f"replaces {cage:.2f} + {body:.2f} = {cage + body:.2f} s: "
              f"x{one / (cage + body):.2f}")
    if blend is not None:
        one, body, face = blend
        print(f"blend: one bake of two bindings (184 + 736 faces) {one:6.2f} s; the two "
              f"single-binding bakes {body:.2f} + {face:.2f} = {body + face:.2f} s: "
              f"x{one / (body + face):.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
