"""Repairing a cage on a stage: an open hand-made cage closed in a new layer.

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

__all__ = ["repair_cage_file"]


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
