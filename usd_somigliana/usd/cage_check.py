"""Cages on a stage before any bind: which prims the stage names as cages, and every problem
of one, read the way :func:`usd_somigliana.usd.bind` reads it.

:func:`check_cage` reads a cage Mesh at a time code (its world points and its faces, quads
and convex n-gons split into fans), reports what stops the reading as problems naming the
prim (:data:`STAGE_KINDS`), and then every problem of the triangles
(:func:`usd_somigliana.geometry.cage_checks.cage_problems`). :func:`named_cages` lists the prims that
``somigliana:cage`` relationships target, bound or not, so that a check sees a cage before
its first bind.
"""

from __future__ import annotations

import numpy as np
from pxr import Sdf, Usd, UsdGeom

from ..geometry.cage_checks import CageProblem, cage_problems
from ..geometry.mesh import polygon_shape_problems
from ..util import tolerances as tol
from ..util.checks import ParameterError
from .author import resolve_bind_time
from .schema import CAGE, binding_view, property_name
from .stage_geometry import (
    DEFAULT_TIME,
    as_prim_path,
    cage_polygons,
    cage_triangles,
    describe_time,
    is_mirror,
    world_points,
    world_transform,
)

__all__ = ["STAGE_KINDS", "cage_users", "check_cage", "named_cages"]

#: The problems of reading a cage off a stage (all errors), before its triangles are
#: checked: ``missing`` (no prim at the path), ``notAMesh``, ``invalidFaces`` (no faces, a
#: face of fewer than 3 vertices, or face counts that do not match the indices),
#: ``noPoints`` (none at the time) and ``untriangulable`` (a face of 4 or more vertices that
#: is not strictly convex, which a fan folds over itself).
STAGE_KINDS = ("missing", "notAMesh", "invalidFaces", "noPoints", "untriangulable")


def cage_users(stage: Usd.Stage) -> dict[Sdf.Path, list[Usd.Prim]]:
    """Every prim a ``somigliana:cage`` relationship (or a named binding's
    ``somigliana:<name>:cage``) targets, with the prims whose relationship does (a
    :class:`usd_somigliana.usd.schema.BindingView` for a named binding's).

    Every prim of the stage counts (instance proxies included), whether or not it has
    SomiglianaBindingAPI applied and whether or not its binding is complete; targets that
    are not existing prims are left out (the binding checks name them).

    Parameters
    ----------
    stage : Usd.Stage

    Returns
    -------
    dict of Sdf.Path to list of Usd.Prim
        The cages' paths in path order, each with the prims that name it, in path order.

    Raises
    ------
    ParameterError
        If ``stage`` is not a ``Usd.Stage``.
    """
    if not isinstance(stage, Usd.Stage):
        raise ParameterError("stage", f"must be a Usd.Stage; got {type(stage).__name__}")
    users: dict[Sdf.Path, list[Usd.Prim]] = {}
    for prim in Usd.PrimRange.Stage(stage, Usd.TraverseInstanceProxies()):
        for name in _cage_relationships(prim):
            rel = prim.GetRelationship(property_name(CAGE, name))
            user = binding_view(prim, name)
            for target in dict.fromkeys(rel.GetTargets()):
                if target.IsPrimPath() and stage.GetPrimAtPath(target):
                    users.setdefault(target, []).append(user)
    return {path: users[path] for path in sorted(users)}


def _cage_relationships(prim: Usd.Prim) -> list:
    """The bindings (None: the unnamed one, or a name) whose cage relationship the prim
    has, applied or not: ``somigliana:cage`` and every ``somigliana:<name>:cage``."""
    out = []
    for rel in prim.GetRelationships():
        parts = rel.GetName().split(":")
        if parts[0] != CAGE.split(":")[0] or parts[-1] != "cage" or len(parts) > 3:
            continue
        out.append(None if len(parts) == 2 else parts[1])
    return out


def named_cages(stage: Usd.Stage) -> list[Usd.Prim]:
    """Every prim a ``somigliana:cage`` relationship targets, once each, in path order.

    Bound or not: the prims of :func:`cage_users`, so that ``usdsomigliana check`` sees a
    cage before its first bind.

    Raises
    ------
    ParameterError
        If ``stage`` is not a ``Usd.Stage``.

    Examples
    --------
    >>> from pxr import Usd, UsdGeom
    >>> stage = Usd.Stage.CreateInMemory()
    >>> _ = UsdGeom.Mesh.Define(stage, "/Cage")
    >>> body = UsdGeom.Mesh.Define(stage, "/Body").GetPrim()
    >>> _ = body.CreateRelationship("somigliana:cage").SetTargets(["/Cage"])
    >>> [str(p.GetPath()) for p in named_cages(stage)]
    ['/Cage']
    """
    return [stage.GetPrimAtPath(path) for path in cage_users(stage)]


def check_cage(stage: Usd.Stage, cage_path, time=None) -> list[CageProblem]:
    """Every problem of a cage Mesh on a stage, as a bind at ``time`` would read it.

    Parameters
    ----------
    stage : Usd.Stage
    cage_path : str, Sdf.Path or Usd.Prim
        The cage prim.
    time : Usd.TimeCode or float, optional
        Where to read the cage; None (default) is the time a bind reads it at by default:
        the default time, or, when the cage's points are only time sampled, the stage's
        start time code or their first sample (:func:`usd_somigliana.usd.resolve_bind_time`).

    Returns
    -------
    list of CageProblem
        Empty for a cage that binds cleanly. First what stops reading it
        (:data:`STAGE_KINDS`); then, on its world-space triangles (faces reversed for a
        ``leftHanded`` cage or a mirroring transform, quads and convex n-gons split into
        fans), every kind :func:`usd_somigliana.geometry.cage_checks.cage_problems` finds. Every
        message names the prim, those of the triangles also the time
        (``"cage /World/Cage (in world space at the default time): cage is not closed:
        ..."``); their face indices are triangle indices.

    Raises
    ------
    ParameterError
        If ``stage`` is not a ``Usd.Stage``, ``cage_path`` not an absolute prim path, or
        ``time`` neither a ``Usd.TimeCode`` nor a finite number.

    Examples
    --------
    An open tetrahedron (one face missing):

    >>> from pxr import Usd, UsdGeom
    >>> stage = Usd.Stage.CreateInMemory()
    >>> cage = UsdGeom.Mesh.Define(stage, "/Cage")
    >>> _ = cage.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1)])
    >>> _ = cage.CreateFaceVertexCountsAttr([3, 3, 3])
    >>> _ = cage.CreateFaceVertexIndicesAttr([0, 2, 1, 0, 1, 3, 0, 3, 2])
    >>> [(p.kind, p.severity) for p in check_cage(stage, "/Cage")]
    [('notClosed', 'error')]
    """
    if not isinstance(stage, Usd.Stage):
        raise ParameterError("stage", f"must be a Usd.Stage; got {type(stage).__name__}")
    path = as_prim_path(cage_path, "cage_path")
    cage = stage.GetPrimAtPath(path)
    if not cage:
        return [_error("missing", f"cage {path} does not exist on the stage")]
    if not cage.IsA(UsdGeom.Mesh):
        return [_error("notAMesh", f"cage {path} is not a Mesh (type {cage.GetTypeName()!r})")]
    time, _ = resolve_bind_time(stage, cage, DEFAULT_TIME if time is None else time)
    problems = []
    try:
        faces = cage_triangles(cage, time, mirrored=is_mirror(world_transform(cage, time)))
    except ValueError as exc:
        faces = None
        problems.append(_error("invalidFaces", str(exc)))
    try:
        points = world_points(cage, time)
    except ValueError as exc:
        points = None
        problems.append(_error("noPoints", f"cage {exc}"))
    if faces is None or points is None:
        return problems
    refused = _untriangulable(cage, time, points)
    if refused is not None:
        problems.append(refused)
    where = f"cage {path} (in world space at {describe_time(time)})"
    return problems + [CageProblem(p.kind, p.severity, f"{where}: {p.message}")
                       for p in cage_problems(points, faces)]


def _error(kind: str, message: str) -> CageProblem:
    return CageProblem(kind=kind, severity="error", message=message)


def _untriangulable(cage: Usd.Prim, time, points: np.ndarray) -> CageProblem | None:
    """The faces of 4 or more vertices a fan cannot triangulate (bind refuses them)."""
    counts, indices = cage_polygons(cage, time)
    if not np.any(counts > 3) or indices.min() < 0 or indices.max() >= len(points):
        return None   # triangles only, or indices cage_problems reports
    refused, _ = polygon_shape_problems(counts, indices, points, tol.NONPLANAR_FACE)
    if not refused:
        return None
    k, why = refused[0]
    return _error("untriangulable", f"cage {cage.GetPath()} face {k} cannot be triangulated: "
                                    f"{why} ({len(refused)} such faces); split it into convex "
                                    f"faces")
