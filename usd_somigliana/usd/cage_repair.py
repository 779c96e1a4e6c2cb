"""Cages on a stage made or mended: an open hand-made cage closed, or a new cage made around
meshes (:func:`make_cage_file`), each in a new layer.

:func:`repair_cage_file` reads the cage Mesh of a file, fills each of its boundary loops with
triangles of its own points (:func:`usd_somigliana.geometry.repair.close_holes`, oriented
like the faces around the hole and checked as a bind checks a cage, in world space) and writes
an override layer that sublayers the input and gives the cage its closed topology
(``faceVertexCounts`` and ``faceVertexIndices`` with the fills appended; the points and their
animation stay as they are).
"""

from __future__ import annotations

import numpy as np
from pxr import Sdf, Usd, UsdGeom, Vt

from ..autocage import RESOLUTION, make_cage
from ..geometry.mesh import fan_triangles
from ..geometry.repair import Repair, close_holes
from .files import check_paths, new_layer, open_input
from .stage_geometry import (
    DEFAULT_TIME,
    as_time,
    describe_time,
    is_mirror,
    world_points,
    world_transform,
)

__all__ = ["make_cage_file", "repair_cage_file"]


def repair_cage_file(input_path, output_path, cage_path, *, time=DEFAULT_TIME) -> Repair:
    """Close the holes of the cage Mesh at ``cage_path`` in a new layer.

    Parameters
    ----------
    input_path, output_path : str or os.PathLike
        The input stays as it is; the output, written atomically, sublayers it and may not be
        a layer the input composes.
    cage_path : str
        The cage Mesh.
    time : Usd.TimeCode or float, optional
        When the cage's points are read for the fill and its check (default: the default
        time, or the first sample of points that are only time sampled).

    Returns
    -------
    Repair
        What was filled (nothing for a closed cage; no layer is written then).

    Raises
    ------
    ValueError
        If the cage is missing or not a Mesh, or a hole cannot be filled (the message says
        which and why; nothing is written).
    """
    source, target = check_paths(input_path, output_path)
    stage = open_input(source, outputs=[(target, "output")])
    prim = stage.GetPrimAtPath(str(cage_path))
    if not prim or not prim.IsA(UsdGeom.Mesh):
        what = "does not exist" if not prim else f"is not a Mesh ({prim.GetTypeName()!r})"
        raise ValueError(f"cage {cage_path} {what} on the stage of {source}")
    mesh = UsdGeom.Mesh(prim)
    time = as_time(time)
    if time.IsDefault() and mesh.GetPointsAttr().Get(time) is None:
        samples = mesh.GetPointsAttr().GetTimeSamples()
        time = Usd.TimeCode(samples[0]) if samples else time
    counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get(time), dtype=np.int64)
    indices = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(time), dtype=np.int64)
    points = world_points(prim, time)
    left = mesh.GetOrientationAttr().Get() == UsdGeom.Tokens.leftHanded
    reversed_winding = left != is_mirror(world_transform(prim, time))
    try:
        repair = close_holes(points, counts, indices, reversed_winding=reversed_winding)
    except ValueError as exc:
        raise ValueError(f"cage {cage_path} (at {describe_time(time)}): {exc}") from None
    if not repair.loops:
        return repair
    comment = f"usd_somigliana cage --repair {cage_path}: {repair.describe()}"
    with new_layer(stage.GetRootLayer(), source, target, sublayer=True,
                   comment=comment) as layer:
        spec = Sdf.CreatePrimInLayer(layer, prim.GetPath())
        spec.specifier = Sdf.SpecifierOver
        for name, value in (
                ("faceVertexCounts", np.r_[counts, np.full(len(repair.triangles), 3)]),
                ("faceVertexIndices", np.r_[indices, repair.triangles.ravel()])):
            attr = Sdf.AttributeSpec(spec, name, Sdf.ValueTypeNames.IntArray)
            attr.default = Vt.IntArray.FromNumpy(np.ascontiguousarray(value, dtype=np.int32))
    return repair


def make_cage_file(input_path, output_path, meshes, *, target_faces: int = 300,
                   margin: float | None = None, time=DEFAULT_TIME, path=None,
                   resolution: int | None = None,
                   progress=None) -> tuple[Sdf.Path, np.ndarray, np.ndarray]:
    """Make a cage around meshes (:func:`usd_somigliana.make_cage`, in world space) and write
    it as a guide-purpose Mesh in a new layer that sublayers the input.

    Parameters
    ----------
    input_path, output_path : str or os.PathLike
        The input stays as it is; the output, written atomically, may not be a layer the
        input composes.
    meshes : iterable of str
        The point-based prims to enclose (Meshes are enclosed with their faces).
    target_faces, margin, resolution
        As :func:`usd_somigliana.make_cage` (margin in world units).
    time : Usd.TimeCode or float, optional
        When the meshes are read (default: the default time).
    path : str, optional
        Where the cage Mesh goes (default: ``SomiglianaCage`` beside the first mesh); it
        must not exist yet.
    progress : bool or callable(done, total), optional
        As :func:`usd_somigliana.make_cage`.

    Returns
    -------
    (the cage's path, its (V, 3) world points, its (F, 3) triangles)
    """
    source, target = check_paths(input_path, output_path)
    stage = open_input(source, outputs=[(target, "output")])
    time = as_time(time)
    prims = []
    for p in meshes:
        prim = stage.GetPrimAtPath(str(p))
        if not prim or not prim.IsA(UsdGeom.PointBased):
            what = "does not exist" if not prim else f"is not point-based ({prim.GetTypeName()!r})"
            raise ValueError(f"mesh {p} {what} on the stage of {source}")
        prims.append(prim)
    if not prims:
        raise ValueError("give at least one mesh to make a cage around")
    points, triangles, offset = [], [], 0
    for prim in prims:
        x = world_points(prim, time)
        points.append(x)
        if prim.IsA(UsdGeom.Mesh):
            mesh = UsdGeom.Mesh(prim)
            counts = mesh.GetFaceVertexCountsAttr().Get(time)
            indices = mesh.GetFaceVertexIndicesAttr().Get(time)
            if counts is not None and len(counts):
                triangles.append(fan_triangles(np.asarray(counts), np.asarray(indices))[0]
                                 + offset)
        offset += len(x)
    cage_path = Sdf.Path(str(path)) if path else prims[0].GetPath().GetParentPath() \
        .AppendChild("SomiglianaCage")
    if stage.GetPrimAtPath(cage_path):
        raise ValueError(f"{cage_path} exists already on the stage of {source}; give --path")
    v, f = make_cage(np.vstack(points), np.vstack(triangles) if triangles else None,
                     target_faces=target_faces, margin=margin,
                     resolution=resolution or RESOLUTION, progress=progress)
    parent = stage.GetPrimAtPath(cage_path.GetParentPath())
    to_local = np.linalg.inv(world_transform(parent, time)) if parent and \
        UsdGeom.Xformable(parent) else np.eye(4)
    local = v @ to_local[:3, :3] + to_local[3, :3]
    faces = f[:, ::-1] if is_mirror(to_local) else f
    comment = (f"usd_somigliana cage --meshes {', '.join(str(p.GetPath()) for p in prims)}: "
               f"{len(f)} faces at {describe_time(time)}")
    with new_layer(stage.GetRootLayer(), source, target, sublayer=True,
                   comment=comment) as layer:
        spec = Sdf.CreatePrimInLayer(layer, cage_path)
        spec.specifier = Sdf.SpecifierDef
        spec.typeName = "Mesh"
        for name, type_name, value in (
                ("points", Sdf.ValueTypeNames.Point3fArray,
                 Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(local, dtype=np.float32))),
                ("faceVertexCounts", Sdf.ValueTypeNames.IntArray,
                 Vt.IntArray.FromNumpy(np.full(len(faces), 3, dtype=np.int32))),
                ("faceVertexIndices", Sdf.ValueTypeNames.IntArray,
                 Vt.IntArray.FromNumpy(np.ascontiguousarray(faces.ravel(), dtype=np.int32))),
                ("purpose", Sdf.ValueTypeNames.Token, UsdGeom.Tokens.guide)):
            attr = Sdf.AttributeSpec(spec, name, type_name,
                                     Sdf.VariabilityUniform if name == "purpose"
                                     else Sdf.VariabilityVarying)
            attr.default = value
    return cage_path, v, f
