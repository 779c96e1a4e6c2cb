"""Stage geometry: prims' world transforms and points, cage triangles, topology hashes.

What the writer, the readers and the evaluator read off a stage at a time code, with the
conventions of the whole USD layer: positions in world space (stage units); Gf matrices use
row vectors, so a local point p maps to ``p @ M[:3, :3] + M[3, :3]``; the cage triangles are
its faceVertexIndices with the winding reversed when the cage is ``leftHanded`` and again
when its bind-time world transform mirrors (negative determinant), so that they run
counter-clockwise seen from outside in world space. Also the small conversions every module
of the layer shares: time codes, prim paths, and how messages name a time.
"""

from __future__ import annotations

import hashlib
import math

import numpy as np
from pxr import Sdf, Usd, UsdGeom

from ..geometry.mesh import fan_triangles
from ..util.checks import ParameterError

__all__ = [
    "DEFAULT_TIME",
    "as_prim_path",
    "as_time",
    "cage_polygons",
    "cage_triangles",
    "describe_time",
    "is_mirror",
    "topology_hash",
    "transform_points",
    "world_points",
    "world_transform",
]

#: The default time code (a module constant, so that signatures show it without a call).
DEFAULT_TIME = Usd.TimeCode.Default()


def as_time(time, name: str = "time") -> Usd.TimeCode:
    """A ``Usd.TimeCode`` from a TimeCode or a finite number; :class:`ParameterError`
    naming ``name`` otherwise."""
    if isinstance(time, Usd.TimeCode):
        return time
    if isinstance(time, (bool, np.bool_)) or not isinstance(time, (int, float, np.number)):
        raise ParameterError(name, f"must be a Usd.TimeCode or a finite float; got {time!r}")
    if not math.isfinite(float(time)):
        raise ParameterError(name, f"must be a Usd.TimeCode or a finite float; got {time!r}")
    return Usd.TimeCode(float(time))


def describe_time(time) -> str:
    """``"time 12"`` for a time code or a frame number, ``"the default time"`` for
    ``Usd.TimeCode.Default()``: how messages and reports name a time."""
    if isinstance(time, Usd.TimeCode):
        return "the default time" if time.IsDefault() else f"time {time.GetValue():g}"
    return f"time {float(time):g}"


def world_transform(prim: Usd.Prim, time=DEFAULT_TIME) -> np.ndarray:
    """Local-to-world transform of a prim at a time code.

    Parameters
    ----------
    prim : Usd.Prim
        An Xformable prim.
    time : Usd.TimeCode or float, optional
        The time code (default: the default time).

    Returns
    -------
    (4, 4) float64 array
        ``M`` in USD's row-vector convention: world = ``p @ M[:3, :3] + M[3, :3]``.

    Raises
    ------
    ValueError
        If the prim is not Xformable.
    """
    prim = getattr(prim, "prim", prim)          # a binding view's prim
    xformable = UsdGeom.Xformable(prim)
    if not xformable:
        raise ValueError(f"{prim.GetPath()} is not Xformable (type {prim.GetTypeName()!r})")
    return np.array(xformable.ComputeLocalToWorldTransform(as_time(time)), dtype=np.float64)


def transform_points(points: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """(N, 3) points mapped by a (4, 4) row-vector affine transform."""
    return points @ matrix[:3, :3] + matrix[3, :3]


def world_points(prim: Usd.Prim, time=DEFAULT_TIME) -> np.ndarray:
    """World-space points of a point-based prim (Mesh, BasisCurves, Points, ...).

    Parameters
    ----------
    prim : Usd.Prim
        A UsdGeom.PointBased prim.
    time : Usd.TimeCode or float, optional
        The time code (default: the default time).

    Returns
    -------
    (N, 3) float64 array
        The ``points`` attribute at ``time`` mapped by :func:`world_transform`.

    Raises
    ------
    ValueError
        If the prim is not point-based or has no points at ``time``.
    """
    time = as_time(time)
    prim = getattr(prim, "prim", prim)          # a binding view's prim
    based = UsdGeom.PointBased(prim)
    if not based:
        raise ValueError(f"{prim.GetPath()} is not a point-based prim (type "
                         f"{prim.GetTypeName()!r})")
    attr = based.GetPointsAttr()
    value = attr.Get(time)
    if value is None or len(value) == 0:
        hint = ""
        if time.IsDefault() and attr.GetNumTimeSamples() > 0:
            first = attr.GetTimeSamples()[0]
            hint = (f" (its points are only time sampled, from time {first:g}: bind at a "
                    f"time code, e.g. time={first:g}, --time {first:g} on the command line)")
        raise ValueError(f"{prim.GetPath()} has no points at {describe_time(time)}{hint}")
    local = np.asarray(value, dtype=np.float64).reshape(-1, 3)
    return transform_points(local, world_transform(prim, time))


def cage_triangles(cage: Usd.Prim, time=DEFAULT_TIME, *,
                   mirrored: bool = False) -> np.ndarray:
    """The triangles of a cage Mesh, counter-clockwise seen from outside in world space.

    Quads and n-gons are triangulated by fans from their first vertex
    (:func:`usd_somigliana.geometry.mesh.fan_triangles`), a rule of the topology alone, so the animated
    cage is read the same way at every frame.

    Parameters
    ----------
    cage : Usd.Prim
        A Mesh of polygons (triangles, quads, n-gons).
    time : Usd.TimeCode or float, optional
        The time code at which the topology is read (default: the default time).
    mirrored : bool, optional
        True when the cage's world transform has a negative determinant: the winding is
        reversed once more, so that an outward cage stays outward in world space.

    Returns
    -------
    (F, 3) int64 array
        The triangles, reversed (``[:, ::-1]``) when the cage is ``leftHanded`` xor
        ``mirrored``.

    Raises
    ------
    ValueError
        If the prim is not a Mesh, has no faces, a face has fewer than 3 vertices, or the
        number of indices does not match the face counts; the message names the prim.
    """
    time = as_time(time)
    path = cage.GetPath()
    counts, indices = cage_polygons(cage, time)
    mesh = UsdGeom.Mesh(cage)
    if counts.size == 0:
        raise ValueError(f"cage {path} has no faces at {describe_time(time)}")
    bad = np.flatnonzero(counts < 3)
    if bad.size:
        f = int(bad[0])
        raise ValueError(f"cage {path} has {bad.size} faces with fewer than 3 vertices (face "
                         f"{f} has {int(counts[f])})")
    if indices.size != int(counts.sum()):
        raise ValueError(f"cage {path} has {indices.size} faceVertexIndices for faces of "
                         f"{int(counts.sum())} vertices in all")
    if np.all(counts == 3):
        faces = indices.reshape(-1, 3)
    else:
        faces, _ = fan_triangles(counts, indices)   # quads and n-gons: fans, by topology
    left = mesh.GetOrientationAttr().Get(time) == UsdGeom.Tokens.leftHanded
    if left != bool(mirrored):
        faces = faces[:, ::-1]
    return np.ascontiguousarray(faces)


def cage_polygons(cage: Usd.Prim, time=DEFAULT_TIME) -> tuple[np.ndarray, np.ndarray]:
    """(faceVertexCounts, faceVertexIndices) of a cage Mesh at a time, as int64 arrays.

    Raises
    ------
    ValueError
        If the prim is not a Mesh.
    """
    if not cage.IsA(UsdGeom.Mesh):
        raise ValueError(f"cage {cage.GetPath()} is not a Mesh (type {cage.GetTypeName()!r})")
    mesh = UsdGeom.Mesh(cage)
    time = as_time(time)
    return (np.asarray(mesh.GetFaceVertexCountsAttr().Get(time) or [], dtype=np.int64),
            np.asarray(mesh.GetFaceVertexIndicesAttr().Get(time) or [], dtype=np.int64))


def topology_hash(faces: np.ndarray) -> str:
    """SHA-256 hex digest of (F, 3) triangle indices as contiguous little-endian int32."""
    return hashlib.sha256(np.ascontiguousarray(faces, dtype="<i4").tobytes()).hexdigest()


def is_mirror(matrix: np.ndarray) -> bool:
    """True when a (4, 4) transform's 3x3 part has a negative determinant."""
    return bool(np.linalg.det(matrix[:3, :3]) < 0.0)


def as_prim_path(path, name: str) -> Sdf.Path:
    """An absolute prim ``Sdf.Path`` from a str, a path or a prim; :class:`ParameterError`
    naming ``name`` otherwise."""
    if isinstance(path, Usd.Prim):
        path = path.GetPath()
    if not isinstance(path, (str, Sdf.Path)):
        raise ParameterError(name, f"must be a prim path (str or Sdf.Path); got {path!r}")
    sdf_path = Sdf.Path(str(path))
    if not sdf_path.IsAbsolutePath() or not sdf_path.IsPrimPath():
        raise ParameterError(name, f"must be an absolute prim path; got {str(path)!r}")
    return sdf_path
