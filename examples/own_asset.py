"""Write a scene the way a DCC exports one: a mesh and an animated closed cage in one file.

The user guide (docs/guide.md, "Your own mesh and cage") starts from such a file, exported from
Blender, Maya or Houdini. Without a DCC at hand, this script writes one from numpy arrays:

    python examples/own_asset.py scene.usda

- ``/World/Body``: a closed capsule of quads (triangle fans at the poles), standing along +y;
- ``/World/Cage``: a closed box of quads around it, outward facing, whose points are time
  sampled over the frames (frame 1 the rest pose, then a bend to one side and a twist), as a
  DCC writes an animated cage: no default value, only samples.

:func:`write_scene` takes any such arrays (USD's ``faceVertexCounts`` and
``faceVertexIndices`` of both meshes), so the script is also a template for writing a scene
from geometry of your own.
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np

#: The body: a capsule of this radius, its axis from y = 0 to y = HEIGHT.
RADIUS, HEIGHT = 0.5, 3.0
#: The cage: a box with this margin around the body, cut into this many quads per side
#: (x, y, z): 2 x 4 x 2 quads per face of the box.
MARGIN, DIVISIONS = 0.25, (2, 4, 2)


def capsule(n_around: int = 16, n_rows: int = 20) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A closed capsule along +y: (points, faceVertexCounts, faceVertexIndices).

    Rows of ``n_around`` points from pole to pole, quads between rows, triangle fans at the
    two poles, counter-clockwise seen from outside.
    """
    t = np.linspace(0.0, 1.0, n_rows + 1)[1:-1]           # the rows between the poles
    angle = np.pi * t                                     # pole to pole, 0 at the bottom
    # a sphere stretched along its axis: y from the cosine, radius from the sine
    y = HEIGHT * 0.5 * (1.0 - np.cos(angle))
    r = RADIUS * np.sin(angle) ** 0.6
    around = 2.0 * np.pi * np.arange(n_around) / n_around
    rows = np.stack([np.c_[ri * np.cos(around), np.full(n_around, yi), -ri * np.sin(around)]
                     for yi, ri in zip(y, r)])
    points = np.vstack([[[0.0, 0.0, 0.0]], rows.reshape(-1, 3), [[0.0, HEIGHT, 0.0]]])
    top = len(points) - 1

    def vid(row: int, col: int) -> int:
        return 1 + row * n_around + col % n_around

    counts, indices = [], []
    for c in range(n_around):                               # the bottom fan
        counts.append(3)
        indices += [0, vid(0, c + 1), vid(0, c)]
    for row in range(len(y) - 1):                           # the quads
        for c in range(n_around):
            counts.append(4)
            indices += [vid(row, c), vid(row, c + 1), vid(row + 1, c + 1), vid(row + 1, c)]
    for c in range(n_around):                               # the top fan
        counts.append(3)
        indices += [top, vid(len(y) - 1, c), vid(len(y) - 1, c + 1)]
    return points, np.array(counts, np.int32), np.array(indices, np.int32)


def box_cage(lo, hi, divisions) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A closed box of quads from corner ``lo`` to ``hi``: (points, counts, indices).

    Each side is a grid of ``divisions`` quads (along x, y, z); the points the sides share
    are merged, and every quad runs counter-clockwise seen from outside.
    """
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    steps = [np.linspace(lo[k], hi[k], divisions[k] + 1) for k in range(3)]
    keys: dict[tuple, int] = {}
    points: list[np.ndarray] = []

    def index(p: np.ndarray) -> int:
        key = tuple(np.round(p, 9))
        if key not in keys:
            keys[key] = len(points)
            points.append(p)
        return keys[key]

    quads = []
    for axis in range(3):
        u, v = (axis + 1) % 3, (axis + 2) % 3           # a right-handed frame (u, v, axis)
        for side, sign in ((lo[axis], -1.0), (hi[axis], 1.0)):
            for i in range(divisions[u]):
                for j in range(divisions[v]):
                    corners = []
                    for di, dj in ((0, 0), (1, 0), (1, 1), (0, 1)):
                        p = np.empty(3)
                        p[axis], p[u], p[v] = side, steps[u][i + di], steps[v][j + dj]
                        corners.append(index(p))
                    # (u, v, axis) is right-handed, so this order faces +axis: reverse on
                    # the low side to face outward there too
                    quads.append(corners if sign > 0 else corners[::-1])
    return (np.array(points), np.full(len(quads), 4, np.int32),
            np.array(quads, np.int32).ravel())


def pose(rest: np.ndarray, bend: float, twist: float) -> np.ndarray:
    """The cage posed: twisted about +y by up to ``twist`` radians at the top, then bent
    about +z by up to ``bend`` radians, both growing with the height above the middle."""
    y = rest[:, 1]
    s = np.clip((y - 0.4 * HEIGHT) / (0.6 * HEIGHT + MARGIN), 0.0, 1.0)
    s = s * s * (3.0 - 2.0 * s)                               # smooth from 0 to 1
    a = twist * s
    x = rest[:, 0] * np.cos(a) + rest[:, 2] * np.sin(a)
    z = -rest[:, 0] * np.sin(a) + rest[:, 2] * np.cos(a)
    pivot = 0.4 * HEIGHT
    b = bend * s
    dy = y - pivot
    return np.c_[x * np.cos(b) - dy * np.sin(b), pivot + x * np.sin(b) + dy * np.cos(b), z]


def write_scene(path: str, body, cage, cage_frames: dict[float, np.ndarray]) -> None:
    """Write ``/World/Body`` and ``/World/Cage`` into a new layer at ``path``.

    ``body`` and ``cage`` are (points, faceVertexCounts, faceVertexIndices); ``cage_frames``
    maps each time code to the cage's (V, 3) points at that time, authored as time samples
    only (as DCCs write animation).
    """
    from pxr import Gf, Usd, UsdGeom, Vt

    times = sorted(cage_frames)
    stage = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 0.1)
    stage.SetStartTimeCode(times[0])
    stage.SetEndTimeCode(times[-1])
    stage.SetTimeCodesPerSecond(24.0)
    stage.SetFramesPerSecond(24.0)
    root = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(root.GetPrim())
    for prim_path, (points, counts, indices) in (("/World/Body", body), ("/World/Cage", cage)):
        mesh = UsdGeom.Mesh.Define(stage, prim_path)
        mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(counts))
        mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(indices))
        mesh.GetSubdivisionSchemeAttr().Set(UsdGeom.Tokens.none)
        if prim_path == "/World/Body":
            mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(points.astype(np.float32)))
            mesh.GetExtentAttr().Set(mesh.ComputeExtent(mesh.GetPointsAttr().Get()))
            mesh.GetDisplayColorAttr().Set([Gf.Vec3f(0.8, 0.6, 0.5)])
        else:
            mesh.GetPurposeAttr().Set(UsdGeom.Tokens.guide)
            for t in times:
                value = Vt.Vec3fArray.FromNumpy(cage_frames[t].astype(np.float32))
                mesh.GetPointsAttr().Set(value, t)
                mesh.GetExtentAttr().Set(mesh.ComputeExtent(value), t)
    stage.GetRootLayer().Save()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("out", metavar="OUT", help="the scene to write, e.g. scene.usda")
    parser.add_argument("--frames", type=int, default=48, metavar="N",
                        help="frames of cage animation, 1 to N (default: 48)")
    args = parser.parse_args(argv)
    if args.frames < 1:
        parser.error(f"--frames must be >= 1; got {args.frames}")
    body = capsule()
    lo = [-RADIUS - MARGIN, -MARGIN, -RADIUS - MARGIN]
    hi = [RADIUS + MARGIN, HEIGHT + MARGIN, RADIUS + MARGIN]
    cage = box_cage(lo, hi, DIVISIONS)
    frames = {}
    for f in range(1, args.frames + 1):
        w = 0.0 if args.frames == 1 else math.sin(0.5 * math.pi * (f - 1) / (args.frames - 1))
        frames[float(f)] = pose(cage[0], bend=math.radians(60) * w,
                                twist=math.radians(45) * w)
    write_scene(args.out, body, cage, frames)
    print(f"wrote {args.out}: /World/Body ({len(body[0])} points) and /World/Cage "
          f"({len(cage[0])} points, {len(cage[1])} quads, frames 1-{args.frames})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
