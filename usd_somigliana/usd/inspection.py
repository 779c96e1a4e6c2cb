"""Inspection: what a binding does, as values on its points and a layer any viewer shows.

Each ``inspect_*`` function reads one bound prim and returns (N,) float64 values, one per
bound point, from the stored binding (dense or compressed):

- :func:`inspect_influence`: how much given cage vertices move each point (the norm of
  their stored coordinates, summed over the vertices); :func:`inspect_face_influence` the
  same for one cage face;
- :func:`inspect_outside`: the points bound outside, on or in an overlap of the cage (a
  category each) and their distances to it;
- :func:`inspect_error`: a compressed binding's error per point against its dense rows
  (recomputed leaf by leaf), as the compression bounds it: the largest displacement the
  stored numbers' error makes under the compression's probe motions, over the cage's extent;
- :func:`inspect_stretch`: the area stretch around each point at a frame (what
  ``--stretchPrimvars`` bakes).

:func:`inspect_file` writes them as an override layer that sublayers its input:
``primvars:displayColor`` (vertex interpolation, a perceptual ramp whose range the layer's
comment gives, or one colour per category) and the raw values as the float primvar
``primvars:somigliana:inspect``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pxr import Sdf, Usd, UsdGeom, Vt

from ..binding.extension import ON_CAGE, OUTSIDE, OVERLAP
from ..compression.probes import probe_variants
from ..coordinates import prepare_points
from ..kernels import rows3d
from ..kinds import kind
from ..util.colors import CATEGORY_COLORS, ramp, srgb_to_linear
from .bake import STRETCH_PRIMVARS
from .evaluate import deform_stage
from .files import check_paths, new_layer, open_input
from .frames import parse_frames
from .read import read_binding
from .schema import binding_view, check_binding_name

__all__ = ["INSPECT_PRIMVAR", "Inspection", "author_inspection", "inspect_error", "inspect_face_influence",
           "inspect_file", "inspect_influence", "inspect_outside", "inspect_stretch"]

#: The float primvar that holds the inspected values (vertex interpolation).
INSPECT_PRIMVAR = "primvars:somigliana:inspect"

#: The categories of :func:`inspect_outside`: 0 strictly inside, then the extension's.
CATEGORIES = ("inside", "outside", "on the cage", "in an overlap")


@dataclass
class Inspection:
    """What :func:`inspect_file` wrote: the prim, what was inspected, the values, the
    colours, and the ramp's range (``categories`` set instead for :func:`inspect_outside`)."""

    prim: Sdf.Path
    what: str
    values: np.ndarray
    colors: np.ndarray
    low: float
    high: float
    categories: dict | None = None


def _bound(prim: Usd.Prim):
    binding, info = read_binding(prim, dtype=np.float32)
    return binding, info


def _selected(binding, columns: np.ndarray) -> np.ndarray:
    """(N, len(columns)) float64: the binding's rows at the given columns (one product, so
    that dense and compressed bindings read alike)."""
    select = np.zeros((binding.n_columns, len(columns)), dtype=np.float32)
    select[columns, np.arange(len(columns))] = 1.0
    return np.asarray(binding.product(select, np.float32), dtype=np.float64)


def _counts(binding) -> tuple[int, int, int, int]:
    nv, nf = kind(binding.kind).field_counts(3)
    return nv, nf, binding.cage.n_vertices, binding.cage.n_faces


def inspect_influence(prim: Usd.Prim, vertices) -> np.ndarray:
    """(N,) float64: per bound point, the sum over ``vertices`` (cage vertex indices) of the
    norm of the point's stored coordinates of that vertex (its 10 Somigliana fields, or its
    Green or mean value weight's absolute value).

    Raises
    ------
    ValueError
        If a vertex index is not one of the cage's (the message names the prim and the
        range).
    """
    binding, _ = _bound(prim)
    nv, _, V, _ = _counts(binding)
    vertices = np.unique(np.asarray(vertices, dtype=np.int64).ravel())
    if vertices.size == 0 or vertices.min() < 0 or vertices.max() >= V:
        raise ValueError(f"{prim.GetPath()}: cage vertices must be indices in 0..{V - 1}; got "
                         f"{vertices.tolist()}")
    columns = (nv * vertices[:, None] + np.arange(nv)).ravel()
    rows = _selected(binding, columns).reshape(binding.n_points, len(vertices), nv)
    return np.linalg.norm(rows, axis=2).sum(axis=1)


def inspect_face_influence(prim: Usd.Prim, face: int) -> np.ndarray:
    """(N,) float64: per bound point, the norm of its stored coordinates of cage ``face``
    (a triangle of the cage as bound: its 7 Somigliana fields or its Green psi).

    Raises
    ------
    ValueError
        If the binding stores no face coordinates (mean value) or ``face`` is not one of the
        cage's triangles.
    """
    binding, _ = _bound(prim)
    nv, nf, V, F = _counts(binding)
    if nf == 0:
        raise ValueError(f"{prim.GetPath()}: {binding.kind} coordinates have no face "
                         f"coordinates; inspect the influence of cage vertices instead")
    if not 0 <= int(face) < F:
        raise ValueError(f"{prim.GetPath()}: the cage face must be a triangle index in "
                         f"0..{F - 1}; got {face}")
    columns = nv * V + nf * int(face) + np.arange(nf)
    return np.linalg.norm(_selected(binding, columns), axis=1)


def inspect_outside(prim: Usd.Prim) -> tuple[np.ndarray, np.ndarray]:
    """(category (N,) int64, distance (N,) float64) of every bound point: 0 strictly inside
    the cage, 1 outside, 2 on the cage, 3 in an overlap (:data:`CATEGORIES`), and its
    distance to the cage surface (0 inside)."""
    binding, _ = _bound(prim)
    category = np.zeros(binding.n_points, dtype=np.int64)
    distance = np.zeros(binding.n_points)
    ext = binding.extension
    if ext is not None and ext.index.size:
        code = {OUTSIDE: 1, ON_CAGE: 2, OVERLAP: 3}
        category[ext.index] = [code[int(c)] for c in ext.category]
        distance[ext.index] = ext.distance
    return category, distance


def inspect_error(prim: Usd.Prim) -> np.ndarray:
    """(N,) float64: a compressed binding's error per point, over the cage's largest extent:
    the largest displacement its stored numbers' error makes under the compression's probe
    motions and variants (the quantity its tolerance bounds), against the dense rows
    recomputed leaf by leaf (one leaf's rows at a time).

    Raises
    ------
    ValueError
        If the binding is stored dense (it is exact: there is no error to show).
    """
    binding, _ = _bound(prim)
    if not getattr(type(binding), "is_compressed", False):
        raise ValueError(f"{prim.GetPath()}: its binding is stored dense and exact; --error "
                         f"inspects compressed bindings (bind with --tolerance T)")
    entry, cage = kind(binding.kind), binding.cage
    geometry = rows3d.face_geometry(cage)
    evaluated = prepare_points(cage.points, cage.faces, binding.points,
                               outside="extend").evaluated
    probes = np.hstack(list(probe_variants(binding.kind, cage)))       # (B, Q) float64
    extent = float(np.ptp(cage.points, axis=0).max())
    error = np.zeros(binding.n_points)
    if not hasattr(binding, "n_leaves"):          # a nested binding: its product, then rows
        approx = np.hstack([binding.product(probes[:, a:a + 12], np.float64)
                            for a in range(0, probes.shape[1], 12)])
        for a in range(0, binding.n_points, 4096):
            b = min(a + 4096, binding.n_points)
            exact = np.empty((b - a, binding.n_columns))
            entry.rows(cage, geometry, evaluated[a:b], exact)
            error[a:b] = np.abs(approx[a:b] - exact @ probes).max(axis=1, initial=0.0)
        return error / extent
    for leaf in range(binding.n_leaves):
        index, stored = binding.leaf_rows(leaf)
        exact = np.empty_like(stored)
        entry.rows(cage, geometry, evaluated[index], exact)
        error[index] = np.abs((stored - exact) @ probes).max(axis=1, initial=0.0)
    return error / extent


def inspect_stretch(stage: Usd.Stage, prim: Usd.Prim, frame) -> np.ndarray:
    """(N,) float64: the area stretch around each point of a bound Mesh at ``frame`` (1 at
    rest): exactly what ``deform --stretchPrimvars`` bakes as ``primvars:somigliana:stretch``,
    evaluated here into a layer of its own (nothing is written to the stage)."""
    if not prim.IsA(UsdGeom.Mesh):
        raise ValueError(f"{prim.GetPath()}: stretch needs a Mesh (its faces); it is a "
                         f"{prim.GetTypeName()!r}")
    times = parse_frames(str(frame))
    if len(times) != 1:
        raise ValueError(f"stretch takes one frame; got {frame!r} ({len(times)} frames)")
    layer = Sdf.Layer.CreateAnonymous(".usda")
    report = deform_stage(stage, str(frame), layer, prims=[prim.GetPath()],
                          stretch_primvars=True)
    spec = layer.GetAttributeAtPath(prim.GetPath().AppendProperty(STRETCH_PRIMVARS[0]))
    if spec is None:
        why = "; ".join(report.lines()) or "no stretch was baked"
        raise ValueError(f"{prim.GetPath()}: the stretch could not be measured: {why}")
    value = layer.QueryTimeSample(spec.path, times[0])
    return np.asarray(value if value is not None else spec.default, dtype=np.float64)


def inspect_file(input_path, output_path, prim_path, *, influence=None, face_influence=None,
                 outside: bool = False, error: bool = False, stretch=None,
                 binding: str | None = None) -> Inspection:
    """Inspect one bound prim of a file (exactly one of the keyword modes) and write the
    values as an override layer at ``output_path`` that sublayers the input, atomically.

    Parameters
    ----------
    input_path, output_path : str or os.PathLike
        The input stays as it is; the output may not be a layer the input composes.
    prim_path : str
        The bound prim.
    influence : iterable of int, optional
        Cage vertex indices (:func:`inspect_influence`).
    face_influence : int, optional
        A cage triangle (:func:`inspect_face_influence`).
    outside : bool
        The points bound outside, on or in an overlap of the cage (:func:`inspect_outside`).
    error : bool
        A compressed binding's error per point (:func:`inspect_error`).
    stretch : float or str, optional
        A frame (:func:`inspect_stretch`): the prim's deformation, all its bindings blended.
    binding : str, optional
        The named binding to inspect (``inspect --binding``); default the unnamed one.

    Returns
    -------
    Inspection
    """
    modes = {"influence": influence is not None, "face_influence": face_influence is not None,
             "outside": bool(outside), "error": bool(error), "stretch": stretch is not None}
    if sum(modes.values()) != 1:
        raise ValueError("inspect takes exactly one of influence, face_influence, outside, "
                         "error and stretch")
    source, target = check_paths(input_path, output_path)
    stage = open_input(source, outputs=[(target, "output")])
    prim = stage.GetPrimAtPath(str(prim_path))
    if not prim:
        raise ValueError(f"{prim_path} does not exist on the stage of {source}")
    whole = prim
    prim = binding_view(prim, check_binding_name(binding))
    categories = None
    if modes["influence"]:
        vertices = np.asarray(influence, dtype=np.int64).ravel()
        values = inspect_influence(prim, vertices)
        noun = "vertex" if len(vertices) == 1 else "vertices"
        what = f"influence of cage {noun} {', '.join(map(str, vertices.tolist()))}"
    elif modes["face_influence"]:
        values = inspect_face_influence(prim, int(face_influence))
        what = f"influence of cage face {int(face_influence)}"
    elif modes["outside"]:
        category, values = inspect_outside(prim)
        what = "points bound outside, on or in an overlap of the cage (values: distances)"
        categories = {name: int(np.count_nonzero(category == i))
                      for i, name in enumerate(CATEGORIES)}
    elif modes["error"]:
        values = inspect_error(prim)
        what = "compressed binding's error per point over the cage's largest extent"
    else:
        values = inspect_stretch(stage, whole, stretch)
        what = f"area stretch at frame {stretch}"
    if categories is not None:
        colors = srgb_to_linear(CATEGORY_COLORS[category])
        low, high = 0.0, float(values.max(initial=0.0))
        legend = ", ".join(f"{name} {count}" for name, count in categories.items())
        comment = f"{what}; colours: {legend}"
    else:
        low, high = float(np.min(values)), float(np.max(values))
        colors = ramp(values, low, high)
        comment = f"{what}; colour ramp from {low:.6g} (dark blue) to {high:.6g} (yellow)"
    comment = f"usd_somigliana inspect {prim.GetPath()}: {comment}"
    with new_layer(stage.GetRootLayer(), source, target, sublayer=True,
                    comment=comment) as layer:
        author_inspection(layer, prim.GetPath(), values, colors)
    return Inspection(prim.GetPath(), what, values, colors, low, high, categories)


def author_inspection(layer: Sdf.Layer, path: Sdf.Path, values: np.ndarray,
                      colors: np.ndarray) -> None:
    """``primvars:displayColor`` and :data:`INSPECT_PRIMVAR` (vertex) on ``path`` in
    ``layer`` (over specs)."""
    spec = Sdf.CreatePrimInLayer(layer, path)
    if spec.specifier != Sdf.SpecifierDef:
        spec.specifier = Sdf.SpecifierOver
    for name, type_name, value in (
            ("primvars:displayColor", Sdf.ValueTypeNames.Color3fArray,
             Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(colors, dtype=np.float32))),
            (INSPECT_PRIMVAR, Sdf.ValueTypeNames.FloatArray,
             Vt.FloatArray.FromNumpy(np.ascontiguousarray(values, dtype=np.float32)))):
        attr = spec.attributes.get(name) or Sdf.AttributeSpec(spec, name, type_name)
        attr.default = value
        attr.SetInfo("interpolation", UsdGeom.Tokens.vertex)
