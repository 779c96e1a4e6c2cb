"""Baking: what a deformed prim writes besides its points, and writing it as time samples.

The evaluator (:mod:`usd_somigliana.usd.evaluate`) computes deformed points; this module
decides and writes everything that goes with them into the output layer, the way DCCs bake
deformers for USD pipelines (docs/usd.md):

- ``points`` in the prim's local space and ``extent`` (padded by half the largest width for
  prims with ``widths``);
- ``normals`` and ``primvars:normals`` recomputed from the deformed points (vertex, varying
  and faceVarying interpolation, :mod:`usd_somigliana.geometry.mesh`), or blocked by a value block
  when they cannot be recomputed; ``accelerations`` blocked (they go stale);
- ``velocities`` in units per second from neighbouring output samples.

:func:`plan_outputs` reads the stage (before anything is written); :func:`prepare_layer` and
:func:`write_samples` use the Sdf API only.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from pxr import Sdf, Usd, UsdGeom, Vt

from ..geometry.mesh import (
    PolygonTopology,
    corner_groups,
    face_varying_normals,
    polygon_topology,
    stretch_measures,
    vertex_normals,
)
from ..util import tolerances as tol
from ..util.signals import check_terminated
from .specs import attribute_spec, block_value

__all__ = [
    "STRETCH_PRIMVARS",
    "NormalsTarget",
    "Outputs",
    "Velocities",
    "is_crate",
    "plan_outputs",
    "prepare_layer",
    "prim_samples",
    "vt_array",
    "write_samples",
]

_T = Sdf.ValueTypeNames

#: The look-development primvars baked with the points when ``somigliana:stretchPrimvars``
#: is on (or ``deform --stretchPrimvars``): one-ring area ratio and largest principal stretch.
STRETCH_PRIMVARS = ("primvars:somigliana:stretch", "primvars:somigliana:principalStretch")


@dataclass
class NormalsTarget:
    """One normals attribute to recompute: ``normals`` or ``primvars:normals``."""

    name: str
    type_name: object
    groups: object = None      # sparse (C, C) for faceVarying, None for vertex normals


@dataclass
class Outputs:
    """What one prim writes besides ``points``, decided before anything is written.

    Attributes
    ----------
    points_type : Sdf.ValueTypeName
        The type of the prim's ``points`` (point3f[] unless it says otherwise).
    normals : list of NormalsTarget
        The normals recomputed per frame.
    topology : PolygonTopology or None
        The mesh's faces, when normals are recomputed.
    blocks : list of (name, Sdf.ValueTypeName)
        Attributes blocked by a value block in the output layer.
    widths : (Usd.Attribute, animated, static values) or None
        The prim's ``widths``, for the extent.
    stretch_rest : (n, 3) float64 array or None
        The prim's points at bind time in its local space, when the stretch primvars
        (:data:`STRETCH_PRIMVARS`) are baked.
    """

    points_type: object
    normals: list = field(default_factory=list)
    topology: PolygonTopology | None = None
    blocks: list = field(default_factory=list)
    widths: tuple | None = None
    stretch_rest: np.ndarray | None = None    # (n, 3) local rest points, when stretch is baked


def _mesh_topology(mesh: UsdGeom.Mesh, time: Usd.TimeCode, n: int):
    """(PolygonTopology, None) or (None, why the normals cannot be recomputed)."""
    counts_attr, indices_attr = mesh.GetFaceVertexCountsAttr(), mesh.GetFaceVertexIndicesAttr()
    if counts_attr.ValueMightBeTimeVarying() or indices_attr.ValueMightBeTimeVarying():
        return None, "its faceVertexCounts or faceVertexIndices are animated"
    try:
        topo = polygon_topology(counts_attr.Get(time) or [], indices_attr.Get(time) or [], n,
                                holes=mesh.GetHoleIndicesAttr().Get(time) or [],
                                left_handed=mesh.GetOrientationAttr().Get(time)
                                == UsdGeom.Tokens.leftHanded)
    except ValueError as exc:
        return None, str(exc)
    return topo, None


def plan_outputs(prim: Usd.Prim, n: int, frames: list, note: Callable[[str], None],
                 stretch_rest: np.ndarray | None = None,
                 velocities: bool | None = None) -> Outputs:
    """Decide what happens to normals, velocities, accelerations and widths (read only).

    ``frames`` are the frames written. ``note(text)`` receives what the user should know
    (blocked normals or accelerations, input samples the output layer hides).
    ``stretch_rest`` (the prim's local points at bind time) asks for the stretch primvars,
    which need a Mesh with faces. ``velocities`` says whether velocities can be differenced
    (default: more than one frame is written; a single frame with evaluated neighbours can).
    """
    if velocities is None:
        velocities = len(frames) > 1
    points_attr = UsdGeom.PointBased(prim).GetPointsAttr()
    out = Outputs(points_type=points_attr.GetTypeName() or _T.Point3fArray)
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
        out.topology, why = _mesh_topology(UsdGeom.Mesh(prim), t0, n)
    else:
        why = f"{prim.GetTypeName() or 'the prim'} has no faces to recompute them from"
    for attr, interpolation, pv in candidates:
        name = attr.GetName()
        element_size = pv.GetElementSize() if pv else 1
        reason = why if out.topology is None else None
        if reason is None and interpolation not in (UsdGeom.Tokens.vertex,
                                                    UsdGeom.Tokens.varying,
                                                    UsdGeom.Tokens.faceVarying):
            reason = f"they have {interpolation} interpolation"
        if reason is None and element_size != 1:
            reason = f"they have elementSize {element_size}"
        target = NormalsTarget(name=name, type_name=attr.GetTypeName())
        if reason is None and interpolation == UsdGeom.Tokens.faceVarying:
            corner = pv.ComputeFlattened(t0) if pv else attr.Get(t0)
            corner = np.asarray(corner if corner is not None else [], dtype=np.float64)
            if corner.size != 3 * out.topology.indices.size:
                reason = (f"they have {corner.size // 3} faceVarying values for "
                          f"{out.topology.indices.size} face-vertices")
            else:
                target.groups = corner_groups(out.topology, corner,
                                              tol.FACE_VARYING_SMOOTH_COS)
        if reason is not None:
            out.blocks.append((name, attr.GetTypeName()))
            note(f"{name} blocked (value block in the output layer): they cannot be "
                 f"recomputed from the deformed points because {reason}")
            continue
        out.normals.append(target)
        if pv and pv.IsIndexed():
            indices = pv.GetIndicesAttr()
            out.blocks.append((indices.GetName(), indices.GetTypeName()))
            note(f"{name} were indexed; written flattened, with {indices.GetName()} blocked")
    velocities_attr = UsdGeom.PointBased(prim).GetVelocitiesAttr()
    if not velocities and velocities_attr.HasAuthoredValue():
        out.blocks.append((velocities_attr.GetName(), velocities_attr.GetTypeName()))
        note("velocities blocked: one frame has no neighbouring samples to difference")
    accelerations = UsdGeom.PointBased(prim).GetAccelerationsAttr()
    if accelerations.HasAuthoredValue():
        out.blocks.append((accelerations.GetName(), accelerations.GetTypeName()))
        note("accelerations blocked: the deformation makes them stale")
    widths = prim.GetAttribute(UsdGeom.Tokens.widths)
    if widths and widths.HasAuthoredValue():
        animated = widths.ValueMightBeTimeVarying()
        out.widths = (widths, animated, None if animated else widths.Get(t0))
    if stretch_rest is not None:
        topology, why = (out.topology, None) if out.topology is not None else (
            _mesh_topology(UsdGeom.Mesh(prim), t0, n) if prim.IsA(UsdGeom.Mesh)
            else (None, f"{prim.GetTypeName() or 'the prim'} has no faces"))
        if topology is None:
            note(f"stretch primvars not written: {why}")
        else:
            out.topology, out.stretch_rest = topology, stretch_rest
    samples = points_attr.GetTimeSamples()
    outside = [s for s in samples if s < frames[0] or s > frames[-1]]
    if outside:
        note(f"the input's {len(outside)} points samples outside frames {frames[0]:g} to "
             f"{frames[-1]:g} (from {outside[0]:g} to {outside[-1]:g}) are hidden by the "
             f"output layer: time samples do not merge across layers")
    return out


def vt_array(type_name, values: np.ndarray):
    """A Vt array of the attribute type ``type_name`` (float64 for the ``double3`` kinds)."""
    cls = type_name.type.pythonClass
    dtype = np.float64 if cls is Vt.Vec3dArray else np.float32
    return cls.FromNumpy(np.ascontiguousarray(values, dtype=dtype))


def prepare_layer(layer: Sdf.Layer, prims: dict, frames: list,
                  note: Callable[[Sdf.Path, str], None],
                  velocities: bool | None = None) -> dict:
    """Create the over specs and attribute specs and author the value blocks (Sdf only).

    Parameters
    ----------
    prims : dict of Sdf.Path to Outputs
    frames : list of float
        The frames written.
    note : callable(path, text)
    velocities : bool, optional
        Whether ``velocities`` are written (default: more than one frame is).

    Returns
    -------
    dict of Sdf.Path to (dict of attribute name to Sdf.Path)
        The property paths each prim's samples are written to.
    """
    specs = {}
    wanted = set(frames)
    if velocities is None:
        velocities = len(frames) > 1
    with Sdf.ChangeBlock():
        for path, outputs in prims.items():
            prim_spec = Sdf.CreatePrimInLayer(layer, path)
            attrs = {"points": attribute_spec(prim_spec, "points", outputs.points_type, False),
                     "extent": attribute_spec(prim_spec, "extent", _T.Float3Array, False)}
            if velocities:
                attrs["velocities"] = attribute_spec(prim_spec, "velocities",
                                                     _T.Vector3fArray, False)
            for target in outputs.normals:
                attrs[target.name] = attribute_spec(prim_spec, target.name,
                                                    target.type_name, False)
            if outputs.stretch_rest is not None:
                for name in STRETCH_PRIMVARS:
                    attrs[name] = attribute_spec(prim_spec, name, _T.FloatArray, False)
                    attrs[name].SetInfo("interpolation", UsdGeom.Tokens.vertex)
            for name, type_name in outputs.blocks:
                block_value(prim_spec, name, type_name)
            kept = [t for t in layer.ListTimeSamplesForPath(attrs["points"].path)
                    if t not in wanted]
            if kept:
                note(path, f"the output layer already held {len(kept)} points samples at "
                           f"other frames; they were kept")
            specs[path] = {name: spec.path for name, spec in attrs.items()}
    return specs


class Velocities:
    """Velocities per second from neighbouring samples, fed one frame at a time in order.

    Central differences inside, one-sided at the first and last frames; uneven spacing is
    allowed (the difference quotient over the two neighbours). ``written`` = (first, stop)
    are the indices whose velocities are returned (default: all); the frames outside it are
    evaluated neighbours that only feed the differences.
    """

    def __init__(self, frames: list, per_second: float, written: tuple | None = None):
        self.t, self.per_second = frames, per_second
        self.written = written if written is not None else (0, len(frames))
        self.kept: dict = {}

    def push(self, i: int, points: np.ndarray) -> list:
        """Store frame i; return [(time, (n, 3) velocities)] that became computable."""
        n = len(self.t)
        self.kept[i] = points
        ready = []
        if n > 1 and i >= 1:
            ready.append(i - 1)
        if n > 1 and i == n - 1:
            ready.append(i)
        first, stop = self.written
        out = [self._at(j) for j in ready if first <= j < stop]
        for j in [j for j in self.kept if j < i - 1]:
            del self.kept[j]
        return out

    def _at(self, j: int):
        lo, hi = max(j - 1, 0), min(j + 1, len(self.t) - 1)
        scale = self.per_second / (self.t[hi] - self.t[lo])
        return self.t[j], (self.kept[hi] - self.kept[lo]) * scale


def _extent(outputs: Outputs, vt_points, t: float):
    extent = UsdGeom.PointBased.ComputeExtent(vt_points)
    if outputs.widths is None or extent is None:
        return extent
    attr, animated, static = outputs.widths
    widths = attr.Get(Usd.TimeCode(t)) if animated else static
    if not widths:
        return extent
    half = 0.5 * float(np.max(np.abs(np.asarray(widths, dtype=np.float64))))
    box = np.asarray(extent, dtype=np.float64) + np.array([[-half], [half]])
    return Vt.Vec3fArray.FromNumpy(box.astype(np.float32))


def prim_samples(outputs: Outputs, paths: dict, local: np.ndarray, frames: list, a: int,
                 velocities: Velocities) -> list:
    """[(property path, time, value)] of one prim for frames a .. a + m - 1.

    ``local`` is (m, n, 3): the prim's output points in its local space. Only the frames in
    ``velocities.written`` are written; the others are evaluated neighbours that feed the
    velocities. Reads widths with the Usd API when they are animated (call outside any
    Sdf.ChangeBlock).
    """
    first, stop = velocities.written
    samples = []
    for j in range(local.shape[0]):
        check_terminated()
        i, t = a + j, frames[a + j]
        if not first <= i < stop:  # an evaluated neighbour: it only feeds the velocities
            for tv, v in velocities.push(i, local[j].astype(np.float64)):
                samples.append((paths["velocities"], tv, vt_array(_T.Vector3fArray, v)))
            continue
        vt_points = vt_array(outputs.points_type, local[j])
        samples.append((paths["points"], t, vt_points))
        samples.append((paths["extent"], t, _extent(outputs, vt_points, t)))
        points64 = local[j].astype(np.float64)
        for target in outputs.normals:
            if target.groups is not None:
                normals = face_varying_normals(points64, outputs.topology, target.groups)
            else:
                normals = vertex_normals(points64, outputs.topology)
            samples.append((paths[target.name], t, vt_array(target.type_name, normals)))
        if outputs.stretch_rest is not None:
            for name, values in zip(STRETCH_PRIMVARS, stretch_measures(
                    outputs.stretch_rest, points64, outputs.topology)):
                samples.append((paths[name], t, Vt.FloatArray.FromNumpy(
                    values.astype(np.float32))))
        for tv, v in velocities.push(i, points64):
            samples.append((paths["velocities"], tv, vt_array(_T.Vector3fArray, v)))
    return samples


def write_samples(layer: Sdf.Layer, samples: list) -> None:
    """Write [(property path, time, value)] into the layer, in one Sdf change block."""
    with Sdf.ChangeBlock():
        for path, t, value in samples:
            layer.SetTimeSample(path, t, value)


def is_crate(layer: Sdf.Layer) -> bool:
    """True for a crate layer (.usdc, or .usd written as crate)."""
    fmt = layer.GetFileFormat()
    if fmt.formatId == "usdc":
        return True
    return fmt.formatId == "usd" and fmt.GetUnderlyingFormatForLayer(layer) == "usdc"
