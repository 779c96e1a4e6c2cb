"""The compiled closest point of a triangle set to each of many points, and the distance
matrix of points and triangles.

Every point meets every triangle (the sets are cages: a few hundred to a few thousand
triangles), by the Voronoi regions of each triangle's vertices, edges and face (Ericson,
Real-Time Collision Detection, 5.1.5), in parallel over the points. A triangle whose
bounding box is farther than the best distance found so far is skipped without its regions.
The numpy form of the same regions is the test's reference (tests/test_extension.py).
:func:`triangle_distance_matrix` meets every point with every triangle by the same regions,
keeping every distance (the nested layout's cluster tree, :mod:`..compression.tree`).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(cache=True, inline="always")
def _on_triangle(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz):
    """The closest point of triangle (a, b, c) to p, as a tuple (x, y, z)."""
    abx, aby, abz = bx - ax, by - ay, bz - az
    acx, acy, acz = cx - ax, cy - ay, cz - az
    apx, apy, apz = px - ax, py - ay, pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        return ax, ay, az
    bpx, bpy, bpz = px - bx, py - by, pz - bz
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:
        return bx, by, bz
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        t = d1 / (d1 - d3)
        return ax + t * abx, ay + t * aby, az + t * abz
    cpx, cpy, cpz = px - cx, py - cy, pz - cz
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0.0 and d5 <= d6:
        return cx, cy, cz
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        t = d2 / (d2 - d6)
        return ax + t * acx, ay + t * acy, az + t * acz
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return bx + t * (cx - bx), by + t * (cy - by), bz + t * (cz - bz)
    denom = 1.0 / (va + vb + vc)
    v = vb * denom
    w = vc * denom
    return ax + abx * v + acx * w, ay + aby * v + acy * w, az + abz * v + acz * w


@njit(cache=True, parallel=True, nogil=True)
def closest_on_triangles(points, triangles, lo, hi, closest, face):
    """closest[m], face[m]: the closest point of the triangles (F, 3, 3) to points[m], and
    the first triangle that has it; lo, hi (F, 3) the triangles' bounding boxes."""
    F = triangles.shape[0]
    for m in prange(points.shape[0]):
        px = points[m, 0]
        py = points[m, 1]
        pz = points[m, 2]
        best = np.inf
        bx = by = bz = 0.0
        k = -1
        for f in range(F):
            # the squared distance to the box bounds the distance to the triangle below
            gx = max(lo[f, 0] - px, 0.0, px - hi[f, 0])
            gy = max(lo[f, 1] - py, 0.0, py - hi[f, 1])
            gz = max(lo[f, 2] - pz, 0.0, pz - hi[f, 2])
            if gx * gx + gy * gy + gz * gz >= best:
                continue
            qx, qy, qz = _on_triangle(px, py, pz, triangles[f, 0, 0], triangles[f, 0, 1],
                                      triangles[f, 0, 2], triangles[f, 1, 0],
                                      triangles[f, 1, 1], triangles[f, 1, 2],
                                      triangles[f, 2, 0], triangles[f, 2, 1],
                                      triangles[f, 2, 2])
            d2 = (qx - px) ** 2 + (qy - py) ** 2 + (qz - pz) ** 2
            if d2 < best:
                best = d2
                bx, by, bz = qx, qy, qz
                k = f
        closest[m, 0] = bx
        closest[m, 1] = by
        closest[m, 2] = bz
        face[m] = k


@njit(cache=True, parallel=True)
def triangle_distance_matrix(points, triangles, out):
    """out[m, f]: the distance from points[m] to the triangle triangles[f] (F, 3, 3)."""
    for m in prange(points.shape[0]):
        px = points[m, 0]
        py = points[m, 1]
        pz = points[m, 2]
        for f in range(triangles.shape[0]):
            qx, qy, qz = _on_triangle(px, py, pz, triangles[f, 0, 0], triangles[f, 0, 1],
                                      triangles[f, 0, 2], triangles[f, 1, 0],
                                      triangles[f, 1, 1], triangles[f, 1, 2],
                                      triangles[f, 2, 0], triangles[f, 2, 1],
                                      triangles[f, 2, 2])
            out[m, f] = np.sqrt((qx - px) ** 2 + (qy - py) ** 2 + (qz - pz) ** 2)
