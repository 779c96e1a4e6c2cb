"""Binding status: what is wrong with a stored binding, one checker per kind of problem.

Each checker of :data:`CHECKERS` owns one kind of problem, with its description, in the
manner of OpenUSD's compliance rules; :func:`inspect_binding` runs the structural ones (what
prevents reading a binding at all) and returns the stored data with the problems found, and
:func:`binding_status` adds the parameter checks. The readers (:mod:`usd_somigliana.usd.read`)
and the validators of ``usdsomigliana check`` (:mod:`usd_somigliana.usd.validation`) build on
these; every problem is a :class:`Problem`, a ``str`` carrying its kind.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Self

import numpy as np
from pxr import Sdf, Usd, UsdGeom

from ..compression import (
    MAX_TOLERANCE,
    factor_problems,
    layout_problems,
    nested_factor_problems,
    nested_problems,
)
from ..geometry.cage import thin_faces, validate_cage
from ..kinds import kind
from ..util import tolerances as tol
from ..util.checks import ParameterError
from .schema import (
    BIND_DATA,
    BIND_TIME,
    CAGE,
    CAGE_BIND_TRANSFORM,
    CAGE_FACE_COUNT,
    CAGE_REST_POINTS,
    CAGE_TOPOLOGY_HASH,
    COORDINATE_KINDS,
    COORDINATES,
    EXTENDED_FACES,
    EXTENDED_OFFSETS,
    EXTENDED_POINTS,
    FACE_COORDINATES,
    FACE_COORDINATES_SHAPE,
    FORMAT_ARRAYS,
    FORMAT_DATA,
    FORMAT_VERSION_ATTR,
    NESTED_FORMAT,
    OPTIONAL_BIND_DATA,
    PARAMETERS_BY_ATTRIBUTE,
    READABLE_FORMATS,
    REST_POINTS,
    SCHEMA_NAME,
    TOLERANCE,
    VERTEX_COORDINATES,
    VERTEX_COORDINATES_SHAPE,
    WEIGHT_PRIMVAR,
    BindingView,
    binding_view,
    is_bound,
    property_name,
    usd_prim,
    view_name,
)
from .stage_geometry import cage_triangles, describe_time, is_mirror, topology_hash

__all__ = [
    "CHECKERS",
    "PROBLEM_KINDS",
    "Checker",
    "Problem",
    "StoredBinding",
    "binding_status",
    "cage_target",
    "inspect_binding",
    "weight_values",
]


class Problem(str):
    """One problem of a stored binding: its message (a ``str``), with :attr:`kind` naming
    what is wrong, for tools that sort problems (the validators of ``usdsomigliana check``).

    Kinds: the :attr:`Checker.kind` of every checker in :data:`CHECKERS`.
    """

    kind: str

    def __new__(cls, kind: str, message: str) -> Self:
        obj = super().__new__(cls, message)
        obj.kind = kind
        return obj


@dataclass
class StoredBinding:
    """The stored data of a bound prim, as far as it could be read.

    Attributes
    ----------
    prim : Usd.Prim
    values : dict
        The bind data (:data:`usd_somigliana.usd.schema.BIND_DATA`) that are authored with
        the right type.
    cage : Usd.Prim or None
        The cage, when ``somigliana:cage`` targets one that exists.
    faces : (F, 3) int64 array or None
        The cage's triangles now, when they match the binding.
    rest_cage : Cage or None
        The validated rest cage (stored rest points and current triangles), when usable.
    bind_time : Usd.TimeCode or None
    """

    prim: Usd.Prim
    values: dict = field(default_factory=dict)
    cage: Usd.Prim | None = None
    faces: np.ndarray | None = None
    rest_cage: object = None
    bind_time: Usd.TimeCode | None = None

    @property
    def time(self) -> Usd.TimeCode:
        """The bind time, or the default time when it is not stored."""
        return self.bind_time if self.bind_time is not None else Usd.TimeCode.Default()

    def attr_path(self, name: str) -> Sdf.Path:
        return self.prim.GetPath().AppendProperty(property_name(name, self.name))

    @property
    def name(self) -> str | None:
        """The binding's name (None: the unnamed binding)."""
        return view_name(self.prim)

    @property
    def n_points(self) -> int | None:
        rest = self.values.get(REST_POINTS)
        return None if rest is None else len(rest)

    @property
    def n_cage_points(self) -> int | None:
        rest = self.values.get(CAGE_REST_POINTS)
        return None if rest is None else len(rest)

    @property
    def version(self):
        return self.values.get(FORMAT_VERSION_ATTR)

    @property
    def compressed(self) -> bool:
        """True for a compressed binding: formatVersion 2 (flat blocks) or 3 (nested)."""
        return self.version in FORMAT_ARRAYS

    @property
    def nested(self) -> bool:
        """True for a formatVersion 3 (nested) binding."""
        return self.version == NESTED_FORMAT

    @property
    def arrays(self) -> dict:
        """The compressed format's arrays, array name -> attribute name ({} when dense)."""
        return FORMAT_ARRAYS.get(self.version, {})

    def layout(self) -> dict:
        """The compressed layout's arrays (numpy views) by array name, as far as read."""
        return {name: np.asarray(self.values[attr]) for name, attr in self.arrays.items()
                if attr in self.values}

    @cached_property
    def kind(self) -> str | None:
        """The coordinate kind, when it is one of the table's."""
        value = self.values.get(COORDINATES)
        return value if value in COORDINATE_KINDS else None

    @cached_property
    def triangles(self) -> tuple[np.ndarray | None, str | None]:
        """(the cage's triangles at bind time, None) or (None, why they cannot be read)."""
        mirrored = (CAGE_BIND_TRANSFORM in self.values
                    and is_mirror(np.array(self.values[CAGE_BIND_TRANSFORM])))
        try:
            return cage_triangles(self.cage, self.time, mirrored=mirrored), None
        except ValueError as exc:
            return None, str(exc)

    @cached_property
    def topology_change(self) -> str | None:
        """How the cage's triangles differ from the binding's, or None."""
        faces, _ = self.triangles
        count = self.values.get(CAGE_FACE_COUNT)
        if faces is None:
            return None
        if count is not None and len(faces) != count:
            return (f"cage {self.cage.GetPath()} topology changed since bind: it has "
                    f"{len(faces)} triangles, the binding {count}; rebind")
        if (CAGE_TOPOLOGY_HASH in self.values
                and topology_hash(faces) != self.values[CAGE_TOPOLOGY_HASH]):
            return (f"cage {self.cage.GetPath()} topology changed since bind: its "
                    f"triangle indices no longer match {CAGE_TOPOLOGY_HASH}; rebind")
        return None

    @cached_property
    def cage_point_count(self) -> int:
        """The cage's point count at bind time (0 when it has none)."""
        value = UsdGeom.PointBased(self.cage).GetPointsAttr().Get(self.time)
        return 0 if value is None else len(value)


# --- the checkers ------------------------------------------------------------------------

class Checker:
    """One kind of problem: :attr:`kind`, :attr:`description` and :meth:`check`."""

    kind: str = ""
    description: str = ""
    #: Run by :func:`inspect_binding` (structure) or only by :func:`binding_status`.
    structural: bool = True

    def problem(self, message: str) -> Problem:
        return Problem(self.kind, message)

    def check(self, stored: StoredBinding) -> list[Problem]:
        """The problems found; may fill in ``stored`` for the checkers that follow."""
        raise NotImplementedError


class BindDataMissing(Checker):
    kind = "BindDataMissing"
    description = ("every bind data attribute is authored with its type, the format version "
                   "is this reader's, the coordinate kind is known and the rest data are not "
                   "empty")

    def check(self, stored):
        prim = stored.prim
        problems = []
        for name, type_name in BIND_DATA.items():
            attr = prim.GetAttribute(name)
            value = attr.Get() if attr else None
            if value is None:
                problems.append(self.problem(
                    f"{stored.attr_path(name)} is not authored (bind data missing; rebind)"))
            elif attr.GetTypeName() != type_name:
                problems.append(self.problem(
                    f"{stored.attr_path(name)} is {attr.GetTypeName()}, expected {type_name}"))
            else:
                stored.values[name] = value
        for name, type_name in OPTIONAL_BIND_DATA.items():
            attr = prim.GetAttribute(name)
            value = attr.Get() if attr else None
            if value is None:
                continue
            if attr.GetTypeName() != type_name:
                problems.append(self.problem(
                    f"{stored.attr_path(name)} is {attr.GetTypeName()}, expected {type_name}"))
            else:
                stored.values[name] = value
        version = stored.values.get(FORMAT_VERSION_ATTR)
        if version is not None and version not in READABLE_FORMATS:
            raise _Unreadable(self.problem(
                f"{stored.attr_path(FORMAT_VERSION_ATTR)} is {version}; this usd_somigliana "
                f"reads versions {', '.join(map(str, READABLE_FORMATS))}"))
        if stored.compressed:
            for name, type_name in FORMAT_DATA[stored.version].items():
                attr = prim.GetAttribute(name)
                value = attr.Get() if attr else None
                if value is None:
                    problems.append(self.problem(
                        f"{stored.attr_path(name)} is not authored (a formatVersion "
                        f"{stored.version} binding needs it; rebind)"))
                elif attr.GetTypeName() != type_name:
                    problems.append(self.problem(
                        f"{stored.attr_path(name)} is {attr.GetTypeName()}, expected "
                        f"{type_name}"))
                else:
                    stored.values[name] = value
        value = stored.values.get(COORDINATES)
        if value is not None and stored.kind is None:
            problems.append(self.problem(
                f"{stored.attr_path(COORDINATES)} is {value!r}; allowed: "
                f"{', '.join(COORDINATE_KINDS)}"))
        if BIND_TIME in stored.values:
            stored.bind_time = Usd.TimeCode(stored.values[BIND_TIME])
        for name, size in ((REST_POINTS, stored.n_points),
                           (CAGE_REST_POINTS, stored.n_cage_points)):
            if size == 0:
                problems.append(self.problem(f"{stored.attr_path(name)} is empty; rebind"))
        return problems


class ArrayShape(Checker):
    kind = "ArrayShape"
    description = ("the coordinate arrays' shape attributes agree with the array lengths, the "
                   "rest points, the rest cage and the coordinate kind")

    def check(self, stored):
        values, problems = stored.values, []
        n, v, f = stored.n_points, stored.n_cage_points, values.get(CAGE_FACE_COUNT)
        counts = kind(stored.kind).field_counts(3) if stored.kind else (None, None)
        for array, shape_name, (what, size), width in (
                (VERTEX_COORDINATES, VERTEX_COORDINATES_SHAPE, ("cage points", v), counts[0]),
                (FACE_COORDINATES, FACE_COORDINATES_SHAPE, ("cage faces", f), counts[1])):
            if array not in values or shape_name not in values:
                continue
            shape = list(values[shape_name])
            if len(shape) != 3 or min(shape) < 0:
                problems.append(self.problem(
                    f"{stored.attr_path(shape_name)} is {shape}; expected 3 sizes >= 0"))
                continue
            length = len(values[array])
            if stored.compressed:
                if length:
                    problems.append(self.problem(
                        f"{stored.attr_path(array)} has {length} values; a formatVersion "
                        f"{stored.version} (compressed) binding keeps it empty"))
            elif shape[0] * shape[1] * shape[2] != length:
                problems.append(self.problem(
                    f"{stored.attr_path(array)} has {length} values but {shape_name} "
                    f"{shape} needs {shape[0] * shape[1] * shape[2]}"))
            if n is not None and shape[0] != n:
                problems.append(self.problem(
                    f"{stored.attr_path(shape_name)} {shape} is for {shape[0]} points but "
                    f"{REST_POINTS} has {n}"))
            if size is not None and shape[1] != size:
                problems.append(self.problem(
                    f"{stored.attr_path(shape_name)} {shape} is for {shape[1]} {what} but "
                    f"the binding has {size}"))
            if width is not None and shape[2] != width:
                problems.append(self.problem(
                    f"{stored.attr_path(shape_name)} {shape} has {shape[2]} numbers per "
                    f"entry; {stored.kind} coordinates have {width}"))
        return problems + self._extension(stored, n, f)

    def _extension(self, stored, n, f):
        """The extended points' arrays: one length, indices in range, finite offsets."""
        present = [name for name in OPTIONAL_BIND_DATA if name in stored.values]
        if not present:
            return []
        lengths = {name: len(stored.values[name]) for name in present}
        if len(set(lengths.values())) > 1 or len(present) != len(OPTIONAL_BIND_DATA):
            return [self.problem(f"{stored.prim.GetPath()} has somigliana:extended* arrays "
                                 f"of different lengths or some missing ({lengths}); rebind")]
        problems = []
        for name, limit in ((EXTENDED_POINTS, n), (EXTENDED_FACES, f)):
            values = np.asarray(stored.values[name])
            if values.size and limit is not None and (values.min() < 0 or values.max() >= limit):
                problems.append(self.problem(
                    f"{stored.attr_path(name)} indexes {int(values.max())} of {limit}"))
        offsets = np.asarray(stored.values[EXTENDED_OFFSETS])
        if offsets.size and not np.isfinite(offsets).all():
            problems.append(self.problem(
                f"{stored.attr_path(EXTENDED_OFFSETS)} holds non-finite values; rebind"))
        return problems


class CompressedStructure(Checker):
    kind = "CompressedStructure"
    description = ("a compressed binding's arrays form its layout: for formatVersion 2 the "
                   "somigliana:compressed:* blocks (permutations of the points and columns, "
                   "leaf and group offsets, every group once per leaf, ranks in range), for 3 "
                   "the somigliana:nested:* tree (a permutation of the points, each node's "
                   "range split between its two children, skeleton sizes, pivots, sorted "
                   "columns); factor lengths, and a tolerance in (0, 0.1)")

    def check(self, stored):

        if not stored.compressed:
            return []
        layout = stored.layout()
        if len(layout) < len(stored.arrays):
            return []   # BindDataMissing said which
        problems = []
        tolerance = stored.values.get(TOLERANCE)
        if tolerance is not None and not (0.0 < tolerance < MAX_TOLERANCE):
            problems.append(self.problem(
                f"{stored.attr_path(TOLERANCE)} is {tolerance:g}; expected a number in "
                f"(0, {MAX_TOLERANCE:g})"))
        n, v, f = stored.n_points, stored.n_cage_points, stored.values.get(CAGE_FACE_COUNT)
        if n is None or v is None or f is None or stored.kind is None:
            return problems
        nv, nf = kind(stored.kind).field_counts(3)
        check = nested_problems if stored.nested else layout_problems
        for name, why in check(layout, n, nv * v + nf * f):
            problems.append(self.problem(f"{stored.attr_path(stored.arrays[name])} {why}; "
                                         f"rebind"))
        return problems


def cage_target(prim: Usd.Prim) -> tuple[Usd.Prim | None, str | None]:
    """(the prim ``somigliana:cage`` targets, None) or (None, what is wrong with the
    relationship: not exactly one target, or a target that does not exist)."""
    rel = prim.GetRelationship(CAGE)
    targets = rel.GetTargets() if rel else []
    where = prim.GetPath().AppendProperty(
        property_name(CAGE, view_name(prim)))
    if len(targets) != 1:
        return None, f"{where} has {len(targets)} targets; expected exactly one cage Mesh"
    cage = prim.GetStage().GetPrimAtPath(targets[0])
    if not cage:
        return None, f"{where}: cage {targets[0]} does not exist"
    return cage, None


class CageMissing(Checker):
    kind = "CageMissing"
    description = "somigliana:cage targets exactly one prim, and it exists"

    def check(self, stored):
        stored.cage, why = cage_target(stored.prim)
        return [] if why is None else [self.problem(why)]


class CageNotClosedTriangleMesh(Checker):
    kind = "CageNotClosedTriangleMesh"
    description = ("the cage is a Mesh of triangles that, with the stored rest points, is a "
                   "closed, outward 2-manifold")

    def check(self, stored):
        faces, why = stored.triangles
        if why is not None:
            return [self.problem(f"{stored.attr_path(CAGE)}: {why}")]
        v = stored.n_cage_points
        if stored.topology_change is not None or v is None or stored.cage_point_count != v:
            return []  # CageTopologyChanged or PointCountChanged says why
        path = stored.cage.GetPath()
        if int(faces.max()) >= v:
            return [self.problem(f"cage {path} triangles index point {int(faces.max())} "
                                 f"of {v}")]
        try:
            stored.rest_cage = validate_cage(
                np.asarray(stored.values[CAGE_REST_POINTS], dtype=np.float64), faces)
        except ValueError as exc:
            return [self.problem(f"cage {path} with {CAGE_REST_POINTS}: {exc}")]
        stored.faces = faces
        return []


class CageThinFaces(Checker):
    kind = "CageThinFaces"
    description = ("no face of the rest cage is too thin for float32 points (height below "
                   "THIN_FACE of the cage size): such a face's normal is made of round-off")
    structural = False    # bindings made before the check still read and deform

    def check(self, stored):
        if stored.rest_cage is None:
            return []
        thin, heights = thin_faces(stored.rest_cage, tol.THIN_FACE)
        if not thin.size:
            return []
        k = int(thin[0])
        return [self.problem(
            f"cage {stored.cage.GetPath()} with {CAGE_REST_POINTS} has {thin.size} faces too "
            f"thin for float32 points (face {k}: height {heights[0]:.3g}, "
            f"{heights[0] / stored.rest_cage.size:.2g} of the cage size; the least accepted is "
            f"{tol.THIN_FACE:g})")]


class CageTopologyChanged(Checker):
    kind = "CageTopologyChanged"
    description = ("the cage's triangle count and cageTopologyHash still match the binding "
                   "(its points may move, its faces may not change)")

    def check(self, stored):
        change = stored.topology_change
        return [] if change is None else [self.problem(change)]


class PointCountChanged(Checker):
    kind = "PointCountChanged"
    description = ("the cage and the bound prim still have, at bind time, the point counts "
                   "of the binding")

    def check(self, stored):
        problems = []
        v, n = stored.n_cage_points, stored.n_points
        when = describe_time(stored.time)
        if v is not None and stored.cage_point_count != v:
            problems.append(self.problem(
                f"cage {stored.cage.GetPath()} has {stored.cage_point_count} points at {when}, "
                f"the binding {v}; rebind"))
        based = UsdGeom.PointBased(usd_prim(stored.prim))
        own = based.GetPointsAttr().Get(stored.time) if based else None
        if n is not None and (own is None or len(own) != n):
            problems.append(self.problem(
                f"{stored.prim.GetPath()} has {0 if own is None else len(own)} points at "
                f"{when}, the binding {n}; rebind"))
        return problems


class NonFiniteCoordinates(Checker):
    kind = "NonFiniteCoordinates"
    description = ("the stored coordinate arrays hold finite numbers only (a NaN or an "
                   "infinity there makes every deformed point of the prim non-finite)")
    structural = False    # a scan of the whole binding: check and info run it, reads do not

    #: Values scanned at a time (bounds the scan's memory on multi-gigabyte bindings).
    SLICE = 1 << 24

    def check(self, stored):

        problems = []
        if stored.compressed:
            layout = stored.layout()
            scan = nested_factor_problems if stored.nested else factor_problems
            factors = [n for n in stored.arrays if n.endswith("Factors")]
            if all(n in layout for n in factors):
                for name, why in scan(layout, self.SLICE):
                    problems.append(self.problem(
                        f"{stored.attr_path(stored.arrays[name])} {why}; rebind"))
        for name, shape_name in ((VERTEX_COORDINATES, VERTEX_COORDINATES_SHAPE),
                                 (FACE_COORDINATES, FACE_COORDINATES_SHAPE)):
            if name not in stored.values:
                continue
            values = np.asarray(stored.values[name]).ravel()
            count, first = 0, None
            for start in range(0, values.size, self.SLICE):
                bad = np.flatnonzero(~np.isfinite(values[start:start + self.SLICE]))
                if bad.size and first is None:
                    first = start + int(bad[0])
                count += bad.size
            if count:
                where = f"value {first}"
                shape = list(stored.values.get(shape_name) or [])
                if len(shape) == 3 and math.prod(shape) == values.size:
                    point, rest = divmod(first, shape[1] * shape[2])
                    element, field_index = divmod(rest, shape[2])
                    what = "cage point" if name == VERTEX_COORDINATES else "cage face"
                    where = f"point {point}, {what} {element}, field {field_index}"
                problems.append(self.problem(
                    f"{stored.attr_path(name)} holds {count} non-finite values (first: {where});"
                    f" rebind"))
        return problems


class ParameterOutOfRange(Checker):
    kind = "ParameterOutOfRange"
    description = ("every authored evaluation parameter (default and time samples) is in its "
                   "range or one of its tokens, and the weight primvar is a float vertex "
                   "primvar in [0, 1]")
    structural = False

    def check(self, stored):
        prim, problems = stored.prim, []
        for name, entry in PARAMETERS_BY_ATTRIBUTE.items():
            attr = prim.GetAttribute(name)
            if not attr:
                continue
            times = [Usd.TimeCode.Default()] + [Usd.TimeCode(t) for t in attr.GetTimeSamples()]
            for t in times:
                value = attr.Get(t)
                if value is None:
                    continue
                why = entry.usd_problem(value)
                if why:
                    problems.append(self.problem(
                        f"{attr.GetPath()} at {describe_time(t)} {why}"))
        attr = prim.GetAttribute(WEIGHT_PRIMVAR)
        name = attr.Get() if attr else None
        n = stored.n_points or 0
        if name and n:
            try:
                weight_values(prim, str(name), n, stored.bind_time or Usd.TimeCode.Default())
            except ParameterError as exc:
                problems.append(self.problem(str(exc)))
        return problems


#: Every checker, in the order problems are reported.
CHECKERS: tuple[Checker, ...] = (BindDataMissing(), ArrayShape(), CompressedStructure(),
                                 CageMissing(),
                                 CageNotClosedTriangleMesh(), CageThinFaces(),
                                 CageTopologyChanged(), PointCountChanged(),
                                 NonFiniteCoordinates(), ParameterOutOfRange())

#: Problem kind -> description, for the validators (``InvalidBinding``: not a bound prim,
#: or a binding of another format version).
PROBLEM_KINDS = {"InvalidBinding": "the prim exists and has SomiglianaBindingAPI applied",
                 **{c.kind: c.description for c in CHECKERS}}

#: The checkers that need the cage (skipped when CageMissing reports a problem).
_NEEDS_CAGE = ("CageNotClosedTriangleMesh", "CageThinFaces", "CageTopologyChanged",
               "PointCountChanged")


class _Unreadable(Exception):
    """Raised by a checker when nothing else can be checked (the problem is in args[0])."""


def _run(prim, structural_only: bool) -> tuple[StoredBinding | None, list[Problem]]:
    if not isinstance(usd_prim(prim), Usd.Prim):
        raise ParameterError("prim", f"must be a Usd.Prim; got {type(prim).__name__}")
    if not prim:
        return None, [Problem("InvalidBinding", f"{prim.GetPath()}: prim does not exist")]
    if not is_bound(prim):
        schema = prim.schema if isinstance(prim, BindingView) else SCHEMA_NAME
        return None, [Problem("InvalidBinding",
                              f"{prim.GetPath()} does not have {schema} applied")]
    stored = StoredBinding(prim=prim)
    problems: list[Problem] = []
    for checker in CHECKERS:
        if structural_only and not checker.structural:
            continue
        if checker.kind in _NEEDS_CAGE and stored.cage is None:
            continue
        try:
            problems += checker.check(stored)
        except _Unreadable as exc:
            return None, [exc.args[0]]
    return stored, problems


def inspect_binding(prim: Usd.Prim, name: str | None = None
                    ) -> tuple[StoredBinding | None, list[Problem]]:
    """Read the bind data of a prim's binding ``name`` (None: the unnamed one); return it
    with every problem that prevents using it.

    Runs the structural checkers (all but ParameterOutOfRange). The stored binding is None
    when there is nothing to read (not a bound prim, another format version).
    """
    return _run(binding_view(prim, name), structural_only=True)


def binding_status(prim: Usd.Prim, name: str | None = None) -> list[Problem]:
    """Problems of a stored binding, as one readable string each (empty: the binding is usable).

    Checks that the schema is applied and the bind data are complete and of this format
    version; that ``somigliana:cage`` has exactly one target, a Mesh of triangles that with
    the stored rest points is a closed outward 2-manifold; that the cage topology (triangle
    count and ``cageTopologyHash``) and point count, and the bound prim's point count, have
    not changed since the bind; that the coordinate shapes agree with the array lengths,
    the rest data and the coordinate kind; and that every authored parameter value
    (default and time samples) is in range, including the weight primvar
    (:data:`CHECKERS`, in that order).

    Parameters
    ----------
    prim : Usd.Prim
        The prim to check.
    name : str, optional
        The named binding to check (``SomiglianaNamedBindingAPI:<name>``); default the
        unnamed SomiglianaBindingAPI one.

    Returns
    -------
    list of Problem
        One message per problem (a ``str`` naming the prim or attribute, with its ``kind``).
    """
    return _run(binding_view(prim, name), structural_only=False)[1]


def weight_values(prim: Usd.Prim, name: str, n: int, time) -> np.ndarray:
    """(n,) float64 values in [0, 1] of the float vertex primvar ``name`` at ``time``.

    Raises
    ------
    ParameterError
        About ``somigliana:weightPrimvar`` (``"<prim>.somigliana:weightPrimvar = 'mask'"``
        then what is wrong): no authored primvar of that name, not float[], not vertex (or
        varying) interpolation, not one value per bound point, or values outside [0, 1].
    """
    where = (f"{prim.GetPath().AppendProperty(property_name(WEIGHT_PRIMVAR, view_name(prim)))}"
             f" = {name!r}")
    primvar = UsdGeom.PrimvarsAPI(usd_prim(prim)).GetPrimvar(name)

    def fail(sep, detail):
        raise ParameterError(where, detail, sep=sep)

    if not primvar or not primvar.HasValue():
        fail(" ", f"names no authored primvar primvars:{name}")
    if primvar.GetTypeName() != Sdf.ValueTypeNames.FloatArray:
        fail(": ", f"primvars:{name} is {primvar.GetTypeName()}, not float[]")
    if primvar.GetInterpolation() not in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying):
        fail(": ", f"primvars:{name} has {primvar.GetInterpolation()} interpolation; it must "
                   f"be vertex (one value per point)")
    values = np.asarray(primvar.ComputeFlattened(time), dtype=np.float64)
    if values.shape != (n,):
        fail(": ", f"primvars:{name} has {values.size} values at {describe_time(time)} for "
                   f"{n} bound points")
    inside = (values >= 0.0) & (values <= 1.0)
    if not np.all(inside):
        bad = np.flatnonzero(~inside)
        fail(": ", f"primvars:{name} has {bad.size} values outside [0, 1] (first at point "
                   f"{int(bad[0])}: {values[bad[0]]:g})")
    return values
