"""Binding objects: the coordinates of N points with respect to one cage, and their layout.

A *binding* holds the coordinates of a set of query points with respect to one cage. The
Somigliana binding stores only the Poisson-ratio-independent integrals (docs/theory.md
section 4, "nu-independent storage"), so that nu is an evaluation-time parameter:
``vertex_matrices`` and ``face_matrices`` assemble the 3x3 (2x2 in 2D) matrix weights for any
nu on demand. Every binding kind also says how its arrays are laid out as per-vertex and
per-face fields (:meth:`fields`, :meth:`from_fields`), which is how files store them, and how
bindings of several point sets on one cage stack (:meth:`concatenate`).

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

Green bindings store one number per vertex (phi) and per face (psi); mean value bindings one
per vertex and none per face.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..geometry.cage import Cage, Polygon
from ..kernels import STREAM_COLUMNS
from ..parameters import parameter

__all__ = [
    "FACE_FIELDS_2D",
    "FACE_FIELDS_3D",
    "VERTEX_FIELDS_2D",
    "VERTEX_FIELDS_3D",
    "GreenBinding",
    "MeanValueBinding",
    "SomiglianaBinding",
    "rows_product",
]

_POISSON_RATIO = parameter("poisson_ratio")

VERTEX_FIELDS_3D = ("phi", "w_x", "w_y", "w_z", "S_xx", "S_yy", "S_zz", "S_xy", "S_xz", "S_yz")
FACE_FIELDS_3D = ("psi", "Hb_xx", "Hb_yy", "Hb_zz", "Hb_xy", "Hb_xz", "Hb_yz")
VERTEX_FIELDS_2D = ("phi", "w", "S_xx", "S_yy", "S_xy")
FACE_FIELDS_2D = ("psi", "H_xx", "H_yy", "H_xy")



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


def rows_product(parts: list, c: np.ndarray) -> np.ndarray:
    """The binding rows times ``c`` (B, k), for rows stored as column ranges of one or more
    arrays: ``parts`` lists (array (N, W) of ``c``'s dtype, first column, width) in the
    order of ``c``'s rows. (N, k) C-contiguous, without an (N, B) copy of the rows. Narrow
    products (k <= :data:`STREAM_COLUMNS`: a single frame or a few) stream the rows once
    through the compiled kernel, skipping the coefficient columns that are zero over a
    range (the local variant's face rows meet 3 of its 12 columns); wide ones accumulate
    BLAS gemms into one output."""
    n, k = parts[0][0].shape[0], c.shape[1]
    out = np.zeros((n, k), dtype=c.dtype)
    if not (n and k):
        return out
    if k <= STREAM_COLUMNS:
        from ..kernels.product import rows_times, rows_times_two

        runs, start = [], 0        # (rows, first, width, first row of c, columns used)
        for rows, first, width in parts:
            used = np.flatnonzero(np.any(c[start:start + width] != 0, axis=0))
            last = runs[-1] if runs else None
            if (last is not None and last[0] is rows and last[1] + last[2] == first
                    and np.array_equal(last[4], used)):      # one pass over both ranges
                runs[-1] = (rows, last[1], last[2] + width, last[3], used)
            elif width and used.size:
                runs.append((rows, first, width, start, used))
            start += width
        zero = c.dtype.type(0)
        while runs:
            rows, first, width, row, used = runs.pop(0)
            ct = np.ascontiguousarray(c[row:row + width, used].T)
            if runs:                                 # two ranges in one pass
                rows_b, first_b, width_b, row_b, used_b = runs.pop(0)
                rows_times_two(rows, first, ct, used, rows_b, first_b,
                               np.ascontiguousarray(c[row_b:row_b + width_b, used_b].T),
                               used_b, out, zero)
            else:
                rows_times(rows, first, ct, used, out, zero)
        return out
    from scipy.linalg.blas import get_blas_funcs

    gemm = get_blas_funcs("gemm", dtype=c.dtype)
    whole = []                       # adjacent ranges of one array as one (no column copy)
    for rows, first, width in parts:
        if whole and whole[-1][0] is rows and whole[-1][1] + whole[-1][2] == first:
            whole[-1] = (rows, whole[-1][1], whole[-1][2] + width)
        else:
            whole.append((rows, first, width))
    # Row-major arrays are column-major transposes: out^T = sum_i c_i^T part_i^T.
    out_t = np.zeros((k, n), dtype=c.dtype, order="F")
    start = 0
    for rows, first, width in whole:
        if width:
            out_t = gemm(1.0, c[start:start + width].T, rows[:, first:first + width].T,
                         beta=1.0, c=out_t, overwrite_c=1)
        start += width
    return out_t.T


class _BindingBase:
    """What every binding kind shares: the cage, the points, and cached precision copies."""

    cage: Cage | Polygon
    points: np.ndarray
    #: The points bound outside, on or in an overlap of the cage
    #: (:class:`usd_somigliana.binding.extension.Extension`), or None.
    extension = None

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

    @property
    def dtype(self) -> np.dtype:
        """The storage precision of the coordinate arrays (float64 or float32)."""
        return self.fields()[0].dtype

    @property
    def n_columns(self) -> int:
        """B, the numbers per point: nv V + nf F (see :meth:`fields`)."""
        vertex, face = self.fields()
        return vertex.shape[1] * vertex.shape[2] + face.shape[1] * face.shape[2]

    def product(self, coefficients: np.ndarray, dtype) -> np.ndarray:
        """The binding rows times coefficients: (N, B) @ (B, k) -> (N, k) in ``dtype``.

        ``coefficients`` follow the stored layout: per vertex its fields, then per face its
        fields. This is the one product of a batch of frames (:mod:`usd_somigliana.deformation.evaluation`).
        """
        raise NotImplementedError

    def fields(self) -> tuple[np.ndarray, np.ndarray]:
        """The coordinates as per-vertex and per-face fields, in the storage precision.

        Returns
        -------
        vertex : (N, V, nv) array
        face : (N, F, nf) array
            ``nv, nf`` are 10, 7 (Somigliana 3D), 5, 4 (Somigliana 2D), 1, 1 (Green) and
            1, 0 (mean value): the layout of the module docstring, which files store.
        """
        raise NotImplementedError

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


class SomiglianaBinding(_BindingBase):
    """Somigliana coordinates of N points with respect to one cage, nu-independent.

    Do not construct directly: use :func:`somigliana_coordinates` or
    :func:`somigliana_coordinates_2d` (or :func:`usd_somigliana.usd.read_binding`).

    Parameters
    ----------
    cage : Cage or Polygon
    points : (N, d) float64 array
    data : (N, B) float array, optional
        The rows, vertex fields first (see :attr:`data`).
    vertex_rows, face_rows : (N, nv V) and (N, nf F) float arrays, optional
        The same rows stored as two arrays (instead of ``data``), as files store them: no
        (N, B) copy is made until :attr:`data` is asked for.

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
        in float64. For a binding stored as two arrays, the first access concatenates
        them into one (N, B) array, kept with the binding (twice the memory).
    vertex_rows : (N, nv V) array
    face_rows : (N, nf F) array
        The vertex and face parts of the rows (views into :attr:`data` when it is stored).
    """

    kind = "somigliana"

    def __init__(self, cage, points, data=None, *, vertex_rows=None, face_rows=None):
        self.cage, self.points = cage, points
        nv = len(VERTEX_FIELDS_3D if points.shape[1] == 3 else VERTEX_FIELDS_2D)
        width = nv * cage.n_vertices
        if data is not None:
            if vertex_rows is not None or face_rows is not None:
                raise ValueError("give data or vertex_rows and face_rows, not both")
            self._data = data
            self.vertex_rows, self.face_rows = data[:, :width], data[:, width:]
        else:
            if vertex_rows is None or face_rows is None:
                raise ValueError("give data, or both vertex_rows and face_rows")
            if vertex_rows.shape != (len(points), width) or \
                    face_rows.shape[0] != len(points) or vertex_rows.dtype != face_rows.dtype:
                raise ValueError(f"vertex_rows and face_rows must be ({len(points)}, {width}) "
                                 f"and ({len(points)}, nf F) of one dtype; got "
                                 f"{vertex_rows.shape} {vertex_rows.dtype} and "
                                 f"{face_rows.shape} {face_rows.dtype}")
            self._data = None
            self.vertex_rows, self.face_rows = vertex_rows, face_rows

    @property
    def data(self) -> np.ndarray:
        if self._data is None:
            self._data = np.concatenate([self.vertex_rows, self.face_rows], axis=1)
            width = self.vertex_rows.shape[1]
            self.vertex_rows, self.face_rows = self._data[:, :width], self._data[:, width:]
        return self._data

    @property
    def vertex_fields(self) -> tuple[str, ...]:
        return VERTEX_FIELDS_3D if self.dim == 3 else VERTEX_FIELDS_2D

    @property
    def face_fields(self) -> tuple[str, ...]:
        return FACE_FIELDS_3D if self.dim == 3 else FACE_FIELDS_2D

    @property
    def vertex_data(self) -> np.ndarray:
        """(N, V, 10) in 3D, (N, V, 5) in 2D: a view into the stored rows."""
        return self.vertex_rows.reshape(self.n_points, self.cage.n_vertices,
                                        len(self.vertex_fields))

    @property
    def face_data(self) -> np.ndarray:
        """(N, F, 7) in 3D, (N, F, 4) in 2D: a view into the stored rows."""
        return self.face_rows.reshape(self.n_points, self.cage.n_faces, len(self.face_fields))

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
            T_i(x) for every point and vertex, with the sign conventions of docs/theory.md
            sections 2-3 (sum_i T_i = I inside the cage).
        """
        return self._vertex_matrices(_POISSON_RATIO.check(poisson_ratio))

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
        return self._face_matrices(_POISSON_RATIO.check(poisson_ratio))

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

    def fields(self) -> tuple[np.ndarray, np.ndarray]:
        return self.vertex_data, self.face_data

    @property
    def dtype(self) -> np.dtype:
        return self.vertex_rows.dtype

    @property
    def n_columns(self) -> int:
        return self.vertex_rows.shape[1] + self.face_rows.shape[1]

    def product(self, coefficients: np.ndarray, dtype) -> np.ndarray:
        c = coefficients.astype(dtype, copy=False)
        width = self.vertex_rows.shape[1]
        if self._data is not None:
            data = self.stacked(dtype)
            return rows_product([(data, 0, width), (data, width, data.shape[1] - width)], c)
        vertex, face = self.as_dtype("vertex_rows", dtype), self.as_dtype("face_rows", dtype)
        return rows_product([(vertex, 0, width), (face, 0, face.shape[1])], c)

    @classmethod
    def from_fields(cls, cage, points, vertex, face, dtype=np.float64) -> SomiglianaBinding:
        """A binding from stored fields: ``vertex`` (N, V, nv) and ``face`` (N, F, nf) (or
        their (N, V nv) and (N, F nf) rows), kept as two arrays: the given ones themselves
        (no copy) when they already are C-contiguous arrays of ``dtype``."""
        n = len(points)
        rows = [np.ascontiguousarray(np.asarray(a).reshape(n, -1), dtype=dtype)
                for a in (vertex, face)]
        return cls(cage=cage, points=points, vertex_rows=rows[0], face_rows=rows[1])

    @classmethod
    def concatenate(cls, bindings) -> SomiglianaBinding:
        """One binding of the points of several bindings on the same cage, rows stacked."""
        return cls(cage=bindings[0].cage, points=np.concatenate([b.points for b in bindings]),
                   vertex_rows=np.concatenate([b.vertex_rows for b in bindings]),
                   face_rows=np.concatenate([b.face_rows for b in bindings]))

    def green(self) -> GreenBinding:
        """The Green coordinates of the same points (phi and psi are part of the binding)."""
        return GreenBinding(cage=self.cage, points=self.points,
                            vertex_weights=np.ascontiguousarray(self.vertex_data[..., 0]),
                            face_weights=np.ascontiguousarray(self.face_data[..., 0]))

    @property
    def nbytes(self) -> int:
        if self._data is not None:
            return int(self._data.nbytes)
        return int(self.vertex_rows.nbytes + self.face_rows.nbytes)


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

    def fields(self) -> tuple[np.ndarray, np.ndarray]:
        return self.vertex_weights[:, :, None], self.face_weights[:, :, None]

    def product(self, coefficients: np.ndarray, dtype) -> np.ndarray:
        vertex = self.as_dtype("vertex_weights", dtype)
        face = self.as_dtype("face_weights", dtype)
        return rows_product([(vertex, 0, vertex.shape[1]), (face, 0, face.shape[1])],
                            coefficients.astype(dtype, copy=False))

    @classmethod
    def from_fields(cls, cage, points, vertex, face, dtype=np.float64) -> GreenBinding:
        """A binding from stored (N, V, 1) phi and (N, F, 1) psi fields (no copy when they
        already are C-contiguous arrays of ``dtype``)."""
        n = len(points)
        return cls(cage=cage, points=points,
                   vertex_weights=np.ascontiguousarray(np.asarray(vertex).reshape(n, -1),
                                                       dtype=dtype),
                   face_weights=np.ascontiguousarray(np.asarray(face).reshape(n, -1),
                                                     dtype=dtype))

    @classmethod
    def concatenate(cls, bindings) -> GreenBinding:
        """One binding of the points of several bindings on the same cage, rows stacked."""
        return cls(cage=bindings[0].cage, points=np.concatenate([b.points for b in bindings]),
                   vertex_weights=np.concatenate([b.vertex_weights for b in bindings]),
                   face_weights=np.concatenate([b.face_weights for b in bindings]))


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

    def fields(self) -> tuple[np.ndarray, np.ndarray]:
        w = self.vertex_weights
        return w[:, :, None], np.empty((w.shape[0], self.cage.n_faces, 0), dtype=w.dtype)

    def product(self, coefficients: np.ndarray, dtype) -> np.ndarray:
        vertex = self.as_dtype("vertex_weights", dtype)
        return rows_product([(vertex, 0, vertex.shape[1])],
                            coefficients.astype(dtype, copy=False))

    @classmethod
    def from_fields(cls, cage, points, vertex, face=None, dtype=np.float64) -> MeanValueBinding:
        """A binding from stored (N, V, 1) weights (there are no face fields)."""
        return cls(cage=cage, points=points,
                   vertex_weights=np.ascontiguousarray(
                       np.asarray(vertex).reshape(len(points), -1), dtype=dtype))

    @classmethod
    def concatenate(cls, bindings) -> MeanValueBinding:
        """One binding of the points of several bindings on the same cage, rows stacked."""
        return cls(cage=bindings[0].cage, points=np.concatenate([b.points for b in bindings]),
                   vertex_weights=np.concatenate([b.vertex_weights for b in bindings]))


