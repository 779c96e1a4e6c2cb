"""Cage repair: the boundary loops of an open cage, each closed by triangles over it.

A hand-made cage is sometimes left open: a few faces missing at a seam, a cap never modelled.
:func:`close_holes` finds the loops of boundary edges of a consistently oriented polygon cage
and fills each with triangles of its own vertices (no new points), oriented like the faces
around it, by ear clipping of the loop seen along its mean normal. A loop that is not simple
seen that way (it folds over itself) is refused with the reason, and so is a cage whose filled
version still has problems (:func:`usd_somigliana.geometry.cage_checks.cage_problems`:
crossing faces, an inward cage, ...): nothing is filled then.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .cage_checks import cage_problems
from .mesh import fan_triangles, polygon_topology

__all__ = ["Repair", "boundary_loops", "close_holes"]


@dataclass(frozen=True)
class Repair:
    """The fill of an open cage.

    Attributes
    ----------
    loops : list of (k,) int arrays
        Each boundary loop's vertices, in the direction of its faces' edges.
    triangles : (T, 3) int array
        The fill triangles of all loops (vertex indices, oriented like the cage).
    per_loop : list of int
        How many of them fill each loop (k - 2 for a loop of k edges).
    """

    loops: list
    triangles: np.ndarray
    per_loop: list

    def describe(self) -> str:
        if not self.loops:
            return "the cage is closed: nothing to fill"
        holes = ", ".join(f"{len(loop)} edges with {n} triangles"
                          for loop, n in zip(self.loops, self.per_loop))
        noun = "hole" if len(self.loops) == 1 else "holes"
        return f"filled {len(self.loops)} {noun} ({holes})"


def boundary_loops(counts, indices, n_points: int) -> list[np.ndarray]:
    """The loops of boundary edges of a polygon mesh, each as its vertices in the direction
    of the edges of the faces they belong to.

    Raises
    ------
    ValueError
        If an edge has more than two faces, two faces use an edge in the same direction
        (inconsistent orientation), or a vertex starts two boundary edges (a loop touches
        itself): the cage cannot be closed by filling loops.
    """
    topo = polygon_topology(counts, indices, n_points)
    a = np.asarray(topo.indices, dtype=np.int64)
    b = np.asarray(topo.following, dtype=np.int64)
    directed = {}
    for u, v in zip(a.tolist(), b.tolist()):
        if (u, v) in directed:
            raise ValueError(f"cage faces use edge ({u}, {v}) twice in the same direction: "
                             f"their orientation is inconsistent, which filling holes does "
                             f"not repair")
        directed[(u, v)] = True
    undirected = {}
    for u, v in directed:
        key = (min(u, v), max(u, v))
        undirected[key] = undirected.get(key, 0) + 1
    boundary = {}
    for u, v in directed:
        if (v, u) not in directed:
            if u in boundary:
                raise ValueError(f"cage vertex {u} starts two boundary edges: a hole touches "
                                 f"itself there, which filling holes does not repair")
            boundary[u] = v
    loops = []
    while boundary:
        first, here = next(iter(boundary.items()))
        loop = [first]
        del boundary[first]
        while here != first:
            loop.append(here)
            here = boundary.pop(here)
        loops.append(np.asarray(loop, dtype=np.int64))
    return loops


def _ear_clip(points2d: np.ndarray) -> list[tuple[int, int, int]] | None:
    """Triangles (indices into the polygon) of a simple polygon in its own orientation, by
    ear clipping; None when no ear is found (the polygon is not simple)."""
    n = len(points2d)
    x, y = points2d[:, 0], points2d[:, 1]
    sign = np.sign(0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)) or 1.0
    order = list(range(n))
    out = []

    def cross(o, p, q):
        return (p[0] - o[0]) * (q[1] - o[1]) - (p[1] - o[1]) * (q[0] - o[0])

    guard = 0
    while len(order) > 3 and guard < 4 * n * n:
        guard += 1
        for k in range(len(order)):
            i, j, m = order[k - 1], order[k], order[(k + 1) % len(order)]
            a, b, c = points2d[i], points2d[j], points2d[m]
            if sign * cross(a, b, c) <= 0:          # reflex or flat: not an ear
                continue
            inside = False
            for r in order:
                if r in (i, j, m):
                    continue
                p = points2d[r]
                if (sign * cross(a, b, p) >= 0 and sign * cross(b, c, p) >= 0
                        and sign * cross(c, a, p) >= 0):
                    inside = True
                    break
            if inside:
                continue
            out.append((i, j, m))
            del order[k]
            break
        else:
            return None
    if len(order) == 3:
        out.append(tuple(order))
    return out


def _fill(points: np.ndarray, loop: np.ndarray) -> np.ndarray:
    """(k - 2, 3) triangles over one loop, oriented against its boundary direction (so that
    each of them uses the loop's edges the other way round, as a closed cage must)."""
    polygon = loop[::-1]                         # the fill runs against the boundary
    p = points[polygon]
    centred = p - p.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    flat = centred @ vt[:2].T                    # seen along the loop's mean normal
    ears = _ear_clip(flat)
    if ears is None or len(ears) != len(loop) - 2:
        raise ValueError(f"the hole of {len(loop)} edges through cage vertices "
                         f"{loop[:6].tolist()}{'...' if len(loop) > 6 else ''} cannot be "
                         f"filled: seen along its mean normal it folds over itself; close "
                         f"it by hand")
    return polygon[np.asarray(ears, dtype=np.int64)]


def close_holes(points, counts, indices, *, reversed_winding: bool = False) -> Repair:
    """Fill every boundary loop of a polygon cage with triangles of its own vertices.

    Parameters
    ----------
    points : (V, 3) float array
        The cage's points (in the space its orientation is judged in: world space).
    counts, indices : int arrays
        Its polygons (``faceVertexCounts``, ``faceVertexIndices``), counter-clockwise seen
        from outside.
    reversed_winding : bool
        The polygons run clockwise seen from outside (a ``leftHanded`` mesh, or a mirroring
        transform): the fills follow the polygons' winding either way, and the check of the
        filled cage reverses both.

    Returns
    -------
    Repair
        The loops and the fill triangles (none for a closed cage).

    Raises
    ------
    ValueError
        If a loop cannot be filled (it folds over itself, or touches itself), the
        orientation is inconsistent, or the filled cage still has a problem (crossing
        faces, inward, ...): the message names the loop or lists the problems.
    """
    points = np.asarray(points, dtype=np.float64)
    loops = boundary_loops(counts, indices, len(points))
    fills = [_fill(points, loop) for loop in loops]
    triangles = np.concatenate(fills) if fills else np.zeros((0, 3), dtype=np.int64)
    if loops:
        closed = np.concatenate([fan_triangles(counts, indices)[0], triangles])
        if reversed_winding:
            closed = closed[:, ::-1]
        problems = [p.message for p in cage_problems(points, closed)]
        if problems:
            raise ValueError("the filled cage still has problems: " + "; ".join(problems))
    return Repair(loops, triangles, [len(f) for f in fills])
