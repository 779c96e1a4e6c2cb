"""Authoring bindings: :func:`bind` computes cage coordinates and writes the schema's data.

:func:`bind` reads a cage Mesh and point-based prims at one time code, computes their cage
coordinates in world space (the kind's function from :mod:`usd_somigliana.kinds`) and
authors the complete binding into one layer: the schema, the relationship to the cage, the
rest data, the float32 coordinate arrays and every evaluation parameter, so that files
evaluate without the schema plugin (docs/schema.md).
"""

from __future__ import annotations

import ctypes
import os
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from time import perf_counter

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, Vt

from ..binding.extension import OUTSIDE_MODES
from ..compression import (
    HEADROOM,
    LAYOUTS,
    MIN_RATIO,
    NestedBinding,
    check_tolerance,
    compress,
    compress_nested,
    leaf_plan,
)
from ..coordinates import coordinate_chunks, prepare_points
from ..estimate import (
    STORE_BYTE_SECONDS,
    BindEstimate,
    check_free_memory,
    estimate_bind,
    free_memory,
)
from ..geometry.cage import thin_faces, validate_cage
from ..geometry.mesh import polygon_shape_problems
from ..kinds import kind
from ..parameters import BIND_OPTIONS
from ..util import tolerances as tol
from ..util.checks import ParameterError, check_choice, check_chunk_size
from ..util.memory import release_free_memory
from ..util.progress import check_progress, make_progress
from ..util.text import plural, ratio_text, seconds_text, size_text
from ._registration import SCHEMA_NAME, require_schema
from .read import stored_bytes
from .schema import (
    BIND_DATA,
    BIND_TIME,
    CAGE,
    CAGE_BIND_TRANSFORM,
    CAGE_FACE_COUNT,
    CAGE_REST_POINTS,
    CAGE_TOPOLOGY_HASH,
    COMPRESSED_ARRAYS,
    COMPRESSED_FORMAT,
    COORDINATES,
    DENSE_FORMAT,
    FACE_COORDINATES,
    FACE_COORDINATES_SHAPE,
    FORMAT_DATA,
    FORMAT_VERSION_ATTR,
    GEOM_BIND_TRANSFORM,
    NAMED_SCHEMA_NAME,
    NESTED_ATTRIBUTES,
    NESTED_FORMAT,
    OPTIONAL_BIND_DATA,
    PARAMETERS_BY_ATTRIBUTE,
    REST_POINTS,
    TOLERANCE,
    VERTEX_COORDINATES,
    VERTEX_COORDINATES_SHAPE,
    binding_view,
    check_binding_name,
    extension_values,
    property_name,
    value_type,
)
from .specs import set_value
from .stage_geometry import (
    DEFAULT_TIME,
    as_prim_path,
    as_time,
    cage_polygons,
    cage_triangles,
    describe_time,
    is_mirror,
    topology_hash,
    world_points,
    world_transform,
)
from .status import weight_values

__all__ = ["BindResult", "bind", "resolve_bind_time"]


@dataclass
class _Prepared:
    prim: Usd.Prim
    spec_path: Sdf.Path
    matrix: np.ndarray
    rest: np.ndarray
    binding: object
    arrays: dict          # the coordinate data as authored: attribute name -> Vt value
    authored: frozenset  # evaluation parameters that already have a value on the stage
    name: str | None = None   # the binding's name (None: the unnamed binding)


def bind(stage: Usd.Stage, cage_path, mesh_paths, *, time=DEFAULT_TIME,
         coordinates: str = "somigliana", layer: Sdf.Layer | None = None,
         poisson_ratio: float | None = None, bulge: float | None = None,
         blend: float | None = None, envelope: float | None = None,
         weight_primvar: str | None = None, mode: str | None = None,
         progress: bool | Callable[[int, int], None] | None = None,
         chunk_size: int | None = None, outside: str = "extend", rows_map=None,
         tolerance: float | None = None, min_ratio: float | None = MIN_RATIO,
         batches_map=None, force: bool = False,
         on_estimate: Callable[[BindEstimate], None] | None = None,
         name: str | None = None, layout: str = "auto", subtrees_map=None) -> dict:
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
        default time, or, when the cage's points are only time sampled, the stage's start
        time code or the cage's first sample: :func:`resolve_bind_time`); stored in
        ``somigliana:bindTime``.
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
    envelope : float in [0, 1], optional
        ``somigliana:envelope``, as ``poisson_ratio`` (fallback 1: fully deformed).
    weight_primvar : str, optional
        ``somigliana:weightPrimvar``: a float vertex primvar of every bound prim, values in
        [0, 1], that masks the deformation per point (named with or without ``primvars:``;
        checked on every prim at ``time``); "" authors none (the fallback).
    mode : {"replace", "additive"}, optional
        ``somigliana:mode``: the bake replaces the points (fallback), or adds the cage's
        displacement to the prim's own, possibly animated, points.
    progress : bool or callable(done, total), optional
        As in :func:`usd_somigliana.somigliana_coordinates`; a callable receives the points
        done and the total over all prims.
    chunk_size : int > 0, optional
        Points computed per chunk (bounds the working memory).
    outside : {"extend", "error"}, default "extend"
        Points outside, on, or in an overlap of the cage: bound with an anchor and an offset
        (as :func:`usd_somigliana.somigliana_coordinates`), stored in the
        ``somigliana:extended*`` attributes and counted in a note, or refused.
    rows_map : callable(jobs, widths), optional
        Computes the coordinate rows elsewhere (a cluster: see
        :func:`usd_somigliana.farm.bind_distributed`). ``jobs`` is a list, one per prim,
        of (kind name, (V, 3) rest cage points, (F, 3) triangles, (n, 3) points the kernels
        evaluate), ``widths`` the row width of each; it yields (job index, start, stop,
        (stop - start, width) float32 rows of :func:`usd_somigliana.coordinates.block_rows`)
        in any order until every row is given. Default: computed here, chunk by chunk.
        With ``tolerance``, for the prims stored dense.
    tolerance : float in [0, 0.1), optional
        Compress the coordinates within this fraction of the cage's largest extent
        (:func:`usd_somigliana.somigliana_coordinates`, ``tolerance=``): stored as
        ``somigliana:formatVersion`` 2 (docs/schema.md). None or 0 (default): dense and
        exact, formatVersion 1.
    min_ratio : float >= 1 or None, default 2
        With ``tolerance``: a prim whose compressed coordinates would not be at least this
        many times smaller than dense ones is stored dense (exact) instead (judged by the
        estimate, then on a few leaves first, so hopeless compressions stop early; the
        result's ``storage`` says which). With ``min_ratio`` at least the default, so is a
        prim whose compressed bind is estimated slower than the dense one (the default
        bind never takes longer than a dense one), unless the dense bind would not fit in
        the free memory (:data:`usd_somigliana.estimate.SLOW_COMPRESSION`). None
        compresses every prim.
    batches_map : callable(kind name, cage points, cage triangles, tolerance, dtype, jobs), optional
        With ``tolerance``: compresses every prim's leaves elsewhere (a cluster: see
        :func:`usd_somigliana.farm.bind_distributed`), given the rest cage's (V, 3) points
        and (F, 3) triangles; ``jobs`` and what it yields are those of ``map_batches`` in
        :func:`usd_somigliana.compression.compress`.
    force : bool, default False
        Bind even where the estimated peak memory exceeds the free memory. Before it
        computes anything, the bind estimates its time, peak memory and stored size from
        the points, the cage and the tolerance (:func:`usd_somigliana.estimate.estimate_bind`,
        summed over the prims; ``result.estimate``), and refuses to start where the peak
        would exceed the memory the system has free (``MemAvailable``).
    on_estimate : callable(BindEstimate), optional
        Called with the estimate once it is made and accepted, before anything is computed
        (the command line prints it with ``-v``).
    layout : {"auto", "nested"}, default "auto"
        With ``tolerance``: "auto" stores each prim as the estimate chooses: for
        Somigliana coordinates where the nested layout's estimated bind is near the dense
        one's (:data:`usd_somigliana.estimate.NESTED_SLACK`), its build first, racing the
        dense bind timed in the same run on a sample of the prim's points (its rows, arrays
        and file: :data:`DENSE_SAMPLE_SHARE`): not begun where its estimate is not inside
        that time, given up on its first leaves where they predict a longer bind, and the
        prim then stored dense; otherwise dense or in the flat
        blocks of formatVersion 2 (``min_ratio``; only these where a ``batches_map`` is
        given: the nested build's budget judges a build made here); "nested" in the nested
        layout of formatVersion 3 (somigliana coordinates; docs/theory.md section 9), built
        and checked a posteriori as :func:`usd_somigliana.compression.compress_nested` says,
        dense where the check fails after its refinements or where it is not ``min_ratio``
        times smaller than dense, its subtrees built by ``subtrees_map`` where given.
    subtrees_map : callable(jobs), optional
        With ``layout="nested"``: builds the nested layout's subtrees elsewhere (a cluster:
        see :func:`usd_somigliana.farm.bind_distributed`), ``jobs`` and what it yields those
        of ``map_subtrees`` in :func:`usd_somigliana.compression.compress_nested`; the same
        binding as built here.
    name : str, optional
        Add or replace the prims' binding of this name (``SomiglianaNamedBindingAPI:<name>``,
        its properties ``somigliana:<name>:*``: docs/schema.md), beside their other
        bindings; the deformation blends a prim's bindings by their weight primvars. An
        identifier that is not the first name of a somigliana: property (``cage``,
        ``compressed``, ...). Default: the unnamed SomiglianaBindingAPI binding, as a
        prim's only or first binding.

    Returns
    -------
    BindResult: dict of Sdf.Path to SomiglianaBinding, GreenBinding, MeanValueBinding or CompressedBinding
        The binding of every prim, in world space, in the order of ``mesh_paths``, with
        float32 coordinate arrays (or compressed factors): read-only views of the values
        written to the layer (the rows are computed chunk by chunk into the layer's arrays,
        and compressed leaves move into them one by one, so the binding is held once, not
        twice).

    Raises
    ------
    ValueError
        If an argument is out of range; the cage is missing, not a Mesh, not made of
        triangles, or not a closed outward 2-manifold in world space; a prim is missing,
        not point-based (CanApplyAPI fails), has no points, or has a point outside or on the
        cage (the core error, prefixed with the prim path); a stronger layer of the
        stage holds bind data that would hide the new binding; or, unless ``force``, the
        estimated peak memory exceeds the free memory (one line naming both and
        ``force=True``). Nothing is authored then.
    usd_somigliana.usd.SchemaRegistrationError
        If the schema could not be registered in this process.

    Notes
    -----
    Every value the evaluator needs is authored, including the evaluation parameters that
    still have their fallback, so that the file evaluates where the plugin is absent. The
    coordinates are stored as float32 in the layout of the numpy bindings: somigliana
    vertex (N, V, 10) and face (N, F, 7) fields, green (N, V, 1) phi and (N, F, 1) psi,
    meanValue (N, V, 1) and (N, F, 0) (formatVersion 1); compressed ones as the blocks'
    float32 factors and int32 tables of docs/schema.md (formatVersion 2).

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
        raise ParameterError("stage", f"must be a Usd.Stage; got {type(stage).__name__}")
    time = as_time(time)
    entry = kind(coordinates)
    name = check_binding_name(name)
    weight_primvar = (weight_primvar.removeprefix("primvars:")
                      if isinstance(weight_primvar, str) else weight_primvar)
    explicit = _explicit_options({"poisson_ratio": poisson_ratio, "bulge": bulge,
                                  "blend": blend, "envelope": envelope,
                                  "weight_primvar": weight_primvar, "mode": mode})
    check_chunk_size(chunk_size)
    check_choice(outside, "outside", OUTSIDE_MODES)
    tolerance = check_tolerance(tolerance)
    _check_layout(layout, entry)
    _check_min_ratio(min_ratio)
    check_progress(progress)
    layer, map_path = _target_layer(stage, layer)
    cage_path, paths = _prim_paths(cage_path, mesh_paths)

    cage = _read_cage(stage, cage_path, time)
    prims = _bound_prims(stage, paths, layer, name)
    matrices = [world_transform(prim, cage.time) for prim in prims]
    pts = [world_points(prim, cage.time) for prim in prims]
    if weight_primvar:
        for prim, x in zip(prims, pts):
            weight_values(prim, weight_primvar, len(x), cage.time)
    notes = list(cage.notes)
    if mode != "additive":
        notes += _animated_points_notes(prims)

    estimate = _estimate(entry, cage.rest, pts, tolerance, min_ratio)
    check_free_memory(estimate, force, f"binding {plural(len(prims), 'prim')} to {cage_path}")
    if on_estimate is not None:
        on_estimate(estimate)

    arrays, storage = _compute(entry, cage, prims, pts, estimate, chunk_size=chunk_size,
                               outside=outside, tolerance=tolerance, min_ratio=min_ratio,
                               progress=progress, rows_map=rows_map, batches_map=batches_map,
                               layout=layout, subtrees_map=subtrees_map)
    prepared = []
    for prim, matrix, x, item in zip(prims, matrices, pts, arrays):
        binding = item.binding()
        if binding.extension is not None:
            notes.append(_extension_note(prim, binding.extension, len(x), cage))
        prepared.append(_Prepared(prim=prim, spec_path=map_path(prim.GetPath()),
                                  matrix=matrix, rest=x, binding=binding,
                                  arrays=item.arrays(),
                                  authored=_authored_parameters(binding_view(prim, name)),
                                  name=name))
    _author_all(layer, prepared, entry, cage, map_path(cage_path), explicit)
    result = BindResult((item.prim.GetPath(), item.binding) for item in prepared)
    result.time = cage.time
    result.notes = notes
    result.storage = storage
    result.estimate = estimate
    return result


# --- the steps of a bind ------------------------------------------------------------------

@dataclass(frozen=True)
class _BindCage:
    """The cage of a bind as read at the bind time: its path, the time, its world transform,
    the validated world-space rest cage and the notes its reading made."""

    path: Sdf.Path
    time: Usd.TimeCode
    matrix: np.ndarray
    rest: object
    notes: tuple


def _explicit_options(given: dict) -> dict:
    """{attribute: USD value} of the bind options given (not None), each checked by its
    parameter table entry."""
    return {p.attribute: p.to_usd(p.check(given[p.name])) for p in BIND_OPTIONS
            if given[p.name] is not None}


def _check_layout(layout, entry) -> None:
    check_choice(layout, "layout", LAYOUTS)
    if layout == "nested" and entry.name != "somigliana":
        raise ParameterError("layout", f"'nested' stores somigliana coordinates only; got "
                                       f"coordinates {entry.name!r}")


def _check_min_ratio(min_ratio) -> None:
    if min_ratio is not None and (isinstance(min_ratio, bool)
                                  or not isinstance(min_ratio, (int, float, np.number))
                                  or not min_ratio >= 1.0 or not np.isfinite(min_ratio)):
        raise ParameterError("min_ratio", f"must be None or a number >= 1; got {min_ratio!r}")


def _target_layer(stage: Usd.Stage, layer):
    """(the layer to author, the map from stage paths to its spec paths)."""
    if layer is None:
        target = stage.GetEditTarget()
        return target.GetLayer(), target.MapToSpecPath
    if isinstance(layer, Sdf.Layer):
        return layer, lambda p: p
    raise ParameterError("layer", f"must be an Sdf.Layer or None; got {layer!r}")


def _prim_paths(cage_path, mesh_paths) -> tuple[Sdf.Path, list]:
    """The cage's path and the bound prims' paths: distinct, at least one, not the cage."""
    cage_path = as_prim_path(cage_path, "cage_path")
    if isinstance(mesh_paths, (str, Sdf.Path, Usd.Prim)):
        mesh_paths = [mesh_paths]
    paths = [as_prim_path(p, "mesh_paths") for p in mesh_paths]
    if not paths:
        raise ParameterError("mesh_paths", "is empty: give at least one prim to bind")
    seen = set()
    for p in paths:
        if p in seen:
            raise ParameterError("mesh_paths", f"lists {p} more than once")
        if p == cage_path:
            raise ParameterError("mesh_paths", f"lists the cage {p} itself")
        seen.add(p)
    return cage_path, paths


def _read_cage(stage: Usd.Stage, cage_path: Sdf.Path, time) -> _BindCage:
    """The cage's topology, world points and transform at the bind time, validated (closed,
    outward, faces thick enough for float32 points)."""
    cage = stage.GetPrimAtPath(cage_path)
    if not cage:
        raise ValueError(f"cage {cage_path} does not exist on the stage")
    if not cage.IsA(UsdGeom.Mesh):
        raise ValueError(f"cage {cage_path} is not a Mesh (type {cage.GetTypeName()!r})")
    time, time_note = resolve_bind_time(stage, cage, time)
    matrix = world_transform(cage, time)
    faces = cage_triangles(cage, time, mirrored=is_mirror(matrix))
    points = world_points(cage, time)
    notes = ([time_note] if time_note else []) + _polygon_notes(cage, time, points)
    try:
        rest = validate_cage(points, faces)
    except ValueError as exc:
        hint = (f"; 'usdsomigliana cage INPUT --repair {cage_path} -o OUTPUT' closes its "
                f"holes" if "not closed" in str(exc) else "")
        raise ValueError(f"cage {cage_path} (in world space at {describe_time(time)}): "
                         f"{exc}{hint}") from exc
    thin, heights = thin_faces(rest, tol.THIN_FACE)
    if thin.size:
        k = int(thin[0])
        raise ValueError(f"cage {cage_path} has {thin.size} faces too thin for float32 points "
                         f"(face {k} {faces[k].tolist()}: height {heights[0]:.3g}, "
                         f"{heights[0] / rest.size:.2g} of the cage size; the least "
                         f"accepted is {tol.THIN_FACE:g}); merge or move their vertices")
    return _BindCage(cage_path, time, matrix, rest, tuple(notes))


def _bound_prims(stage: Usd.Stage, paths: list, layer: Sdf.Layer, name=None) -> list:
    """The prims to bind: present, editable, able to take the schema, and not hidden by a
    stronger layer's bind data."""
    prims = []
    for p in paths:
        prim = stage.GetPrimAtPath(p)
        if not prim:
            raise ValueError(f"mesh {p} does not exist on the stage")
        if prim.IsInstanceProxy():
            raise ValueError(f"mesh {p} is an instance proxy and cannot be edited; bind the "
                             f"prim in its prototype or make the instance non-instanceable")
        can = (prim.CanApplyAPI(SCHEMA_NAME) if name is None
               else prim.CanApplyAPI(NAMED_SCHEMA_NAME, name))
        if not can:
            why = getattr(can, "whyNot", "") or (can[1] if isinstance(can, tuple) else "")
            schema = SCHEMA_NAME if name is None else f"{NAMED_SCHEMA_NAME}:{name}"
            raise ValueError(f"{schema} cannot be applied to {p} (type "
                             f"{prim.GetTypeName()!r}): {why}")
        prims.append(prim)
    _refuse_stronger_opinions(stage, prims, layer, name)
    return prims


def _compute(entry, cage: _BindCage, prims: list, pts: list, estimate, *, chunk_size,
             outside, tolerance, min_ratio, progress, rows_map, batches_map, layout,
             subtrees_map=None):
    """Compute (or compress) every prim's coordinates: ([_CoordinateArrays], {prim path:
    storage note}). Dense rows are computed here chunk by chunk, or by ``rows_map``."""
    arrays = []
    for prim, x in zip(prims, pts):
        try:
            arrays.append(_CoordinateArrays(entry, cage.rest, x, chunk_size, outside))
        except ValueError as exc:
            raise ValueError(f"{prim.GetPath()} (bound to cage {cage.path}): {exc}") from exc
    total = sum(len(x) for x in pts)
    storage, done = {}, 0
    for prim, item, part in zip(prims, arrays, estimate.parts):
        report = progress
        if callable(progress):
            def report(d, _t, _offset=done):
                progress(_offset + d, total)
        path, tried, slow = prim.GetPath(), "", False
        if tolerance is not None and layout == "auto" and part.nested:
            # the nested layout, where its estimate is near the dense bind's: its build
            # gives up on its first leaves where they predict a longer bind than the dense
            # one, timed here on a sample (not on a cluster: the budget judges a build
            # made here)
            if batches_map is None:
                tried = _try_nested(item, part, path, tolerance, min_ratio, report, chunk_size)
            # given up within the dense bind's time: flat blocks would be slower still
            slow = bool(tried) and part.nested_budget is not None
            part = part.fallback
        if item.compressed is not None:
            storage[path] = tried
        elif tried and slow:
            storage[path] = f"{tried}stored dense and exact (formatVersion {DENSE_FORMAT})"
        elif tolerance is not None and layout == "nested":
            storage[path] = item.compress_nested(path, tolerance, min_ratio, report,
                                                 subtrees_map=subtrees_map)
        elif tolerance is not None and not part.compressed:
            storage[path] = tried + item.dense_note(path, tolerance, part.reason)
        elif tolerance is not None:
            # estimated slower than dense within the estimate's error: timed on the first
            # leaves (here; a cluster's times are not this machine's)
            check = STORE_BYTE_SECONDS if part.speed_check and batches_map is None else None
            storage[path] = tried + item.compress(path, tolerance, min_ratio, report,
                                                  batches_map, check)
        if item.compressed is None and rows_map is None:
            item.compute(chunk_size, report)
        done += item.n
    dense = [item for item in arrays if item.compressed is None]
    if rows_map is not None and dense:
        _map_rows(rows_map, entry, cage.rest, dense, progress, sum(item.n for item in dense))
    return arrays, storage


def _try_nested(item, part, path, tolerance: float, min_ratio, report, chunk_size) -> str:
    """The default's nested try of one prim (``part`` its estimate): the dense bind timed on
    a sample (or, where no scratch file can be written, its estimate) is the budget; where
    the nested build's estimate is not :data:`HEADROOM` inside it, the build is not begun
    (the note says why), else it judges itself on its first leaves. The note where it gave
    up (ending ": "), or where it succeeded."""
    budget, name = part.nested_budget, "allowed (the dense bind's estimate)"
    if budget is None:                         # no dense bind could run: no race
        return item.compress_nested(path, tolerance, min_ratio, report, fallback=True)
    try:
        budget, sampled = item.timed_dense_seconds(chunk_size)
        name = f"a dense bind takes (timed on {sampled:,} of its points)"
    except (OSError, RuntimeError):            # no scratch file: the estimate
        pass
    if part.nested_seconds * HEADROOM > budget:
        return (f"{path}: in a nested layout its coordinates would take about "
                f"{seconds_text(part.nested_seconds)} to build (estimated), more than "
                f"{1 / HEADROOM:.0%} of the {seconds_text(budget)} {name} ({item.n} points): ")
    return item.compress_nested(path, tolerance, min_ratio, report, budget=budget,
                                budget_name=name, fallback=True)


def _extension_note(prim: Usd.Prim, extension, n_points: int, cage: _BindCage) -> str:
    e = extension.summary(cage.rest.size)
    return (f"{prim.GetPath()}: {extension.index.size} of {n_points} points are not "
            f"strictly inside cage {cage.path} ({e['outside']} outside, {e['onCage']} on it, "
            f"{e['overlap']} in an overlap; farthest {e['farthest']:.2g} of the cage size): "
            f"bound to anchors on their closest faces (--outside error refuses them)")


def _authored_parameters(prim: Usd.Prim) -> frozenset:
    """The evaluation parameters (unnamed attribute names) that already have a value on
    the stage for ``prim`` (or a binding view of it)."""
    return frozenset(name for name in PARAMETERS_BY_ATTRIBUTE
                     if prim.GetAttribute(name) and prim.GetAttribute(name).HasAuthoredValue())


def _author_all(layer: Sdf.Layer, prepared: list, entry, cage: _BindCage,
                cage_target: Sdf.Path, explicit: dict) -> None:
    """Author every prepared prim's binding into ``layer``, in one Sdf change block."""
    rest = cage.rest
    common = {
        COORDINATES: entry.name,
        BIND_TIME: cage.time.GetValue(),
        CAGE_REST_POINTS: Vt.Vec3fArray.FromNumpy(
            np.ascontiguousarray(rest.points, dtype=np.float32)),
        CAGE_FACE_COUNT: int(rest.n_faces),
        CAGE_TOPOLOGY_HASH: topology_hash(rest.faces),
        CAGE_BIND_TRANSFORM: Gf.Matrix4d(cage.matrix.tolist()),
    }
    # Sdf only from here on: the Usd API must not be called inside an Sdf.ChangeBlock.
    with Sdf.ChangeBlock():
        for item in prepared:
            _author(layer, item, cage_target, common, explicit)


def _estimate(entry, cage, points: list, tolerance, min_ratio) -> BindEstimate:
    """The estimate of binding each of ``points`` to ``cage`` (summed; one part per prim),
    from the leaf plans of the points where the bind may compress."""
    leaves = None
    if tolerance is not None:
        leaves = [leaf_plan(entry.name, cage, x) for x in points]
    return estimate_bind([len(x) for x in points], cage.n_vertices, cage.n_faces,
                         entry.name, tolerance, min_ratio=min_ratio, leaves=leaves,
                         free_bytes=free_memory() if tolerance is not None else None)


def _animated_points_notes(prims) -> list:
    """A note for every prim whose own points are time sampled: ``replace`` (the default
    mode) bakes the deformation of its rest points, so its animation would be lost."""
    notes = []
    for prim in prims:
        attr = UsdGeom.PointBased(prim).GetPointsAttr()
        count = attr.GetNumTimeSamples() if attr else 0
        if count > 1:
            notes.append(f"{prim.GetPath()}: its points are animated ({count} time samples); "
                         f"the bake replaces them with the deformation of its points at the "
                         f"bind time, and --mode additive (mode='additive') adds the cage's "
                         f"displacement to its own animation instead")
    return notes


def _polygon_notes(cage: Usd.Prim, time, points: np.ndarray) -> list:
    """Refuse cage polygons a fan cannot triangulate; notes for the non-planar ones."""
    counts, indices = cage_polygons(cage, time)
    if not np.any(counts > 3):
        return []
    refused, bent = polygon_shape_problems(counts, indices, points, tol.NONPLANAR_FACE)
    if refused:
        k, why = refused[0]
        raise ValueError(f"cage {cage.GetPath()} face {k} cannot be triangulated: {why} "
                         f"({len(refused)} such faces); split it into convex faces")
    n_poly = int(np.count_nonzero(counts > 3))
    notes = [(f"cage {cage.GetPath()} has {n_poly} faces of 4 or more vertices: triangulated "
              f"by fans from each face's first vertex (the same at every frame)")]
    if bent:
        k, deviation = max(bent, key=lambda item: item[1])
        notes.append(f"cage {cage.GetPath()} has {len(bent)} non-planar faces (face {k} "
                     f"strays {deviation:.0%} of its size from its plane): the fan's fold "
                     f"shapes the deformation there; split them as you want them bent")
    return notes


class BindResult(dict):
    """What :func:`bind` returns: a dict of prim path to binding, plus :attr:`time` (the
    time code bound at), :attr:`notes` (what the user should know, as ``str``), with
    ``tolerance``, :attr:`storage` (prim path -> how its coordinates were stored: compressed
    and how much smaller, or dense because compression would save too little or cost more
    time than it saves), and :attr:`estimate`, the
    :class:`usd_somigliana.estimate.BindEstimate` the bind made before it started
    (``estimate.describe()`` is one line)."""

    time: Usd.TimeCode
    notes: list
    storage: dict
    estimate: BindEstimate


def resolve_bind_time(stage: Usd.Stage, cage: Usd.Prim, time) -> tuple[Usd.TimeCode, str | None]:
    """The time code a bind reads the rest pose at, and a note when it is not the obvious one.

    The default time stays the default time when the cage's points have a default value.
    When they are only time sampled (every cage exported from a DCC), the bind happens at the
    stage's start time code if it has one, else at the cage's first sample, and the note says
    so. A time code outside the cage's samples binds to a held value (USD holds the first or
    last sample there): the note says that too.

    Returns
    -------
    time : Usd.TimeCode
    note : str or None
    """
    time = as_time(time)
    points = UsdGeom.Mesh(cage).GetPointsAttr()
    samples = points.GetTimeSamples()
    if not samples:
        return time, None
    path = cage.GetPath()
    if time.IsDefault():
        if points.Get(time) is not None:
            return time, None
        if stage.HasAuthoredTimeCodeRange():
            chosen, why = stage.GetStartTimeCode(), "the stage's start time code"
        else:
            chosen, why = samples[0], "the cage's first sample"
        note = (f"cage {path} has no points at the default time (only time samples, from "
                f"{samples[0]:g} to {samples[-1]:g}): bound at {describe_time(chosen)}, {why}; "
                f"give --time (time=) to bind at another frame")
        return Usd.TimeCode(chosen), note
    t = time.GetValue()
    if t < samples[0] or t > samples[-1]:
        held = samples[0] if t < samples[0] else samples[-1]
        return time, (f"{describe_time(time)} is outside the samples of cage {path}'s points "
                      f"({samples[0]:g} to {samples[-1]:g}): USD holds the sample at "
                      f"{held:g} there, so that is the rest pose bound")
    return time, None


def _writable(values: Vt.FloatArray) -> np.ndarray:
    """A writable float32 view of a Vt.FloatArray's own storage, which its buffer shows to
    numpy read only: for filling in place an array made here that nothing else holds yet
    (a copy through ``Vt.FloatArray.FromNumpy`` and a slice assignment per block took 2.5 s
    of the 9.4 s a 2.3 GB dense binding's arrays took to fill)."""
    view = np.asarray(values)
    if view.dtype != np.float32 or not view.flags.c_contiguous:
        raise TypeError(f"expected contiguous float32 storage; got {view.dtype}")
    if view.size == 0:
        return np.zeros(0, dtype=np.float32)
    address = view.__array_interface__["data"][0]
    return np.ctypeslib.as_array((ctypes.c_float * view.size).from_address(address))


#: The share of a prim's points on which a bind times the dense bind that the nested
#: layout's build races (:meth:`_CoordinateArrays.timed_dense_seconds`): rows, the layer's
#: arrays and a .usdc file. A real mesh in its cage subdivided to 113,546 points in 416 faces
#: took 1.7 s to compute its dense rows, 2.5-3.8 s to fill the layer's arrays (most of it
#: their first touch) and 8.2-8.4 s to save them, so the rows alone, or a fixed estimate,
#: said little of the bind; a 2% sample took about 2% of the bind.
DENSE_SAMPLE_SHARE = 0.02

#: Points the dense bind is timed on at least (or all of a smaller prim's).
DENSE_SAMPLE_POINTS = 256


class _CoordinateArrays:
    """The coordinate data of one prim as the layer stores them: dense float32 arrays filled
    block by block straight into the Vt arrays the layer stores (allocated on first use), or
    a compressed binding whose factors move into Vt arrays; the binding views them (read
    only), so it is held once, not as numpy arrays and their copy."""

    def __init__(self, entry, cage, points: np.ndarray, chunk_size, outside):
        nv, nf = entry.field_counts(3)
        self.entry, self.cage, self.points, self.outside = entry, cage, points, outside
        self.n, self.nv, self.nf = len(points), nv, nf
        self.vw, self.fw = nv * cage.n_vertices, nf * cage.n_faces
        self.prepared = prepare_points(cage.points, cage.faces, points,
                                       chunk_size=chunk_size, outside=outside)
        self.vertex = self.face = None
        self.compressed = None
        self._stored = None

    @property
    def width(self) -> int:
        return self.vw + self.fw

    def fill(self, a: int, b: int, rows: np.ndarray) -> None:
        """Store the rows of points a..b (float64 or float32, (b - a, width))."""
        if self.vertex is None:
            self.vertex = Vt.FloatArray(self.n * self.vw)
            self.face = Vt.FloatArray(self.n * self.fw)
        vw, fw = self.vw, self.fw
        _writable(self.vertex).reshape(self.n, vw)[a:b] = rows[:, :vw]
        if fw:
            _writable(self.face).reshape(self.n, fw)[a:b] = rows[:, vw:]

    def compute(self, chunk_size, progress) -> None:
        """Compute every row here, chunk by chunk."""
        for a, b, rows in coordinate_chunks(self.entry.rows, self.width, self.prepared,
                                            chunk_size=chunk_size, progress=progress,
                                            label=f"{self.entry.name} bind"):
            self.fill(a, b, rows)
        if self.vertex is None:     # no points
            self.fill(0, 0, np.zeros((0, self.width)))

    def timed_dense_seconds(self, chunk_size) -> tuple[float, int]:
        """The seconds a dense bind of this prim takes, timed in this run on an even sample
        of its points (:data:`DENSE_SAMPLE_SHARE`, at least :data:`DENSE_SAMPLE_POINTS`):
        their rows computed and filled as :meth:`compute` fills them, and saved to a scratch
        .usdc file (removed after), scaled to every point; and the sample's size. This
        prim's own arrays are left as they are. Raises OSError (or USD's RuntimeError)
        where the scratch file cannot be written."""
        n = self.n
        m = min(n, max(DENSE_SAMPLE_POINTS, int(DENSE_SAMPLE_SHARE * n)))
        pick = np.linspace(0, n - 1, m).round().astype(np.int64)
        sample = _CoordinateArrays(self.entry, self.cage, self.points[pick], chunk_size,
                                   self.outside)
        started = perf_counter()
        sample.compute(chunk_size, None)
        with tempfile.TemporaryDirectory(prefix="usdsomigliana-timing-") as folder:
            layer = Sdf.Layer.CreateNew(os.path.join(folder, "dense.usdc"))
            if layer is None:
                raise OSError(f"could not create a scratch layer in {folder}")
            spec = Sdf.CreatePrimInLayer(layer, "/Sample")
            for name, values in (("vertex", sample.vertex), ("face", sample.face)):
                Sdf.AttributeSpec(spec, name, Sdf.ValueTypeNames.FloatArray).default = values
            layer.Save()
            del layer
        return (perf_counter() - started) * n / max(1, m), m

    def dense_note(self, path, tolerance: float, reason: str) -> str:
        """The note of a prim the estimate stores dense: why (``reason``, a clause of
        :class:`usd_somigliana.estimate.BindEstimate`)."""
        return (f"{path}: compressed within {tolerance:g}, its coordinates {reason} "
                f"({self.n} points): stored dense and exact (formatVersion {DENSE_FORMAT})")

    def compress(self, path, tolerance: float, min_ratio, progress, batches_map,
                 speed_check=None) -> str:
        """Compress the rows (float32 blocks); the note that says how it went."""
        why: list = []
        self.compressed = compress(self.entry, self.prepared, tolerance, dtype=np.float32,
                                   progress=progress, min_ratio=min_ratio,
                                   speed_check=speed_check, why=why,
                                   label=f"{self.entry.name} compressed bind",
                                   map_batches=None if batches_map is None else
                                   lambda jobs: batches_map(self.entry.name, self.cage.points,
                                                            self.cage.faces, tolerance,
                                                            np.float32, jobs))
        if self.compressed is None:
            reason = why[0] if why else f"would not be {min_ratio:g}x smaller than dense"
            return (f"{path}: compressed within {tolerance:g}, its coordinates {reason} "
                    f"({self.n} points): stored dense and exact (formatVersion "
                    f"{DENSE_FORMAT})")
        stored, dense = stored_bytes(self.arrays(), COMPRESSED_FORMAT), self.dense_bytes
        return (f"{path}: coordinates compressed within {tolerance:g} of the cage's extent: "
                f"{size_text(stored)} instead of {size_text(dense)} dense "
                f"({ratio_text(dense, stored)}; formatVersion {COMPRESSED_FORMAT})")

    def compress_nested(self, path, tolerance: float, min_ratio, progress, *, budget=None,
                        budget_name: str = "allowed", fallback: bool = False,
                        subtrees_map=None) -> str:
        """Build and check the nested layout (float32 couplings and near blocks), in at most
        ``budget`` seconds where given; the note that says how. Where it gives up, the note
        says the prim is stored dense, or with ``fallback`` only why (ending ": "), to be
        followed by what is stored instead."""
        why: list = []
        self.compressed = compress_nested(self.entry, self.prepared, tolerance,
                                          dtype=np.float32, progress=progress, why=why,
                                          label=f"{self.entry.name} nested bind",
                                          budget=budget, budget_name=budget_name,
                                          map_subtrees=subtrees_map)
        if (self.compressed is not None and min_ratio is not None
                and self.compressed.ratio < min_ratio):
            self.compressed = None
            why.append(f"would not be {min_ratio:g}x smaller than dense")
        if self.compressed is None and fallback:
            return f"{path}: in a nested layout its coordinates {why[0]} ({self.n} points): "
        if self.compressed is None:
            return (f"{path}: compressed within {tolerance:g} in a nested layout, its "
                    f"coordinates {why[0]} ({self.n} points): stored dense and exact "
                    f"(formatVersion {DENSE_FORMAT})")
        stored, dense = stored_bytes(self.arrays(), NESTED_FORMAT), self.dense_bytes
        return (f"{path}: coordinates compressed within {tolerance:g} of the cage's extent "
                f"in a nested layout of depth {self.compressed.depth}: {size_text(stored)} "
                f"instead of {size_text(dense)} dense ({ratio_text(dense, stored)}; "
                f"formatVersion {NESTED_FORMAT})")

    @property
    def dense_bytes(self) -> int:
        """Bytes of the dense float32 coordinate arrays (what ``info`` calls dense)."""
        return 4 * self.n * (self.nv * self.cage.n_vertices + self.nf * self.cage.n_faces)

    def binding(self):
        if self.compressed is not None:
            self.arrays()       # the binding then views the layer's arrays
            return self.compressed
        binding = self.entry.binding.from_fields(
            self.cage, self.points, np.asarray(self.vertex).reshape(self.n, self.vw),
            np.asarray(self.face).reshape(self.n, self.fw), dtype=np.float32)
        binding.extension = self.prepared.extension
        return binding

    def arrays(self) -> dict:
        """The coordinate data to author, attribute name -> Vt value."""
        if self._stored is not None:
            return self._stored
        V, F = self.cage.n_vertices, self.cage.n_faces
        shapes = {VERTEX_COORDINATES_SHAPE: Vt.IntArray([self.n, V, self.nv]),
                  FACE_COORDINATES_SHAPE: Vt.IntArray([self.n, F, self.nf])}
        b = self.compressed
        if b is None:
            self._stored = {FORMAT_VERSION_ATTR: DENSE_FORMAT, VERTEX_COORDINATES: self.vertex,
                            FACE_COORDINATES: self.face, **shapes}
            return self._stored
        if isinstance(b, NestedBinding):
            self._stored = _nested_arrays(b, shapes)
            return self._stored
        stored = {FORMAT_VERSION_ATTR: COMPRESSED_FORMAT, VERTEX_COORDINATES: Vt.FloatArray(),
                  FACE_COORDINATES: Vt.FloatArray(), TOLERANCE: float(b.tolerance), **shapes}
        for name, values in b.layout_indices().items():
            stored[COMPRESSED_ARRAYS[name]] = Vt.IntArray.FromNumpy(values.astype(np.int32))
        sizes = b.factor_sizes()
        flats = []
        for pieces, size in ((b.leaf_u, sizes[0]), (b.block_vt, sizes[1])):
            flat, pos, released = Vt.FloatArray(size), 0, 0
            for i, piece in enumerate(pieces):
                flat[pos:pos + piece.size] = Vt.FloatArray.FromNumpy(piece.ravel())
                pos += piece.size
                released += piece.nbytes
                pieces[i] = None            # released: the binding is held once
                if released >= _TRIM_BYTES:
                    release_free_memory()
                    released = 0
            flats.append(flat)
        release_free_memory()
        stored[COMPRESSED_ARRAYS["leftFactors"]] = flats[0]
        stored[COMPRESSED_ARRAYS["rightFactors"]] = flats[1]
        b.adopt_factors(np.asarray(flats[0]), np.asarray(flats[1]))
        self._stored = stored
        return stored


def _nested_arrays(b: NestedBinding, shapes: dict) -> dict:
    """A nested binding's formatVersion 3 values (int32 tables, float32 couplings and near
    blocks, float64 interpolations); the binding then views the layer's factor arrays, each
    taken over as soon as it is copied (held once, but for the array being copied)."""
    import dataclasses

    stored = {FORMAT_VERSION_ATTR: NESTED_FORMAT, VERTEX_COORDINATES: Vt.FloatArray(),
              FACE_COORDINATES: Vt.FloatArray(), TOLERANCE: float(b.tolerance), **shapes}
    fields = {"interpolationFactors": "interpolation", "couplingFactors": "couplings",
              "nearFactors": "near"}
    for name, values in b.arrays().items():
        attr = NESTED_ATTRIBUTES[name]
        if name == "interpolationFactors":
            stored[attr] = Vt.DoubleArray.FromNumpy(np.ascontiguousarray(values, np.float64))
        elif name in fields:
            stored[attr] = Vt.FloatArray.FromNumpy(np.ascontiguousarray(values, np.float32))
        else:
            stored[attr] = Vt.IntArray.FromNumpy(values.astype(np.int32))
        if name in fields:
            del values
            b.layout = dataclasses.replace(b.layout, **{fields[name]: np.asarray(stored[attr])})
            release_free_memory()
    return stored


#: Bytes of released compressed leaves after which the freed heap is handed back (see
#: :func:`usd_somigliana.util.memory.release_free_memory`) while they move into the layer's
#: arrays: the many small leaf arrays otherwise stay in the process as free heap.
_TRIM_BYTES = 64 << 20


def _map_rows(rows_map, entry, cage, arrays: list, progress, total: int) -> None:
    """Fill every prim's arrays from ``rows_map`` (see :func:`bind`), checking that each row
    comes once with the right shape."""

    jobs = [(entry.name, cage.points, cage.faces, item.prepared.evaluated) for item in arrays]
    missing = [np.ones(item.n, dtype=bool) for item in arrays]
    reporter = make_progress(progress, total, f"{entry.name} bind")
    done = 0
    try:
        for j, a, b, rows in rows_map(jobs, [item.width for item in arrays]):
            item = arrays[j]
            if rows.shape != (b - a, item.width) or not missing[j][a:b].all():
                raise ValueError(f"rows_map gave rows {a}..{b} of job {j} with shape "
                                 f"{rows.shape}, or twice (expected ({b - a}, {item.width}))")
            item.fill(a, b, rows)
            missing[j][a:b] = False
            done += b - a
            reporter(done)
    finally:
        reporter.close()
    left = sum(int(m.sum()) for m in missing)
    if left:
        raise ValueError(f"rows_map ended with {left} rows not given")


def _apply_schema(prim_spec: Sdf.PrimSpec, token: str = SCHEMA_NAME) -> None:
    """Add ``token`` (the schema, or a named binding's ``SomiglianaNamedBindingAPI:<name>``)
    to the spec's apiSchemas: prepended for the schema, appended for a named binding, so
    that a prim's named bindings keep the order they were made in."""
    op = prim_spec.GetInfo("apiSchemas") if prim_spec.HasInfo("apiSchemas") else None
    if op is None:
        op = Sdf.TokenListOp()
    if op.isExplicit:
        if token not in op.explicitItems:
            op.explicitItems = list(op.explicitItems) + [token]
    else:
        if token in op.deletedItems:
            op.deletedItems = [x for x in op.deletedItems if x != token]
        if token not in op.prependedItems and token not in op.appendedItems:
            if token == SCHEMA_NAME:
                op.prependedItems = list(op.prependedItems) + [token]
            else:
                op.appendedItems = list(op.appendedItems) + [token]
    prim_spec.SetInfo("apiSchemas", op)


def _author(layer: Sdf.Layer, item: _Prepared, cage_target: Sdf.Path, common: dict,
            explicit: dict) -> None:
    """Author one prim's binding with the Sdf API (callers hold an Sdf.ChangeBlock)."""
    prim_spec = Sdf.CreatePrimInLayer(layer, item.spec_path)
    binding = item.name
    _apply_schema(prim_spec, SCHEMA_NAME if binding is None
                  else f"{NAMED_SCHEMA_NAME}:{binding}")

    def named(attribute):
        return property_name(attribute, binding)

    rel = prim_spec.relationships.get(named(CAGE))
    if rel is None:
        other = prim_spec.properties.get(named(CAGE))
        if other is not None:
            prim_spec.RemoveProperty(other)
        rel = Sdf.RelationshipSpec(prim_spec, named(CAGE), False)
    rel.targetPathList.ClearEdits()
    rel.targetPathList.explicitItems = [cage_target]

    values = dict(common)
    values[GEOM_BIND_TRANSFORM] = Gf.Matrix4d(item.matrix.tolist())
    values[REST_POINTS] = Vt.Vec3fArray.FromNumpy(
        np.ascontiguousarray(item.rest, dtype=np.float32))
    values.update(item.arrays)
    for name, type_name in BIND_DATA.items():
        set_value(prim_spec, named(name), type_name, True, values[name])
    written = FORMAT_DATA.get(values[FORMAT_VERSION_ATTR], {})
    for name, type_name in {k: v for data in FORMAT_DATA.values() for k, v in data.items()}.items():
        if name in written:
            set_value(prim_spec, named(name), type_name, True, values[name])
        elif named(name) in prim_spec.properties:      # an earlier compressed binding's
            prim_spec.RemoveProperty(prim_spec.properties[named(name)])
    for name, value in extension_values(item.binding.extension).items():
        set_value(prim_spec, named(name), OPTIONAL_BIND_DATA[name], True, value)

    for name, entry in PARAMETERS_BY_ATTRIBUTE.items():
        if name in explicit:
            value = explicit[name]
        elif name in item.authored:
            continue  # keep the artist's (possibly animated) value
        else:
            value = entry.usd_fallback
        set_value(prim_spec, named(name), value_type(entry), entry.uniform, value)


def _refuse_stronger_opinions(stage: Usd.Stage, prims, layer: Sdf.Layer, name=None) -> None:
    """Refuse to write bind data that a stronger layer of the stage would hide."""
    stack = list(stage.GetLayerStack(includeSessionLayers=True))
    if layer not in stack:
        return
    ours = stack.index(layer)
    for prim in prims:
        for attribute in (VERTEX_COORDINATES, REST_POINTS, CAGE_REST_POINTS):
            attr = prim.GetAttribute(property_name(attribute, name))
            if not attr:
                continue
            for spec in attr.GetPropertyStack(Usd.TimeCode.Default()):
                if spec.layer in stack and stack.index(spec.layer) < ours:
                    raise ValueError(
                        f"{attr.GetPath()} has an opinion in the stronger layer "
                        f"{spec.layer.identifier}, which would hide the new binding "
                        f"authored in {layer.identifier}; bind into that layer or remove "
                        f"the old binding from it")
