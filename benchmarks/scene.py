"""The benchmark scene at the paper's size: 39,000 points inside a 94-vertex, 184-face cage.

The cage is the convex hull of 94 points spread evenly (Fibonacci lattice) on an ellipsoid,
then dented inward at a few vertices so it is not convex; the points are drawn uniformly
inside it (seeded). Shared by the benchmark scripts so their figures refer to one scene.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

N_POINTS = 39_000
N_CAGE_VERTICES = 94


def fibonacci_directions(n: int) -> np.ndarray:
    """(n, 3) unit vectors spread evenly over the sphere (a Fibonacci lattice)."""
    i = np.arange(n) + 0.5
    polar = np.arccos(1.0 - 2.0 * i / n)
    azim = np.pi * (1.0 + 5.0 ** 0.5) * i
    return np.c_[np.cos(azim) * np.sin(polar), np.sin(azim) * np.sin(polar), np.cos(polar)]


def hull_cage(n: int) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) lattice points on a 1 x 0.7 x 1.3 ellipsoid and their (2n - 4, 3) outward hull
    triangles."""
    from scipy.spatial import ConvexHull

    p = fibonacci_directions(n) * [1.0, 0.7, 1.3]
    faces = ConvexHull(p).simplices.copy()
    centre = p.mean(axis=0)
    for k, (a, b, c) in enumerate(faces):
        if np.dot(np.cross(p[b] - p[a], p[c] - p[a]), p[a] - centre) < 0:
            faces[k] = [a, c, b]
    return p, faces


def paper_cage() -> tuple[np.ndarray, np.ndarray]:
    """(94, 3) points and (184, 3) outward triangles."""
    p, faces = hull_cage(N_CAGE_VERTICES)
    # dent every 9th vertex inward by 15%: a non-convex cage with reflex edges
    p[::9] *= 0.85
    return p, faces


def paper_points(cage_points, cage_faces, n: int = N_POINTS, seed: int = 0) -> np.ndarray:
    """(n, 3) seeded points strictly inside the cage."""
    from usd_somigliana.kernels.rows3d import winding_numbers

    rng = np.random.default_rng(seed)
    lo, hi = cage_points.min(axis=0), cage_points.max(axis=0)
    out = []
    have = 0
    while have < n:
        cand = rng.uniform(lo, hi, size=(2 * n, 3))
        keep = cand[np.abs(winding_numbers(cage_points, cage_faces, cand) - 1.0) < 1e-6]
        out.append(keep)
        have += len(keep)
    return np.vstack(out)[:n]


def subdivide(points: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Midpoint subdivision: every triangle into four, the same surface with 4x the faces
    and (about) 4x the points (a real mesh made denser, or a cage with more faces that
    keeps its enclosing surface)."""
    f = np.asarray(faces, dtype=np.int64)
    pairs = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    edges, which = np.unique(np.sort(pairs, axis=1), axis=0, return_inverse=True)
    mid = len(points) + which.reshape(3, -1)                   # ab, bc, ca of every face
    new = np.vstack([points, 0.5 * (points[edges[:, 0]] + points[edges[:, 1]])])
    a, b, c = f[:, 0], f[:, 1], f[:, 2]
    ab, bc, ca = mid
    out = np.concatenate([np.c_[a, ab, ca], np.c_[ab, b, bc], np.c_[ca, bc, c],
                          np.c_[ab, bc, ca]])
    return new, out


#: The shared real assets (each a mesh in its hand-made cage), beside the repository.
HUGGING = Path(__file__).resolve().parents[2] / "shared" / "data" / "hugging"


def obj_triangles(path) -> tuple[np.ndarray, np.ndarray]:
    """(points, triangles) of an OBJ file, its polygons split into fans."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from cages import load_obj

    from usd_somigliana.geometry.mesh import fan_triangles

    points, polygons = load_obj(path)
    return points, fan_triangles([len(p) for p in polygons], [i for p in polygons for i in p])[0]


def hugging_asset(name: str, mesh_subdivisions: int = 0, cage_subdivisions: int = 0):
    """(cage points, cage triangles, mesh points, mesh triangles) of a shared real asset,
    each midpoint-subdivided the given number of times."""
    v, f = obj_triangles(HUGGING / name / "cage.obj")
    x, xf = obj_triangles(HUGGING / name / "mesh.obj")
    for _ in range(cage_subdivisions):
        v, f = subdivide(v, f)
    for _ in range(mesh_subdivisions):
        x, xf = subdivide(x, xf)
    return v, f, x, xf
