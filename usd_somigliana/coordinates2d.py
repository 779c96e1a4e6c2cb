"""2D coordinates for closed counter-clockwise polygon cages, in closed form.

The 2D counterparts of :func:`usd_somigliana.somigliana_coordinates`,
:func:`usd_somigliana.green_coordinates` and :func:`usd_somigliana.mean_value_coordinates`.
A polygon cage is a (V, 2) array of counter-clockwise vertices; edge k runs from vertex k to
vertex k + 1 (mod V) and plays the role of a 3D face (so F = V). The bindings are the same
objects as in 3D, with the 2D stored layout of :mod:`usd_somigliana.binding.objects` (per vertex
phi, w, S_xx, S_yy, S_xy; per edge psi, H_xx, H_yy, H_xy). Every segment integral is
evaluated exactly (see :mod:`usd_somigliana.kernels.rows2d`), so the coordinates stay accurate to
float64 round-off for points arbitrarily close to the cage.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .binding.objects import GreenBinding, MeanValueBinding, SomiglianaBinding
from .coordinates import fill_chunks, refuse_outside
from .geometry.cage import Polygon, as_query_points, validate_polygon
from .util import tolerances as tol
from .util.checks import check_chunk_size, check_dtype

__all__ = ["green_coordinates_2d", "mean_value_coordinates_2d", "somigliana_coordinates_2d"]

Progress = bool | Callable[[int, int], None] | None


def _prepare(cage_points, points, chunk_size) -> tuple[Polygon, np.ndarray]:
    """Validate the inputs and refuse points that are not strictly inside the polygon."""
    from .kernels import rows2d as k2

    poly = validate_polygon(cage_points)
    pts = as_query_points(points, 2)
    check_chunk_size(chunk_size)
    winding, dist = k2.classify(poly, pts)
    refuse_outside(winding, dist <= tol.ON_CAGE * poly.size)
    return poly, pts


def somigliana_coordinates_2d(cage_points, points, *, chunk_size: int | None = None,
                              progress: Progress = None, dtype=np.float64) -> SomiglianaBinding:
    """Somigliana coordinates of points inside a closed polygon cage, in closed form.

    Parameters
    ----------
    cage_points : (V, 2) float array
        Rest polygon vertices, counter-clockwise (see :func:`validate_polygon`); edge k runs
        from vertex k to vertex (k + 1) mod V.
    points : (N, 2) float array
        Query points, all strictly inside the polygon.
    chunk_size : int > 0, optional
        Points computed per chunk (default 4096). The binding, N x 9V float64, is the only
        allocation that grows with N.
    progress : bool or callable(done, total), optional
        ``True`` draws a progress bar on stderr when it is a terminal; a callable is called
        after every chunk with the number of points done and the total.
    dtype : {numpy.float64, numpy.float32}, default numpy.float64
        Storage precision of the binding (computed in float64 either way).

    Returns
    -------
    SomiglianaBinding
        Stores the nu-independent integrals, (N, 5V + 4V): ``.vertex_matrices(nu)`` gives the
        (N, V, 2, 2) T_i and ``.face_matrices(nu)`` the (N, V, 2, 2) edge matrices K_k.

    Raises
    ------
    ValueError
        If the polygon is invalid (see :func:`validate_polygon`, e.g. clockwise), ``points``
        is not (N, 2) finite, ``chunk_size`` is not a positive integer, or any point is
        outside the polygon or within ``tolerances.ON_CAGE`` times the polygon size of an
        edge (the message gives how many and the first indices).

    Notes
    -----
    Chen, de Goes, Desbrun, "Somigliana Coordinates", SIGGRAPH 2023, with the 2D (plane
    strain) Kelvin and traction kernels of docs/theory.md section 2 (mu = 1). The matrices are

    T_i = [(1 - 2 nu)(phi_i I + w_i J) - S_i] / (2 (1 - nu)),
    K_k = (3 - 4 nu)/(4 (1 - nu)) psi_k I + H_k / (2 (1 - nu)),

    with phi, psi the 2D Green coordinates, J the +90 degree rotation and
    w_i = psi_i/L_i - psi_{i-1}/L_{i-1} (L the edge lengths). As nu -> infinity, T_i tends
    to phi_i I + w_i J and sum_i T_i v~_i becomes the 2D Green deformation.

    Examples
    --------
    >>> import numpy as np
    >>> from usd_somigliana import somigliana_coordinates_2d
    >>> square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    >>> b = somigliana_coordinates_2d(square, [[0.5, 0.5]])
    >>> T = b.vertex_matrices(0.3)
    >>> bool(np.allclose(T.sum(axis=1), np.eye(2)))
    True
    """
    from .kernels import rows2d as k2

    dtype = check_dtype(dtype)
    poly, pts = _prepare(cage_points, points, chunk_size)
    (data,) = fill_chunks(pts.shape[0], [9 * poly.n_vertices], dtype, chunk_size, progress,
                          "somigliana 2d bind",
                          lambda a, b, out: k2.somigliana_chunk(poly, pts[a:b], out))
    return SomiglianaBinding(cage=poly, points=pts, data=data)


def green_coordinates_2d(cage_points, points, *, chunk_size: int | None = None,
                         progress: Progress = None, dtype=np.float64) -> GreenBinding:
    """2D Green coordinates of points inside a closed polygon cage (Lipman et al. 2008).

    Parameters
    ----------
    cage_points : (V, 2) float array
        Counter-clockwise polygon.
    points : (N, 2) float array
        Query points strictly inside the polygon.
    chunk_size, progress, dtype
        As in :func:`somigliana_coordinates_2d`.

    Returns
    -------
    GreenBinding
        ``.vertex_weights`` (N, V) phi_i = (1/2pi) sum_e int N_i (r.n)/|r|^2 ds and
        ``.face_weights`` (N, V) psi_k = -(1/2pi) int_k log|r| ds, with
        x = sum_i phi_i v_i + sum_k psi_k n_k, n_k the outward unit edge normals.

    Raises
    ------
    ValueError
        As :func:`somigliana_coordinates_2d`.

    Notes
    -----
    The deformation of Lipman, Levin and Cohen-Or is
    x~ = sum_i phi_i v~_i + sum_k psi_k s_k n~_k with s_k = |e~_k| / |e_k|.

    Examples
    --------
    >>> import numpy as np
    >>> from usd_somigliana import green_coordinates_2d
    >>> tri = np.array([[0, 0], [1, 0], [0, 1]], float)
    >>> g = green_coordinates_2d(tri, [[0.2, 0.3]])
    >>> x = g.vertex_weights @ tri + g.face_weights @ g.cage.normals
    >>> bool(np.allclose(x, [[0.2, 0.3]]))
    True
    """
    from .kernels import rows2d as k2

    dtype = check_dtype(dtype)
    poly, pts = _prepare(cage_points, points, chunk_size)
    V = poly.n_vertices
    phi, psi = fill_chunks(pts.shape[0], [V, V], dtype, chunk_size, progress, "green 2d bind",
                           lambda a, b, o1, o2: k2.green_chunk(poly, pts[a:b], o1, o2))
    return GreenBinding(cage=poly, points=pts, vertex_weights=phi, face_weights=psi)


def mean_value_coordinates_2d(cage_points, points, *, chunk_size: int | None = None,
                              progress: Progress = None, dtype=np.float64) -> MeanValueBinding:
    """2D mean value coordinates of points inside a closed polygon cage (Floater 2003).

    Parameters
    ----------
    cage_points : (V, 2) float array
        Counter-clockwise polygon.
    points : (N, 2) float array
        Query points strictly inside the polygon.
    chunk_size, progress, dtype
        As in :func:`somigliana_coordinates_2d`.

    Returns
    -------
    MeanValueBinding
        ``.vertex_weights`` (N, V), summing to 1, with x = sum_i w_i v_i; positive inside
        convex polygons.

    Raises
    ------
    ValueError
        As :func:`somigliana_coordinates_2d`.

    Notes
    -----
    w_i is proportional to (tan(alpha_{i-1}/2) + tan(alpha_i/2)) / |v_i - x|, alpha_k the
    signed angle that edge k subtends at x (Floater 2003; Hormann and Floater 2006 for
    non-convex polygons). The half-angle tangent is A/(r r' + D) when the dot product D is
    non-negative and (r r' - D)/A otherwise (A the cross product), so neither form cancels:
    the weights stay accurate next to edges and vertices.

    Examples
    --------
    >>> import numpy as np
    >>> from usd_somigliana import mean_value_coordinates_2d
    >>> square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    >>> m = mean_value_coordinates_2d(square, [[0.5, 0.5]])
    >>> m.vertex_weights.round(6).tolist()
    [[0.25, 0.25, 0.25, 0.25]]
    """
    from .kernels import rows2d as k2

    dtype = check_dtype(dtype)
    poly, pts = _prepare(cage_points, points, chunk_size)
    (w,) = fill_chunks(pts.shape[0], [poly.n_vertices], dtype, chunk_size, progress,
                       "mean value 2d bind",
                       lambda a, b, out: k2.mean_value_chunk(poly, pts[a:b], out))
    return MeanValueBinding(cage=poly, points=pts, vertex_weights=w)
