"""UsdValidation validators for SomiglianaBindingAPI bindings (what ``usdsomigliana check`` runs).

The usd-core wheel has no ``usdchecker``, but it has ``pxr.UsdValidation``: this module
registers Python prim validators with its registry, so that any tool that builds a
``UsdValidation.ValidationContext`` from them (or from their keyword ``usdSomigliana``) checks
bindings the way ``usdchecker`` checks core schemas:

``usdSomigliana:CageValidator`` (a stage validator)
    Every prim that a ``somigliana:cage`` relationship names (:func:`named_cages`, bound or
    not), checked as a bind reads it (:func:`check_cage`): one error or warning per kind of
    problem, sited on the cage and named ``Cage`` + the capitalised kind
    (``CageNotClosed``, ``CageNonManifoldEdge``, ``CageBowtieVertex``,
    ``CageInconsistentOrientation``, ``CageInward``, ``CageDegenerateFace``,
    ``CageUnusedVertex``, ``CageRepeatedVertex``, ``CageIndexOutOfRange``,
    ``CageNonFinitePoints``, ``CageThinFaces``, ``CageNotAMesh``, ``CageInvalidFaces``,
    ``CageNoPoints``, ``CageUntriangulable``; warnings ``CageSelfIntersection``,
    ``CageNestedComponent``, ``CageInwardComponent``), the message naming the cage, the
    time and the first face, edge or vertex. A cage is read at the bind time of every bound
    prim that names it, and at the time a bind would read it when an unbound prim (or one
    without a bind time) names it. This validator owns the cage's geometry: the
    BindingValidator leaves its ``CageNotClosedTriangleMesh`` and ``CageThinFaces`` to it
    when the cage still has the stored rest points at bind time; a bound prim's
    ``CageNotClosedTriangleMesh`` for a cage that is not a Mesh or has unreadable faces, and
    its ``PointCountChanged`` for a cage without points, stay with the BindingValidator
    (sited on the bound prim), and this validator does not repeat them.
``usdSomigliana:BindingValidator`` (errors)
    Everything :func:`usd_somigliana.usd.binding_status` finds on a bound prim, one error each,
    named by the kind of the checker that found it (:data:`usd_somigliana.usd.status.CHECKERS`:
    ``BindDataMissing``, ``ArrayShape``, ``CompressedStructure``, ``CageMissing``,
    ``CageNotClosedTriangleMesh``,
    ``CageThinFaces``, ``CageTopologyChanged``, ``PointCountChanged``, ``NonFiniteCoordinates``,
    ``ParameterOutOfRange``; ``InvalidBinding``
    for a prim that is not a readable binding), except the cage geometry the CageValidator
    reports (above).
``usdSomigliana:CageAnimationValidator`` (time dependent)
    Errors ``PointCountChanged`` and ``NonFinitePoints`` for a cage time sample (in the
    validated time range) whose point count differs from the binding's or that holds NaN or
    infinity; a warning ``CageTopologyAnimated`` when the cage's faceVertexCounts or
    faceVertexIndices are time sampled (a binding assumes one topology).
``usdSomigliana:RestPoseValidator`` (warnings)
    ``RestPointsEdited`` / ``CageRestPointsEdited``: the bound prim or the cage no longer has,
    at bind time, the points stored in the binding. The deformation uses the stored rest
    points, so an edit made after the bind is silently ignored until the prim is rebound.
``usdSomigliana:CageFitValidator`` (warnings)
    ``PointsOutsideCage``: points were bound outside the cage farther than
    ``tolerances.OUTSIDE_WARN`` of its size, or in an overlap of it (a cage that intersects
    itself is the CageValidator's ``CageSelfIntersection`` or ``CageNestedComponent``).
``usdSomigliana:SchemaNotAppliedValidator`` (warnings)
    ``SchemaNotApplied``: a prim has ``somigliana:*`` properties but not the API schema (an
    ``apiSchemas`` edit lost in composition, for instance), so nothing evaluates it.
``usdSomigliana:BakeValidator``
    For the bakes in the stage's layer stack (deform outputs and stitched farm bakes, which
    record the binding fingerprint of every prim they bake): a warning ``BakeStale`` when a
    bake, or a chunk of a stitched one, was computed from another binding than the one the
    stage holds now (the prim was rebound since); an error ``ChunkMissing`` when a stitched
    bake names a chunk layer that does not exist.

Registration happens on import and is idempotent; :func:`validate` runs all seven on a stage.
"""

from __future__ import annotations

import os

import numpy as np
from pxr import Gf, Usd, UsdGeom, UsdValidation

from ..util import tolerances as tol
from ..util.text import plural
from .cage_check import cage_users, check_cage
from .evaluate import prim_fingerprint
from .files import CHUNK_DATA, recorded_chunk_data
from .read import extended_summary, read_binding_info
from .schema import (
    BIND_TIME,
    CAGE_REST_POINTS,
    REST_POINTS,
    SCHEMA_NAME,
    WEIGHT_PRIMVAR,
    binding_names,
    binding_view,
    has_binding,
    is_bound,
)
from .stage_geometry import cage_triangles, describe_time, is_mirror, world_points, world_transform
from .status import binding_status, cage_target, weight_values

__all__ = [
    "KEYWORD",
    "VALIDATOR_NAMES",
    "register_validators",
    "validate",
    "validators",
]

#: Keyword shared by every validator of this module (``ValidationRegistry`` metadata).
KEYWORD = "usdSomigliana"

_CAGE = f"{KEYWORD}:CageValidator"
_BINDING = f"{KEYWORD}:BindingValidator"
_CAGE_ANIMATION = f"{KEYWORD}:CageAnimationValidator"
_REST_POSE = f"{KEYWORD}:RestPoseValidator"
_NOT_APPLIED = f"{KEYWORD}:SchemaNotAppliedValidator"
_CAGE_FIT = f"{KEYWORD}:CageFitValidator"
_BAKE = f"{KEYWORD}:BakeValidator"
_BLEND = f"{KEYWORD}:BlendValidator"

#: The registered validator names, in the order :func:`validate` runs them.
VALIDATOR_NAMES = (_CAGE, _BINDING, _CAGE_ANIMATION, _REST_POSE, _NOT_APPLIED, _CAGE_FIT,
                   _BAKE, _BLEND)

_ERROR = UsdValidation.ValidationErrorType.Error
_WARN = UsdValidation.ValidationErrorType.Warn

#: The binding checkers whose problems are the cage's geometry, which the CageValidator
#: reports on the cage instead.
_CAGE_GEOMETRY = ("CageNotClosedTriangleMesh", "CageThinFaces")

#: What the BindingValidator says of a bound prim's cage that cannot be read (as
#: ``CageNotClosedTriangleMesh`` or ``PointCountChanged``): the CageValidator leaves these
#: to it for a cage that a bound prim names.
_READ_BY_BINDING = ("notAMesh", "invalidFaces", "noPoints")


def _error(name: str, kind, prim: Usd.Prim, message: str):
    site = UsdValidation.ValidationErrorSite(prim.GetStage(), prim.GetPath())
    return UsdValidation.ValidationError(name, kind, [site], message)


def _cage_of(prim: Usd.Prim) -> Usd.Prim | None:
    """The bound prim's cage when it is a Mesh (else the BindingValidator reports it)."""
    cage, _ = cage_target(prim)
    return cage if cage is not None and cage.IsA(UsdGeom.Mesh) else None


def _bind_time(prim: Usd.Prim) -> Usd.TimeCode | None:
    """A bound prim's stored bind time (NaN is the default time), or None."""
    attr = prim.GetAttribute(BIND_TIME) if is_bound(prim) else None
    value = attr.Get() if attr else None
    return None if value is None else Usd.TimeCode(value)


def _rest_drift(prim: Usd.Prim, source: Usd.Prim, attr_name: str,
                time: Usd.TimeCode) -> tuple[float, float] | None:
    """How far ``source``'s world points at ``time`` are from the points ``prim`` stores in
    ``attr_name`` (largest distance and the scale it is judged by), or None when there is
    nothing to compare (no points, no stored points, other counts)."""
    attr = prim.GetAttribute(attr_name)
    stored = attr.Get() if attr else None
    try:
        current = world_points(source, time)
    except ValueError:
        return None   # the BindingValidator reports missing points
    if stored is None or len(stored) != len(current):
        return None   # ditto for changed counts
    return _drift(stored, current)


# --- the validators' tasks ---------------------------------------------------------------

def _check_cages(stage: Usd.Stage, _time_range=None):
    errors = []
    for path, users in cage_users(stage).items():
        cage = stage.GetPrimAtPath(path)
        times = {_bind_time(user) for user in users}
        bind_times = sorted(times - {None})
        seen = set()
        # bind times first; None (a user without one) reads where a bind would, which is
        # often one of them: the same message is reported once
        for time in bind_times + ([None] if None in times else []):
            for problem in check_cage(stage, path, time):
                if (bind_times and problem.kind in _READ_BY_BINDING) or problem.message in seen:
                    continue   # the BindingValidator says it on the bound prim, or said above
                seen.add(problem.message)
                kind = _ERROR if problem.severity == "error" else _WARN
                name = "Cage" + problem.kind[0].upper() + problem.kind[1:]
                errors.append(_error(name, kind, cage, problem.message))
    return errors


def _geometry_checked_on_cage(prim: Usd.Prim) -> bool:
    """True when the CageValidator checks the geometry the binding's cage checkers do: the
    cage is a Mesh whose faces read at bind time and whose world points there are the
    stored rest points."""
    cage = _cage_of(prim)
    time = _bind_time(prim)
    if cage is None or time is None:
        return False
    try:
        cage_triangles(cage, time, mirrored=is_mirror(world_transform(cage, time)))
    except ValueError:
        return False
    drift = _rest_drift(prim, cage, CAGE_REST_POINTS, time)
    return drift is not None and drift[0] <= tol.REST_POSE_EDITED * drift[1]


def _check_binding(prim: Usd.Prim, _time_range=None):
    if not is_bound(prim):
        return []
    problems = binding_status(prim)
    if any(p.kind in _CAGE_GEOMETRY for p in problems) and _geometry_checked_on_cage(prim):
        problems = [p for p in problems if p.kind not in _CAGE_GEOMETRY]
    return [_error(p.kind, _ERROR, prim, p) for p in problems]


def _sample_times(attr: Usd.Attribute, time_range) -> list[float]:
    interval = time_range.GetInterval() if time_range is not None else Gf.Interval.GetFullInterval()
    return list(attr.GetTimeSamplesInInterval(interval))


def _check_cage_animation(prim: Usd.Prim, time_range=None):
    if not is_bound(prim):
        return []
    cage = _cage_of(prim)
    stored = prim.GetAttribute(CAGE_REST_POINTS)
    stored = stored.Get() if stored else None
    if cage is None or stored is None:
        return []  # the BindingValidator reports it
    errors = []
    mesh = UsdGeom.Mesh(cage)
    points = mesh.GetPointsAttr()
    count_errors = []
    bad_values = []
    times = _sample_times(points, time_range)
    for t in times:
        value = points.Get(t)
        n = 0 if value is None else len(value)
        if n != len(stored):
            count_errors.append((t, n))
        elif not np.all(np.isfinite(np.asarray(value))):
            bad_values.append(t)
    if count_errors:
        t, n = count_errors[0]
        errors.append(_error(
            "PointCountChanged", _ERROR, prim,
            f"cage {cage.GetPath()} has {n} points at time {t:g}, the binding "
            f"{len(stored)} ({len(count_errors)} of {plural(len(times), 'time sample')} "
            f"differ); the deformation fails at those frames"))
    if bad_values:
        errors.append(_error(
            "NonFinitePoints", _ERROR, prim,
            f"cage {cage.GetPath()} has NaN or infinite points at time {bad_values[0]:g} "
            f"({len(bad_values)} of {plural(len(times), 'time sample')})"))
    animated = [a.GetName() for a in (mesh.GetFaceVertexCountsAttr(),
                                      mesh.GetFaceVertexIndicesAttr())
                if a.GetNumTimeSamples() > 0]
    if animated:
        errors.append(_error(
            "CageTopologyAnimated", _WARN, prim,
            f"cage {cage.GetPath()} has time samples on {' and '.join(animated)}: the binding "
            f"of {prim.GetPath()} holds one topology, read at bind time; frames with another "
            f"topology fail"))
    return errors


def _drift(stored, current: np.ndarray) -> tuple[float, float]:
    """Largest distance between stored and current points, and the scale it is judged by."""
    stored = np.asarray(stored, dtype=np.float64).reshape(-1, 3)
    scale = max(float(np.linalg.norm(stored.max(0) - stored.min(0))),
                float(np.abs(stored).max()), np.finfo(np.float32).tiny)
    return float(np.abs(current - stored).max()), scale


def _check_rest_pose(prim: Usd.Prim, _time_range=None):
    time = _bind_time(prim)
    if time is None:
        return []
    errors = []
    checks = [("RestPointsEdited", prim, REST_POINTS, f"{prim.GetPath()}")]
    cage = _cage_of(prim)
    if cage is not None:
        checks.append(("CageRestPointsEdited", cage, CAGE_REST_POINTS,
                       f"cage {cage.GetPath()}"))
    for name, source, attr_name, what in checks:
        measured = _rest_drift(prim, source, attr_name, time)
        if measured is None:
            continue
        drift, scale = measured
        if drift > tol.REST_POSE_EDITED * scale:
            when = describe_time(time)
            errors.append(_error(
                name, _WARN, prim,
                f"{what} points at bind time ({when}) moved by up to {drift:.3g} from "
                f"{prim.GetPath().AppendProperty(attr_name)} since the bind; the deformation "
                f"ignores the edit until {prim.GetPath()} is rebound"))
    return errors


def _check_schema_applied(prim: Usd.Prim, _time_range=None):
    if has_binding(prim):
        return []
    names = [n for n in prim.GetPropertyNames() if n.startswith("somigliana:")]
    if not names:
        return []
    return [_error("SchemaNotApplied", _WARN, prim,
                   f"{prim.GetPath()} has {plural(len(names), 'somigliana:* property')} "
                   f"({', '.join(names[:3])}) but not {SCHEMA_NAME} in its apiSchemas; it is not "
                   f"evaluated")]


def _check_cage_fit(prim: Usd.Prim, _time_range=None):
    if not is_bound(prim):
        return []
    errors = []
    summary = extended_summary(prim)
    if summary and (summary["farthest"] > tol.OUTSIDE_WARN or summary["overlap"]):
        errors.append(_error(
            "PointsOutsideCage", _WARN, prim,
            f"{prim.GetPath()} has points bound outside the cage ({summary['outside']} outside, "
            f"{summary['onCage']} on it, {summary['overlap']} in an overlap; farthest "
            f"{summary['farthest']:.2g} of the cage size, the warning starts at "
            f"{tol.OUTSIDE_WARN:g}): they follow their closest face; enlarge the cage to "
            f"enclose them"))
    return errors


def _check_bake(prim: Usd.Prim, _time_range=None):
    if not has_binding(prim):
        return []
    try:
        current = prim_fingerprint(prim)
    except ValueError:
        return []  # an unreadable binding: the BindingValidator reports it
    path = str(prim.GetPath())
    errors = []
    for layer in prim.GetStage().GetLayerStack(includeSessionLayers=False):
        data = layer.customLayerData.get(CHUNK_DATA) or {}
        baked = dict(data.get("bindings") or {})
        if path not in baked:
            continue
        name = layer.realPath or layer.identifier
        if baked[path] != current:
            errors.append(_error(
                "BakeStale", _WARN, prim,
                f"the points of {path} baked in {name} were computed from another binding "
                f"than the one the stage holds now (it was rebound since): bake it again"))
            continue
        folder = os.path.dirname(layer.realPath) if layer.realPath else None
        for chunk in list(data.get("chunks") or []) if folder else []:
            file = os.path.normpath(os.path.join(folder, chunk))
            recorded = _chunk_binding(file, path)
            if recorded is None:
                errors.append(_error(
                    "ChunkMissing", _ERROR, prim,
                    f"the stitched bake {name} reads chunk {file}, which does not exist (or "
                    f"is not a chunk): bake its frames again and stitch"))
            elif recorded != current:
                errors.append(_error(
                    "BakeStale", _WARN, prim,
                    f"chunk {file} of the stitched bake {name} was computed from another "
                    f"binding of {path} than the one the stage holds now: bake it again"))
    return errors


def _check_blend(prim: Usd.Prim, _time_range=None):
    """A prim with several bindings: warn where their weights add up to zero (those points
    keep their input points)."""
    names = binding_names(prim)
    if len(names) < 2:
        return []
    total, n = None, None
    for name in names:
        try:
            info = read_binding_info(prim, name)
        except ValueError:
            return []       # the BindingValidator reports it
        n = len(info.rest_points)
        view = binding_view(prim, name)
        attr = view.GetAttribute(WEIGHT_PRIMVAR)
        primvar = str(attr.Get() or "") if attr else ""
        try:
            w = (weight_values(view, primvar, n, info.bind_time) if primvar
                 else np.ones(n))
        except ValueError:
            return []       # out of range or missing: the BindingValidator reports it
        if len(w) != n or (total is not None and len(total) != n):
            return []
        total = w if total is None else total + w
    zero = np.flatnonzero(total <= 0.0)
    if not zero.size:
        return []
    labels = ", ".join("(unnamed)" if name is None else name for name in names)
    return [_error("BlendWeightsZero", _WARN, prim,
                   f"{prim.GetPath()}: the weights of its bindings ({labels}) add up to zero "
                   f"on {plural(int(zero.size), 'point')} at bind time (first: point "
                   f"{int(zero[0])}); no binding moves those points, which keep their input "
                   f"points")]


def _each_binding(check):
    """A prim validator running ``check`` on each binding of the prim (a binding view for a
    named one; messages about a named binding say its name)."""
    def run(prim: Usd.Prim, time_range=None):
        errors = []
        for name in binding_names(prim):
            errors += check(binding_view(prim, name), time_range)
        return errors
    run.__name__ = check.__name__
    run.__doc__ = check.__doc__
    return run


def _chunk_binding(path: str, prim_path: str) -> str | None:
    """The binding fingerprint a chunk layer records for a prim, or None (no such chunk)."""
    return dict(recorded_chunk_data(path).get("bindings") or {}).get(prim_path)


_DOCS = {
    _CAGE: ("Named cages (targets of somigliana:cage, bound or not), as a bind reads them: a "
            "Mesh with faces and points, closed, manifold at every edge and vertex, "
            "consistently outward, faces of nonzero area thick enough for float32, no unused "
            "vertices; warnings for faces that cross and components nested or inward."),
    _BINDING: ("Bound prims: the SomiglianaBindingAPI bind data is complete, its cage exists "
               "and is a Mesh whose topology and point count, and the prim's point count, "
               "match the binding (its geometry is the CageValidator's); shapes and "
               "parameters are valid."),
    _CAGE_ANIMATION: ("Bound prims: every cage time sample has the binding's point count and "
                      "finite points; the cage topology is not time sampled."),
    _REST_POSE: ("Bound prims: the prim and its cage still have, at bind time, the rest "
                 "points stored in the binding (else an edit is ignored until a rebind)."),
    _NOT_APPLIED: "Prims with somigliana:* properties have SomiglianaBindingAPI applied.",
    _CAGE_FIT: ("Bound prims: no point was bound farther outside the cage than OUTSIDE_WARN of "
                "its size or in an overlap."),
    _BAKE: ("Bound prims: the bakes in the layer stack (and the chunks of stitched ones) "
            "were computed from the binding the stage holds, and every chunk exists."),
    _BLEND: ("Prims with several bindings: their weights do not add up to zero on any point "
             "at bind time (such points keep their input points)."),
}

#: The stage validators (the others are prim validators).
_STAGE_TASKS = (_CAGE,)

#: name -> (task, time dependent?)
_TASKS = {
    _CAGE: (_check_cages, False),
    _BINDING: (_each_binding(_check_binding), False),
    _CAGE_ANIMATION: (_each_binding(_check_cage_animation), True),
    _REST_POSE: (_each_binding(_check_rest_pose), False),
    _NOT_APPLIED: (_check_schema_applied, False),
    _CAGE_FIT: (_each_binding(_check_cage_fit), False),
    _BAKE: (_check_bake, False),
    _BLEND: (_check_blend, False),
}


def register_validators() -> None:
    """Register this module's validators with ``UsdValidation.ValidationRegistry()``.

    Idempotent (already registered names are skipped); called when the module is imported.
    """
    registry = UsdValidation.ValidationRegistry()
    for name, (task, time_dependent) in _TASKS.items():
        if registry.HasValidator(name):
            continue
        metadata = UsdValidation.ValidatorMetadata(
            name=name, doc=_DOCS[name], keywords=[KEYWORD], isTimeDependent=time_dependent)
        if name in _STAGE_TASKS:
            registry.RegisterStageValidator(metadata, task)
        else:
            registry.RegisterPrimValidator(metadata, task)


def validators() -> list:
    """The registered ``UsdValidation.Validator`` objects, in :data:`VALIDATOR_NAMES` order."""
    register_validators()
    registry = UsdValidation.ValidationRegistry()
    return [registry.GetOrLoadValidatorByName(name) for name in VALIDATOR_NAMES]


def validate(stage: Usd.Stage, *, extra_validators=()) -> list:
    """Run the binding validators (and optionally others) on every prim of a stage.

    Parameters
    ----------
    stage : Usd.Stage
        The composed stage to check.
    extra_validators : iterable of UsdValidation.Validator, optional
        Further validators to run in the same context (for example every validator of the
        registry, as ``usdchecker`` does).

    Returns
    -------
    list of UsdValidation.ValidationError
        Sorted by site path, then validator and error name (validators run in parallel, so
        USD returns them in no fixed order). Time-dependent validators see every time sample.

    Raises
    ------
    ValueError
        If ``stage`` is not a ``Usd.Stage``.

    Examples
    --------
    >>> from pxr import Usd
    >>> validate(Usd.Stage.CreateInMemory())
    []
    """
    if not isinstance(stage, Usd.Stage):
        raise ValueError(f"stage must be a Usd.Stage; got {type(stage).__name__}")  # noqa: TRY004
    chosen = validators()
    names = set(VALIDATOR_NAMES)
    chosen += [v for v in extra_validators if v.GetMetadata().name not in names]
    errors = list(UsdValidation.ValidationContext(chosen).Validate(stage))

    def key(error):
        sites = error.GetSites()
        path = str(sites[0].GetPrim().GetPath()) if sites and sites[0].GetPrim() else ""
        return path, error.GetIdentifier(), error.GetMessage()

    return sorted(errors, key=key)


register_validators()
