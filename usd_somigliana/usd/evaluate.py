"""Time-sampled evaluation of cage bindings on a USD stage, baked into an override layer.

This module owns the stage-level deformer. :func:`deform_stage` reads the bound prims of a
stage (the SomiglianaBindingAPI data of :mod:`usd_somigliana.usd.binding`), reads the animated
cage in world space at every requested frame (its ``points`` time samples and the animated
transforms of the cage and its ancestors), evaluates :func:`usd_somigliana.deform` and writes
the result as time samples into a separate layer, the way DCCs bake deformers for USD
pipelines:

- ``points`` in each prim's local space at that frame, and ``extent``;
- ``normals`` recomputed from the deformed points (vertex, varying and faceVarying
  interpolation) or blocked when they cannot be recomputed;
- ``velocities`` in units per second from neighbouring output samples.

:func:`parse_frames` reads OpenUSD frame specs (``1001:1100x2``).

USD facts this module relies on (see USD_NOTES.md):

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

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
from pxr import Sdf, Tf, Usd, UsdGeom, UsdUtils, Vt

from .. import tolerances as tol
from .._progress import make_progress
from ..bindings import GreenBinding, MeanValueBinding, SomiglianaBinding
from ..parameters import parameter
from ..deform import deform
from .binding import (
    BindingInfo,
    BindingParameters,
    _attribute_spec,
    _is_mirror,
    bound_prims,
    cage_triangles,
    read_binding,
    read_binding_info,
    read_parameters,
)

__all__ = ["DeformReport", "deform_stage", "parse_frames"]

#: Frame values are rounded to this many decimals, so that a spec's accumulated strides
#: (1 + 7 x 0.1 = 1.7000000000000002) and the same frame written directly (1.7) are one frame.
FRAME_DECIMALS = 9

#: Most frames one spec may produce: guards against specs such as "1:1e12" that would
#: otherwise enumerate forever.
MAX_FRAMES = 1_000_000

#: Upper bound on the deformed points held per batch of frames (frames x points x 3 float64):
#: bounds the working memory on long shots whatever the point count (at least one frame).
BATCH_BYTES = 64 * 2 ** 20

#: Prims on one cage whose bindings together stay below this size are deformed by one
#: concatenated binding (one deform call per group of equal parameters, so the per-frame cage
#: analysis runs once for all of them); larger ones are deformed alone, so that concatenating
#: never doubles the memory of a large binding.
UNIT_BYTES = 256 * 2 ** 20

_BULGE_TYPE = {"solidAngle": "solid_angle", "sweptVolume": "swept_volume"}
_FACE_ROTATION = {"polar": "polar", "firstEdge": "first_edge"}

_T = Sdf.ValueTypeNames


# --- frame specs ------------------------------------------------------------------------

def parse_frames(spec: str) -> list[float]:
    """Frames of an OpenUSD frame spec, sorted and without duplicates.

    Parameters
    ----------
    spec : str
        Comma-separated parts, each ``FRAME``, ``START:END`` or ``START:ENDxSTRIDE`` as read
        by ``pxr.UsdUtils.TimeCodeRange.CreateFromFrameSpec`` (``1001``, ``1001:1100``,
        ``1001:1100x2``, ``1001:1010x0.25``, ``1, 5, 10:20``); spaces around parts are allowed.

    Returns
    -------
    list of float
        Ascending, unique, rounded to :data:`FRAME_DECIMALS` decimals.

    Raises
    ------
    ValueError
        If ``spec`` is not a string, is empty, has an empty or invalid part (zero stride,
        stride of the wrong sign, non-finite frames), or enumerates more than
        :data:`MAX_FRAMES` frames; the message names the spec.

    Examples
    --------
    >>> parse_frames("1:2x0.25")
    [1.0, 1.25, 1.5, 1.75, 2.0]
    >>> parse_frames("10, 1:3, 2")
    [1.0, 2.0, 3.0, 10.0]
    """
    if not isinstance(spec, str):
        raise ValueError(f"frames must be a frame spec string such as '1001:1100x2'; "
                         f"got {spec!r}")
    parts = [part.strip() for part in spec.split(",")]
    if not spec.strip():
        raise ValueError(f"frame spec {spec!r} is empty; give e.g. '1001:1100'")
    frames: set[float] = set()
    for part in parts:
        if not part:
            raise ValueError(f"frame spec {spec!r} has an empty part")
        try:
            r = UsdUtils.TimeCodeRange.CreateFromFrameSpec(part)
        except Tf.ErrorException as exc:
            raise ValueError(f"invalid frame spec {spec!r}: {part!r} is not FRAME, START:END "
                             f"or START:ENDxSTRIDE ({_tf_message(exc)})") from None
        start, end, stride = r.startTimeCode.GetValue(), r.endTimeCode.GetValue(), r.stride
        if not (math.isfinite(start) and math.isfinite(end)) or not r.IsValid():
            raise ValueError(f"invalid frame spec {spec!r}: {part!r} is not a finite range")
        count = math.floor((end - start) / stride + 1e-9) + 1
        if count > MAX_FRAMES:
            raise ValueError(f"frame spec {spec!r}: {part!r} has {count} frames, more than "
                             f"{MAX_FRAMES}")
        for t in r:
            frames.add(round(t.GetValue(), FRAME_DECIMALS) + 0.0)
    if not frames:
        raise ValueError(f"frame spec {spec!r} has no frames")
    return sorted(frames)


def _tf_message(exc: Exception) -> str:
    """The last quoted message of a Tf error (without file and line)."""
    text = str(exc).strip()
    if "'" in text:
        inner = text[text.find(" : ") + 3:] if " : " in text else text
        return inner.strip().strip("'")
    return text


def _as_frames(frames) -> list[float]:
    if isinstance(frames, str):
        return parse_frames(frames)
    if isinstance(frames, (int, float, np.number)) and not isinstance(frames, bool):
        frames = [frames]
    try:
        values = [float(t) for t in frames]
    except (TypeError, ValueError):
        raise ValueError(f"frames must be a frame spec or a list of numbers; got "
                         f"{frames!r}") from None
    if not values:
        raise ValueError("frames is empty: give at least one frame")
    bad = [t for t in values if not math.isfinite(t)]
    if bad:
        raise ValueError(f"frames must be finite; got {bad[0]!r}")
    return sorted({round(t, FRAME_DECIMALS) + 0.0 for t in values})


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
    """

    prims: list = field(default_factory=list)
    cages: list = field(default_factory=list)
    frames: list = field(default_factory=list)
    n_points: int = 0
    notes: dict = field(default_factory=dict)

    def note(self, path, text: str) -> None:
        self.notes.setdefault(Sdf.Path(str(path)), []).append(text)

    def lines(self) -> list[str]:
        """Every note as ``"<path>: <note>"``, prims and cages in report order."""
        return [f"{path}: {text}" for path, texts in self.notes.items() for text in texts]


# --- normals (numpy only) ---------------------------------------------------------------

@dataclass
class _Topology:
    """Face-vertex topology of a Mesh as corner arrays (C corners, F faces, n points)."""

    indices: np.ndarray        # (C,) point of each corner
    face: np.ndarray           # (C,) face of each corner
    starts: np.ndarray         # (F,) first corner of each face (corners of a face are a run)
    following: np.ndarray      # (C,) point of the following corner of the same face
    n_faces: int
    n_points: int
    holes: np.ndarray          # (F,) bool
    left_handed: bool
    point_faces: object = None  # sparse (n, F): how often face f uses point i

    def __post_init__(self):
        from scipy.sparse import csr_matrix

        self.point_faces = csr_matrix(
            (np.ones(self.indices.size), (self.indices, self.face)),
            shape=(self.n_points, self.n_faces))


def _mesh_topology(mesh: UsdGeom.Mesh, time: Usd.TimeCode, n: int):
    """(_Topology, None) or (None, why the normals cannot be recomputed)."""
    counts_attr, indices_attr = mesh.GetFaceVertexCountsAttr(), mesh.GetFaceVertexIndicesAttr()
    if counts_attr.ValueMightBeTimeVarying() or indices_attr.ValueMightBeTimeVarying():
        return None, "its faceVertexCounts or faceVertexIndices are animated"
    counts = np.asarray(counts_attr.Get(time) or [], dtype=np.int64)
    indices = np.asarray(indices_attr.Get(time) or [], dtype=np.int64)
    if counts.size == 0:
        return None, "it has no faces"
    if counts.min() < 3:
        return None, "a face has fewer than 3 vertices"
    if int(counts.sum()) != indices.size:
        return None, (f"its {indices.size} faceVertexIndices do not match the "
                      f"{int(counts.sum())} of faceVertexCounts")
    if indices.min() < 0 or indices.max() >= n:
        return None, f"faceVertexIndices index point {int(indices.max())} of {n}"
    n_faces = counts.size
    face = np.repeat(np.arange(n_faces), counts)
    starts = np.cumsum(counts) - counts
    nxt = np.arange(indices.size) + 1
    nxt[starts + counts - 1] = starts
    following = indices[nxt]
    holes = np.zeros(n_faces, dtype=bool)
    hole_indices = np.asarray(mesh.GetHoleIndicesAttr().Get(time) or [], dtype=np.int64)
    hole_indices = hole_indices[(hole_indices >= 0) & (hole_indices < n_faces)]
    holes[hole_indices] = True
    left = mesh.GetOrientationAttr().Get(time) == UsdGeom.Tokens.leftHanded
    return _Topology(indices, face, starts, following, n_faces, n, holes, bool(left)), None


def _unit(x: np.ndarray) -> np.ndarray:
    """Normalise rows; zero rows stay zero."""
    norm = np.linalg.norm(x, axis=-1, keepdims=True)
    return x / np.where(norm > 0.0, norm, 1.0)


def face_area_vectors(points: np.ndarray, topo: _Topology) -> np.ndarray:
    """(F, 3) area vectors (area times unit normal, Newell's formula) of a Mesh's faces.

    ``0.5 sum_j p_j x p_(j+1)`` over each face's corners, with the points taken relative to
    their mean (exact for planar polygons, the best planar fit otherwise); negated for a
    ``leftHanded`` mesh; zero for hole faces.
    """
    p = points - points.mean(axis=0)
    a, b = np.take(p, topo.indices, axis=0), np.take(p, topo.following, axis=0)
    cross = np.empty_like(a)
    cross[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    cross[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    cross[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    area = np.add.reduceat(cross, topo.starts, axis=0)
    area *= -0.5 if topo.left_handed else 0.5
    area[topo.holes] = 0.0
    return area


def vertex_normals(points: np.ndarray, topo: _Topology) -> np.ndarray:
    """(n, 3) area-weighted unit vertex normals (zero for points no face uses)."""
    return _unit(np.asarray(topo.point_faces @ face_area_vectors(points, topo)))


def corner_groups(topo: _Topology, corner_normals: np.ndarray):
    """Sparse (C, C) matrix joining the corners that share a point and a smooth normal.

    Corners c and c' are joined when they use the same point and their (input) normals make
    an angle whose cosine is at least ``tolerances.FACE_VARYING_SMOOTH_COS``; every corner is
    joined to itself. Hard edges (corners of one point with different normals) stay split.
    """
    from scipy.sparse import csr_matrix

    C = topo.indices.size
    u = _unit(np.asarray(corner_normals, dtype=np.float64).reshape(C, 3))
    incidence = csr_matrix((np.ones(C), (np.arange(C), topo.indices)), shape=(C, topo.n_points))
    pairs = (incidence @ incidence.T).tocoo()
    r, c = pairs.row, pairs.col
    keep = (r == c) | (np.einsum("ij,ij->i", u[r], u[c]) >= tol.FACE_VARYING_SMOOTH_COS)
    return csr_matrix((np.ones(int(keep.sum())), (r[keep], c[keep])), shape=(C, C))


def face_varying_normals(points: np.ndarray, topo: _Topology, groups) -> np.ndarray:
    """(C, 3) unit normals per corner: the area-weighted face normals of its group."""
    per_corner = face_area_vectors(points, topo)[topo.face]
    return _unit(np.asarray(groups @ per_corner))


# --- plans ------------------------------------------------------------------------------

@dataclass
class _Normals:
    """One normals attribute to recompute: ``normals`` or ``primvars:normals``."""

    name: str
    type_name: object
    groups: object = None      # sparse (C, C) for faceVarying, None for vertex normals


@dataclass
class _Cage:
    prim: Usd.Prim
    n_points: int
    frames: np.ndarray = None  # (f, V, 3) float64 world-space points


@dataclass
class _Plan:
    """Everything about one bound prim that deform_stage reads before writing."""

    prim: Usd.Prim
    info: BindingInfo
    nbytes: int
    keys: list                 # per frame, the deform() parameters (tuple)
    envelope: np.ndarray       # (f,)
    mode: str
    weight_name: str
    weights: np.ndarray | None = None       # (N,) when the primvar is not animated
    weights_animated: bool = False
    points_attr: Usd.Attribute = None
    points_type: object = None
    inverses: np.ndarray = None             # (f, 4, 4) world to local
    normals: list = field(default_factory=list)
    topology: _Topology | None = None
    blocks: list = field(default_factory=list)    # [(name, type)] blocked with a ValueBlock
    widths: tuple | None = None                   # (attribute, animated, static values)

    @property
    def path(self) -> Sdf.Path:
        return self.prim.GetPath()

    @property
    def n(self) -> int:
        return len(self.info.rest_points)

    @property
    def needs_input(self) -> bool:
        return (self.mode == "additive" or bool(self.weight_name)
                or bool(np.any(self.envelope != 1.0)))


def _time_str(t: float) -> str:
    return f"time {t:g}"


def _deform_key(kind: str, p: BindingParameters) -> tuple:
    if kind != "somigliana":
        return ()  # green and mean value ignore every parameter
    return (p.poisson_ratio, p.bulge, p.blend, p.bulge_type, p.force_balance,
            p.face_rotation, p.rotation_blend)


def _deform_kwargs(key: tuple) -> dict:
    if not key:
        return {}
    nu, gamma, blend, bulge_type, balance, face_rotation, rotation_blend = key
    return {"poisson_ratio": nu, "bulge": gamma, "blend": blend,
            "bulge_type": _BULGE_TYPE[bulge_type], "force_balance": balance,
            "face_rotation": _FACE_ROTATION[face_rotation], "rotation_blend": rotation_blend}


def _resolve_prims(stage: Usd.Stage, prims) -> list:
    if prims is None:
        found = bound_prims(stage)
        if not found:
            raise ValueError("the stage has no prim with SomiglianaBindingAPI applied: "
                             "nothing to deform (bind first)")
        return found
    if isinstance(prims, (str, Sdf.Path, Usd.Prim)):
        prims = [prims]
    out, seen = [], set()
    for p in prims:
        path = p.GetPath() if isinstance(p, Usd.Prim) else p
        if not isinstance(path, (str, Sdf.Path)):
            raise ValueError(f"prims must be prim paths (str or Sdf.Path); got {p!r}")
        path = Sdf.Path(str(path))
        if not path.IsAbsolutePath() or not path.IsPrimPath():
            raise ValueError(f"prims must be absolute prim paths; got {str(p)!r}")
        if path in seen:
            raise ValueError(f"prims lists {path} more than once")
        seen.add(path)
        prim = stage.GetPrimAtPath(path)
        if not prim:
            raise ValueError(f"prims: {path} does not exist on the stage")
        out.append(prim)
    if not out:
        raise ValueError("prims is empty: give at least one bound prim (or None for all)")
    return out


def _plan_prim(prim: Usd.Prim, frames: list, overrides: dict) -> _Plan:
    """Read and check one bound prim's binding and parameters (nothing is written)."""
    path = prim.GetPath()
    if prim.IsInstanceProxy():
        raise ValueError(f"{path} is an instance proxy: instancing ignores per-prim "
                         f"overrides, so its deformed points cannot be written; make the "
                         f"instance non-instanceable")
    info = read_binding_info(prim)  # ValueError naming the prim and every problem
    nbytes = info.coordinate_bytes(itemsize=4)  # the float32 binding _unit_binding reads
    params = [read_parameters(prim, t) for t in frames]
    if overrides:
        params = [replace(p, **overrides) for p in params]
    first = params[0]
    plan = _Plan(prim=prim, info=info, nbytes=nbytes,
                 keys=[_deform_key(info.coordinates, p) for p in params],
                 envelope=np.array([p.envelope for p in params], dtype=np.float64),
                 mode=first.mode, weight_name=first.weight_primvar)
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
    plan.points_type = plan.points_attr.GetTypeName() or _T.Point3fArray
    query = Usd.AttributeQuery(plan.points_attr)
    for t in frames:
        value = query.Get(Usd.TimeCode(t))
        count = 0 if value is None else len(value)
        if count != plan.n:
            raise ValueError(f"{path} has {count} points at {_time_str(t)}, the binding "
                             f"{plan.n}: its point count changed since bind; rebind")
    return plan


def _plan_outputs(plan: _Plan, frames: list, report: DeformReport) -> None:
    """Decide what happens to normals, velocities, accelerations and widths (read only)."""
    prim, path = plan.prim, plan.path
    t0 = Usd.TimeCode(frames[0])
    candidates = []
    primvar = UsdGeom.PrimvarsAPI(prim).GetPrimvar("normals")
    if primvar and primvar.GetAttr().HasAuthoredValue():
        candidates.append((primvar.GetAttr(), primvar.GetInterpolation(), primvar))
    normals_attr = prim.GetAttribute(UsdGeom.Tokens.normals)
    if normals_attr and normals_attr.HasAuthoredValue():
        candidates.append((normals_attr, UsdGeom.PointBased(prim).GetNormalsInterpolation(),
                           None))
    if candidates and prim.IsA(UsdGeom.Mesh):
        plan.topology, why = _mesh_topology(UsdGeom.Mesh(prim), t0, plan.n)
    else:
        why = f"{prim.GetTypeName() or 'the prim'} has no faces to recompute them from"
    for attr, interpolation, pv in candidates:
        name = attr.GetName()
        element_size = pv.GetElementSize() if pv else 1
        reason = why if plan.topology is None else None
        if reason is None and interpolation not in (UsdGeom.Tokens.vertex,
                                                    UsdGeom.Tokens.varying,
                                                    UsdGeom.Tokens.faceVarying):
            reason = f"they have {interpolation} interpolation"
        if reason is None and element_size != 1:
            reason = f"they have elementSize {element_size}"
        target = _Normals(name=name, type_name=attr.GetTypeName())
        if reason is None and interpolation == UsdGeom.Tokens.faceVarying:
            corner = pv.ComputeFlattened(t0) if pv else attr.Get(t0)
            corner = np.asarray(corner if corner is not None else [], dtype=np.float64)
            if corner.size != 3 * plan.topology.indices.size:
                reason = (f"they have {corner.size // 3} faceVarying values for "
                          f"{plan.topology.indices.size} face-vertices")
            else:
                target.groups = corner_groups(plan.topology, corner)
        if reason is not None:
            plan.blocks.append((name, attr.GetTypeName()))
            report.note(path, f"{name} blocked (value block in the output layer): they "
                              f"cannot be recomputed from the deformed points because "
                              f"{reason}")
            continue
        plan.normals.append(target)
        if pv and pv.IsIndexed():
            indices = pv.GetIndicesAttr()
            plan.blocks.append((indices.GetName(), indices.GetTypeName()))
            report.note(path, f"{name} were indexed; written flattened, with "
                              f"{indices.GetName()} blocked")
    velocities = UsdGeom.PointBased(prim).GetVelocitiesAttr()
    if len(frames) == 1 and velocities.HasAuthoredValue():
        plan.blocks.append((velocities.GetName(), velocities.GetTypeName()))
        report.note(path, "velocities blocked: one frame has no neighbouring samples to "
                          "difference")
    accelerations = UsdGeom.PointBased(prim).GetAccelerationsAttr()
    if accelerations.HasAuthoredValue():
        plan.blocks.append((accelerations.GetName(), accelerations.GetTypeName()))
        report.note(path, "accelerations blocked: the deformation makes them stale")
    widths = prim.GetAttribute(UsdGeom.Tokens.widths)
    if widths and widths.HasAuthoredValue():
        animated = widths.ValueMightBeTimeVarying()
        plan.widths = (widths, animated, None if animated else widths.Get(t0))
    samples = plan.points_attr.GetTimeSamples()
    outside = [s for s in samples if s < frames[0] or s > frames[-1]]
    if outside:
        report.note(path, f"the input's {len(outside)} points samples outside frames "
                          f"{frames[0]:g} to {frames[-1]:g} (from {outside[0]:g} to "
                          f"{outside[-1]:g}) are hidden by the output layer: time samples "
                          f"do not merge across layers")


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
        raise ValueError(f"{path} has a singular world transform at {_time_str(frames[i])} "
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
            raise ValueError(f"cage {path} has {count} points at {_time_str(t)}, the "
                             f"binding of {plans[0].path} has {V}: the cage topology "
                             f"changed since bind; rebind")
        local = np.asarray(value, dtype=np.float64).reshape(V, 3)
        out[i] = local @ matrices[i, :3, :3] + matrices[i, 3, :3]
    bad = ~np.isfinite(out).all(axis=2)
    if bad.any():
        i, v = (int(x) for x in np.argwhere(bad)[0])
        raise ValueError(f"cage {path} has non-finite points in world space at "
                         f"{_time_str(frames[i])} (point {v}; {int(bad.sum())} in all)")
    cage.frames = out
    counts, indices = mesh.GetFaceVertexCountsAttr(), mesh.GetFaceVertexIndicesAttr()
    if counts.ValueMightBeTimeVarying() or indices.ValueMightBeTimeVarying():
        for plan in plans:
            mirrored = _is_mirror(plan.info.cage_bind_transform)
            for t in frames:
                try:
                    faces = cage_triangles(prim, t, mirrored=mirrored)
                except ValueError as exc:
                    raise ValueError(f"{exc} (at {_time_str(t)}, bound to "
                                     f"{plan.path})") from exc
                if not np.array_equal(faces, plan.info.cage_faces):
                    raise ValueError(f"cage {path} topology at {_time_str(t)} differs from "
                                     f"the binding of {plan.path}: the cage topology "
                                     f"changed since bind; rebind")


def _cage_samples_note(cage: _Cage, frames: list, report: DeformReport) -> None:
    """Note frames outside the authored animation of the cage points or transforms."""
    prim = cage.prim
    ranges = []
    points = UsdGeom.Mesh(prim).GetPointsAttr().GetTimeSamples()
    if points:
        ranges.append(("points", points[0], points[-1]))
    xform_times = []
    p = prim
    while p and not p.IsPseudoRoot():
        xformable = UsdGeom.Xformable(p)
        if xformable:
            xform_times += xformable.GetTimeSamples()
        p = p.GetParent()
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


# --- writing ----------------------------------------------------------------------------

def _vt_array(type_name, values: np.ndarray):
    cls = type_name.type.pythonClass
    dtype = np.float64 if cls is Vt.Vec3dArray else np.float32
    return cls.FromNumpy(np.ascontiguousarray(values, dtype=dtype))


def _prepare_layer(layer: Sdf.Layer, plans: list, frames: list, report: DeformReport) -> dict:
    """Create the over specs and attribute specs; author the value blocks. Sdf only."""
    specs = {}
    wanted = set(frames)
    with Sdf.ChangeBlock():
        for plan in plans:
            prim_spec = Sdf.CreatePrimInLayer(layer, plan.path)
            attrs = {"points": _attribute_spec(prim_spec, "points", plan.points_type, False),
                     "extent": _attribute_spec(prim_spec, "extent", _T.Float3Array, False)}
            if len(frames) > 1:
                attrs["velocities"] = _attribute_spec(prim_spec, "velocities",
                                                      _T.Vector3fArray, False)
            for target in plan.normals:
                attrs[target.name] = _attribute_spec(prim_spec, target.name,
                                                     target.type_name, False)
            for name, type_name in plan.blocks:
                spec = _attribute_spec(prim_spec, name, type_name, False)
                spec.default = Sdf.ValueBlock()
                if spec.HasInfo("timeSamples"):
                    spec.ClearInfo("timeSamples")
            kept = [t for t in layer.ListTimeSamplesForPath(attrs["points"].path)
                    if t not in wanted]
            if kept:
                report.note(plan.path, f"the output layer already held {len(kept)} points "
                                       f"samples at other frames; they were kept")
            specs[plan.path] = {name: spec.path for name, spec in attrs.items()}
    return specs


class _Velocities:
    """Velocities per second from neighbouring samples, fed one frame at a time in order.

    Central differences inside, one-sided at the first and last frames; uneven spacing is
    allowed (the difference quotient over the two neighbours).
    """

    def __init__(self, frames: list, per_second: float):
        self.t, self.per_second = frames, per_second
        self.kept: dict = {}

    def push(self, i: int, points: np.ndarray) -> list:
        """Store frame i; return [(time, (n, 3) velocities)] that became computable."""
        n = len(self.t)
        self.kept[i] = points
        ready = []
        if n > 1 and i >= 1:
            ready.append(self._at(i - 1))
        if n > 1 and i == n - 1:
            ready.append(self._at(i))
        for j in [j for j in self.kept if j < i - 1]:
            del self.kept[j]
        return ready

    def _at(self, j: int):
        lo, hi = max(j - 1, 0), min(j + 1, len(self.t) - 1)
        scale = self.per_second / (self.t[hi] - self.t[lo])
        return self.t[j], (self.kept[hi] - self.kept[lo]) * scale


def _unit_binding(plans: list):
    """One binding for several prims on one rest cage: their rows stacked."""
    # float32, as stored and as deform multiplies: no widened float64 copy in memory
    bindings = [read_binding(plan.prim, dtype=np.float32)[0] for plan in plans]
    if len(bindings) == 1:
        return bindings[0]
    first = bindings[0]
    points = np.concatenate([b.points for b in bindings])
    if isinstance(first, SomiglianaBinding):
        return SomiglianaBinding(cage=first.cage, points=points,
                                 data=np.concatenate([b.data for b in bindings]))
    if isinstance(first, GreenBinding):
        return GreenBinding(cage=first.cage, points=points,
                            vertex_weights=np.concatenate([b.vertex_weights for b in bindings]),
                            face_weights=np.concatenate([b.face_weights for b in bindings]))
    return MeanValueBinding(cage=first.cage, points=points,
                            vertex_weights=np.concatenate([b.vertex_weights for b in bindings]))


def _units(plans: list) -> list:
    """Split the prims of one cage into lists deformed by one (concatenated) binding."""
    units: list = []
    open_units: dict = {}
    for plan in plans:
        info = plan.info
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


def _is_crate(layer: Sdf.Layer) -> bool:
    fmt = layer.GetFileFormat()
    if fmt.formatId == "usdc":
        return True
    return fmt.formatId == "usd" and fmt.GetUnderlyingFormatForLayer(layer) == "usdc"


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
        inv = plan.inverses[i]
        if plan.mode == "replace":
            moved = world[j] @ inv[:3, :3] + inv[3, :3]
        else:
            moved = (world[j] - rest) @ inv[:3, :3]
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


def _extent(plan: _Plan, vt_points, t: float):
    extent = UsdGeom.PointBased.ComputeExtent(vt_points)
    if plan.widths is None or extent is None:
        return extent
    attr, animated, static = plan.widths
    widths = attr.Get(Usd.TimeCode(t)) if animated else static
    if not widths:
        return extent
    half = 0.5 * float(np.max(np.abs(np.asarray(widths, dtype=np.float64))))
    box = np.asarray(extent, dtype=np.float64) + np.array([[-half], [half]])
    return Vt.Vec3fArray.FromNumpy(box.astype(np.float32))


# --- the evaluator ----------------------------------------------------------------------

def deform_stage(stage: Usd.Stage, frames, layer: Sdf.Layer, *, prims=None,
                 poisson_ratio: float | None = None, bulge: float | None = None,
                 blend: float | None = None, save_every: int | None = None,
                 progress: bool | Callable[[int, int], None] | None = None) -> DeformReport:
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
        The bound prims to deform (default: every prim with SomiglianaBindingAPI).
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
        a world transform is singular; a cage is itself one of the prims. During the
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

    Frames outside the cage's authored samples see its first or last pose (USD holds the
    end values); the report notes it. Prims on one cage with the same rest cage, coordinate
    kind and parameters are deformed together, in batches of frames of bounded size
    (:data:`BATCH_BYTES`), one deform call per group of frames with equal parameters. The
    product precision is float32 (``usd_somigliana.deform``'s default), like USD's points.
    """
    if not isinstance(stage, Usd.Stage):
        raise ValueError(f"stage must be a Usd.Stage; got {type(stage).__name__}")
    if not isinstance(layer, Sdf.Layer):
        raise ValueError(f"layer must be an Sdf.Layer; got {type(layer).__name__}")
    if layer in stage.GetUsedLayers():
        raise ValueError(f"layer {layer.identifier} is one of the layers of the stage: "
                         f"deform_stage writes into a separate layer (the input layers stay "
                         f"untouched, and written samples would feed later frames); create a "
                         f"new layer and sublayer it over the input afterwards")
    if not layer.permissionToEdit:
        raise ValueError(f"layer {layer.identifier} does not permit edits")
    frames = _as_frames(frames)
    overrides = {}
    if poisson_ratio is not None:
        overrides["poisson_ratio"] = parameter("poisson_ratio").check(poisson_ratio)
    if bulge is not None:
        overrides["bulge"] = parameter("bulge").check(bulge)
    if blend is not None:
        overrides["blend"] = parameter("blend").check(blend)
    if save_every is not None and (isinstance(save_every, bool)
                                   or not isinstance(save_every, (int, np.integer))
                                   or save_every < 1):
        raise ValueError(f"save_every must be a positive int or None; got {save_every!r}")
    targets = _resolve_prims(stage, prims)
    total = len(targets) * len(frames)
    reporter = make_progress(progress, total, "deform")  # validates progress
    try:
        return _deform(stage, frames, layer, targets, overrides, save_every, reporter)
    finally:
        reporter.close()


def _deform(stage, frames, layer, targets, overrides, save_every, reporter) -> DeformReport:
    report = DeformReport(frames=list(frames))
    # 1. Read and check everything (nothing is written before this block ends).
    plans = [_plan_prim(prim, frames, overrides) for prim in targets]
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
    written = {plan.path for plan in plans}
    for cage_path in cages:
        if cage_path in written:
            raise ValueError(f"cage {cage_path} is itself one of the prims to deform: deform "
                             f"it in a separate pass first (and sublayer that result)")
    matrices = _transforms(cages, plans, frames)
    for cage_path, cage in cages.items():
        _read_cage(cage, matrices[cage_path], frames,
                   [p for p in plans if p.info.cage_path == cage_path])
    for plan in plans:
        plan.inverses = _check_invertible(plan.path, matrices[plan.path], frames)
        _plan_outputs(plan, frames, report)
    for cage in cages.values():
        _cage_samples_note(cage, frames, report)
    if overrides:
        for plan in plans:
            if plan.info.coordinates != "somigliana":
                report.note(plan.path, f"{plan.info.coordinates} coordinates ignore the "
                                       f"poissonRatio, bulge and blend overrides")
    report.prims = [plan.path for plan in plans]
    report.cages = list(cages)
    report.n_points = sum(plan.n for plan in plans)

    # 2. Write.
    specs = _prepare_layer(layer, plans, frames, report)
    per_second = stage.GetTimeCodesPerSecond()
    save = save_every is not None and not layer.anonymous and bool(layer.realPath) \
        and _is_crate(layer)
    done = 0
    for cage_path, cage in cages.items():
        for unit in _units([p for p in plans if p.info.cage_path == cage_path]):
            done = _deform_unit(unit, cage, frames, layer, specs, per_second,
                                save_every if save else None, reporter, done)
    if save:
        _save(layer)
    return report


def _save(layer: Sdf.Layer) -> None:
    if not layer.Save():
        raise OSError(f"could not save layer {layer.realPath}")


def _deform_unit(unit: list, cage: _Cage, frames: list, layer: Sdf.Layer, specs: dict,
                 per_second: float, save_every: int | None, reporter, done: int) -> int:
    binding = _unit_binding(unit)
    offsets = np.cumsum([0] + [plan.n for plan in unit])
    n_total = int(offsets[-1])
    step = max(1, BATCH_BYTES // max(1, 3 * 8 * n_total))
    if save_every is not None:
        step = min(step, save_every)
    velocities = {plan.path: _Velocities(frames, per_second) for plan in unit}
    keys = unit[0].keys
    unsaved = 0
    for a in range(0, len(frames), step):
        b = min(len(frames), a + step)
        world = np.empty((b - a, n_total, 3))
        for key, idx in _frame_groups(keys[a:b]):
            try:
                world[idx] = deform(binding, cage.frames[a:b][idx], dtype=np.float32,
                                    **_deform_kwargs(key))
            except ValueError as exc:
                raise ValueError(f"deforming {', '.join(str(p.path) for p in unit)} at "
                                 f"{_time_str(frames[a + idx[0]])}: {exc}") from exc
        bad = ~np.isfinite(world).all(axis=(1, 2))
        if bad.any():
            t = frames[a + int(np.flatnonzero(bad)[0])]
            raise ValueError(f"the deformation of {', '.join(str(p.path) for p in unit)} by "
                             f"cage {cage.prim.GetPath()} is not finite at {_time_str(t)} "
                             f"(is the cage degenerate there?)")
        samples = []  # (path, time, value): built with Usd reads, written with Sdf only
        for plan, lo, hi in zip(unit, offsets[:-1], offsets[1:]):
            local = _finish_prim(plan, world[:, lo:hi], binding.points[lo:hi], frames, a)
            paths = specs[plan.path]
            for j in range(b - a):
                i, t = a + j, frames[a + j]
                vt_points = _vt_array(plan.points_type, local[j])
                samples.append((paths["points"], t, vt_points))
                samples.append((paths["extent"], t, _extent(plan, vt_points, t)))
                points64 = local[j].astype(np.float64)
                for target in plan.normals:
                    if target.groups is not None:
                        normals = face_varying_normals(points64, plan.topology, target.groups)
                    else:
                        normals = vertex_normals(points64, plan.topology)
                    samples.append((paths[target.name], t,
                                    _vt_array(target.type_name, normals)))
                for tv, v in velocities[plan.path].push(i, points64):
                    samples.append((paths["velocities"], tv, _vt_array(_T.Vector3fArray, v)))
        with Sdf.ChangeBlock():
            for path, t, value in samples:
                layer.SetTimeSample(path, t, value)
        unsaved += b - a
        if save_every is not None and unsaved >= save_every:
            _save(layer)
            unsaved = 0
        done += (b - a) * len(unit)
        reporter(done)
    return done
