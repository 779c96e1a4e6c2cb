"""Scenes shared by the examples: the built-in demo limb, or the garment asset in a folder.

Not part of the library: the examples import it from their own folder.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from usd_somigliana import demo


@dataclass
class Scene:
    """A cage, its posed copy and a triangulated mesh inside it (numpy arrays)."""

    name: str
    cage_points: np.ndarray      # (V, 3)
    cage_faces: np.ndarray       # (F, 3)
    posed_cage: np.ndarray       # (V, 3)
    points: np.ndarray           # (N, 3)
    triangles: np.ndarray        # (M, 3)
    closed: bool                 # whether the mesh encloses a volume


def triangulate(counts, indices) -> np.ndarray:
    """Fan-triangulate polygons given as USD faceVertexCounts and faceVertexIndices."""
    counts = np.asarray(counts)
    indices = np.asarray(indices)
    starts = np.r_[0, np.cumsum(counts)[:-1]]
    out = [np.c_[np.full(k - 2, indices[s]), indices[s + 1:s + k - 1], indices[s + 2:s + k]]
           for s, k in zip(starts, counts)]
    return np.vstack(out)


def demo_scene(small: bool = False, bend: float = 75.0, twist: float = 60.0) -> Scene:
    """The built-in limb and cage, posed by ``bend`` and ``twist`` degrees."""
    mesh = demo.limb_mesh(16, 10) if small else demo.limb_mesh()
    cage_points, cage_faces = demo.limb_cage()
    posed = demo.pose_points(cage_points, math.radians(bend), math.radians(twist))
    return Scene(name="demo limb", cage_points=cage_points, cage_faces=cage_faces,
                 posed_cage=posed, points=mesh.points,
                 triangles=triangulate(mesh.face_vertex_counts, mesh.face_vertex_indices),
                 closed=True)


def read_obj(path: Path) -> tuple[np.ndarray, list[list[int]]]:
    """Vertices and 0-based polygon index lists of a Wavefront OBJ file (v and f lines)."""
    points, faces = [], []
    for line in Path(path).read_text().splitlines():
        fields = line.split()
        if fields and fields[0] == "v":
            points.append([float(t) for t in fields[1:4]])
        elif fields and fields[0] == "f":
            faces.append([int(t.split("/")[0]) - 1 for t in fields[1:]])
    return np.array(points, dtype=np.float64), faces


def garment_scene(folder) -> Scene:
    """The garment asset: cage.obj, cage_deformed.obj and clothing.obj in ``folder``."""
    folder = Path(folder)
    missing = [n for n in ("cage.obj", "cage_deformed.obj", "clothing.obj")
               if not (folder / n).is_file()]
    if missing:
        raise FileNotFoundError(f"{folder} lacks {', '.join(missing)}")
    cage_points, cage_faces = read_obj(folder / "cage.obj")
    posed, _ = read_obj(folder / "cage_deformed.obj")
    points, faces = read_obj(folder / "clothing.obj")
    counts = [len(f) for f in faces]
    return Scene(name="garment", cage_points=cage_points, cage_faces=np.array(cage_faces),
                 posed_cage=posed, points=points,
                 triangles=triangulate(counts, np.concatenate(faces)), closed=False)


def load_scene(data=None, small: bool = False) -> Scene:
    """The garment in ``data`` if given, else the built-in demo limb."""
    return garment_scene(data) if data is not None else demo_scene(small)


def write_garment_shot(folder, path, frames: int = 24) -> Path:
    """A shot of the garment asset: /World/Garment and /World/Cage, the cage moving from its
    rest pose (frame 1) to the posed cage (frame ``frames``), with ease in and out."""
    from pxr import Usd, UsdGeom, Vt

    scene = garment_scene(folder)
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(frames)
    stage.SetTimeCodesPerSecond(24)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    _, faces = read_obj(Path(folder) / "clothing.obj")
    garment = UsdGeom.Mesh.Define(stage, "/World/Garment")
    garment.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(scene.points.astype(np.float32)))
    garment.GetFaceVertexCountsAttr().Set([len(f) for f in faces])
    garment.GetFaceVertexIndicesAttr().Set([int(i) for f in faces for i in f])
    cage = UsdGeom.Mesh.Define(stage, "/World/Cage")
    cage.GetFaceVertexCountsAttr().Set([3] * len(scene.cage_faces))
    cage.GetFaceVertexIndicesAttr().Set(scene.cage_faces.ravel().tolist())
    cage.GetPurposeAttr().Set(UsdGeom.Tokens.guide)
    points = cage.GetPointsAttr()
    points.Set(Vt.Vec3fArray.FromNumpy(scene.cage_points.astype(np.float32)))
    for frame in range(1, frames + 1):
        u = (frame - 1) / (frames - 1)
        w = u * u * (3 - 2 * u)
        pose = (1 - w) * scene.cage_points + w * scene.posed_cage
        points.Set(Vt.Vec3fArray.FromNumpy(pose.astype(np.float32)), frame)
    stage.GetRootLayer().Save()
    return Path(path)
