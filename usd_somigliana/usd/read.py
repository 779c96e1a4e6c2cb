"""Reading bindings: the numpy binding, the rest of the bind data, the evaluation parameters.

:func:`read_binding` rebuilds the numpy binding (float64 or float32) of a bound prim and a
:class:`BindingInfo` with the rest of the bind data, after the structural checks of
:mod:`usd_somigliana.usd.status`; :func:`read_parameters` reads the (animatable) evaluation
parameters at a time code, with the schema fallbacks where nothing is authored, also without
the schema plugin; :func:`binding_summary` describes a binding for ``usdsomigliana info``,
broken or not; :func:`bound_prims` finds the bound prims of a stage.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, make_dataclass

import numpy as np
from pxr import Sdf, Usd

from ..binding.extension import ON_CAGE, OUTSIDE, OVERLAP, Extension
from ..compression import CompressedBinding, NestedBinding
from ..kinds import kind
from ..parameters import PARAMETERS
from ..util.checks import ParameterError, check_dtype
from .schema import (
    BIND_TIME,
    CAGE,
    CAGE_BIND_TRANSFORM,
    CAGE_FACE_COUNT,
    CAGE_REST_POINTS,
    CAGE_TOPOLOGY_HASH,
    COMPRESSED_FORMAT,
    COORDINATE_KINDS,
    COORDINATES,
    EXTENDED_CATEGORIES,
    EXTENDED_DISTANCES,
    EXTENDED_FACES,
    EXTENDED_OFFSETS,
    EXTENDED_POINTS,
    FACE_COORDINATES,
    FACE_COORDINATES_SHAPE,
    FORMAT_ARRAYS,
    FORMAT_VERSION_ATTR,
    GEOM_BIND_TRANSFORM,
    NESTED_ATTRIBUTES,
    NESTED_FORMAT,
    REST_POINTS,
    TOLERANCE,
    VERTEX_COORDINATES,
    VERTEX_COORDINATES_SHAPE,
    WEIGHT_PRIMVAR,
    BindingView,
    binding_label,
    binding_names,
    binding_view,
    check_binding_name,
    property_name,
)
from .stage_geometry import DEFAULT_TIME, as_prim_path, as_time, describe_time, world_points
from .status import binding_status, inspect_binding, weight_values

__all__ = [
    "BindingInfo",
    "BindingParameters",
    "binding_summary",
    "bound_prims",
    "extended_summary",
    "read_binding",
    "read_binding_info",
    "read_parameters",
]


# --- evaluation parameters ---------------------------------------------------------------

def _deform_arguments(self, entry) -> dict:
    """The :func:`usd_somigliana.deform` keywords that the coordinate kind ``entry``
    (:mod:`usd_somigliana.kinds`) reads, as Python values (tokens turned into choices)."""
    return {p.name: p.from_usd(getattr(self, p.name)) for p in entry.deform_parameters}


def _parameters_doc() -> str:
    lines = ["Evaluation parameters of a binding at one time code (see docs/schema.md).",
             "", "Values are as USD stores them (tokens for choices). One field per entry of",
             ":data:`usd_somigliana.parameters.PARAMETERS`.", "", "Attributes", "----------"]
    for p in PARAMETERS:
        what = {"real": "float", "bool": "bool", "name": "str"}.get(p.value)
        kind_text = (f"float in {p.range_text}" if p.value == "real"
                     else "{" + ", ".join(f'"{t}"' for t in p.tokens) + "}" if p.tokens
                     else what)
        lines += [f"{p.name} : {kind_text}", f"    {p.doc[0].upper()}{p.doc[1:]}."]
    return "\n".join(lines) + "\n"


BindingParameters = make_dataclass(
    "BindingParameters", [(p.name, object) for p in PARAMETERS], frozen=True,
    namespace={"deform_arguments": _deform_arguments, "__module__": __name__})
BindingParameters.__doc__ = _parameters_doc()


def read_parameters(prim: Usd.Prim, time=DEFAULT_TIME, *,
                    name: str | None = None) -> BindingParameters:
    """The evaluation parameters of a bound prim's binding at a time code.

    Unauthored parameters take the schema fallbacks
    (:data:`usd_somigliana.usd.PARAMETER_FALLBACKS`), also when the schema plugin is not
    loaded.

    Parameters
    ----------
    prim : Usd.Prim
        A prim with SomiglianaBindingAPI applied.
    time : Usd.TimeCode or float, optional
        The time code (default: the default time); the parameters may be animated.
    name : str, optional
        The named binding's parameters (``somigliana:<name>:*``); default the unnamed one.

    Returns
    -------
    BindingParameters

    Raises
    ------
    ParameterError
        If a value is out of its range or not an allowed token; the message names the
        attribute and the time (``parameter`` is the attribute's path).
    """
    time = as_time(time)
    view = binding_view(prim, check_binding_name(name))
    values = {}
    for entry in PARAMETERS:
        attr = view.GetAttribute(entry.attribute)
        value = attr.Get(time) if attr else None
        if value is None:
            value = entry.usd_fallback
        problem = entry.usd_problem(value)
        if problem:
            where = view.GetPath().AppendProperty(property_name(entry.attribute, name))
            raise ParameterError(str(where),
                                 f"at {describe_time(time)} {problem}")
        values[entry.name] = entry.to_usd(entry.from_usd(value))
    return BindingParameters(**values)


# --- bind data ---------------------------------------------------------------------------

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
        The cage triangles as used by the binding (see
        :func:`usd_somigliana.usd.cage_triangles`).
    cage_face_count : int
    cage_topology_hash : str
    cage_rest_points : (V, 3) float64 array
        World space, at bind time.
    geom_bind_transform, cage_bind_transform : (4, 4) float64 arrays
        Local-to-world transforms at bind time (row-vector convention).
    rest_points : (N, 3) float64 array
        The bound points in world space at bind time.
    tolerance : float or None
        The tolerance of a compressed (formatVersion 2 or 3) binding; None for a dense one.
    stored_bytes : int
        Bytes of the stored coordinate arrays (dense, or the compressed layout's).
    name : str or None
        The binding's name (None: the unnamed SomiglianaBindingAPI binding).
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
    tolerance: float | None = None
    stored_bytes: int = 0
    name: str | None = None

    @property
    def compressed(self) -> bool:
        """True for a compressed (formatVersion 2 or 3) binding."""
        return self.tolerance is not None

    @property
    def path(self) -> Sdf.Path:
        return self.prim.GetPath()

    @property
    def label(self) -> str:
        """The prim path, with the binding's name for a named one (for messages)."""
        return binding_label(self.prim.GetPath(), self.name)

    @property
    def cage_path(self) -> Sdf.Path:
        return self.cage.GetPath()

    def coordinate_bytes(self, itemsize: int = 4) -> int:
        """Size of the dense coordinate arrays, N (nv V + nf F) x ``itemsize`` bytes (for a
        compressed binding, the size it would have dense)."""
        nv, nf = kind(self.coordinates).field_counts(3)
        return itemsize * len(self.rest_points) * (nv * len(self.cage_rest_points)
                                                   + nf * self.cage_face_count)

    def parameters(self, time=DEFAULT_TIME) -> BindingParameters:
        """The evaluation parameters at ``time`` (see :func:`read_parameters`)."""
        return read_parameters(self.prim, time, name=self.name)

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
        time = as_time(time)
        view = binding_view(self.prim, self.name)
        attr = view.GetAttribute(WEIGHT_PRIMVAR)            # uniform: no need to read the
        name = str(attr.Get() or "") if attr else ""        # other parameters at ``time``
        if not name:
            return None
        return weight_values(view, name, len(self.rest_points), time)




def read_binding(prim: Usd.Prim, *, dtype=np.float64, name: str | None = None):
    """Rebuild the numpy binding of a bound prim from its stored data.

    Parameters
    ----------
    prim : Usd.Prim
        A prim bound by :func:`usd_somigliana.usd.bind` (the schema plugin need not be
        loaded).
    dtype : {numpy.float64, numpy.float32}, default numpy.float64
        Precision of the coordinate arrays of the returned binding. float32 keeps the stored
        values as they are (half the memory; :func:`usd_somigliana.deform` then evaluates in
        float32 by default), float64 widens them once.
    name : str, optional
        The named binding to read (``SomiglianaNamedBindingAPI:<name>``); default the
        unnamed SomiglianaBindingAPI one.

    Returns
    -------
    binding : SomiglianaBinding, GreenBinding, MeanValueBinding or CompressedBinding
        Coordinate arrays in ``dtype`` rebuilt from the stored float32 ones, with the cage
        made of ``cageRestPoints`` and the cage's current triangles, and the points
        ``restPoints``; a :class:`usd_somigliana.CompressedBinding` for a formatVersion 2
        binding (its float32 factors viewed where the file maps them when ``dtype`` is
        float32).
    info : BindingInfo
        The rest of the bind data.

    Raises
    ------
    ValueError
        If the binding cannot be used: any problem :func:`usd_somigliana.usd.binding_status`
        reports except out-of-range parameters (those are checked by
        :meth:`BindingInfo.parameters`); the message lists every problem.
    """
    dtype = check_dtype(dtype)
    info, stored = _read_info(prim, name)
    if info.format_version == NESTED_FORMAT:
        binding = NestedBinding.from_arrays(
            info.coordinates, stored.rest_cage, info.rest_points, info.tolerance,
            stored.layout(), dtype=dtype, extension=_extension(stored.values))
        return binding, info
    if info.compressed:
        binding = CompressedBinding.from_layout(
            info.coordinates, stored.rest_cage, info.rest_points, info.tolerance,
            stored.layout(), dtype=dtype, extension=_extension(stored.values))
        return binding, info
    n = len(info.rest_points)
    # float32 views of the stored arrays (no copy), converted once into the final arrays.
    vertex = np.asarray(stored.values[VERTEX_COORDINATES]).reshape(n, -1)
    face = np.asarray(stored.values[FACE_COORDINATES]).reshape(n, -1)
    binding = kind(info.coordinates).binding.from_fields(stored.rest_cage, info.rest_points,
                                                         vertex, face, dtype=dtype)
    binding.extension = _extension(stored.values)
    return binding, info


def _extension(values: dict):
    """The stored :class:`usd_somigliana.binding.extension.Extension`, or None."""

    index = np.asarray(values.get(EXTENDED_POINTS, []), dtype=np.int64)
    if not index.size:
        return None
    return Extension(index=index,
                     face=np.asarray(values[EXTENDED_FACES], dtype=np.int64),
                     offset=np.asarray(values[EXTENDED_OFFSETS], dtype=np.float64).reshape(-1, 3),
                     category=np.asarray(values[EXTENDED_CATEGORIES], dtype=np.int8),
                     distance=np.asarray(values[EXTENDED_DISTANCES], dtype=np.float64))


def read_binding_info(prim: Usd.Prim, name: str | None = None) -> BindingInfo:
    """The bind data of a bound prim's binding (``name``: a named one) except the coordinate
    arrays (checked as by :func:`read_binding`, but nothing large is copied)."""
    return _read_info(prim, name)[0]


def _read_info(prim: Usd.Prim, name: str | None = None):
    if isinstance(prim, BindingView):           # a view names its binding itself
        prim, name = prim.prim, prim.name
    name = check_binding_name(name)
    stored, problems = inspect_binding(prim, name)
    if problems or stored is None:
        raise ValueError(f"cannot read the binding of {binding_label(prim.GetPath(), name)}: "
                         + "; ".join(problems))
    values = stored.values
    info = BindingInfo(
        prim=prim, cage=stored.cage, coordinates=values[COORDINATES],
        format_version=int(values[FORMAT_VERSION_ATTR]), bind_time=stored.bind_time,
        cage_faces=stored.faces, cage_face_count=int(values[CAGE_FACE_COUNT]),
        cage_topology_hash=str(values[CAGE_TOPOLOGY_HASH]),
        cage_rest_points=stored.rest_cage.points,
        geom_bind_transform=np.array(values[GEOM_BIND_TRANSFORM], dtype=np.float64),
        cage_bind_transform=np.array(values[CAGE_BIND_TRANSFORM], dtype=np.float64),
        rest_points=np.asarray(values[REST_POINTS], dtype=np.float64).reshape(-1, 3),
        tolerance=float(values[TOLERANCE]) if stored.compressed else None,
        stored_bytes=stored_bytes(values, stored.version), name=name)
    return info, stored


def stored_bytes(values: dict, version: int) -> int:
    """Bytes of the stored coordinate arrays (float32 and int32 values; a nested binding's
    interpolations float64) of a binding of formatVersion ``version``."""
    names = (list(FORMAT_ARRAYS[version].values()) if version in FORMAT_ARRAYS
             else [VERTEX_COORDINATES, FACE_COORDINATES])
    return sum((8 if name == NESTED_ATTRIBUTES["interpolationFactors"] else 4)
               * len(values[name]) for name in names if values.get(name) is not None)


def bound_prims(stage: Usd.Stage, root=Sdf.Path.absoluteRootPath, *,
                name: str | None = None) -> list:
    """Prims under ``root`` (default: the whole stage) with a binding applied: the unnamed
    SomiglianaBindingAPI or any SomiglianaNamedBindingAPI; with ``name``, those holding the
    binding of that name.

    Works without the schema plugin (it reads the ``apiSchemas`` metadata); instance
    proxies are included.
    """
    name = check_binding_name(name)
    start = stage.GetPrimAtPath(as_prim_path(root, "root")
                                if root != Sdf.Path.absoluteRootPath else root)
    if not start:
        raise ParameterError("root", f"{root} does not exist on the stage")
    found = []
    for p in Usd.PrimRange(start, Usd.TraverseInstanceProxies()):
        names = binding_names(p)
        if names and (name is None or name in names):
            found.append(p)
    return found


# --- description -------------------------------------------------------------------------

def binding_summary(prim: Usd.Prim, name: str | None = None) -> dict:
    """What ``usdsomigliana info`` says about one binding of a prim (``name``: a named
    one), as plain JSON values.

    Read attribute by attribute, so that a broken binding is still described.

    Returns
    -------
    dict
        ``prim``, ``name`` (the binding's, None for the unnamed one), ``cage`` (a path, or
        the list of targets when there is not exactly one),
        ``coordinates``, ``bindTime`` (None for the default time), ``N``, ``V``, ``F``,
        ``bytes`` (the stored coordinate arrays), ``denseBytes`` (their dense size;
        ``MB`` and ``denseMB`` are the same in units of 1e6 bytes, kept for older scripts),
        ``storage`` ("dense" or "compressed"), ``tolerance`` (None when dense),
        ``layout`` ("flat" for formatVersion 2, "nested" for 3, None when dense; a nested
        one adds ``treeDepth`` and ``nearShare``, ``farShare``: the shares of its stored
        factors in the leaves' near blocks and in the far field's interpolations and
        couplings),
        ``parameters`` (USD name -> ``{"value",
        "authored"[, "timeSamples"]}``, only the parameters the coordinate kind reads and
        those of every kind) and ``problems`` (:func:`usd_somigliana.usd.binding_status`).
    """
    binding = check_binding_name(name)
    view = binding_view(prim, binding)

    def get(attribute):
        attr = view.GetAttribute(attribute)
        return attr.Get() if attr else None

    version = get(FORMAT_VERSION_ATTR)
    compressed = version in FORMAT_ARRAYS

    rel = view.GetRelationship(CAGE)
    targets = [str(t) for t in rel.GetTargets()] if rel else []
    vshape = list(get(VERTEX_COORDINATES_SHAPE) or [])
    fshape = list(get(FACE_COORDINATES_SHAPE) or [])
    n_values = (math.prod(vshape) if len(vshape) == 3 else 0) + \
        (math.prod(fshape) if len(fshape) == 3 else 0)
    stored = (stored_bytes({a: get(a) for a in FORMAT_ARRAYS[version].values()}, version)
              if compressed else 4 * n_values)
    bind_time = get(BIND_TIME)
    coordinates = get(COORDINATES)
    used = set(kind(coordinates).parameters) if coordinates in COORDINATE_KINDS else None
    parameters = {}
    for entry in PARAMETERS:
        if used is not None and entry.scope == "deform" and entry.name not in used:
            continue  # authored on every binding, but this kind does not read it
        attr = view.GetAttribute(entry.attribute)
        value = attr.Get() if attr and attr.HasAuthoredValue() else None
        item = {"value": entry.usd_fallback if value is None else _plain(value),
                "authored": value is not None}
        if attr and attr.GetNumTimeSamples():
            item["timeSamples"] = attr.GetNumTimeSamples()
        parameters[entry.usd_name] = item
    return {
        "prim": str(prim.GetPath()),
        "name": binding,
        "cage": targets[0] if len(targets) == 1 else targets,
        "coordinates": coordinates,
        "bindTime": None if bind_time is None or math.isnan(bind_time) else bind_time,
        "N": vshape[0] if vshape else None,
        "V": vshape[1] if len(vshape) > 1 else None,
        "F": fshape[1] if len(fshape) > 1 else None,
        "bytes": stored,
        "denseBytes": 4 * n_values,
        "MB": stored / 1e6,
        "denseMB": 4 * n_values / 1e6,
        "storage": "compressed" if compressed else "dense",
        "tolerance": _plain(get(TOLERANCE)) if compressed else None,
        "layout": {COMPRESSED_FORMAT: "flat", NESTED_FORMAT: "nested"}.get(version),
        **(_tree_summary(view) if version == NESTED_FORMAT else {}),
        "parameters": parameters,
        "extended": extended_summary(view),
        "problems": binding_status(prim, binding),
    }


def _tree_summary(view) -> dict:
    """A nested binding's tree depth and the near and far shares of its factors (None
    where its arrays are missing or do not form a tree: ``problems`` says why)."""
    def size(name):
        attr = view.GetAttribute(NESTED_ATTRIBUTES[name])
        value = attr.Get() if attr else None
        return None if value is None else len(value)

    children = view.GetAttribute(NESTED_ATTRIBUTES["nodeChildren"])
    children = children.Get() if children else None
    depth = None
    if children is not None and len(children) % 2 == 0:
        c = np.asarray(children, dtype=np.int64).reshape(-1, 2)
        level = np.zeros(len(c), dtype=np.int64)
        for i in range(len(c)):               # breadth first: a parent before its children
            if c[i, 0] > i and c[i, 1] < len(c):
                level[c[i]] = level[i] + 1
        depth = int(level.max(initial=0))
    near, far = size("nearFactors"), [size("interpolationFactors"), size("couplingFactors")]
    if near is None or None in far or near + sum(far) == 0:
        return {"treeDepth": depth, "nearShare": None, "farShare": None}
    total = near + sum(far)
    return {"treeDepth": depth, "nearShare": near / total, "farShare": sum(far) / total}


def extended_summary(prim: Usd.Prim) -> dict | None:
    """Counts of the points bound outside, on, or in an overlap of the cage, and the farthest
    distance relative to the cage size (None when the binding has no such points)."""

    attr = prim.GetAttribute(EXTENDED_CATEGORIES)
    categories = np.asarray(attr.Get() if attr and attr.Get() is not None else [])
    if not categories.size:
        return None
    distances = np.asarray(prim.GetAttribute(EXTENDED_DISTANCES).Get() or [0.0])
    rest = prim.GetAttribute(CAGE_REST_POINTS)
    cage = np.asarray(rest.Get() if rest and rest.Get() is not None else [[0, 0, 0]], float)
    size = float(np.linalg.norm(cage.max(axis=0) - cage.min(axis=0))) or 1.0
    return {"outside": int(np.count_nonzero(categories == OUTSIDE)),
            "onCage": int(np.count_nonzero(categories == ON_CAGE)),
            "overlap": int(np.count_nonzero(categories == OVERLAP)),
            "farthest": float(distances.max()) / size}


def _plain(value):
    if isinstance(value, (bool, int, float, str)):
        return value
    try:
        return float(value)
    except (TypeError, ValueError):
        return str(value)
