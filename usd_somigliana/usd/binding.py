"""Binding read and write: SomiglianaBindingAPI on USD stages, numpy in and out.

This module owns the translation between the numpy binding objects of
:mod:`usd_somigliana.coordinates` and the ``somigliana:*`` properties of the
SomiglianaBindingAPI schema (see ``schemas/schema.usda``):

- :func:`bind` reads a cage Mesh and point-based prims at one time code, computes their cage
  coordinates in world space and authors the complete binding (the schema, the relationship
  to the cage, the rest data, the float32 coordinate arrays and every evaluation parameter)
  into one layer, so that files evaluate without the schema plugin;
- :func:`read_binding` rebuilds the numpy binding (float64 or float32) and a :class:`BindingInfo` with
  the rest of the bind data; :meth:`BindingInfo.parameters` reads the (animatable)
  evaluation parameters at a time code;
- :func:`binding_status` lists what is wrong with a binding as strings (stale cage
  topology, changed point counts, inconsistent shapes, out-of-range parameters), for scripts
  and for ``usdsomigliana check``.

Conventions: positions are in world space (stage units); Gf matrices use row vectors, so a
local point p maps to ``p @ M[:3, :3] + M[3, :3]``. The cage triangles are its
faceVertexIndices, with the winding reversed when the cage is ``leftHanded`` and again when
its bind-time world transform mirrors (negative determinant), so that they are
counter-clockwise seen from outside in world space.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Self

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, Vt

from .. import coordinates as _coordinates
from ..cage import validate_cage
from ..bindings import GreenBinding, MeanValueBinding, SomiglianaBinding
from ..checks import check_chunk_size, check_dtype
from ..parameters import parameter
from ._registration import SCHEMA_NAME, require_schema

__all__ = [
    "COORDINATE_KINDS",
    "FORMAT_VERSION",
    "PARAMETER_FALLBACKS",
    "BindingInfo",
    "BindingParameters",
    "bind",
    "binding_status",
    "bound_prims",
    "cage_triangles",
    "read_binding",
    "read_parameters",
    "topology_hash",
    "world_points",
    "world_transform",
]

#: The default time code (a module constant, so that signatures show it without a call).
DEFAULT_TIME = Usd.TimeCode.Default()

#: Layout version written to ``somigliana:formatVersion``; readers refuse others.
FORMAT_VERSION = 1

#: Allowed values of ``somigliana:coordinates``.
COORDINATE_KINDS = ("somigliana", "green", "meanValue")

#: Numbers per (point, cage vertex) and per (point, cage face) for each coordinate kind.
_FIELD_COUNTS = {"somigliana": (10, 7), "green": (1, 1), "meanValue": (1, 0)}

_COMPUTE = {
    "somigliana": "somigliana_coordinates",
    "green": "green_coordinates",
    "meanValue": "mean_value_coordinates",
}

# --- property names --------------------------------------------------------------------

CAGE = "somigliana:cage"
FORMAT_VERSION_ATTR = "somigliana:formatVersion"
COORDINATES = "somigliana:coordinates"
BIND_TIME = "somigliana:bindTime"
CAGE_REST_POINTS = "somigliana:cageRestPoints"
CAGE_FACE_COUNT = "somigliana:cageFaceCount"
CAGE_TOPOLOGY_HASH = "somigliana:cageTopologyHash"
GEOM_BIND_TRANSFORM = "somigliana:geomBindTransform"
CAGE_BIND_TRANSFORM = "somigliana:cageBindTransform"
REST_POINTS = "somigliana:restPoints"
VERTEX_COORDINATES = "somigliana:vertexCoordinates"
VERTEX_COORDINATES_SHAPE = "somigliana:vertexCoordinatesShape"
FACE_COORDINATES = "somigliana:faceCoordinates"
FACE_COORDINATES_SHAPE = "somigliana:faceCoordinatesShape"
POISSON_RATIO = "somigliana:poissonRatio"
BULGE = "somigliana:bulge"
BLEND = "somigliana:blend"
BULGE_TYPE = "somigliana:bulgeType"
FORCE_BALANCE = "somigliana:forceBalance"
FACE_ROTATION = "somigliana:faceRotation"
ROTATION_BLEND = "somigliana:rotationBlend"
ENVELOPE = "somigliana:envelope"
WEIGHT_PRIMVAR = "somigliana:weightPrimvar"
MODE = "somigliana:mode"

_T = Sdf.ValueTypeNames

#: Bind data: written by :func:`bind` only, uniform, no schema fallback.
_BIND_DATA = {
    FORMAT_VERSION_ATTR: _T.Int,
    COORDINATES: _T.Token,
    BIND_TIME: _T.Double,
    CAGE_REST_POINTS: _T.Point3fArray,
    CAGE_FACE_COUNT: _T.Int,
    CAGE_TOPOLOGY_HASH: _T.String,
    GEOM_BIND_TRANSFORM: _T.Matrix4d,
    CAGE_BIND_TRANSFORM: _T.Matrix4d,
    REST_POINTS: _T.Point3fArray,
    VERTEX_COORDINATES: _T.FloatArray,
    VERTEX_COORDINATES_SHAPE: _T.IntArray,
    FACE_COORDINATES: _T.FloatArray,
    FACE_COORDINATES_SHAPE: _T.IntArray,
}

#: Evaluation parameters: name -> (value type, uniform?, schema fallback). The fallbacks
#: repeat schema.usda so that files opened without the plugin read the same values
#: (tests/test_schema.py checks that they agree with the registered schema).
_PARAMETERS = {
    POISSON_RATIO: (_T.Float, False, 0.0),
    BULGE: (_T.Float, False, 0.0),
    BLEND: (_T.Float, False, 1.0),
    BULGE_TYPE: (_T.Token, False, "solidAngle"),
    FORCE_BALANCE: (_T.Bool, False, True),
    FACE_ROTATION: (_T.Token, True, "polar"),
    ROTATION_BLEND: (_T.Token, True, "log"),
    ENVELOPE: (_T.Float, False, 1.0),
    WEIGHT_PRIMVAR: (_T.Token, True, ""),
    MODE: (_T.Token, True, "replace"),
}

#: The schema fallback of every evaluation parameter (and of formatVersion, coordinates).
PARAMETER_FALLBACKS = {name: spec[2] for name, spec in _PARAMETERS.items()}

_ALLOWED_TOKENS = {
    COORDINATES: COORDINATE_KINDS,
    BULGE_TYPE: ("solidAngle", "sweptVolume"),
    FACE_ROTATION: ("polar", "firstEdge"),
    ROTATION_BLEND: ("log", "cayley"),
    MODE: ("replace", "additive"),
}


# --- small readers shared by bind, read_binding and binding_status ----------------------

def _as_time(time) -> Usd.TimeCode:
    if isinstance(time, Usd.TimeCode):
        return time
    if isinstance(time, (bool, np.bool_)) or not isinstance(time, (int, float, np.number)):
        raise ValueError(f"time must be a Usd.TimeCode or a finite float; got {time!r}")
    if not math.isfinite(float(time)):
        raise ValueError(f"time must be a Usd.TimeCode or a finite float; got {time!r}")
    return Usd.TimeCode(float(time))


def _time_str(time: Usd.TimeCode) -> str:
    return "the default time" if time.IsDefault() else f"time {time.GetValue():g}"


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
    xformable = UsdGeom.Xformable(prim)
    if not xformable:
        raise ValueError(f"{prim.GetPath()} is not Xformable (type {prim.GetTypeName()!r})")
    return np.array(xformable.ComputeLocalToWorldTransform(_as_time(time)), dtype=np.float64)


def _transform_points(points: np.ndarray, matrix: np.ndarray) -> np.ndarray:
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
    time = _as_time(time)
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
        raise ValueError(f"{prim.GetPath()} has no points at {_time_str(time)}{hint}")
    local = np.asarray(value, dtype=np.float64).reshape(-1, 3)
    return _transform_points(local, world_transform(prim, time))


def cage_triangles(cage: Usd.Prim, time=DEFAULT_TIME, *,
                   mirrored: bool = False) -> np.ndarray:
    """The triangles of a cage Mesh, counter-clockwise seen from outside in world space.

    Parameters
    ----------
    cage : Usd.Prim
        A Mesh whose faces are all triangles.
    time : Usd.TimeCode or float, optional
        The time code at which the topology is read (default: the default time).
    mirrored : bool, optional
        True when the cage's world transform has a negative determinant: the winding is
        reversed once more, so that an outward cage stays outward in world space.

    Returns
    -------
    (F, 3) int64 array
        The faceVertexIndices as triangles, reversed (``[:, ::-1]``) when the cage is
        ``leftHanded`` xor ``mirrored``.

    Raises
    ------
    ValueError
        If the prim is not a Mesh, has no faces, a face is not a triangle, or the number
        of indices does not match the face counts; the message names the prim.
    """
    time = _as_time(time)
    path = cage.GetPath()
    if not cage.IsA(UsdGeom.Mesh):
        raise ValueError(f"cage {path} is not a Mesh (type {cage.GetTypeName()!r})")
    mesh = UsdGeom.Mesh(cage)
    counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get(time) or [], dtype=np.int64)
    indices = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(time) or [], dtype=np.int64)
    if counts.size == 0:
        raise ValueError(f"cage {path} has no faces at {_time_str(time)}")
    bad = np.flatnonzero(counts != 3)
    if bad.size:
        f = int(bad[0])
        raise ValueError(f"cage {path} is not a triangle mesh: {bad.size} of {counts.size} "
                         f"faces do not have 3 vertices (face {f} has {int(counts[f])}); "
                         f"triangulate it")
    if indices.size != 3 * counts.size:
        raise ValueError(f"cage {path} has {indices.size} faceVertexIndices for "
                         f"{counts.size} triangles (expected {3 * counts.size})")
    faces = indices.reshape(-1, 3)
    left = mesh.GetOrientationAttr().Get(time) == UsdGeom.Tokens.leftHanded
    if left != bool(mirrored):
        faces = faces[:, ::-1]
    return np.ascontiguousarray(faces)


def topology_hash(faces: np.ndarray) -> str:
    """SHA-256 hex digest of (F, 3) triangle indices as contiguous little-endian int32."""
    return hashlib.sha256(np.ascontiguousarray(faces, dtype="<i4").tobytes()).hexdigest()


def _is_mirror(matrix: np.ndarray) -> bool:
    return bool(np.linalg.det(matrix[:3, :3]) < 0.0)


def _as_path(path, name: str) -> Sdf.Path:
    if isinstance(path, Usd.Prim):
        path = path.GetPath()
    if not isinstance(path, (str, Sdf.Path)):
        raise ValueError(f"{name} must be a prim path (str or Sdf.Path); got {path!r}")
    sdf_path = Sdf.Path(str(path))
    if not sdf_path.IsAbsolutePath() or not sdf_path.IsPrimPath():
        raise ValueError(f"{name} must be an absolute prim path; got {str(path)!r}")
    return sdf_path


# --- bind -------------------------------------------------------------------------------

@dataclass
class _Prepared:
    prim: Usd.Prim
    spec_path: Sdf.Path
    matrix: np.ndarray
    rest: np.ndarray
    binding: object
    authored: frozenset  # evaluation parameters that already have a value on the stage


def bind(stage: Usd.Stage, cage_path, mesh_paths, *, time=DEFAULT_TIME,
         coordinates: str = "somigliana", layer: Sdf.Layer | None = None,
         poisson_ratio: float | None = None, bulge: float | None = None,
         blend: float | None = None,
         progress: bool | Callable[[int, int], None] | None = None,
         chunk_size: int | None = None) -> dict:
    """Bind point-based prims to a cage Mesh and author the binding into a layer.

    Parameters
    ----------
    stage : Usd.Stage
        The stage holding the cage and the prims (in-memory stages work).
    cage_path : str or Sdf.Path
        The cage: a Mesh of triangles forming a closed, consistently oriented surface that
        encloses every bound point at ``time``.
    mesh_paths : str, Sdf.Path or iterable of them
        The prims to bind: point-based (Mesh, Points, BasisCurves, ...), distinct, not the
        cage.
    time : Usd.TimeCode or float, optional
        Time code at which the cage, the points and the transforms are read (default: the
        default time); stored in ``somigliana:bindTime``.
    coordinates : {"somigliana", "green", "meanValue"}, optional
        The kind of coordinates to compute (default "somigliana").
    layer : Sdf.Layer, optional
        Where to author (default: the layer of the stage's edit target). Prims that the
        layer does not define get ``over`` specs. The layer need not be part of the stage
        (for example a new layer to sublayer over the input later), but then the stage
        does not see the binding until the layer is composed.
    poisson_ratio : float in (-1, 0.5), optional
        Authored to ``somigliana:poissonRatio`` (time samples of it in ``layer`` are
        cleared). None keeps an authored value or authors the fallback 0.
    bulge : float >= 0, optional
        ``somigliana:bulge``, as ``poisson_ratio`` (fallback 0).
    blend : float in [0, 1], optional
        ``somigliana:blend``, as ``poisson_ratio`` (fallback 1).
    progress : bool or callable(done, total), optional
        As in :func:`usd_somigliana.somigliana_coordinates`; a callable receives the points
        done and the total over all prims.
    chunk_size : int > 0, optional
        Points computed per chunk (bounds the working memory).

    Returns
    -------
    dict of Sdf.Path to SomiglianaBinding, GreenBinding or MeanValueBinding
        The binding of every prim, in world space, in the order of ``mesh_paths``, with
        float32 coordinate arrays (the values written to the layer).

    Raises
    ------
    ValueError
        If an argument is out of range; the cage is missing, not a Mesh, not made of
        triangles, or not a closed outward 2-manifold in world space; a prim is missing,
        not point-based (CanApplyAPI fails), has no points, or has a point outside or on the
        cage (the core error, prefixed with the prim path); or a stronger layer of the
        stage holds bind data that would hide the new binding. Nothing is authored then.
    usd_somigliana.usd.SchemaRegistrationError
        If the schema could not be registered in this process.

    Notes
    -----
    Every value the evaluator needs is authored, including the evaluation parameters that
    still have their fallback, so that the file evaluates where the plugin is absent. The
    coordinates are stored as float32 in the layout of the numpy bindings: somigliana
    vertex (N, V, 10) and face (N, F, 7) fields, green (N, V, 1) phi and (N, F, 1) psi,
    meanValue (N, V, 1) and (N, F, 0).

    Examples
    --------
    Bind a point in a tetrahedron cage; its mean value coordinates give it back:

    >>> import numpy as np
    >>> from pxr import Usd, UsdGeom
    >>> from usd_somigliana.usd import bind, read_binding
    >>> stage = Usd.Stage.CreateInMemory()
    >>> cage = UsdGeom.Mesh.Define(stage, "/Cage")
    >>> _ = cage.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1)])
    >>> _ = cage.CreateFaceVertexCountsAttr([3, 3, 3, 3])
    >>> _ = cage.CreateFaceVertexIndicesAttr([0, 2, 1, 0, 1, 3, 0, 3, 2, 1, 2, 3])
    >>> _ = UsdGeom.Points.Define(stage, "/Body").CreatePointsAttr([(0.2, 0.2, 0.2)])
    >>> _ = bind(stage, "/Cage", "/Body", coordinates="meanValue")
    >>> binding, info = read_binding(stage.GetPrimAtPath("/Body"))
    >>> x = binding.vertex_weights @ info.cage_rest_points
    >>> bool(np.allclose(x, [[0.2, 0.2, 0.2]], atol=1e-6))
    True
    """
    require_schema()
    if not isinstance(stage, Usd.Stage):
        raise ValueError(f"stage must be a Usd.Stage; got {type(stage).__name__}")
    time = _as_time(time)
    if coordinates not in COORDINATE_KINDS:
        raise ValueError(f"coordinates must be one of {', '.join(COORDINATE_KINDS)}; "
                         f"got {coordinates!r}")
    if poisson_ratio is not None:
        poisson_ratio = parameter("poisson_ratio").check(poisson_ratio)
    bulge = None if bulge is None else parameter("bulge").check(bulge)
    blend = None if blend is None else parameter("blend").check(blend)
    check_chunk_size(chunk_size)
    if not (progress is None or isinstance(progress, bool) or callable(progress)):
        raise ValueError(f"progress must be a bool, a callable(done, total) or None; "
                         f"got {progress!r}")
    if layer is None:
        target = stage.GetEditTarget()
        layer = target.GetLayer()
        map_path = target.MapToSpecPath
    elif isinstance(layer, Sdf.Layer):
        def map_path(p):
            return p
    else:
        raise ValueError(f"layer must be an Sdf.Layer or None; got {layer!r}")

    cage_path = _as_path(cage_path, "cage_path")
    if isinstance(mesh_paths, (str, Sdf.Path, Usd.Prim)):
        mesh_paths = [mesh_paths]
    paths = [_as_path(p, "mesh_paths") for p in mesh_paths]
    if not paths:
        raise ValueError("mesh_paths is empty: give at least one prim to bind")
    seen = set()
    for p in paths:
        if p in seen:
            raise ValueError(f"mesh_paths lists {p} more than once")
        if p == cage_path:
            raise ValueError(f"mesh_paths lists the cage {p} itself")
        seen.add(p)

    # Cage: topology, world points, world transform, all at `time`.
    cage = stage.GetPrimAtPath(cage_path)
    if not cage:
        raise ValueError(f"cage {cage_path} does not exist on the stage")
    if not cage.IsA(UsdGeom.Mesh):
        raise ValueError(f"cage {cage_path} is not a Mesh (type {cage.GetTypeName()!r})")
    cage_matrix = world_transform(cage, time)
    faces = cage_triangles(cage, time, mirrored=_is_mirror(cage_matrix))
    cage_points = world_points(cage, time)
    try:
        rest_cage = validate_cage(cage_points, faces)
    except ValueError as exc:
        raise ValueError(f"cage {cage_path} (in world space at {_time_str(time)}): "
                         f"{exc}") from exc

    prims = []
    for p in paths:
        prim = stage.GetPrimAtPath(p)
        if not prim:
            raise ValueError(f"mesh {p} does not exist on the stage")
        if prim.IsInstanceProxy():
            raise ValueError(f"mesh {p} is an instance proxy and cannot be edited; bind the "
                             f"prim in its prototype or make the instance non-instanceable")
        can = prim.CanApplyAPI(SCHEMA_NAME)
        if not can:
            why = getattr(can, "whyNot", "") or (can[1] if isinstance(can, tuple) else "")
            raise ValueError(f"{SCHEMA_NAME} cannot be applied to {p} (type "
                             f"{prim.GetTypeName()!r}): {why}")
        prims.append(prim)
    _refuse_stronger_opinions(stage, prims, layer)

    pts = []
    matrices = []
    for prim in prims:
        matrices.append(world_transform(prim, time))
        pts.append(world_points(prim, time))

    total = sum(len(x) for x in pts)
    compute = getattr(_coordinates, _COMPUTE[coordinates])
    prepared = []
    done = 0
    for prim, matrix, x in zip(prims, matrices, pts):
        report = progress
        if callable(progress):
            def report(d, _t, _offset=done):
                progress(_offset + d, total)
        try:
            # float32 storage, as the file stores it: half the memory of a float64 binding
            binding = compute(rest_cage.points, rest_cage.faces, x, chunk_size=chunk_size,
                              progress=report, dtype=np.float32)
        except ValueError as exc:
            raise ValueError(f"{prim.GetPath()}: {exc}") from exc
        done += len(x)
        authored = frozenset(name for name in _PARAMETERS
                             if prim.GetAttribute(name)
                             and prim.GetAttribute(name).HasAuthoredValue())
        prepared.append(_Prepared(prim=prim, spec_path=map_path(prim.GetPath()),
                                  matrix=matrix, rest=x, binding=binding, authored=authored))

    common = {
        FORMAT_VERSION_ATTR: FORMAT_VERSION,
        COORDINATES: coordinates,
        BIND_TIME: time.GetValue(),
        CAGE_REST_POINTS: Vt.Vec3fArray.FromNumpy(
            np.ascontiguousarray(rest_cage.points, dtype=np.float32)),
        CAGE_FACE_COUNT: int(rest_cage.n_faces),
        CAGE_TOPOLOGY_HASH: topology_hash(rest_cage.faces),
        CAGE_BIND_TRANSFORM: Gf.Matrix4d(cage_matrix.tolist()),
    }
    explicit = {POISSON_RATIO: poisson_ratio, BULGE: bulge, BLEND: blend}
    cage_target = map_path(cage_path)
    # Sdf only from here on: the Usd API must not be called inside an Sdf.ChangeBlock.
    with Sdf.ChangeBlock():
        for item in prepared:
            _author(layer, item, cage_target, common, explicit)
    return {item.prim.GetPath(): item.binding for item in prepared}


def _coordinate_arrays(binding, kind: str):
    """(vertex (N, V, nv), face (N, F, nf)) float32 arrays of a numpy binding."""
    if kind == "somigliana":
        vertex, face = binding.vertex_data, binding.face_data
    elif kind == "green":
        vertex = binding.vertex_weights[:, :, None]
        face = binding.face_weights[:, :, None]
    else:
        vertex = binding.vertex_weights[:, :, None]
        face = np.empty((binding.n_points, binding.cage.n_faces, 0))
    return (np.ascontiguousarray(vertex, dtype=np.float32),
            np.ascontiguousarray(face, dtype=np.float32))


def _attribute_spec(prim_spec: Sdf.PrimSpec, name: str, type_name, uniform: bool):
    spec = prim_spec.attributes.get(name)
    if spec is not None and spec.typeName != type_name:
        prim_spec.RemoveProperty(spec)
        spec = None
    if spec is None:
        other = prim_spec.properties.get(name)
        if other is not None:
            prim_spec.RemoveProperty(other)
        variability = Sdf.VariabilityUniform if uniform else Sdf.VariabilityVarying
        spec = Sdf.AttributeSpec(prim_spec, name, type_name, variability)
    return spec


def _set_value(prim_spec: Sdf.PrimSpec, name: str, type_name, uniform: bool, value) -> None:
    spec = _attribute_spec(prim_spec, name, type_name, uniform)
    spec.default = value
    if spec.HasInfo("timeSamples"):
        spec.ClearInfo("timeSamples")


def _apply_schema(prim_spec: Sdf.PrimSpec) -> None:
    op = prim_spec.GetInfo("apiSchemas") if prim_spec.HasInfo("apiSchemas") else None
    if op is None:
        op = Sdf.TokenListOp()
    if op.isExplicit:
        if SCHEMA_NAME not in op.explicitItems:
            op.explicitItems = list(op.explicitItems) + [SCHEMA_NAME]
    else:
        if SCHEMA_NAME in op.deletedItems:
            op.deletedItems = [x for x in op.deletedItems if x != SCHEMA_NAME]
        if SCHEMA_NAME not in op.prependedItems and SCHEMA_NAME not in op.appendedItems:
            op.prependedItems = list(op.prependedItems) + [SCHEMA_NAME]
    prim_spec.SetInfo("apiSchemas", op)


def _author(layer: Sdf.Layer, item: _Prepared, cage_target: Sdf.Path, common: dict,
            explicit: dict) -> None:
    """Author one prim's binding with the Sdf API (callers hold an Sdf.ChangeBlock)."""
    kind = common[COORDINATES]
    prim_spec = Sdf.CreatePrimInLayer(layer, item.spec_path)
    _apply_schema(prim_spec)

    rel = prim_spec.relationships.get(CAGE)
    if rel is None:
        other = prim_spec.properties.get(CAGE)
        if other is not None:
            prim_spec.RemoveProperty(other)
        rel = Sdf.RelationshipSpec(prim_spec, CAGE, False)
    rel.targetPathList.ClearEdits()
    rel.targetPathList.explicitItems = [cage_target]

    vertex, face = _coordinate_arrays(item.binding, kind)
    values = dict(common)
    values[GEOM_BIND_TRANSFORM] = Gf.Matrix4d(item.matrix.tolist())
    values[REST_POINTS] = Vt.Vec3fArray.FromNumpy(
        np.ascontiguousarray(item.rest, dtype=np.float32))
    values[VERTEX_COORDINATES] = Vt.FloatArray.FromNumpy(vertex.reshape(-1))
    values[VERTEX_COORDINATES_SHAPE] = Vt.IntArray(list(vertex.shape))
    values[FACE_COORDINATES] = Vt.FloatArray.FromNumpy(face.reshape(-1))
    values[FACE_COORDINATES_SHAPE] = Vt.IntArray(list(face.shape))
    for name, type_name in _BIND_DATA.items():
        _set_value(prim_spec, name, type_name, True, values[name])

    for name, (type_name, uniform, fallback) in _PARAMETERS.items():
        value = explicit.get(name)
        if value is not None:
            _set_value(prim_spec, name, type_name, uniform, value)
            continue
        if name in item.authored:
            continue  # keep the artist's (possibly animated) value
        _set_value(prim_spec, name, type_name, uniform, fallback)


def _refuse_stronger_opinions(stage: Usd.Stage, prims, layer: Sdf.Layer) -> None:
    """Refuse to write bind data that a stronger layer of the stage would hide."""
    stack = list(stage.GetLayerStack(includeSessionLayers=True))
    if layer not in stack:
        return
    ours = stack.index(layer)
    for prim in prims:
        for name in (VERTEX_COORDINATES, REST_POINTS, CAGE_REST_POINTS):
            attr = prim.GetAttribute(name)
            if not attr:
                continue
            for spec in attr.GetPropertyStack(Usd.TimeCode.Default()):
                if spec.layer in stack and stack.index(spec.layer) < ours:
                    raise ValueError(
                        f"{attr.GetPath()} has an opinion in the stronger layer "
                        f"{spec.layer.identifier}, which would hide the new binding "
                        f"authored in {layer.identifier}; bind into that layer or remove "
                        f"the old binding from it")


# --- read -------------------------------------------------------------------------------

@dataclass(frozen=True)
class BindingParameters:
    """Evaluation parameters of a binding at one time code (see schemas/schema.usda).

    Attributes
    ----------
    poisson_ratio : float in (-1, 0.5)
    bulge : float >= 0
    blend : float in [0, 1]
        0 global, 1 local.
    bulge_type : {"solidAngle", "sweptVolume"}
    force_balance : bool
    face_rotation : {"polar", "firstEdge"}
    rotation_blend : {"log", "cayley"}
    envelope : float in [0, 1]
        0 gives the input points, 1 the fully deformed points.
    weight_primvar : str
        Name of a float vertex primvar with values in [0, 1] masking the deformation per
        point; empty for none.
    mode : {"replace", "additive"}
    """

    poisson_ratio: float
    bulge: float
    blend: float
    bulge_type: str
    force_balance: bool
    face_rotation: str
    rotation_blend: str
    envelope: float
    weight_primvar: str
    mode: str


_PARAMETER_FIELDS = {
    POISSON_RATIO: "poisson_ratio", BULGE: "bulge", BLEND: "blend", BULGE_TYPE: "bulge_type",
    FORCE_BALANCE: "force_balance", FACE_ROTATION: "face_rotation",
    ROTATION_BLEND: "rotation_blend", ENVELOPE: "envelope", WEIGHT_PRIMVAR: "weight_primvar",
    MODE: "mode",
}


def _parameter_problem(name: str, value) -> str | None:
    """Why a parameter value is invalid, or None."""
    if name in _ALLOWED_TOKENS:
        if value not in _ALLOWED_TOKENS[name]:
            return f"is {value!r}; allowed: {', '.join(_ALLOWED_TOKENS[name])}"
        return None
    if name == FORCE_BALANCE:
        return None if isinstance(value, (bool, np.bool_)) else f"is {value!r}, not a bool"
    if name == WEIGHT_PRIMVAR:
        return None if isinstance(value, str) else f"is {value!r}, not a token"
    try:
        v = float(value)
    except (TypeError, ValueError):
        return f"is {value!r}, not a number"
    if name == POISSON_RATIO and not (-1.0 < v < 0.5):
        return f"is {v:g}; must be in (-1, 0.5)"
    if name == BULGE and not (math.isfinite(v) and v >= 0.0):
        return f"is {v:g}; must be finite and >= 0"
    if name in (BLEND, ENVELOPE) and not (0.0 <= v <= 1.0):
        return f"is {v:g}; must be in [0, 1]"
    return None


def read_parameters(prim: Usd.Prim, time=DEFAULT_TIME) -> BindingParameters:
    """The evaluation parameters of a bound prim at a time code.

    Unauthored parameters take the schema fallbacks (:data:`PARAMETER_FALLBACKS`), also
    when the schema plugin is not loaded.

    Parameters
    ----------
    prim : Usd.Prim
        A prim with SomiglianaBindingAPI applied.
    time : Usd.TimeCode or float, optional
        The time code (default: the default time); the parameters may be animated.

    Returns
    -------
    BindingParameters

    Raises
    ------
    ValueError
        If a value is out of its range or not an allowed token; the message names the
        attribute and the time.
    """
    time = _as_time(time)
    values = {}
    for name, field_name in _PARAMETER_FIELDS.items():
        attr = prim.GetAttribute(name)
        value = attr.Get(time) if attr else None
        if value is None:
            value = PARAMETER_FALLBACKS[name]
        problem = _parameter_problem(name, value)
        if problem:
            raise ValueError(f"{prim.GetPath().AppendProperty(name)} at {_time_str(time)} "
                             f"{problem}")
        if isinstance(value, (float, np.floating)):
            value = float(value)
        elif isinstance(value, (bool, np.bool_)):
            value = bool(value)
        else:
            value = str(value)
        values[field_name] = value
    return BindingParameters(**values)


@dataclass(frozen=True, eq=False)
class BindingInfo:
    """Everything of a stored binding except the coordinate arrays.

    Attributes
    ----------
    prim : Usd.Prim
        The bound prim.
    cage : Usd.Prim
        The cage Mesh (the target of ``somigliana:cage``).
    coordinates : {"somigliana", "green", "meanValue"}
    format_version : int
    bind_time : Usd.TimeCode
    cage_faces : (F, 3) int64 array
        The cage triangles as used by the binding (see :func:`cage_triangles`).
    cage_face_count : int
    cage_topology_hash : str
    cage_rest_points : (V, 3) float64 array
        World space, at bind time.
    geom_bind_transform, cage_bind_transform : (4, 4) float64 arrays
        Local-to-world transforms at bind time (row-vector convention).
    rest_points : (N, 3) float64 array
        The bound points in world space at bind time.
    """

    prim: Usd.Prim
    cage: Usd.Prim
    coordinates: str
    format_version: int
    bind_time: Usd.TimeCode
    cage_faces: np.ndarray
    cage_face_count: int
    cage_topology_hash: str
    cage_rest_points: np.ndarray
    geom_bind_transform: np.ndarray
    cage_bind_transform: np.ndarray
    rest_points: np.ndarray

    @property
    def path(self) -> Sdf.Path:
        return self.prim.GetPath()

    @property
    def cage_path(self) -> Sdf.Path:
        return self.cage.GetPath()

    def coordinate_bytes(self, itemsize: int = 4) -> int:
        """Size of the coordinate arrays, N (nv V + nf F) x ``itemsize`` bytes."""
        nv, nf = _FIELD_COUNTS[self.coordinates]
        return itemsize * len(self.rest_points) * (nv * len(self.cage_rest_points)
                                                   + nf * self.cage_face_count)

    def parameters(self, time=DEFAULT_TIME) -> BindingParameters:
        """The evaluation parameters at ``time`` (see :func:`read_parameters`)."""
        return read_parameters(self.prim, time)

    def cage_points(self, time=DEFAULT_TIME) -> np.ndarray:
        """(V, 3) float64 world-space cage points at ``time`` (same order as the rest)."""
        return world_points(self.cage, time)

    def points(self, time=DEFAULT_TIME) -> np.ndarray:
        """(N, 3) float64 world-space points of the bound prim at ``time`` (additive mode)."""
        return world_points(self.prim, time)

    def weights(self, time=DEFAULT_TIME) -> np.ndarray | None:
        """(N,) float64 per-point weight mask at ``time``, or None if weightPrimvar is empty.

        Raises
        ------
        ValueError
            If the named primvar is missing, not a float vertex primvar with one value per
            point, or has values outside [0, 1].
        """
        time = _as_time(time)
        attr = self.prim.GetAttribute(WEIGHT_PRIMVAR)       # uniform: no need to read the
        name = str(attr.Get() or "") if attr else ""        # other parameters at ``time``
        if not name:
            return None
        problem, values = _weight_values(self.prim, name, len(self.rest_points), time)
        if problem:
            raise ValueError(problem)
        return values


def _weight_values(prim: Usd.Prim, name: str, n: int, time: Usd.TimeCode):
    primvar = UsdGeom.PrimvarsAPI(prim).GetPrimvar(name)
    where = f"{prim.GetPath().AppendProperty(WEIGHT_PRIMVAR)} = {name!r}"
    if not primvar or not primvar.HasValue():
        return f"{where} names no authored primvar primvars:{name}", None
    if primvar.GetTypeName() != _T.FloatArray:
        return f"{where}: primvars:{name} is {primvar.GetTypeName()}, not float[]", None
    if primvar.GetInterpolation() not in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying):
        return (f"{where}: primvars:{name} has {primvar.GetInterpolation()} interpolation; "
                f"it must be vertex (one value per point)"), None
    values = np.asarray(primvar.ComputeFlattened(time), dtype=np.float64)
    if values.shape != (n,):
        return (f"{where}: primvars:{name} has {values.size} values at {_time_str(time)} for "
                f"{n} bound points"), None
    if not np.all((values >= 0.0) & (values <= 1.0)):
        bad = np.flatnonzero(~((values >= 0.0) & (values <= 1.0)))
        return (f"{where}: primvars:{name} has {bad.size} values outside [0, 1] (first at "
                f"point {int(bad[0])}: {values[bad[0]]:g})"), None
    return None, values


class Problem(str):
    """One problem of a stored binding: its message (a ``str``), with :attr:`kind` naming
    what is wrong, for tools that sort problems (the validators of ``usdsomigliana check``).

    Kinds: ``BindDataMissing``, ``ArrayShape``, ``CageMissing``, ``CageNotClosedTriangleMesh``,
    ``CageTopologyChanged``, ``PointCountChanged``, ``ParameterOutOfRange``, ``InvalidBinding``.
    """

    kind: str

    def __new__(cls, kind: str, message: str) -> Self:
        obj = super().__new__(cls, message)
        obj.kind = kind
        return obj

@dataclass
class _Raw:
    values: dict
    cage: Usd.Prim | None = None
    faces: np.ndarray | None = None
    rest_cage: object = None          # the validated Cage, when the topology is usable
    bind_time: Usd.TimeCode | None = None


def _inspect(prim: Usd.Prim) -> tuple[_Raw | None, list[str]]:
    """Read the bind data of a prim; return it with every problem that prevents using it."""
    if not isinstance(prim, Usd.Prim):
        raise ValueError(f"prim must be a Usd.Prim; got {type(prim).__name__}")
    if not prim:
        return None, [Problem("InvalidBinding", f"{prim.GetPath()}: prim does not exist")]
    path = prim.GetPath()
    if SCHEMA_NAME not in prim.GetPrimTypeInfo().GetAppliedAPISchemas():
        return None, [Problem("InvalidBinding", f"{path} does not have {SCHEMA_NAME} applied")]

    def attr_path(name):
        return path.AppendProperty(name)

    values = {}
    problems = []
    for name, type_name in _BIND_DATA.items():
        attr = prim.GetAttribute(name)
        value = attr.Get() if attr else None
        if value is None:
            problems.append(Problem(
                "BindDataMissing",
                f"{attr_path(name)} is not authored (bind data missing; rebind)"))
        elif attr.GetTypeName() != type_name:
            problems.append(Problem(
                "BindDataMissing",
                f"{attr_path(name)} is {attr.GetTypeName()}, expected {type_name}"))
        else:
            values[name] = value
    if FORMAT_VERSION_ATTR in values and values[FORMAT_VERSION_ATTR] != FORMAT_VERSION:
        return None, [Problem("BindDataMissing",
                              f"{attr_path(FORMAT_VERSION_ATTR)} is "
                              f"{values[FORMAT_VERSION_ATTR]}; this usd_somigliana reads "
                              f"version {FORMAT_VERSION}")]
    kind = values.get(COORDINATES)
    if kind is not None and kind not in COORDINATE_KINDS:
        problems.append(Problem(
            "BindDataMissing",
            f"{attr_path(COORDINATES)} is {kind!r}; allowed: "
            f"{', '.join(COORDINATE_KINDS)}"))
        kind = None
    raw = _Raw(values=values)
    if BIND_TIME in values:
        raw.bind_time = Usd.TimeCode(values[BIND_TIME])
    time = raw.bind_time if raw.bind_time is not None else Usd.TimeCode.Default()

    # Shapes against the array lengths and the rest data.
    n = len(values[REST_POINTS]) if REST_POINTS in values else None
    v = len(values[CAGE_REST_POINTS]) if CAGE_REST_POINTS in values else None
    f = values.get(CAGE_FACE_COUNT)
    for name, size in ((REST_POINTS, n), (CAGE_REST_POINTS, v)):
        if size == 0:
            problems.append(Problem(
                "BindDataMissing",
                f"{attr_path(name)} is empty; rebind"))
    counts = _FIELD_COUNTS.get(kind)
    for array, shape_name, axis, width in (
            (VERTEX_COORDINATES, VERTEX_COORDINATES_SHAPE, ("V", v), counts and counts[0]),
            (FACE_COORDINATES, FACE_COORDINATES_SHAPE, ("F", f), counts and counts[1])):
        if array not in values or shape_name not in values:
            continue
        shape = list(values[shape_name])
        if len(shape) != 3 or min(shape) < 0:
            problems.append(Problem(
                "ArrayShape",
                f"{attr_path(shape_name)} is {shape}; expected 3 sizes >= 0"))
            continue
        size = len(values[array])
        if shape[0] * shape[1] * shape[2] != size:
            problems.append(Problem(
                "ArrayShape",
                f"{attr_path(array)} has {size} values but {shape_name} "
                f"{shape} needs {shape[0] * shape[1] * shape[2]}"))
        if n is not None and shape[0] != n:
            problems.append(Problem(
                "ArrayShape",
                f"{attr_path(shape_name)} {shape} is for {shape[0]} points but "
                f"{REST_POINTS} has {n}"))
        if axis[1] is not None and shape[1] != axis[1]:
            what = "cage points" if axis[0] == "V" else "cage faces"
            problems.append(Problem(
                "ArrayShape",
                f"{attr_path(shape_name)} {shape} is for {shape[1]} {what} but "
                f"the binding has {axis[1]}"))
        if width is not None and shape[2] != width:
            problems.append(Problem(
                "ArrayShape",
                f"{attr_path(shape_name)} {shape} has {shape[2]} numbers per "
                f"entry; {kind} coordinates have {width}"))

    # The cage as it is now.
    targets = prim.GetRelationship(CAGE).GetTargets() if prim.GetRelationship(CAGE) else []
    if len(targets) != 1:
        problems.append(Problem(
            "CageMissing",
            f"{attr_path(CAGE)} has {len(targets)} targets; expected exactly one "
            f"cage Mesh"))
        return raw, problems
    cage = prim.GetStage().GetPrimAtPath(targets[0])
    if not cage:
        problems.append(Problem(
            "CageMissing",
            f"{attr_path(CAGE)}: cage {targets[0]} does not exist"))
        return raw, problems
    raw.cage = cage
    mirrored = (CAGE_BIND_TRANSFORM in values
                and _is_mirror(np.array(values[CAGE_BIND_TRANSFORM])))
    try:
        faces = cage_triangles(cage, time, mirrored=mirrored)
    except ValueError as exc:
        problems.append(Problem(
            "CageNotClosedTriangleMesh",
            f"{attr_path(CAGE)}: {exc}"))
        faces = None
    if faces is not None:
        if f is not None and len(faces) != f:
            problems.append(Problem(
                "CageTopologyChanged",
                f"cage {cage.GetPath()} topology changed since bind: it has "
                f"{len(faces)} triangles, the binding {f}; rebind"))
        elif (CAGE_TOPOLOGY_HASH in values
              and topology_hash(faces) != values[CAGE_TOPOLOGY_HASH]):
            problems.append(Problem(
                "CageTopologyChanged",
                f"cage {cage.GetPath()} topology changed since bind: its "
                f"triangle indices no longer match {CAGE_TOPOLOGY_HASH}; rebind"))
        else:
            raw.faces = faces
    cage_now = UsdGeom.PointBased(cage).GetPointsAttr().Get(time)
    if v is not None and (cage_now is None or len(cage_now) != v):
        problems.append(Problem(
            "PointCountChanged",
            f"cage {cage.GetPath()} has {0 if cage_now is None else len(cage_now)} "
            f"points at {_time_str(time)}, the binding {v}; rebind"))
    elif raw.faces is not None and v is not None and int(raw.faces.max()) >= v:
        problems.append(Problem(
            "CageNotClosedTriangleMesh",
            f"cage {cage.GetPath()} triangles index point {int(raw.faces.max())} "
            f"of {v}"))
        raw.faces = None
    elif raw.faces is not None and v is not None:
        try:
            raw.rest_cage = validate_cage(np.asarray(values[CAGE_REST_POINTS], dtype=np.float64),
                                          raw.faces)
        except ValueError as exc:
            problems.append(Problem(
                "CageNotClosedTriangleMesh",
                f"cage {cage.GetPath()} with {CAGE_REST_POINTS}: {exc}"))
            raw.faces = None

    based = UsdGeom.PointBased(prim)
    own = based.GetPointsAttr().Get(time) if based else None
    if n is not None and (own is None or len(own) != n):
        problems.append(Problem(
            "PointCountChanged",
            f"{path} has {0 if own is None else len(own)} points at "
            f"{_time_str(time)}, the binding {n}; rebind"))
    return raw, problems


def _parameter_problems(prim: Usd.Prim) -> list[str]:
    """Out-of-range parameter values at the default time and at every time sample."""
    problems = []
    for name in _PARAMETERS:
        attr = prim.GetAttribute(name)
        if not attr:
            continue
        times = [Usd.TimeCode.Default()] + [Usd.TimeCode(t) for t in attr.GetTimeSamples()]
        for t in times:
            value = attr.Get(t)
            if value is None:
                continue
            problem = _parameter_problem(name, value)
            if problem:
                problems.append(Problem(
                    "ParameterOutOfRange",
                    f"{attr.GetPath()} at {_time_str(t)} {problem}"))
    return problems


def binding_status(prim: Usd.Prim) -> list[str]:
    """Problems of a stored binding, as one readable string each (empty: the binding is usable).

    Checks that the schema is applied and the bind data are complete and of this format
    version; that ``somigliana:cage`` has exactly one target, a Mesh of triangles that with
    the stored rest points is a closed outward 2-manifold; that the cage topology (triangle
    count and ``cageTopologyHash``) and point count, and the bound prim's point count, have
    not changed since the bind; that the coordinate shapes agree with the array lengths,
    the rest data and the coordinate kind; and that every authored parameter value
    (default and time samples) is in range, including the weight primvar.

    Parameters
    ----------
    prim : Usd.Prim
        The prim to check.

    Returns
    -------
    list of Problem
        One message per problem (a ``str`` naming the prim or attribute, with its ``kind``).
    """
    raw, problems = _inspect(prim)
    if raw is None:
        return problems
    problems += _parameter_problems(prim)
    attr = prim.GetAttribute(WEIGHT_PRIMVAR)
    name = attr.Get() if attr else None
    n = len(raw.values.get(REST_POINTS, ()))
    if name and n:
        problem, _ = _weight_values(prim, str(name), n, raw.bind_time or Usd.TimeCode.Default())
        if problem:
            problems.append(Problem("ParameterOutOfRange", problem))
    return problems


def read_binding(prim: Usd.Prim, *, dtype=np.float64):
    """Rebuild the numpy binding of a bound prim from its stored data.

    Parameters
    ----------
    prim : Usd.Prim
        A prim bound by :func:`bind` (the schema plugin need not be loaded).
    dtype : {numpy.float64, numpy.float32}, default numpy.float64
        Precision of the coordinate arrays of the returned binding. float32 keeps the stored
        values as they are (half the memory; what :func:`usd_somigliana.deform` multiplies
        with by default), float64 widens them once.

    Returns
    -------
    binding : SomiglianaBinding, GreenBinding or MeanValueBinding
        Coordinate arrays in ``dtype`` rebuilt from the stored float32 ones, with the cage
        made of ``cageRestPoints`` and the cage's current triangles, and the points
        ``restPoints``.
    info : BindingInfo
        The rest of the bind data.

    Raises
    ------
    ValueError
        If the binding cannot be used: any problem :func:`binding_status` reports except
        out-of-range parameters (those are checked by :meth:`BindingInfo.parameters`);
        the message lists every problem.
    """
    dtype = check_dtype(dtype)
    info, raw = _read_info(prim)
    kind, cage, rest, n = info.coordinates, raw.rest_cage, info.rest_points, len(info.rest_points)
    # float32 views of the stored arrays (no copy), converted once into the final arrays.
    vertex = np.asarray(raw.values[VERTEX_COORDINATES]).reshape(n, -1)
    face = np.asarray(raw.values[FACE_COORDINATES]).reshape(n, -1)
    if kind == "somigliana":
        data = np.empty((n, vertex.shape[1] + face.shape[1]), dtype=dtype)
        data[:, :vertex.shape[1]] = vertex
        data[:, vertex.shape[1]:] = face
        binding = SomiglianaBinding(cage=cage, points=rest, data=data)
    elif kind == "green":
        binding = GreenBinding(cage=cage, points=rest, vertex_weights=vertex.astype(dtype),
                               face_weights=face.astype(dtype))
    else:
        binding = MeanValueBinding(cage=cage, points=rest, vertex_weights=vertex.astype(dtype))
    return binding, info


def read_binding_info(prim: Usd.Prim) -> BindingInfo:
    """The bind data of a bound prim except the coordinate arrays (checked as by
    :func:`read_binding`, but nothing large is copied)."""
    return _read_info(prim)[0]


def _read_info(prim: Usd.Prim):
    raw, problems = _inspect(prim)
    if problems or raw is None:
        raise ValueError(f"cannot read the binding of {prim.GetPath()}: "
                         + "; ".join(problems))
    values = raw.values
    rest = np.asarray(values[REST_POINTS], dtype=np.float64).reshape(-1, 3)
    info = BindingInfo(
        prim=prim, cage=raw.cage, coordinates=values[COORDINATES],
        format_version=int(values[FORMAT_VERSION_ATTR]), bind_time=raw.bind_time,
        cage_faces=raw.faces, cage_face_count=int(values[CAGE_FACE_COUNT]),
        cage_topology_hash=str(values[CAGE_TOPOLOGY_HASH]),
        cage_rest_points=raw.rest_cage.points,
        geom_bind_transform=np.array(values[GEOM_BIND_TRANSFORM], dtype=np.float64),
        cage_bind_transform=np.array(values[CAGE_BIND_TRANSFORM], dtype=np.float64),
        rest_points=rest)
    return info, raw


def bound_prims(stage: Usd.Stage, root=Sdf.Path.absoluteRootPath) -> list:
    """Prims under ``root`` (default: the whole stage) with SomiglianaBindingAPI applied.

    Works without the schema plugin (it reads the ``apiSchemas`` metadata); instance
    proxies are included.
    """
    start = stage.GetPrimAtPath(_as_path(root, "root") if root != Sdf.Path.absoluteRootPath
                                else root)
    if not start:
        raise ValueError(f"root {root} does not exist on the stage")
    return [p for p in Usd.PrimRange(start, Usd.TraverseInstanceProxies())
            if SCHEMA_NAME in p.GetPrimTypeInfo().GetAppliedAPISchemas()]
