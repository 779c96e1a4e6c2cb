"""Automatic cages: a closed, outward, coarse triangle cage around any points or mesh.

:func:`make_cage` builds the cage in four steps, each on a well-kept library where one does
the step well:

1. the distance to the input (its points, and its triangles sampled at half a cell) on a
   regular grid, by a k-d tree (scipy);
2. the surface at ``margin`` plus a cell and a half from the input, with enclosed cavities
   filled (the outside is what connects to the grid's border, scipy.ndimage), contoured by
   marching cubes (scikit-image): closed, manifold and outward by construction, for closed,
   open and multi-piece meshes alike (gaps narrower than twice the offset close);
3. quadric decimation to the face count asked for (fast-simplification);
4. the points the decimation left outside or nearer than ``margin`` push the vertices of
   their closest faces outward along the vertex normals, until every point is inside with
   the margin, and the result is checked as a bind checks a cage
   (:func:`usd_somigliana.geometry.cage_checks.cage_problems`).

docs/guide.md (step 2 of the walk-through) says why this method and what it measured against the
hand-made cages of the shared assets.
"""

from __future__ import annotations

import numpy as np

from .binding.extension import closest_points
from .geometry.cage_checks import cage_problems
from .geometry.mesh import polygon_topology, vertex_normals
from .util.checks import ParameterError
from .util.progress import make_progress
from .util.signals import check_terminated

__all__ = ["make_cage"]

#: Grid cells along the input's longest side.
RESOLUTION = 64

#: The contour's offsets tried, as multiples of the margin (plus a cell and a half), until
#: the decimated cage passes the checks: a wider one merges thin parts that a coarse cage
#: cannot follow.
OFFSETS = (1.0, 1.5, 2.25, 3.5, 5.0)

#: Rounds of the outward push at most.
PUSH_ROUNDS = 40

#: Rounds without fewer points short of the margin than the best round so far, after which
#: the push gives up and the next, wider contour is tried (the last contour's push runs all
#: PUSH_ROUNDS): a push that stalls this long folds the cage where it is concave and does
#: not recover (measured on the 1M-point armadillo, where the short points grew from 900 to
#: 67,000 over 40 rounds).
PUSH_STALL = 5

_MISSING = ("make_cage needs scikit-image and fast-simplification, which are not installed: "
            "pip install 'usd_somigliana[cage]'")


def _samples(points: np.ndarray, faces, spacing: float) -> np.ndarray:
    """The points and, for triangles, points on them at most ``spacing`` apart."""
    if faces is None or len(faces) == 0:
        return points
    tri = points[np.asarray(faces, dtype=np.int64)]
    longest = np.maximum(np.linalg.norm(tri[:, 1] - tri[:, 0], axis=1),
                         np.linalg.norm(tri[:, 2] - tri[:, 0], axis=1))
    steps = np.clip(np.ceil(longest / spacing).astype(np.int64), 1, 32)
    out = [points]
    for n in np.unique(steps[steps > 1]):
        sel = tri[steps == n]
        a, b = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        keep = (a + b) <= n
        u, v = a[keep] / n, b[keep] / n
        w = 1.0 - u - v
        out.append((sel[:, None, 0] * w[None, :, None] + sel[:, None, 1] * u[None, :, None]
                    + sel[:, None, 2] * v[None, :, None]).reshape(-1, 3))
    return np.vstack(out)


def _contour(samples: np.ndarray, lo, hi, cell: float, offset: float):
    """(vertices, triangles) of the outer surface at ``offset`` from the samples."""
    from scipy import ndimage
    from scipy.spatial import cKDTree
    from skimage import measure

    pad = offset + 3.0 * cell
    axes = [np.arange(lo[i] - pad, hi[i] + pad + cell, cell) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    # Only the sign of the field matters beyond two cells from the level: farther grid
    # points stop their search there (their distance reads as infinite, i.e. far outside).
    dist, _ = cKDTree(samples).query(grid.reshape(-1, 3), workers=-1,
                                     distance_upper_bound=offset + 2.0 * cell)
    field = np.minimum(dist.reshape(grid.shape[:3]) - offset, 2.0 * cell)
    outside = field > 0
    labels, _ = ndimage.label(outside)
    border = np.unique(np.concatenate([labels[[0, -1]].ravel(), labels[:, [0, -1]].ravel(),
                                       labels[:, :, [0, -1]].ravel()]))
    field[outside & ~np.isin(labels, border[border > 0])] = -cell     # cavities: solid
    vertices, triangles, _, _ = measure.marching_cubes(field, 0.0, spacing=(cell,) * 3)
    return vertices + np.array([a[0] for a in axes]), triangles.astype(np.int64)


def _push(v: np.ndarray, f: np.ndarray, points: np.ndarray, margin: float,
          patience: int | None = PUSH_STALL, tick=None) -> np.ndarray:
    """Move vertices outward until every point is inside, at least ``margin`` from the cage:
    each round, the vertices of the closest face of every point short of it move along their
    normals by twice the shortfall and a twentieth of the margin (a vertex normal is not
    the face's, so a push of the shortfall alone would close only part of it).

    A round moves every point of the cage by at most the largest vertex step, ``last``, so a
    point's distance drops by at most that much, and a point changes sides only if the cage
    swept it, which leaves it within ``last`` of the moved cage. So each point keeps a lower
    bound of its distance, and a round looks again only at the points outside and those whose
    bound is within the margin or ``last``: the thin shell the cage moves through.
    ``tick(round)`` is called after each round (progress)."""
    from .kernels.rows3d import winding_numbers

    topo = polygon_topology(np.full(len(f), 3), f.ravel(), len(v))
    inside = winding_numbers(v, f, points) > 0.5
    bound = np.zeros(len(points))            # a lower bound of every point's distance
    face = np.zeros(len(points), np.int64)
    last = 0.0
    fewest, since = len(points) + 1, 0
    for round_ in range(PUSH_ROUNDS):
        check_terminated()
        if tick is not None:
            tick(round_)
        look = np.flatnonzero(~inside | (bound <= max(margin, last)))
        near, face[look] = closest_points(points[look], v[f])
        bound[look] = np.linalg.norm(near - points[look], axis=1)
        if round_:
            swept = look[bound[look] <= last]
            inside[swept] = winding_numbers(v, f, points[swept]) > 0.5
        short = np.where(inside[look], margin - bound[look], margin + bound[look])
        bad = look[short > 0]
        if not bad.size:
            return v
        fewest, since = (bad.size, 0) if bad.size < fewest else (fewest, since + 1)
        if patience is not None and since >= patience:
            raise ValueError(f"pushing the cage out to hold every point {margin:.3g} inside "
                             f"left {fewest} or more points short after {round_ + 1} rounds")
        step = np.zeros(len(v))
        for k in range(3):
            np.maximum.at(step, f[face[bad], k], 2.0 * short[short > 0] + 0.05 * margin)
        v = v + vertex_normals(v, topo) * step[:, None]
        last = float(step.max())
        bound -= last
    raise ValueError(f"the cage could not be made to hold every point {margin:.3g} inside "
                     f"after {PUSH_ROUNDS} rounds; ask for more faces or a smaller margin")


def make_cage(points, faces=None, *, target_faces: int = 300, margin: float | None = None,
              resolution: int = RESOLUTION, progress=None) -> tuple[np.ndarray, np.ndarray]:
    """A closed, outward triangle cage around points or a triangle mesh.

    Parameters
    ----------
    points : (N, 3) float array
        The points to enclose (a mesh's points, in the space the cage is wanted in).
    faces : (F, 3) int array, optional
        The mesh's triangles: sampled too, so that the cage encloses the surface between the
        points (open, holed and multi-piece meshes work).
    target_faces : int >= 20, default 300
        The cage's triangle count (met within 15%).
    margin : float > 0, optional
        The least distance from any point to the cage (default 1% of the input's largest
        extent).
    resolution : int >= 16, default 64
        Grid cells along the input's longest side: finer follows thin parts (fingers,
        ears) more closely, at more time and memory.
    progress : bool or callable(done, total), optional
        None/False: silent; True: a bar on stderr when it is a terminal; a callable gets
        the steps done and their total (each contour tried, its decimation and each round
        of its push; the steps of contours not needed are skipped at the end).

    Returns
    -------
    cage_points : (V, 3) float64 array
    cage_faces : (F, 3) int64 array
        Counter-clockwise seen from outside; every input point strictly inside (winding
        number 1), at least ``margin`` from the cage; no faces cross, none too thin.

    Raises
    ------
    ParameterError
        For an argument out of range.
    ValueError
        If the cage cannot be made to hold the points or to pass the cage checks (the
        message says what; a larger ``target_faces`` or a smaller ``margin`` helps).
    ImportError
        If scikit-image or fast-simplification is missing (the ``cage`` extra).
    """
    try:
        import fast_simplification
    except ImportError:
        raise ImportError(_MISSING) from None
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 4 or not np.isfinite(pts).all():
        raise ParameterError("points", f"must be (N, 3) finite numbers, N >= 4; got shape "
                                       f"{pts.shape}")
    if isinstance(target_faces, bool) or not isinstance(target_faces, (int, np.integer)) \
            or target_faces < 20:
        raise ParameterError("target_faces", f"must be an integer >= 20; got {target_faces!r}")
    if isinstance(resolution, bool) or not isinstance(resolution, (int, np.integer)) \
            or resolution < 16:
        raise ParameterError("resolution", f"must be an integer >= 16; got {resolution!r}")
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    extent = float((hi - lo).max())
    if not extent > 0:
        raise ParameterError("points", "must not all lie at one place")
    margin = 0.01 * extent if margin is None else float(margin)
    if not (np.isfinite(margin) and margin > 0):
        raise ParameterError("margin", f"must be a number > 0; got {margin!r}")
    cell = extent / int(resolution)
    steps = 2 + PUSH_ROUNDS                # per contour: itself, its decimation, the rounds
    report = make_progress(progress, len(OFFSETS) * steps, "cage")
    try:
        samples = _samples(pts, faces, 0.5 * cell)
        why = []
        for k, widen in enumerate(OFFSETS):  # thin parts that decimation cannot keep merge
            check_terminated()
            vertices, triangles = _contour(samples, lo, hi, cell, widen * margin + 1.5 * cell)
            report(k * steps + 1)
            reduction = max(0.0, 1.0 - int(target_faces) / len(triangles))
            v, f = fast_simplification.simplify(vertices.astype(np.float64), triangles,
                                                reduction)
            v, f = np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64)
            problems = [p.message for p in cage_problems(v, f)]
            report(k * steps + 2)
            if not problems:
                try:
                    # the last contour's push may take every round: there is no next one
                    v = _push(v, f, pts, margin, None if widen == OFFSETS[-1] else PUSH_STALL,
                              lambda r, base=k * steps + 2: report(base + r + 1))
                except ValueError as exc:
                    problems = [str(exc)]
                else:
                    problems = [p.message for p in cage_problems(v, f)]
            if not problems:
                report(len(OFFSETS) * steps)
                return v, f
            why.append(f"at {widen:g}x the margin: {problems[0]}")
    finally:
        report.close()
    raise ValueError("no cage of about " + f"{int(target_faces)} faces passed the cage "
                     "checks (" + "; ".join(why) + "); ask for more faces or a finer "
                     "resolution")
