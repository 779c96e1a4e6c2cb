"""Time-sampled evaluation of cage bindings on a USD stage, baked into an override layer.

This module owns the stage-level deformer. :func:`deform_stage` reads the bound prims of a
stage (their bind data, :mod:`usd_somigliana.usd.read`), reads the animated cage in world
space at every requested frame (its ``points`` time samples and the animated transforms of
the cage and its ancestors), evaluates :func:`usd_somigliana.deform` and writes the result
as time samples into a separate layer (:mod:`usd_somigliana.usd.bake` decides and writes
points, extent, normals and velocities).

USD facts this module relies on (see docs/usd.md):

- Time samples do not merge across layers: the strongest layer holding samples of an
  attribute supplies all of them. The output layer therefore replaces every input sample of
  the attributes it writes; write a shot's whole range into one layer (farm chunks: one layer
  per chunk, stitched with ``UsdUtils.StitchClips``). A value block authored as the default
  of a stronger layer's attribute also hides the weaker layers' time samples (checked).
- Outside the authored samples of an attribute USD holds the first or last value, so frames
  before or after the cage's animation see the cage in its first or last pose; the report
  notes it.
- The Usd API must not run inside ``Sdf.ChangeBlock``: each batch of frames is read with Usd
  first, then written with Sdf only.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
from pxr import Sdf, Usd, UsdGeom

from ..binding.extension import Extension
from ..compression import CompressedBinding, NestedBinding
from ..deform import deform
from ..kinds import kind
from ..parameters import OVERRIDABLE
from ..util import tolerances as tol
from ..util.checks import ParameterError, check_bool
from ..util.progress import make_progress
from ..util.signals import check_terminated
from ..util.text import join_words
from .bake import (
    Outputs,
    Velocities,
    is_crate,
    plan_outputs,
    prepare_layer,
    prim_samples,
    write_samples,
)
from .frames import as_frames, frame_stride, velocity_neighbours
from .read import BindingInfo, bound_prims, read_binding, read_binding_info, read_parameters
from .schema import (
    CAGE,
    OPTIONAL_BIND_DATA,
    SCHEMA_NAME,
    binding_names,
    has_binding,
    property_name,
)
from .specs import save_layer
from .stage_geometry import cage_triangles, describe_time, is_mirror

__all__ = ["DeformReport", "binding_fingerprint", "deform_stage", "plan_deform"]

#: Upper bound on the deformed points held per batch of frames (frames x points x 3 float64):
#: bounds the working memory on long shots whatever the point count (at least one frame).
BATCH_BYTES = 64 * 2 ** 20

#: Prims on one cage whose bindings together stay below this size are deformed by one
#: concatenated binding (one deform call per group of equal parameters, so the per-frame cage
#: analysis runs once for all of them); larger ones are deformed alone, so that concatenating
#: never doubles the memory of a large binding.
UNIT_BYTES = 256 * 2 ** 20


# --- report -----------------------------------------------------------------------------

@dataclass
class DeformReport:
    """What :func:`deform_stage` wrote.

    Attributes
    ----------
    prims : list of Sdf.Path
        The prims whose points were written, in the order given (or found).
    cages : list of Sdf.Path
        Their cages, each once, in order of first use.
    frames : list of float
        The frames written (ascending).
    n_points : int
        Points written per frame, over all prims.
    notes : dict of Sdf.Path to list of str
        Per prim (or cage) what the user should know: blocked normals or accelerations,
        frames outside the cage's animation, input samples hidden by the output layer.
    neighbours : (float or None, float or None)
        The frames before and after ``frames`` that were evaluated (not written) for the
        velocities at the ends (see :func:`usd_somigliana.usd.velocity_neighbours`).
    fingerprint : str
        SHA-256 (hex) of everything the written samples depend on: the bindings (see
        :func:`binding_fingerprint`), the world-space cage points, the prims' transforms and
        parameters at every frame evaluated, the prims' own points where the mode reads
        them, the frames, the neighbours, the outputs decided and the time codes per second.
        Equal fingerprints mean equal results, so a farm rerun can keep a chunk.
    bindings : dict of str to str
        Per prim path, its :func:`binding_fingerprint`.
    within : list of float or None
        The whole range the frames were baked as a chunk of, when one was given.
    """

    prims: list = field(default_factory=list)
    cages: list = field(default_factory=list)
    frames: list = field(default_factory=list)
    n_points: int = 0
    notes: dict = field(default_factory=dict)
    neighbours: tuple = (None, None)
    within: list | None = None
    fingerprint: str = ""
    bindings: dict = field(default_factory=dict)

    def note(self, path, text: str) -> None:
        self.notes.setdefault(Sdf.Path(str(path)), []).append(text)

    def lines(self) -> list[str]:
        """Every note as ``"<path>: <note>"``, prims and cages in report order."""
        return [f"{path}: {text}" for path, texts in self.notes.items() for text in texts]


# --- plans ------------------------------------------------------------------------------

@dataclass
class _Cage:
    prim: Usd.Prim
    n_points: int
    frames: np.ndarray = None  # (f, V, 3) float64 world-space points
    bound: bool = False        # the cage is itself a bound prim: its frames are its bake


@dataclass
class _Plan:
    """Everything about one bound prim that deform_stage reads before writing."""

    prim: Usd.Prim
    info: BindingInfo
    nbytes: int
    keys: list                 # per frame, the deform() keywords the kind reads (tuple)
    envelope: np.ndarray       # (f,)
    mode: str
    weight_name: str
    weights: np.ndarray | None = None       # (N,) when the primvar is not animated
    weights_animated: bool = False
    stretch_primvars: bool = False
    points_attr: Usd.Attribute = None
    inverses: np.ndarray = None             # (f, 4, 4) world to local
    outputs: Outputs | None = None          # what is written besides the points
    written: bool = True                    # False: a cage evaluated for others only
    name: str | None = None                 # the binding's name (None: the unnamed one)
    blended: bool = False                   # one of several bindings of its prim

    @property
    def path(self) -> Sdf.Path:
        return self.prim.GetPath()

    @property
    def label(self) -> str:
        return self.info.label

    @property
    def n(self) -> int:
        return len(self.info.rest_points)

    @property
    def needs_input(self) -> bool:
        return (self.mode == "additive" or bool(self.weight_name)
                or bool(np.any(self.envelope != 1.0)))


def _resolve_prims(stage: Usd.Stage, prims) -> list:
    if prims is None:
        found = bound_prims(stage)
        if not found:
            raise ValueError(f"the stage has no prim with {SCHEMA_NAME} applied: nothing to "
                             f"deform (bind first)")
        return found
    if isinstance(prims, (str, Sdf.Path, Usd.Prim)):
        prims = [prims]
    out, seen = [], set()
    for p in prims:
        path = p.GetPath() if isinstance(p, Usd.Prim) else p
        if not isinstance(path, (str, Sdf.Path)):
            raise ParameterError("prims", f"must be prim paths (str or Sdf.Path); got {p!r}")
        path = Sdf.Path(str(path))
        if not path.IsAbsolutePath() or not path.IsPrimPath():
            raise ParameterError("prims", f"must be absolute prim paths; got {str(p)!r}")
        if path in seen:
            raise ParameterError("prims", f"lists {path} more than once")
        seen.add(path)
        prim = stage.GetPrimAtPath(path)
        if not prim:
            raise ParameterError("prims", f"{path} does not exist on the stage", sep=": ")
        out.append(prim)
    if not out:
        raise ParameterError("prims", "is empty: give at least one bound prim (or None for all)")
    return out


def _cage_of(prim: Usd.Prim, name: str | None = None) -> Usd.Prim | None:
    """The prim a bound prim's ``somigliana:cage`` (of its binding ``name``) targets (None
    when it targets nothing)."""
    rel = prim.GetRelationship(property_name(CAGE, name))
    targets = rel.GetForwardedTargets() if rel else []
    cage = prim.GetStage().GetPrimAtPath(targets[0]) if targets else None
    return cage if cage else None


def _with_cages(targets: list) -> tuple[list, set]:
    """The prims to evaluate for ``targets``: each one after the bound cages it rides on
    (a cage that is itself a bound prim is evaluated first, at the same frames), and the
    paths of those added only to drive others (evaluated, not written).

    Raises
    ------
    ValueError
        If the cages form a cycle (naming its prims in order).
    """
    order, added, state = [], set(), {}        # state: 1 on the path, 2 done
    given = {p.GetPath() for p in targets}

    def visit(prim, path_so_far):
        path = prim.GetPath()
        if state.get(path) == 2:
            return
        if state.get(path) == 1:
            loop = path_so_far[path_so_far.index(path):] + [path]
            raise ValueError("the cages form a cycle: " + " -> ".join(map(str, loop))
                             + " (each is bound to the next); no order can evaluate them")
        state[path] = 1
        for name in binding_names(prim):
            cage = _cage_of(prim, name)
            if cage is not None and has_binding(cage):
                visit(cage, path_so_far + [path])
        state[path] = 2
        order.append(prim)
        if path not in given:
            added.add(path)

    for prim in targets:
        visit(prim, [])
    return order, added


def _plan_prim(prim: Usd.Prim, frames: list, overrides: dict) -> list:
    """Read and check a bound prim's bindings and parameters (nothing is written): one plan
    per binding, the unnamed one first, then the named ones in apiSchemas order."""
    names = binding_names(prim) or [None]
    plans = [_plan_binding(prim, name, frames, overrides) for name in names]
    for plan in plans:
        plan.blended = len(plans) > 1
    return plans


def _plan_binding(prim: Usd.Prim, name, frames: list, overrides: dict) -> _Plan:
    """The plan of one binding of a prim (see :func:`_plan_prim`)."""
    path = prim.GetPath()
    if prim.IsInstanceProxy():
        raise ValueError(f"{path} is an instance proxy: instancing ignores per-prim "
                         f"overrides, so its deformed points cannot be written; make the "
                         f"instance non-instanceable")
    info = read_binding_info(prim, name)  # ValueError naming the prim and every problem
    nbytes = info.coordinate_bytes(itemsize=4)  # the float32 binding _unit_binding reads
    params = [read_parameters(prim, t, name=name) for t in frames]
    if overrides:
        params = [replace(p, **overrides) for p in params]
    first = params[0]
    entry = kind(info.coordinates)
    plan = _Plan(prim=prim, info=info, nbytes=nbytes,
                 keys=[tuple(p.deform_arguments(entry).items()) for p in params],
                 envelope=np.array([p.envelope for p in params], dtype=np.float64),
                 mode=first.mode, weight_name=first.weight_primvar,
                 stretch_primvars=first.stretch_primvars, name=name)
    if plan.weight_name:
        primvar = UsdGeom.PrimvarsAPI(prim).GetPrimvar(plan.weight_name)
        plan.weights_animated = bool(primvar) and primvar.ValueMightBeTimeVarying()
        if plan.weights_animated:
            for t in frames:
                info.weights(t)  # ValueError naming the primvar and the time
        else:
            plan.weights = info.weights(frames[0])
    based = UsdGeom.PointBased(prim)
    plan.points_attr = based.GetPointsAttr()
    query = Usd.AttributeQuery(plan.points_attr)
    for t in frames:
        value = query.Get(Usd.TimeCode(t))
        count = 0 if value is None else len(value)
        if count != plan.n:
            raise ValueError(f"{path} has {count} points at {describe_time(t)}, the binding "
                             f"{'' if name is None else name + ' '}{plan.n}: its point count "
                             f"changed since bind; rebind")
    return plan


def _stretch_rest(plan: _Plan, override: bool | None) -> np.ndarray | None:
    """The prim's local points at bind time, when its stretch primvars are baked."""
    wanted = plan.stretch_primvars if override is None else override
    if not wanted:
        return None
    inverse = np.linalg.inv(plan.info.geom_bind_transform)
    return plan.info.rest_points @ inverse[:3, :3] + inverse[3, :3]


def _transforms(cages: dict, plans: list, frames: list) -> dict:
    """Per frame world transforms of the cages and the prims (one XformCache per frame)."""
    cache = UsdGeom.XformCache()
    prims = [c.prim for c in cages.values()] + [p.prim for p in plans]
    out = {prim.GetPath(): np.empty((len(frames), 4, 4)) for prim in prims}
    for i, t in enumerate(frames):
        cache.SetTime(Usd.TimeCode(t))
        for prim in prims:
            out[prim.GetPath()][i] = np.array(cache.GetLocalToWorldTransform(prim))
    return out


def _check_invertible(path: Sdf.Path, matrices: np.ndarray, frames: list) -> np.ndarray:
    """Inverses of (f, 4, 4) row-vector affine transforms; ValueError when singular."""
    m = matrices[:, :3, :3]
    det = np.linalg.det(m)
    scale = np.prod(np.linalg.norm(m, axis=2), axis=1)
    bad = ~(np.abs(det) > tol.SINGULAR_TRANSFORM * scale)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"{path} has a singular world transform at {describe_time(frames[i])} "
                         f"(determinant {det[i]:g}, a zero scale?): its points cannot be "
                         f"written in its local space")
    return np.linalg.inv(matrices)


def _read_cage(cage: _Cage, matrices: np.ndarray, frames: list, plans: list) -> None:
    """World-space cage points per frame, with the checks of the cage against each binding."""
    prim, path = cage.prim, cage.prim.GetPath()
    mesh = UsdGeom.Mesh(prim)
    query = Usd.AttributeQuery(mesh.GetPointsAttr())
    V = cage.n_points
    out = np.empty((len(frames), V, 3))
    for i, t in enumerate(frames):
        value = query.Get(Usd.TimeCode(t))
        count = 0 if value is None else len(value)
        if count != V:
            raise ValueError(f"cage {path} has {count} points at {describe_time(t)}, the "
                             f"binding of {plans[0].path} has {V}: the cage topology "
                             f"changed since bind; rebind")
        local = np.asarray(value, dtype=np.float64).reshape(V, 3)
        out[i] = local @ matrices[i, :3, :3] + matrices[i, 3, :3]
    bad = ~np.isfinite(out).all(axis=2)
    if bad.any():
        i, v = (int(x) for x in np.argwhere(bad)[0])
        raise ValueError(f"cage {path} has non-finite points in world space at "
                         f"{describe_time(frames[i])} (point {v}; {int(bad.sum())} in all)")
    cage.frames = out
    counts, indices = mesh.GetFaceVertexCountsAttr(), mesh.GetFaceVertexIndicesAttr()
    if counts.ValueMightBeTimeVarying() or indices.ValueMightBeTimeVarying():
        for plan in plans:
            mirrored = is_mirror(plan.info.cage_bind_transform)
            for t in frames:
                try:
                    faces = cage_triangles(prim, t, mirrored=mirrored)
                except ValueError as exc:
                    raise ValueError(f"{exc} (at {describe_time(t)}, bound to "
                                     f"{plan.path})") from exc
                if not np.array_equal(faces, plan.info.cage_faces):
                    raise ValueError(f"cage {path} topology at {describe_time(t)} differs from "
                                     f"the binding of {plan.path}: the cage topology "
                                     f"changed since bind; rebind")


def _cage_samples_note(cage: _Cage, frames: list, report: DeformReport) -> None:
    """Note frames outside the authored animation of the cage points or transforms."""
    prim = cage.prim
    ranges = []
    points = UsdGeom.Mesh(prim).GetPointsAttr().GetTimeSamples()
    if points:
        ranges.append(("points", points[0], points[-1]))
    xform_times = _transform_samples(prim)
    if xform_times:
        ranges.append(("transforms", min(xform_times), max(xform_times)))
    for what, lo, hi in ranges:
        outside = [t for t in frames if t < lo or t > hi]
        if outside:
            report.note(prim.GetPath(),
                        f"{len(outside)} of the frames (from {outside[0]:g} to "
                        f"{outside[-1]:g}) are outside the authored samples of the cage's "
                        f"{what} ({lo:g} to {hi:g}): USD holds the first or last value "
                        f"there, so the cage does not move")


def _animation_span(targets: list) -> tuple | None:
    """(first, last) authored time sample of anything that moves the deformed points of the
    prims: every attribute of the prims and of their cages, and the transforms of their
    ancestors; None when nothing is time sampled."""
    prims = list(targets)
    for prim in targets:
        for name in binding_names(prim) or [None]:
            cage = _cage_of(prim, name)
            if cage is not None:
                prims.append(cage)
    times: list = []
    for prim in prims:
        for attr in prim.GetAttributes():
            samples = attr.GetTimeSamples()
            if samples:
                times += [samples[0], samples[-1]]
        times += _transform_samples(prim)
    return (min(times), max(times)) if times else None


def _transform_samples(prim: Usd.Prim) -> list:
    """The authored time samples of the transforms of a prim and its ancestors."""
    times = []
    while prim and not prim.IsPseudoRoot():
        xformable = UsdGeom.Xformable(prim)
        if xformable:
            times += xformable.GetTimeSamples()
        prim = prim.GetParent()
    return times


def _hash_arrays(h, *arrays) -> None:
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())


def binding_fingerprint(info: BindingInfo) -> str:
    """SHA-256 (hex) of what a stored binding was computed from and how it is laid out.

    Covers the coordinate kind, the format version, the bind time, the rest points, the
    rest cage (points and triangles), both bind transforms, the coordinate array sizes (for
    a compressed binding also its tolerance and stored size) and the extension data (the
    ``somigliana:extended*`` arrays). Binding is deterministic, so
    two bindings with equal fingerprints hold the same coordinates; the coordinate arrays
    themselves (gigabytes for a production prim) are not read.
    """
    h = hashlib.sha256(b"usd_somigliana binding 1\0")
    h.update(f"{info.coordinates}|{info.format_version}|{info.bind_time}|"
             f"{info.coordinate_bytes()}|{info.cage_topology_hash}".encode())
    if info.compressed:     # the tolerance and the stored layout's size (not its values)
        h.update(f"|{info.tolerance!r}|{info.stored_bytes}".encode())
    _hash_arrays(h, info.rest_points, info.cage_rest_points, info.cage_faces,
                 info.geom_bind_transform, info.cage_bind_transform)
    for name in OPTIONAL_BIND_DATA:
        attr = info.prim.GetAttribute(property_name(name, info.name))
        value = attr.Get() if attr and attr.HasAuthoredValue() else None
        h.update(name.encode())
        if value is not None:
            _hash_arrays(h, np.asarray(value))
    return h.hexdigest()


def combined_fingerprint(fingerprints: list) -> str:
    """One prim's fingerprint from [(binding name, binding fingerprint)] of its bindings:
    the binding's own for a prim with only the unnamed binding (as before named bindings
    existed), else a SHA-256 of them all."""
    if len(fingerprints) == 1 and fingerprints[0][0] is None:
        return fingerprints[0][1]
    h = hashlib.sha256(b"usd_somigliana bindings 1\0")
    for name, fp in fingerprints:
        h.update(f"{name}|{fp}\0".encode())
    return h.hexdigest()


def prim_fingerprint(prim: Usd.Prim) -> str:
    """The fingerprint a bake records for a bound prim: :func:`binding_fingerprint` of its
    binding, combined over its bindings when it has several (:func:`combined_fingerprint`).

    Raises
    ------
    ValueError
        If a binding cannot be read.
    """
    return combined_fingerprint([(name, binding_fingerprint(read_binding_info(prim, name)))
                                 for name in binding_names(prim) or [None]])


def _fingerprint(plans: list, cages: dict, frames_eval: list, written: tuple,
                 per_second: float) -> tuple[str, dict]:
    """The run's fingerprint and the prims' binding fingerprints (see DeformReport)."""
    h = hashlib.sha256(b"usd_somigliana deform 1\0")
    h.update(repr((list(frames_eval), tuple(written), float(per_second))).encode())
    per_prim: dict = {}
    for plan in plans:
        fp = binding_fingerprint(plan.info)
        per_prim.setdefault(str(plan.path), []).append((plan.name, fp))
        out = plan.outputs
        h.update(repr((str(plan.path), plan.name, fp, plan.keys, plan.mode, plan.weight_name,
                       str(plan.info.cage_path), [t.name for t in out.normals],
                       [str(name) for name, _ in out.blocks],
                       out.stretch_rest is not None)).encode())
        _hash_arrays(h, plan.envelope, plan.inverses)
        for target in out.normals:
            if target.groups is not None:
                _hash_arrays(h, target.groups.indptr, target.groups.indices)
        if plan.weights is not None:
            _hash_arrays(h, plan.weights)
        if out.widths is not None:
            attr, animated, static = out.widths
            for t in (frames_eval if animated else []):
                _hash_arrays(h, np.asarray(attr.Get(Usd.TimeCode(t)) or [], dtype=np.float32))
            if static is not None:
                _hash_arrays(h, np.asarray(static, dtype=np.float32))
        if plan.needs_input or plan.blended:
            query = Usd.AttributeQuery(plan.points_attr)
            for t in frames_eval:
                _hash_arrays(h, np.asarray(query.Get(Usd.TimeCode(t)), dtype=np.float32))
                if plan.weights_animated:
                    _hash_arrays(h, plan.info.weights(t))
    for path, cage in cages.items():
        h.update(str(path).encode())
        _hash_arrays(h, cage.frames)
    bindings = {path: combined_fingerprint(fps) for path, fps in per_prim.items()}
    return h.hexdigest(), bindings


# --- evaluation -------------------------------------------------------------------------

def _unit_binding(plans: list):
    """One binding for several prims on one rest cage: their rows stacked."""
    # float32, as stored: deform then multiplies in float32, with no widened copy in memory
    bindings = [read_binding(plan.prim, dtype=np.float32, name=plan.name)[0] for plan in plans]
    if len(bindings) == 1:
        return bindings[0]
    joined = type(bindings[0]).concatenate(bindings)
    joined.extension = Extension.join([b.extension for b in bindings],
                                      [b.n_points for b in bindings])
    return joined


def _units(plans: list) -> list:
    """Split the prims of one cage into lists deformed by one (concatenated) binding."""
    units: list = []
    open_units: dict = {}
    for plan in plans:
        info = plan.info
        if info.compressed:     # compressed bindings are not stacked: each is a unit
            units.append([plan])
            continue
        key = (info.coordinates, info.cage_rest_points.tobytes(), info.cage_faces.tobytes(),
               tuple(plan.keys))
        unit = open_units.get(key)
        if unit is None or unit[0] + plan.nbytes > UNIT_BYTES:
            unit = [0, []]
            open_units[key] = unit
            units.append(unit[1])
        unit[0] += plan.nbytes
        unit[1].append(plan)
    return units


def _frame_groups(keys: list) -> list:
    """[(key, frame indices)] of equal deform parameters, in order of first appearance."""
    groups: dict = {}
    for i, key in enumerate(keys):
        groups.setdefault(key, []).append(i)
    return list(groups.items())


def _non_finite_data(binding, lo: int, hi: int) -> list:
    """The stored arrays (names after ``somigliana:``) that hold non-finite numbers for the
    rows lo..hi of a unit's binding (a compressed binding is alone in its unit: all of it)."""
    if isinstance(binding, CompressedBinding):
        pieces = {"compressed:leftFactors": binding.leaf_u,
                  "compressed:rightFactors": binding.block_vt}
        return [name for name, arrays in pieces.items()
                if not all(np.isfinite(a).all() for a in arrays)]
    if isinstance(binding, NestedBinding):
        return [f"nested:{name}" for name, array in binding.arrays().items()
                if name.endswith("Factors") and not np.isfinite(array).all()]
    vertex, face = binding.fields()
    return [name for name, array in (("vertexCoordinates", vertex), ("faceCoordinates", face))
            if not np.isfinite(array[lo:hi]).all()]


def _raise_not_finite(unit: list, binding, offsets, cage: _Cage, t: float) -> None:
    """Say why a deformation is not finite: a binding holding non-finite numbers (named), or
    else the cage at that frame."""
    for plan, lo, hi in zip(unit, offsets[:-1], offsets[1:]):
        for name in _non_finite_data(binding, lo, hi):
            raise ValueError(f"the binding of {plan.path} holds non-finite numbers in "
                             f"somigliana:{name}, so its deformed points are not finite; "
                             f"rebind it ('usdsomigliana check' reports the binding)")
    raise ValueError(f"the deformation of {', '.join(str(p.path) for p in unit)} by cage "
                     f"{cage.prim.GetPath()} is not finite at {describe_time(t)} (is the cage "
                     f"degenerate there?)")


def _local(plan: _Plan, world: np.ndarray, rest: np.ndarray, i: int) -> np.ndarray:
    """A binding's (n, 3) result at frame i in the prim's local space: its deformed points
    (mode replace) or its displacement of the rest points (mode additive)."""
    inv = plan.inverses[i]
    if plan.mode == "replace":
        return world @ inv[:3, :3] + inv[3, :3]
    return (world - rest) @ inv[:3, :3]


def _finish_prim(plan: _Plan, world: np.ndarray, rest: np.ndarray, frames: list, a: int):
    """(m, n, 3) float32 local output points of one prim for frames a .. a + m - 1.

    Reads the prim's own points and weights at each frame when the mode needs them (Usd API:
    call outside any Sdf.ChangeBlock).
    """
    m = world.shape[0]
    out = np.empty(world.shape, dtype=np.float32)
    needs_input = plan.needs_input
    query = Usd.AttributeQuery(plan.points_attr) if needs_input else None
    for j in range(m):
        i = a + j
        t = frames[i]
        moved = _local(plan, world[j], rest, i)
        if not needs_input:
            out[j] = moved
            continue
        own = np.asarray(query.Get(Usd.TimeCode(t)), dtype=np.float64).reshape(-1, 3)
        w = plan.envelope[i]
        if plan.weight_name:
            mask = plan.info.weights(t) if plan.weights_animated else plan.weights
            w = (w * mask)[:, None]
        if plan.mode == "replace":
            out[j] = own + w * (moved - own)
        else:
            out[j] = own + w * moved
    return out


# --- the evaluator ----------------------------------------------------------------------

def deform_stage(stage: Usd.Stage, frames, layer: Sdf.Layer, *, prims=None,
                 poisson_ratio: float | None = None, bulge: float | None = None,
                 blend: float | None = None, save_every: int | None = None,
                 progress: bool | Callable[[int, int], None] | None = None,
                 stretch_primvars: bool | None = None, within=None) -> DeformReport:
    """Deform the bound prims of a stage at frames and write the result into a layer.

    Parameters
    ----------
    stage : Usd.Stage
        The input: the bound prims, their cages and their animation. Never modified.
    frames : str or iterable of float
        A frame spec (see :func:`parse_frames`) or time codes; sorted and de-duplicated.
    layer : Sdf.Layer
        Where the results go, as ``over`` prim specs at the stage's prim paths: sublayer it
        over the stage's root layer (or the root layer under it) to see them. It must not be
        one of the layers the stage composes (the samples written would become the input of
        later frames, and the input layers stay untouched).
    prims : iterable of str, Sdf.Path or Usd.Prim, optional
        The bound prims to deform and write (default: every prim with
        SomiglianaBindingAPI); the bound cages they ride on are evaluated too.
    poisson_ratio : float in (-1, 0.5), optional
        Replaces the authored ``somigliana:poissonRatio`` at every frame (somigliana only).
    bulge : float >= 0, optional
        Replaces ``somigliana:bulge``.
    blend : float in [0, 1], optional
        Replaces ``somigliana:blend``.
    save_every : int > 0, optional
        When the layer is a crate file (.usdc, or .usd written as crate), ``layer.Save()``
        after every ``save_every`` frames and at the end: bounds memory on long shots. Text
        layers are saved only by the caller (each save rewrites the whole file).
    progress : bool or callable(done, total), optional
        None/False: silent; True: a bar on stderr when it is a terminal; a callable receives
        the (prim, frame) pairs done and their total.
    stretch_primvars : bool, optional
        Bake (True) or not (False) ``primvars:somigliana:stretch`` and
        ``primvars:somigliana:principalStretch`` for every Mesh; default: as each binding's
        ``somigliana:stretchPrimvars`` says.
    within : str or iterable of float, optional
        The whole range this bake is one chunk of (a frame spec or time codes; default:
        ``frames``), in which ``frames`` must be one run of consecutive frames. The
        velocities at the first and last frame written are differenced with the
        neighbouring frames of ``within``, evaluated but not written, and at the ends of
        ``within`` with the frame one spacing further out where the animation reaches it
        (:func:`usd_somigliana.usd.velocity_neighbours`): chunks baked separately then
        equal one bake of the whole range.

    Returns
    -------
    DeformReport

    Raises
    ------
    ValueError
        Before anything is written: an argument is invalid; a prim is missing, not bound,
        an instance proxy, or its binding is unusable (cage missing, not a closed triangle
        mesh, cage topology or point count changed since bind, the prim's point count
        changed: :func:`usd_somigliana.usd.read_binding`'s problems, naming the prim); a
        parameter is out of range at a frame; the weight primvar is invalid; the prim's
        point count at a frame differs from the binding's; the cage's point count or
        topology at a frame differs; the cage has non-finite world-space points at a frame;
        a world transform is singular; the cages form a cycle. During the
        evaluation (earlier frames may then be in ``layer``): the deformation fails
        (``rotationBlend = cayley`` at 180 degrees) or is not finite.

    Notes
    -----
    Per frame t and prim, with M(t) its local-to-world transform (row vectors), the rest
    points x0 and the world cage C(t) (points time samples through the transforms of the
    cage and its ancestors), y(t) = deform(binding, C(t)) in world space, w(t) = envelope(t)
    times the per-point weight mask (1 without one), and p(t) the prim's own local points:

    - replace mode: points(t) = p(t) + w(t) (y(t) M(t)^-1 - p(t)), a lerp between the input
      and the deformed points;
    - additive mode: points(t) = p(t) + w(t) (y(t) - x0) M3(t)^-1, the displacement the cage
      gives the rest points, carried to the prim's own animated points.

    ``extent`` is ``UsdGeom.PointBased.ComputeExtent`` of the written points (padded by half
    the largest width for prims with ``widths``). Authored ``normals`` and
    ``primvars:normals`` with vertex or varying interpolation become area-weighted vertex
    normals of the written points; faceVarying ones are, per face-vertex, the area-weighted
    normals of the faces around its point whose input normal there agrees with its own
    (``tolerances.FACE_VARYING_SMOOTH_COS``; the input normals of the first frame), so hard
    edges stay hard. ``orientation = leftHanded`` flips them; hole faces do not contribute.
    Other normals (uniform, constant, elementSize > 1, prims without faces) are blocked by
    a value block in ``layer``, which hides weaker time samples too. ``velocities`` are
    differences of the written points over neighbouring frames times timeCodesPerSecond.
    Other primvars (UVs, ...) are not touched.

    A cage that is itself a bound prim (a fine cage riding a coarse one) is evaluated first,
    at the same frames, and the prims it drives see its baked points (its written float32
    points in world space), as a bake of the cage read back by a second bake would give;
    with ``prims``, the cages the given prims need are evaluated too but not written.

    Frames outside the cage's authored samples see its first or last pose (USD holds the
    end values); the report notes it. Prims on one cage with the same rest cage, coordinate
    kind and parameters are deformed together, in batches of frames of bounded size
    (:data:`BATCH_BYTES`), one deform call per group of frames with equal parameters. The
    bindings are read as stored, in float32, so the product is float32 too (the precision
    :func:`usd_somigliana.deform` follows), like USD's points.
    """
    if not isinstance(stage, Usd.Stage):
        raise ParameterError("stage", f"must be a Usd.Stage; got {type(stage).__name__}")
    if not isinstance(layer, Sdf.Layer):
        raise ParameterError("layer", f"must be an Sdf.Layer; got {type(layer).__name__}")
    if layer in stage.GetUsedLayers():
        raise ValueError(f"layer {layer.identifier} is one of the layers of the stage: "
                         f"deform_stage writes into a separate layer (the input layers stay "
                         f"untouched, and written samples would feed later frames); create a "
                         f"new layer and sublayer it over the input afterwards")
    if not layer.permissionToEdit:
        raise ValueError(f"layer {layer.identifier} does not permit edits")
    if save_every is not None and (isinstance(save_every, bool)
                                   or not isinstance(save_every, (int, np.integer))
                                   or save_every < 1):
        raise ParameterError("save_every", f"must be a positive int or None; got {save_every!r}")
    return _run(stage, frames, layer, prims, poisson_ratio, bulge, blend, save_every, progress,
                stretch_primvars, within)


def plan_deform(stage: Usd.Stage, frames, *, prims=None, poisson_ratio: float | None = None,
                bulge: float | None = None, blend: float | None = None,
                stretch_primvars: bool | None = None, within=None) -> DeformReport:
    """Read and check what :func:`deform_stage` would do, and write nothing.

    Takes the arguments of :func:`deform_stage` (without the layer) and raises what it
    raises before writing. The report has every field a bake's report has but the notes
    the writing adds: in particular :attr:`DeformReport.fingerprint`, which a farm run
    compares with the one recorded in an existing chunk to keep it.
    """
    if not isinstance(stage, Usd.Stage):
        raise ParameterError("stage", f"must be a Usd.Stage; got {type(stage).__name__}")
    return _run(stage, frames, None, prims, poisson_ratio, bulge, blend, None, None,
                stretch_primvars, within)


def _run(stage, frames, layer, prims, poisson_ratio, bulge, blend, save_every, progress,
         stretch_primvars, within) -> DeformReport:
    stride = frame_stride(within if within is not None else frames)
    frames = as_frames(frames)
    given_within = within is not None
    within = frames if within is None else as_frames(within, "within")
    given = {"poisson_ratio": poisson_ratio, "bulge": bulge, "blend": blend}
    overrides = {p.name: p.check(given[p.name]) for p in OVERRIDABLE if given[p.name] is not None}
    if stretch_primvars is not None:
        stretch_primvars = check_bool(stretch_primvars, "stretch_primvars")
    targets, drivers = _with_cages(_resolve_prims(stage, prims))
    before, after = velocity_neighbours(frames, within, _animation_span(targets), stride)
    evaluated = [t for t in (before,) if t is not None] + frames + \
        [t for t in (after,) if t is not None]
    written = (int(before is not None), int(before is not None) + len(frames))
    total = len(targets) * len(evaluated)
    reporter = make_progress(progress, total, "deform")  # validates progress
    try:
        report = _deform(stage, evaluated, written, layer, targets, overrides, save_every,
                         reporter, stretch_primvars, drivers)
    finally:
        reporter.close()
    report.neighbours = (before, after)
    report.within = list(within) if given_within else None
    return report


def _deform(stage, evaluated, written, layer, targets, overrides, save_every, reporter,
            stretch_primvars=None, drivers=frozenset()) -> DeformReport:
    """Deform at the frames ``evaluated``; write those of indices written[0]..written[1].

    ``targets`` lists every cage before the prims it drives (:func:`_with_cages`); those in
    ``drivers`` are evaluated for them and not written."""
    frames = evaluated[written[0]:written[1]]
    report = DeformReport(frames=list(frames))
    # 1. Read and check everything (nothing is written before this block ends).
    plans = [plan for prim in targets for plan in _plan_prim(prim, evaluated, overrides)]
    for plan in plans:
        plan.written = plan.path not in drivers
    cages: dict = {}
    for plan in plans:
        cage_path = plan.info.cage_path
        if cage_path not in cages:
            cages[cage_path] = _Cage(prim=plan.info.cage,
                                     n_points=len(plan.info.cage_rest_points))
        elif len(plan.info.cage_rest_points) != cages[cage_path].n_points:
            raise ValueError(f"{plan.path} was bound to cage {cage_path} with "
                             f"{len(plan.info.cage_rest_points)} points, another prim with "
                             f"{cages[cage_path].n_points}: rebind them to the current cage")
    deformed = {plan.path for plan in plans}
    for cage_path, cage in cages.items():
        cage.bound = cage_path in deformed      # its frames are its own bake (step 2)
    matrices = _transforms(cages, plans, evaluated)
    for cage_path, cage in cages.items():
        _read_cage(cage, matrices[cage_path], evaluated,
                   [p for p in plans if p.info.cage_path == cage_path])
    velocities = len(evaluated) > 1
    outputs: dict = {}                  # one per prim: its first binding decides them
    for plan in plans:
        plan.inverses = _check_invertible(plan.path, matrices[plan.path], evaluated)
        if plan.path not in outputs:
            outputs[plan.path] = plan_outputs(
                plan.prim, plan.n, frames,
                (lambda text, path=plan.path: report.note(path, text))
                if plan.written else (lambda text: None),
                stretch_rest=_stretch_rest(plan, stretch_primvars), velocities=velocities)
        plan.outputs = outputs[plan.path]
    for cage in cages.values():
        if not cage.bound:
            _cage_samples_note(cage, frames, report)
    if overrides:
        for plan in plans:
            used = kind(plan.info.coordinates).parameters
            ignored = [p.usd_name for p in OVERRIDABLE if p.name not in used]
            if ignored:
                report.note(plan.path, f"{plan.info.coordinates} coordinates ignore the "
                                       f"{join_words(ignored)} overrides")
    report.prims = list(dict.fromkeys(plan.path for plan in plans if plan.written))
    report.cages = list(cages)
    report.n_points = sum({plan.path: plan.n for plan in plans if plan.written}.values())
    per_second = stage.GetTimeCodesPerSecond()
    report.fingerprint, report.bindings = _fingerprint(plans, cages, evaluated, written,
                                                       per_second)
    if layer is None:  # plan_deform: nothing is written
        return report

    # 2. Write.
    specs = prepare_layer(layer, {plan.path: plan.outputs for plan in plans if plan.written},
                          frames, report.note, velocities=velocities)
    save = save_every is not None and not layer.anonymous and bool(layer.realPath) \
        and is_crate(layer)
    done = 0
    # The prims of a cage after those of the cage it rides on (targets are in that order).
    feeds = {path: (cage, matrices[path]) for path, cage in cages.items() if cage.bound}
    order = list(dict.fromkeys(plan.info.cage_path for plan in plans))
    blends = {path: _Blend([p for p in plans if p.path == path])
              for path in dict.fromkeys(p.path for p in plans if p.blended)}
    for cage_path in order:
        for unit in _units([p for p in plans if p.info.cage_path == cage_path]):
            done = _deform_unit(unit, cages[cage_path], evaluated, written, layer, specs,
                                per_second, save_every if save else None, reporter, done,
                                feeds, blends)
    if save:
        save_layer(layer)
    return report


def _deform_unit(unit: list, cage: _Cage, frames: list, written: tuple, layer: Sdf.Layer,
                 specs: dict, per_second: float, save_every: int | None, reporter,
                 done: int, feeds: dict, blends: dict) -> int:
    """Deform one unit over all frames and write its prims' samples; a prim that is the
    cage of others (in ``feeds``: path -> (its _Cage, its world transforms)) leaves its
    written points, in world space, as that cage's frames, as a bake of it read back would.
    A binding of a prim with several (in ``blends``: path -> _Blend) adds its share to the
    prim's blend, which is written (and fed) once its last binding is in."""
    binding = _unit_binding(unit)
    offsets = np.cumsum([0] + [plan.n for plan in unit])
    n_total = int(offsets[-1])
    step = max(1, BATCH_BYTES // max(1, 3 * 8 * n_total))
    if save_every is not None:
        step = min(step, save_every)
    velocities = {plan.path: Velocities(frames, per_second, written)
                  for plan in unit if not plan.blended}
    for plan in unit:
        if plan.path in feeds and not plan.blended:
            feeds[plan.path][0].frames = np.empty((len(frames), plan.n, 3))
    keys = unit[0].keys
    unsaved = 0
    for a in range(0, len(frames), step):
        check_terminated()
        b = min(len(frames), a + step)
        world = np.empty((b - a, n_total, 3))
        for key, idx in _frame_groups(keys[a:b]):
            try:
                world[idx] = deform(binding, cage.frames[a:b][idx], **dict(key))
            except ValueError as exc:
                raise ValueError(f"deforming {', '.join(p.label for p in unit)} at "
                                 f"{describe_time(frames[a + idx[0]])}: {exc}") from exc
        bad = ~np.isfinite(world).all(axis=(1, 2))
        if bad.any():
            t = frames[a + int(np.flatnonzero(bad)[0])]
            _raise_not_finite(unit, binding, offsets, cage, t)
        samples = []  # (path, time, value): built with Usd reads, written with Sdf only
        for plan, lo, hi in zip(unit, offsets[:-1], offsets[1:]):
            if plan.blended:
                blends[plan.path].add(plan, world[:, lo:hi], binding.points[lo:hi], frames, a)
                continue
            local = _finish_prim(plan, world[:, lo:hi], binding.points[lo:hi], frames, a)
            if plan.path in feeds:
                _feed(feeds[plan.path], local, a, b)
            if plan.written:
                samples += prim_samples(plan.outputs, specs[plan.path], local, frames, a,
                                        velocities[plan.path])
        write_samples(layer, samples)
        unsaved += b - a
        if save_every is not None and unsaved >= save_every:
            save_layer(layer)
            unsaved = 0
        done += (b - a) * len(unit)
        reporter(done)
    for plan in unit:
        blend = blends.get(plan.path) if plan.blended else None
        if blend is not None and blend.done(plan):
            blend.finish(frames, written, per_second, layer, specs, feeds, step)
            del blends[plan.path]
    return done


def _feed(feed: tuple, local: np.ndarray, a: int, b: int) -> None:
    """Store a bound cage's output points of frames a .. b - 1 as its world-space frames."""
    fed, matrices = feed
    if fed.frames is None:
        fed.frames = np.empty((len(matrices), local.shape[1], 3))
    m = matrices[a:b]
    fed.frames[a:b] = np.asarray(local, dtype=np.float64) @ m[:, :3, :3] + m[:, None, 3, :3]


class _Blend:
    """The bindings of one prim blended (docs/theory.md section 12): each binding adds
    ``envelope w (target - input)`` with its weight ``w`` (its primvar, or 1). Held: the
    sum of ``envelope w x`` over the bindings (x: the deformed points in replace mode, the
    displacement in additive mode), float32 like the points written, so that a blend holds
    about the size of its result; and each binding's mode, envelopes and weights (per point,
    or per frame where animated), from which the share of the input the replace bindings
    take and the sum of the weights come when the prim is written: ``input + (sum - share
    input) / max(1, sum of w)``. A prim with one binding is not blended (its weight stays
    the mask it always was)."""

    def __init__(self, plans: list):
        self.plans = plans
        self.pending = {id(p) for p in plans}
        self.first = plans[0]
        self.moved = None           # (f, n, 3) float32: the sum of envelope w x

    @staticmethod
    def _weights(plan: _Plan, frames: list, i: int) -> np.ndarray:
        if not plan.weight_name:
            return np.ones(plan.n)
        return plan.info.weights(frames[i]) if plan.weights_animated else plan.weights

    def add(self, plan: _Plan, world: np.ndarray, rest: np.ndarray, frames: list, a: int):
        """Add one binding's world-space deformed points of frames a .. a + m - 1."""
        if self.moved is None:
            self.moved = np.zeros((len(frames), plan.n, 3), dtype=np.float32)
        for j in range(world.shape[0]):
            i = a + j
            x = _local(plan, world[j], rest, i)
            ew = plan.envelope[i] * self._weights(plan, frames, i)
            self.moved[i] += ew[:, None] * x

    def done(self, plan: _Plan) -> bool:
        """Mark a binding's unit finished; True once every binding of the prim is in."""
        self.pending.discard(id(plan))
        return not self.pending

    def finish(self, frames: list, written: tuple, per_second: float, layer, specs: dict,
               feeds: dict, step: int) -> None:
        """Write the blended points (and feed the prim as a cage) frame batch by batch."""
        plan = self.first
        query = Usd.AttributeQuery(plan.points_attr)
        velocities = Velocities(frames, per_second, written)
        for a in range(0, len(frames), step):
            check_terminated()
            b = min(len(frames), a + step)
            local = np.empty((b - a, plan.n, 3), dtype=np.float32)
            for j in range(b - a):
                i = a + j
                own = np.asarray(query.Get(Usd.TimeCode(frames[i])),
                                 dtype=np.float64).reshape(-1, 3)
                share, weight = np.zeros(plan.n), np.zeros(plan.n)
                for p in self.plans:
                    w = self._weights(p, frames, i)
                    weight += w
                    if p.mode == "replace":
                        share += p.envelope[i] * w
                scale = 1.0 / np.maximum(1.0, weight)
                local[j] = own + (self.moved[i] - share[:, None] * own) * scale[:, None]
            if plan.path in feeds:
                _feed(feeds[plan.path], local, a, b)
            if plan.written:
                write_samples(layer, prim_samples(plan.outputs, specs[plan.path], local,
                                                  frames, a, velocities))
        self.moved = None
