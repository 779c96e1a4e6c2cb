"""Binding objects and the public 3D coordinate functions.

A *binding* holds the coordinates of a set of query points with respect to one cage. The
Somigliana binding stores only the Poisson-ratio-independent integrals (SCIENCE.md section 4,
"nu-independent storage"), so that nu is an evaluation-time parameter: ``vertex_matrices``
and ``face_matrices`` assemble the 3x3 (2x2 in 2D) matrix weights for any nu on demand.

Stored layout (mu = 1, 1/(4 pi) factors folded in), per point, vertex fields first:

3D, per cage vertex i (10 numbers), summed over the faces around i:

- ``phi``: the Green vertex weight, (1/4pi) int N_i (r.n)/|r|^3 dA;
- ``w`` (3): axial vector of the skew part, [w]_x = (1/4pi) sum_f (n a^T - a n^T) with
  a = int_f N_i r/|r|^3 dA, i.e. w = (1/4pi) sum_f a x n;
- ``S`` (6: xx, yy, zz, xy, xz, yz): (1/4pi) sum_f 3 d_f int_f N_i r r^T/|r|^5 dA, with
  d_f = (x - y).n_f the signed height of the point above face f;

so that T_i = [(1 - 2 nu)(phi I + [w]_x) - S] / (2 (1 - nu)).

3D, per cage face k (7 numbers): ``psi`` = (1/4pi) int 1/|r| dA and ``Hb`` (6), the Hessian
of (1/8pi) int |r| dA, so that K_k = psi I - Hb / (2 (1 - nu)).

2D, per vertex (5): ``phi``, ``w`` (the skew part is w J with J the +90 degree rotation) and
``S`` (3: xx, yy, xy) = (1/pi) sum_e d_e int_e N_i r r^T/|r|^4 ds, so that
T_i = [(1 - 2 nu)(phi I + w J) - S] / (2 (1 - nu)); per edge (4): ``psi`` =
-(1/2pi) int log|r| ds and ``H`` (3) = (1/4pi) int r r^T/|r|^2 ds, so that
K_k = (3 - 4 nu)/(4 (1 - nu)) psi I + H / (2 (1 - nu)).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from . import tolerances as tol
from ._progress import make_progress
from .cage import Cage, Polygon, as_query_points, validate_cage

__all__ = [
    "FACE_FIELDS_2D",
    "FACE_FIELDS_3D",
    "VERTEX_FIELDS_2D",
    "VERTEX_FIELDS_3D",
    "GreenBinding",
    "MeanValueBinding",
    "SomiglianaBinding",
    "green_coordinates",
    "mean_value_coordinates",
    "somigliana_coordinates",
]

VERTEX_FIELDS_3D = ("phi", "w_x", "w_y", "w_z", "S_xx", "S_yy", "S_zz", "S_xy", "S_xz", "S_yz")
FACE_FIELDS_3D = ("psi", "Hb_xx", "Hb_yy", "Hb_zz", "Hb_xy", "Hb_xz", "Hb_yz")
VERTEX_FIELDS_2D = ("phi", "w", "S_xx", "S_yy", "S_xy")
FACE_FIELDS_2D = ("psi", "H_xx", "H_yy", "H_xy")

#: Default number of points computed per chunk: bounds the working set (the kernels write
#: straight into the binding, so a chunk costs only per-thread scratch of size O(V + F)).
DEFAULT_CHUNK = 4096


def check_real(value, name: str, lo: float, hi: float, lo_open: bool, hi_open: bool) -> float:
    """Validate a real number (int, float or numpy scalar; not bool or str) in a range.

    The one check behind every physical parameter of the package, so that the numpy API, the
    USD API and the CLI accept and refuse the same values with the same message.
    """
    interval = ("(" if lo_open else "[") + f"{lo:g}, {hi:g}" + (")" if hi_open else "]")
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.number)):
        raise ValueError(f"{name} must be a number in {interval}; got {value!r}")
    v = float(value)
    ok = math.isfinite(v) and (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
    if not ok:
        raise ValueError(f"{name} must be in {interval}; got {value!r}")
    return v


def check_poisson_ratio(poisson_ratio, name: str = "poisson_ratio") -> float:
    """Validate a Poisson ratio: a number in (-1, 0.5) (0.5, incompressible, is singular)."""
    return check_real(poisson_ratio, name, -1.0, 0.5, True, True)


def check_bulge(bulge, name: str = "bulge") -> float:
    """Validate a bulge factor gamma: a finite number >= 0."""
    return check_real(bulge, name, 0.0, math.inf, False, True)


def check_blend(blend, name: str = "blend") -> float:
    """Validate a global/local blend: a number in [0, 1]."""
    return check_real(blend, name, 0.0, 1.0, False, False)


def _sym3(s: np.ndarray) -> np.ndarray:
    """(..., 6) xx, yy, zz, xy, xz, yz -> (..., 3, 3)."""
    out = np.empty(s.shape[:-1] + (3, 3))
    out[..., 0, 0], out[..., 1, 1], out[..., 2, 2] = s[..., 0], s[..., 1], s[..., 2]
    out[..., 0, 1] = out[..., 1, 0] = s[..., 3]
    out[..., 0, 2] = out[..., 2, 0] = s[..., 4]
    out[..., 1, 2] = out[..., 2, 1] = s[..., 5]
    return out


def _sym2(s: np.ndarray) -> np.ndarray:
    """(..., 3) xx, yy, xy -> (..., 2, 2)."""
    out = np.empty(s.shape[:-1] + (2, 2))
    out[..., 0, 0], out[..., 1, 1] = s[..., 0], s[..., 1]
    out[..., 0, 1] = out[..., 1, 0] = s[..., 2]
    return out


class _BindingBase:
    """What every binding kind shares: the cage, the points, and cached precision copies."""

    cage: Cage | Polygon
    points: np.ndarray

    @property
    def dim(self) -> int:
        return self.points.shape[1]

    @property
    def n_points(self) -> int:
        return self.points.shape[0]

    @property
    def cage_points(self) -> np.ndarray:
        return self.cage.points

    @property
    def cage_faces(self) -> np.ndarray:
        return self.cage.faces

    def __repr__(self) -> str:
        c = self.cage
        return (f"{type(self).__name__}(N={self.n_points}, V={c.n_vertices}, F={c.n_faces}, "
                f"dim={self.dim}, {self.nbytes / 2**20:.1f} MiB)")

    def as_dtype(self, name: str, dtype) -> np.ndarray:
        """Array attribute ``name`` in ``dtype``, C-contiguous: the attribute itself when it
        already is, otherwise a copy made once and kept with the binding."""
        arr = getattr(self, name)
        dtype = np.dtype(dtype)
        if arr.dtype == dtype and arr.flags.c_contiguous:
            return arr
        copies = self.__dict__.setdefault("_copies", {})
        if (name, dtype) not in copies:
            copies[name, dtype] = np.ascontiguousarray(arr, dtype=dtype)
        return copies[name, dtype]


@dataclass(eq=False, repr=False)
class SomiglianaBinding(_BindingBase):
    """Somigliana coordinates of N points with respect to one cage, nu-independent.

    Do not construct directly: use :func:`somigliana_coordinates` or
    :func:`somigliana_coordinates_2d`.

    Attributes
    ----------
    cage : Cage or Polygon
        The validated rest cage.
    points : (N, d) float64 array
        The bound (rest) points.
    data : (N, B) float64 or float32 array
        Per point, the vertex fields of every vertex followed by the face fields of every
        face; B = 10 V + 7 F in 3D and 5 V + 4 F in 2D (see the module docstring). float32
        when made with ``dtype=np.float32`` (as :func:`usd_somigliana.usd.bind` does) or
        read from a USD file that way: half the memory; the matrices are still assembled
        in float64.
    """

    cage: Cage | Polygon
    points: np.ndarray
    data: np.ndarray
    kind: str = field(default="somigliana", init=False)

    @property
    def vertex_fields(self) -> tuple[str, ...]:
        return VERTEX_FIELDS_3D if self.dim == 3 else VERTEX_FIELDS_2D

    @property
    def face_fields(self) -> tuple[str, ...]:
        return FACE_FIELDS_3D if self.dim == 3 else FACE_FIELDS_2D

    @property
    def vertex_data(self) -> np.ndarray:
        """(N, V, 10) in 3D, (N, V, 5) in 2D: a view into :attr:`data`."""
        nv = len(self.vertex_fields)
        V = self.cage.n_vertices
        return self.data[:, : nv * V].reshape(self.n_points, V, nv)

    @property
    def face_data(self) -> np.ndarray:
        """(N, F, 7) in 3D, (N, F, 4) in 2D: a view into :attr:`data`."""
        nv, nf = len(self.vertex_fields), len(self.face_fields)
        V, F = self.cage.n_vertices, self.cage.n_faces
        return self.data[:, nv * V:].reshape(self.n_points, F, nf)

    def stacked(self, dtype=np.float64) -> np.ndarray:
        """The (N, B) binding rows in ``dtype``, C-contiguous: :attr:`data` itself when it
        already is, otherwise a copy made once and cached."""
        return self.as_dtype("data", dtype)

    def vertex_matrices(self, poisson_ratio: float) -> np.ndarray:
        """Matrix weights T_i of the cage vertices.

        Parameters
        ----------
        poisson_ratio : float in (-1, 0.5)
            The Poisson ratio nu.

        Returns
        -------
        (N, V, d, d) float64 array
            T_i(x) for every point and vertex, with the sign conventions of SCIENCE.md
            sections 2-3 (sum_i T_i = I inside the cage).
        """
        nu = check_poisson_ratio(poisson_ratio)
        return self._vertex_matrices(nu)

    def _vertex_matrices(self, nu: float) -> np.ndarray:
        vd = self.vertex_data
        c = (1.0 - 2.0 * nu) / (2.0 * (1.0 - nu))
        e = 1.0 / (2.0 * (1.0 - nu))
        if self.dim == 3:
            out = -e * _sym3(vd[..., 4:10])
            phi, w = vd[..., 0], vd[..., 1:4]
            for k in range(3):
                out[..., k, k] += c * phi
            out[..., 0, 1] -= c * w[..., 2]
            out[..., 1, 0] += c * w[..., 2]
            out[..., 0, 2] += c * w[..., 1]
            out[..., 2, 0] -= c * w[..., 1]
            out[..., 1, 2] -= c * w[..., 0]
            out[..., 2, 1] += c * w[..., 0]
        else:
            out = -e * _sym2(vd[..., 2:5])
            phi, w = vd[..., 0], vd[..., 1]
            out[..., 0, 0] += c * phi
            out[..., 1, 1] += c * phi
            out[..., 0, 1] -= c * w
            out[..., 1, 0] += c * w
        return out

    def face_matrices(self, poisson_ratio: float) -> np.ndarray:
        """Matrix weights K_k of the cage faces (edges in 2D).

        Parameters
        ----------
        poisson_ratio : float in (-1, 0.5)
            The Poisson ratio nu.

        Returns
        -------
        (N, F, d, d) float64 array
            K_k(x), symmetric, with mu = 1.
        """
        nu = check_poisson_ratio(poisson_ratio)
        return self._face_matrices(nu)

    def _face_matrices(self, nu: float) -> np.ndarray:
        fd = self.face_data
        e = 1.0 / (2.0 * (1.0 - nu))
        if self.dim == 3:
            out = -e * _sym3(fd[..., 1:7])
            for k in range(3):
                out[..., k, k] += fd[..., 0]
        else:
            out = e * _sym2(fd[..., 1:4])
            a = (3.0 - 4.0 * nu) / (4.0 * (1.0 - nu))
            out[..., 0, 0] += a * fd[..., 0]
            out[..., 1, 1] += a * fd[..., 0]
        return out

    def green(self) -> GreenBinding:
        """The Green coordinates of the same points (phi and psi are part of the binding)."""
        return GreenBinding(cage=self.cage, points=self.points,
                            vertex_weights=np.ascontiguousarray(self.vertex_data[..., 0]),
                            face_weights=np.ascontiguousarray(self.face_data[..., 0]))

    @property
    def nbytes(self) -> int:
        return int(self.data.nbytes)


@dataclass(eq=False, repr=False)
class GreenBinding(_BindingBase):
    """Green coordinates: x = sum_i phi_i v_i + sum_t psi_t n_t (Lipman et al. 2008).

    Attributes
    ----------
    cage : Cage or Polygon
    points : (N, d) float64 array
    vertex_weights : (N, V) float64 (or float32, see ``dtype``) array
        phi_i; they sum to 1 inside the cage.
    face_weights : (N, F) float64 array
        psi_t, multiplying the outward unit normals of the faces (edges in 2D).
    """

    cage: Cage | Polygon
    points: np.ndarray
    vertex_weights: np.ndarray
    face_weights: np.ndarray
    kind: str = field(default="green", init=False)

    @property
    def nbytes(self) -> int:
        return int(self.vertex_weights.nbytes + self.face_weights.nbytes)


@dataclass(eq=False, repr=False)
class MeanValueBinding(_BindingBase):
    """Mean value coordinates: x = sum_i w_i v_i, sum_i w_i = 1 (Ju et al. 2005).

    Attributes
    ----------
    cage : Cage or Polygon
    points : (N, d) float64 array
    vertex_weights : (N, V) float64 array
    """

    cage: Cage | Polygon
    points: np.ndarray
    vertex_weights: np.ndarray
    kind: str = field(default="meanValue", init=False)

    @property
    def nbytes(self) -> int:
        return int(self.vertex_weights.nbytes)


def _chunks(n: int, chunk_size: int | None):
    """(start, stop) ranges of at most ``chunk_size`` points (validated by check_chunk_size)."""
    step = DEFAULT_CHUNK if chunk_size is None else int(chunk_size)
    for start in range(0, n, step):
        yield start, min(n, start + step)


def check_chunk_size(chunk_size) -> None:
    if chunk_size is not None and (not isinstance(chunk_size, (int, np.integer))
                                   or isinstance(chunk_size, bool) or chunk_size <= 0):
        raise ValueError(f"chunk_size must be a positive integer or None; got {chunk_size!r}")


def refuse_outside(winding: np.ndarray, on_cage: np.ndarray) -> None:
    """Raise if any point is not strictly inside (winding number 1 and off the cage)."""
    bad = np.flatnonzero(on_cage | (np.abs(winding - 1.0) >= tol.INSIDE_WINDING))
    if bad.size:
        n_on = int(np.count_nonzero(on_cage))
        raise ValueError(
            f"{bad.size} of {winding.size} points are not strictly inside the cage "
            f"({n_on} on it, {bad.size - n_on} outside); first indices: {bad[:10].tolist()}")


def _prepare_3d(cage_points, cage_faces, points, chunk_size):
    """Validate the inputs, refuse points not strictly inside; (cage, face geometry, points)."""
    from . import _kernels3d as k3

    cage = validate_cage(cage_points, cage_faces)
    pts = as_query_points(points, 3)
    check_chunk_size(chunk_size)
    geo = k3.face_geometry(cage)
    refuse_outside(*k3.classify(cage, geo, pts))
    return cage, geo, pts


def run_chunks(n: int, chunk_size, progress, label: str, work) -> None:
    """Call ``work(start, stop)`` over point chunks, reporting progress after each."""
    report = make_progress(progress, n, label)
    for a, b in _chunks(n, chunk_size):
        work(a, b)
        report(b)
    report.close()


def check_dtype(dtype) -> np.dtype:
    """Validate a storage precision: float32 or float64."""
    try:
        dt = np.dtype(dtype)
    except TypeError:
        raise ValueError(f"dtype must be numpy.float32 or numpy.float64; got {dtype!r}") from None
    if dt not in (np.float32, np.float64):
        raise ValueError(f"dtype must be numpy.float32 or numpy.float64; got {dt}")
    return dt


def fill_chunks(n: int, widths, dtype, chunk_size, progress, label: str, kernel):
    """Allocate ``(n, w)`` outputs of ``dtype`` and fill them chunk by chunk.

    ``kernel(start, stop, *outs)`` writes float64 rows of points start..stop into ``outs``
    (one C-contiguous float64 array per width). For float64 storage those are slices of the
    results; for float32 they are one reused float64 chunk buffer each, rounded into the
    results, so the working set stays O(chunk) and the results take half the memory.
    """
    outs = [np.empty((n, w), dtype=dtype) for w in widths]
    step = DEFAULT_CHUNK if chunk_size is None else int(chunk_size)
    scratch = None if dtype == np.float64 else [np.empty((min(step, n), w)) for w in widths]

    def work(a, b):
        if scratch is None:
            kernel(a, b, *(o[a:b] for o in outs))
        else:
            bufs = [s[: b - a] for s in scratch]
            kernel(a, b, *bufs)
            for o, s in zip(outs, bufs):
                o[a:b] = s

    run_chunks(n, chunk_size, progress, label, work)
    return outs


def somigliana_coordinates(cage_points, cage_faces, points, *, chunk_size: int | None = None,
                           progress: bool | Callable[[int, int], None] | None = None,
                           dtype=np.float64) -> SomiglianaBinding:
    """Somigliana coordinates of points inside a closed triangle cage, in closed form.

    Parameters
    ----------
    cage_points : (V, 3) float array
        Rest cage vertices.
    cage_faces : (F, 3) int array
        Cage triangles, counter-clockwise seen from outside (see :func:`validate_cage`).
    points : (N, 3) float array
        Query points, all strictly inside the cage.
    chunk_size : int > 0, optional
        Points computed per chunk (default 4096). The working set is O(chunk) scratch; the
        binding, N x (10 V + 7 F) numbers of ``dtype``, is the only allocation that grows
        with N.
    progress : bool or callable(done, total), optional
        ``True`` draws a progress bar on stderr when it is a terminal; a callable is called
        after every chunk with the number of points done and the total.
    dtype : {numpy.float64, numpy.float32}, default numpy.float64
        Storage precision of the binding. The integrals are always computed in float64;
        float32 rounds them when stored (relative 6e-8, what USD files store), which halves
        the binding's memory.

    Returns
    -------
    SomiglianaBinding
        Stores the nu-independent integrals; ``.vertex_matrices(nu)`` gives the (N, V, 3, 3)
        T_i and ``.face_matrices(nu)`` the (N, F, 3, 3) K_k.

    Raises
    ------
    ValueError
        If the cage is invalid (see :func:`validate_cage`), ``points`` is not (N, 3) finite,
        ``chunk_size`` is not a positive integer, or any point is outside or on the cage (the
        message gives how many and the first indices).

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
    from . import _kernels3d as k3

    dtype = check_dtype(dtype)
    cage, geo, pts = _prepare_3d(cage_points, cage_faces, points, chunk_size)
    (data,) = fill_chunks(pts.shape[0], [10 * cage.n_vertices + 7 * cage.n_faces], dtype,
                          chunk_size, progress, "somigliana bind",
                          lambda a, b, out: k3.somigliana_chunk(cage, geo, pts[a:b], out))
    return SomiglianaBinding(cage=cage, points=pts, data=data)


def green_coordinates(cage_points, cage_faces, points, *, chunk_size: int | None = None,
                      progress: bool | Callable[[int, int], None] | None = None,
                      dtype=np.float64) -> GreenBinding:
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
    from . import _kernels3d as k3

    dtype = check_dtype(dtype)
    cage, geo, pts = _prepare_3d(cage_points, cage_faces, points, chunk_size)
    phi, psi = fill_chunks(pts.shape[0], [cage.n_vertices, cage.n_faces], dtype, chunk_size,
                           progress, "green bind",
                           lambda a, b, o1, o2: k3.green_chunk(cage, geo, pts[a:b], o1, o2))
    return GreenBinding(cage=cage, points=pts, vertex_weights=phi, face_weights=psi)


def mean_value_coordinates(cage_points, cage_faces, points, *, chunk_size: int | None = None,
                           progress: bool | Callable[[int, int], None] | None = None,
                           dtype=np.float64) -> MeanValueBinding:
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
    from . import _mvc

    dtype = check_dtype(dtype)
    cage, _, pts = _prepare_3d(cage_points, cage_faces, points, chunk_size)
    (w,) = fill_chunks(pts.shape[0], [cage.n_vertices], dtype, chunk_size, progress,
                       "mean value bind",
                       lambda a, b, out: _mvc.mean_value_chunk_3d(cage.points, cage.faces,
                                                                  pts[a:b], out))
    return MeanValueBinding(cage=cage, points=pts, vertex_weights=w)
