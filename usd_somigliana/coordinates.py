"""The public 3D coordinate functions and the chunked filling of bindings.

:func:`somigliana_coordinates`, :func:`green_coordinates` and :func:`mean_value_coordinates`
validate a closed triangle cage and the query points, refuse points that are not strictly
inside, and fill a binding (:mod:`usd_somigliana.binding.objects`) chunk by chunk with the compiled
closed-form kernels, so that the working set stays bounded whatever the number of points.
The 2D counterparts live in :mod:`usd_somigliana.coordinates2d` and share
:func:`fill_chunks` and :func:`refuse_outside`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .binding.extension import OUTSIDE_MODES, anchor_points, closest_points
from .binding.objects import GreenBinding, MeanValueBinding, SomiglianaBinding
from .compression import LAYOUTS, compress, compress_nested
from .geometry.cage import as_query_points, validate_cage
from .kinds import kind
from .parameters import check_tolerance
from .util import tolerances as tol
from .util.checks import check_choice, check_chunk_size, check_dtype
from .util.memory import populated_empty
from .util.progress import make_progress
from .util.signals import check_terminated

__all__ = [
    "DEFAULT_CHUNK",
    "GreenBinding",
    "MeanValueBinding",
    "PreparedPoints",
    "SomiglianaBinding",
    "block_rows",
    "check_tolerance",
    "coordinate_chunks",
    "fill_chunks",
    "green_coordinates",
    "mean_value_coordinates",
    "prepare_points",
    "refuse_outside",
    "somigliana_coordinates",
]

#: Default number of points computed per chunk, at most: bounds the working set (the kernels
#: write straight into the binding, so a chunk costs only per-thread scratch of size
#: O(V + F), plus a float64 chunk buffer where the rows are stored elsewhere).
DEFAULT_CHUNK = 4096

#: ... and the default chunk's float64 rows stay within this many bytes, so that the working
#: set does not grow with the cage (a 1,000-face cage has B = 12,000 numbers per point).
CHUNK_BYTES = 64 * 2 ** 20


def _step(chunk_size: int | None, width: int) -> int:
    """Points per chunk: ``chunk_size``, or the default bounded by :data:`CHUNK_BYTES`."""
    if chunk_size is not None:
        return int(chunk_size)
    return max(64, min(DEFAULT_CHUNK, CHUNK_BYTES // max(1, 8 * width)))


def _chunks(n: int, step: int):
    """(start, stop) ranges of at most ``step`` points."""
    for start in range(0, n, step):
        yield start, min(n, start + step)


def refuse_outside(winding: np.ndarray, on_cage: np.ndarray, farthest: float | None = None
                   ) -> None:
    """Raise if any point is not strictly inside (winding number 1 and off the cage).

    The message separates points on the cage, outside it, and in an overlap of a
    self-intersecting cage (winding number 2 or more: inside, but covered twice), and gives
    the farthest distance from the cage relative to its size when ``farthest`` is known.
    """
    bad = np.flatnonzero(on_cage | (np.abs(winding - 1.0) >= tol.INSIDE_WINDING))
    if bad.size:
        n_on = int(np.count_nonzero(on_cage))
        n_overlap = int(np.count_nonzero(~on_cage & (winding > 1.5)))
        n_out = bad.size - n_on - n_overlap
        overlap = (f", {n_overlap} in an overlap of the cage (winding number 2: the cage "
                   f"intersects itself there)") if n_overlap else ""
        far = f"; farthest {farthest:.2g} of the cage size from it" if farthest else ""
        raise ValueError(
            f"{bad.size} of {winding.size} points are not strictly inside the cage "
            f"({n_on} on it, {n_out} outside{overlap}){far}; first indices: "
            f"{bad[:10].tolist()} (outside=\"extend\" binds them)")


def _prepare_3d(cage_points, cage_faces, points, chunk_size, outside: str = "error"):
    """Validate the inputs; refuse or anchor the points not strictly inside.

    Returns (cage, face geometry, points, the points the kernels evaluate, extension or None).
    """
    from .kernels import rows3d as k3

    check_choice(outside, "outside", OUTSIDE_MODES)
    cage = validate_cage(cage_points, cage_faces)
    pts = as_query_points(points, 3)
    check_chunk_size(chunk_size)
    geo = k3.face_geometry(cage)
    winding, on_cage = k3.classify(cage, geo, pts)
    if outside == "extend":
        evaluated, extension = anchor_points(cage, geo, pts, winding, on_cage,
                                             tol.INSIDE_WINDING)
        return cage, geo, pts, evaluated, extension
    bad = on_cage | (np.abs(winding - 1.0) >= tol.INSIDE_WINDING)
    if bad.any():
        q, _ = closest_points(pts[bad], cage.points[cage.faces])
        farthest = float(np.linalg.norm(pts[bad] - q, axis=1).max()) / cage.size
        refuse_outside(winding, on_cage, farthest=farthest)
    return cage, geo, pts, pts, None


def _compressed(kind_name, cage_points, cage_faces, points, chunk_size, outside, tolerance,
                dtype, progress):
    """The compressed binding of a kind (:mod:`usd_somigliana.compression`)."""

    prepared = prepare_points(cage_points, cage_faces, points, chunk_size=chunk_size,
                              outside=outside)
    return compress(kind(kind_name), prepared, tolerance, dtype=dtype, progress=progress,
                    label=f"{kind_name} compressed bind")


def _extended(binding, extension):
    """The binding with its :class:`usd_somigliana.binding.extension.Extension` (or None)."""
    binding.extension = extension
    return binding


@dataclass
class PreparedPoints:
    """Validated inputs of a bind: the cage, its face geometry, the points, the points the
    kernels evaluate (the extended ones replaced by their anchors) and the extension."""

    cage: object
    geometry: object
    points: np.ndarray
    evaluated: np.ndarray
    extension: object


def prepare_points(cage_points, cage_faces, points, *, chunk_size: int | None = None,
                   outside: str = "error") -> PreparedPoints:
    """Validate as the coordinate functions do and anchor (or refuse) the points not strictly
    inside (``outside``, as in :func:`somigliana_coordinates`)."""
    return PreparedPoints(*_prepare_3d(cage_points, cage_faces, points, chunk_size, outside))


def coordinate_chunks(rows, width: int, prepared: PreparedPoints, *,
                      chunk_size: int | None = None, progress=None, label: str = "bind"):
    """Yield the rows of prepared points chunk by chunk.

    For writers that store the rows elsewhere (a USD layer's arrays) without ever holding
    them twice.

    Parameters
    ----------
    rows : callable(cage, geometry, points (m, 3), out (m, width))
        A kind's row kernel (``somigliana_rows``, ``green_rows``, ``mean_value_rows``; the
        ``rows`` of :mod:`usd_somigliana.kinds`).
    width : int
        B, the numbers per point.
    prepared : PreparedPoints
        From :func:`prepare_points`.
    chunk_size, progress
        As in :func:`somigliana_coordinates`.

    Yields
    ------
    start, stop : int
    rows : (stop - start, width) float64 array
        One reused buffer: copy what you keep before the next chunk.
    """
    cage, geo, pts = prepared.cage, prepared.geometry, prepared.evaluated
    n = pts.shape[0]
    step = _step(chunk_size, width)
    buffer = np.empty((min(step, n), width))
    report = make_progress(progress, n, label)
    try:
        for a, b in _chunks(n, step):
            check_terminated()
            out = buffer[: b - a]
            rows(cage, geo, pts[a:b], out)
            yield a, b, out
            report(b)
    finally:
        report.close()


def block_rows(kind_name: str, cage_points, cage_faces, points, *,
               chunk_size: int | None = None) -> np.ndarray:
    """The float32 rows of points the kernels evaluate, as a bind stores them.

    For binds whose rows are computed elsewhere (a task on a cluster): the points are the
    ones :func:`prepare_points` gives as ``evaluated`` (strictly inside the cage; they are
    not classified again), and each row depends on its point only, so blocks of points give
    the rows of the whole.

    Parameters
    ----------
    kind_name : {"somigliana", "green", "meanValue"}
    cage_points : (V, 3) float array
    cage_faces : (F, 3) int array
    points : (m, 3) float array
    chunk_size : int > 0, optional
        Points per kernel call (bounds the float64 working set).

    Returns
    -------
    (m, B) float32 array
        B = 10 V + 7 F (somigliana), V + F (green) or V (meanValue).
    """
    from .kernels import rows3d as k3

    entry = kind(kind_name)
    cage = validate_cage(cage_points, cage_faces)
    pts = as_query_points(points, 3)
    check_chunk_size(chunk_size)
    geo = k3.face_geometry(cage)
    nv, nf = entry.field_counts(3)
    width = nv * cage.n_vertices + nf * cage.n_faces
    out = populated_empty((len(pts), width), dtype=np.float32)
    step = _step(chunk_size, width)
    buffer = None if entry.rows_any_dtype else np.empty((min(step, len(pts)), width))
    for a, b in _chunks(len(pts), step):
        check_terminated()
        if buffer is None:                   # the kernel rounds as it stores: written once
            entry.rows(cage, geo, pts[a:b], out[a:b])
        else:
            entry.rows(cage, geo, pts[a:b], buffer[: b - a])
            out[a:b] = buffer[: b - a]
    return out


def fill_chunks(n: int, widths, dtype, chunk_size, progress, label: str, kernel,
                any_dtype: bool = False):
    """Allocate ``(n, w)`` outputs of ``dtype`` and fill them chunk by chunk.

    ``kernel(start, stop, *outs)`` writes float64 rows of points start..stop into ``outs``
    (one C-contiguous float64 array per width). For float64 storage those are slices of the
    results; for float32 they are one reused float64 chunk buffer each, rounded into the
    results, so the working set stays O(chunk) and the results take half the memory. A
    kernel that computes in float64 and rounds as it stores (``any_dtype``) gets slices of
    the results in either dtype, so the results are written once. Progress (see
    :func:`usd_somigliana.util.progress.make_progress`) is reported after every chunk.
    """
    outs = [populated_empty((n, w), dtype=dtype) for w in widths]
    step = _step(chunk_size, sum(widths))
    direct = any_dtype or dtype == np.float64
    scratch = None if direct else [np.empty((min(step, n), w)) for w in widths]
    report = make_progress(progress, n, label)
    for a, b in _chunks(n, step):
        check_terminated()
        if scratch is None:
            kernel(a, b, *(o[a:b] for o in outs))
        else:
            bufs = [buf[: b - a] for buf in scratch]
            kernel(a, b, *bufs)
            for o, buf in zip(outs, bufs):
                o[a:b] = buf
        report(b)
    report.close()
    return outs


def somigliana_coordinates(cage_points, cage_faces, points, *, chunk_size: int | None = None,
                           progress: bool | Callable[[int, int], None] | None = None,
                           dtype=np.float64, outside: str = "extend",
                           tolerance: float | None = None,
                           layout: str = "auto") -> SomiglianaBinding:
    """Somigliana coordinates of points inside a closed triangle cage, in closed form.

    Parameters
    ----------
    cage_points : (V, 3) float array
        Rest cage vertices.
    cage_faces : (F, 3) int array
        Cage triangles, counter-clockwise seen from outside (see :func:`validate_cage`).
    points : (N, 3) float array
        Query points: strictly inside the cage, or anywhere with ``outside="extend"``.
    chunk_size : int > 0, optional
        Points computed per chunk (default 4096, fewer for large cages, so that a chunk's
        float64 rows stay within 64 MiB). The working set is O(chunk) scratch; the binding,
        N x (10 V + 7 F) numbers of ``dtype``, is the only allocation that grows with N.
    progress : bool or callable(done, total), optional
        ``True`` draws a progress bar on stderr when it is a terminal; a callable is called
        after every chunk with the number of points done and the total.
    dtype : {numpy.float64, numpy.float32}, default numpy.float64
        Storage precision of the binding. The integrals are always computed in float64;
        float32 rounds them when stored (relative 6e-8, what USD files store), which halves
        the binding's memory.
    outside : {"extend", "error"}, default "extend"
        What to do with points that are not strictly inside the cage (outside it, on it, or
        in an overlap of a cage that intersects itself). "error" refuses them, counting each
        category and giving the farthest distance. "extend" (the default) binds them too: each gets an
        anchor just inside its closest face, whose coordinates are stored, and is carried by
        that face's deformation gradient at every frame (:mod:`usd_somigliana.binding.extension`;
        docs/theory.md section 10); ``binding.extension`` says which points and how far.
    tolerance : float in [0, 0.1), optional
        None (or 0): the dense binding, exact to float64 round-off. A number: a
        :class:`usd_somigliana.compression.CompressedBinding`, whose deformed points stay
        within ``tolerance`` x the largest extent of the cage's bounding box of the dense
        result; checked a posteriori for probe motions of the cage and every variant, on
        every point of a leaf, or on about one point in seven (its fit points, a stratified
        sample and the leaf's rim) of a leaf built from samples (see
        :func:`usd_somigliana.compression.compress` for exactly what is checked and how).
        Computed one leaf of points at a time: the dense rows never exist, and leaves small
        against the cage compute only the cage faces they need. It saves
        memory from tens of thousands of points on (``.ratio``); a few thousand points can
        take more room compressed than dense (``usd_somigliana.usd.bind``'s ``min_ratio``
        stores those dense). The bound is against the dense float64 result: with
        ``dtype=numpy.float32`` the deformation also carries float32's own rounding, which
        a dense float32 binding has too (measured up to 1.7e-6 of the extent with nu 0.45
        and half-blended rotations), so tolerances below 1e-5 hold in float64 only.
    layout : {"auto", "nested"}, default "auto"
        With ``tolerance``: "auto" the flat blocks above; "nested" a
        :class:`usd_somigliana.compression.NestedBinding` (docs/theory.md section 9), built
        a tree level at a time and checked a posteriori on sample points
        (:func:`usd_somigliana.compression.compress_nested`), or the dense binding where
        that check still fails after its refinements.

    Returns
    -------
    SomiglianaBinding
        Stores the nu-independent integrals; ``.vertex_matrices(nu)`` gives the (N, V, 3, 3)
        T_i and ``.face_matrices(nu)`` the (N, F, 3, 3) K_k.

    Raises
    ------
    ValueError
        If the cage is invalid (see :func:`validate_cage`), ``points`` is not (N, 3) finite,
        ``chunk_size`` is not a positive integer, ``outside`` is not one of its choices, or
        (``outside="error"``) a point is outside, on or in an overlap of the cage (the
        message gives how many of each, the farthest distance and the first indices).

    Notes
    -----
    Chen, de Goes, Desbrun, "Somigliana Coordinates", SIGGRAPH 2023; the integrals are
    evaluated exactly per triangle with the divergence theorem (Thiery, Michel, Chen 2024,
    Eqs. 41-49), accurate to float64 round-off for points arbitrarily close to the cage.

    Examples
    --------
    >>> import numpy as np
    >>> from usd_somigliana import somigliana_coordinates
    >>> v = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    >>> f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
    ...               [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    >>> b = somigliana_coordinates(v, f, [[0.5, 0.5, 0.5]])
    >>> T = b.vertex_matrices(0.3)
    >>> bool(np.allclose(T.sum(axis=1), np.eye(3)))
    True
    """
    from .kernels import lanes3d

    dtype = check_dtype(dtype)
    tolerance = check_tolerance(tolerance)
    check_choice(layout, "layout", LAYOUTS)
    if tolerance is not None and layout == "nested":
        prepared = prepare_points(cage_points, cage_faces, points, chunk_size=chunk_size,
                                  outside=outside)
        nested = compress_nested(kind("somigliana"), prepared, tolerance, dtype=dtype,
                                 progress=progress)
        if nested is not None:
            return nested
    elif tolerance is not None:
        return _compressed("somigliana", cage_points, cage_faces, points, chunk_size,
                           outside, tolerance, dtype, progress)
    cage, geo, pts, at, ext = _prepare_3d(cage_points, cage_faces, points, chunk_size, outside)
    (data,) = fill_chunks(pts.shape[0], [10 * cage.n_vertices + 7 * cage.n_faces], dtype,
                          chunk_size, progress, "somigliana bind",
                          lambda a, b, out: lanes3d.somigliana_chunk(cage, geo, at[a:b], out),
                          any_dtype=True)
    return _extended(SomiglianaBinding(cage=cage, points=pts, data=data), ext)


def green_coordinates(cage_points, cage_faces, points, *, chunk_size: int | None = None,
                      progress: bool | Callable[[int, int], None] | None = None,
                      dtype=np.float64, outside: str = "extend",
                      tolerance: float | None = None) -> GreenBinding:
    """Green coordinates of points inside a closed triangle cage (Lipman et al. 2008).

    Parameters
    ----------
    cage_points : (V, 3) float array
    cage_faces : (F, 3) int array
        Counter-clockwise seen from outside.
    points : (N, 3) float array
        Query points strictly inside the cage.
    chunk_size, progress, dtype
        As in :func:`somigliana_coordinates`.
    tolerance : float in [0, 0.1), optional
        As in :func:`somigliana_coordinates`: a compressed binding within it.

    Returns
    -------
    GreenBinding
        ``.vertex_weights`` (N, V) phi_i and ``.face_weights`` (N, F) psi_t with
        x = sum_i phi_i v_i + sum_t psi_t n_t, n_t the outward unit normals.

    Raises
    ------
    ValueError
        As :func:`somigliana_coordinates`.

    Examples
    --------
    >>> import numpy as np
    >>> from usd_somigliana import green_coordinates
    >>> v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    >>> f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    >>> g = green_coordinates(v, f, [[0.2, 0.2, 0.2]])
    >>> x = g.vertex_weights @ v + g.face_weights @ g.cage.normals
    >>> bool(np.allclose(x, [[0.2, 0.2, 0.2]]))
    True
    """
    from .kernels import rows3d as k3

    dtype = check_dtype(dtype)
    tolerance = check_tolerance(tolerance)
    if tolerance is not None:
        return _compressed("green", cage_points, cage_faces, points, chunk_size,
                           outside, tolerance, dtype, progress)
    cage, geo, pts, at, ext = _prepare_3d(cage_points, cage_faces, points, chunk_size, outside)
    phi, psi = fill_chunks(pts.shape[0], [cage.n_vertices, cage.n_faces], dtype, chunk_size,
                           progress, "green bind",
                           lambda a, b, o1, o2: k3.green_chunk(cage, geo, at[a:b], o1, o2))
    return _extended(GreenBinding(cage=cage, points=pts, vertex_weights=phi, face_weights=psi),
                     ext)


def mean_value_coordinates(cage_points, cage_faces, points, *, chunk_size: int | None = None,
                           progress: bool | Callable[[int, int], None] | None = None,
                           dtype=np.float64, outside: str = "extend",
                           tolerance: float | None = None) -> MeanValueBinding:
    """Mean value coordinates of points inside a closed triangle cage (Ju et al. 2005).

    Parameters
    ----------
    cage_points : (V, 3) float array
    cage_faces : (F, 3) int array
        Counter-clockwise seen from outside.
    points : (N, 3) float array
        Query points strictly inside the cage.
    chunk_size, progress, dtype
        As in :func:`somigliana_coordinates`.
    tolerance : float in [0, 0.1), optional
        As in :func:`somigliana_coordinates`: a compressed binding within it.

    Returns
    -------
    MeanValueBinding
        ``.vertex_weights`` (N, V), positive inside convex cages, summing to 1, with
        x = sum_i w_i v_i.

    Raises
    ------
    ValueError
        As :func:`somigliana_coordinates`.

    Notes
    -----
    Uses the per-triangle half-angle formulation of Ju, Schaefer and Warren (2005), which
    stays accurate for points close to a face or a vertex.
    """
    from .kernels import mean_value

    dtype = check_dtype(dtype)
    tolerance = check_tolerance(tolerance)
    if tolerance is not None:
        return _compressed("meanValue", cage_points, cage_faces, points, chunk_size,
                           outside, tolerance, dtype, progress)
    cage, _, pts, at, ext = _prepare_3d(cage_points, cage_faces, points, chunk_size, outside)
    (w,) = fill_chunks(pts.shape[0], [cage.n_vertices], dtype, chunk_size, progress,
                       "mean value bind",
                       lambda a, b, out: mean_value.mean_value_chunk_3d(cage.points, cage.faces,
                                                                  at[a:b], out))
    return _extended(MeanValueBinding(cage=cage, points=pts, vertex_weights=w), ext)
