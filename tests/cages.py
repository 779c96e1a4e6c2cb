"""Hand-made test cages (3D triangle cages and 2D polygons) and the shared real asset.

Every cage here is closed and outward oriented; ``interior_points`` gives seeded points that
are strictly inside, including some very close to the cage.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


def cube(size: float = 1.0):
    """Unit cube [0, size]^3 with 12 triangles."""
    v = size * np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return v, f


def dented_cube():
    """Non-convex cube whose top face is a 4-triangle fan around a centre pushed down to
    z = 0.6: the lines through the dented edges and the planes of the dented faces pass
    through the interior (extended-edge-line test points)."""
    v, _ = cube()
    v = np.vstack([v, [[0.5, 0.5, 0.6]]])
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4],
                  [8, 1, 5], [8, 5, 7], [8, 7, 3], [8, 3, 1]])
    return v, f


def dented_cube_edge_line_points():
    """Interior points exactly on the extended lines of the dented edges of dented_cube."""
    v, _ = dented_cube()
    c = v[8]
    out = []
    for corner in (1, 3, 5, 7):
        d = c - v[corner]
        for t in (0.2, 0.5, 0.8):
            out.append(c + t * d)
    return np.array(out)


def tetrahedron():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    return v, f


def icosphere(subdivisions: int = 1):
    """Unit icosahedron sphere, subdivided (20 * 4^s faces)."""
    t = (1 + 5 ** 0.5) / 2
    v = [[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t],
         [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]]
    f = [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
         [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
         [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]]
    v = [np.array(p, float) / np.linalg.norm(p) for p in v]
    def midpoint(mid, a, b):
        key = (min(a, b), max(a, b))
        if key not in mid:
            p = v[a] + v[b]
            v.append(p / np.linalg.norm(p))
            mid[key] = len(v) - 1
        return mid[key]

    for _ in range(subdivisions):
        mid = {}
        nf = []
        for a, b, c in f:
            ab, bc, ca = midpoint(mid, a, b), midpoint(mid, b, c), midpoint(mid, c, a)
            nf += [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
        f = nf
    return np.array(v), np.array(f)


def extrude(poly: np.ndarray, z0: float = 0.0, z1: float = 1.0):
    """Prism over a simple counter-clockwise polygon, with fan-free ear-clipped caps."""
    n = len(poly)
    tris = _ear_clip(poly)
    v = np.vstack([np.c_[poly, np.full(n, z0)], np.c_[poly, np.full(n, z1)]])
    f = [[a, c, b] for a, b, c in tris] + [[a + n, b + n, c + n] for a, b, c in tris]
    for i in range(n):
        j = (i + 1) % n
        f += [[i, j, j + n], [i, j + n, i + n]]
    return v, np.array(f)


def _ear_clip(poly):
    idx = list(range(len(poly)))
    out = []

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    while len(idx) > 3:
        for k in range(len(idx)):
            a, b, c = idx[k - 1], idx[k], idx[(k + 1) % len(idx)]
            if cross(poly[a], poly[b], poly[c]) <= 0:
                continue
            if any(_in_tri(poly[p], poly[a], poly[b], poly[c]) for p in idx if p not in (a, b, c)):
                continue
            out.append([a, b, c])
            idx.pop(k)
            break
    out.append(idx)
    return out


def _in_tri(p, a, b, c):
    def s(o, u, w):
        return (u[0] - o[0]) * (w[1] - o[1]) - (u[1] - o[1]) * (w[0] - o[0])
    return s(a, b, p) >= 0 and s(b, c, p) >= 0 and s(c, a, p) >= 0


def l_shape_polygon():
    """Non-convex L-shaped polygon, counter-clockwise."""
    return np.array([[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]], float)


def star_polygon(n: int = 7, r0: float = 0.45, r1: float = 1.0):
    """Non-convex star polygon, counter-clockwise."""
    ang = np.pi * np.arange(2 * n) / n
    r = np.where(np.arange(2 * n) % 2 == 0, r1, r0)
    return np.c_[r * np.cos(ang), r * np.sin(ang)]


def l_prism():
    """Non-convex 3D cage: an extruded L."""
    return extrude(l_shape_polygon(), 0.0, 1.0)


CAGES_3D = {
    "tetrahedron": tetrahedron,
    "cube": cube,
    "icosphere": lambda: icosphere(1),
    "l_prism": l_prism,
    "dented_cube": dented_cube,
}

POLYGONS_2D = {
    "square": lambda: np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float),
    "l_shape": l_shape_polygon,
    "star": star_polygon,
}


def inside_points_3d(v, f, n: int, rng, near: bool = True):
    """Seeded points strictly inside a 3D cage: random ones by rejection, plus (``near``)
    points pushed inward from face centroids, edge midpoints and vertices by 1e-6 to 1e-2 of
    the cage size (for points on extended edge lines see dented_cube_edge_line_points)."""
    from usd_somigliana import green_coordinates  # noqa: F401  (winding test below)
    from usd_somigliana.kernels.rows3d import winding_numbers

    lo, hi = v.min(0), v.max(0)
    size = np.linalg.norm(hi - lo)
    cand = rng.uniform(lo, hi, size=(20 * n, 3))
    w = winding_numbers(v, f, cand)
    pts = [cand[np.abs(w - 1) < 1e-6][:n]]
    if near:
        p0, p1, p2 = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
        nrm = np.cross(p1 - p0, p2 - p0)
        nrm /= np.linalg.norm(nrm, axis=1)[:, None]
        anchors = []
        for d in (1e-6, 1e-4, 1e-2):
            anchors.append((p0 + p1 + p2) / 3 - d * size * nrm)                 # above faces
            anchors.append(0.5 * (p0 + p1) - d * size * nrm)                     # near edges
            anchors.append(0.98 * p0 + 0.01 * p1 + 0.01 * p2 - d * size * nrm)  # near vertices
        near_pts = np.vstack(anchors)
        w = winding_numbers(v, f, near_pts)
        pts.append(near_pts[np.abs(w - 1) < 1e-6])
    return np.vstack(pts)


def load_obj(path: Path):
    """Minimal OBJ reader: vertices and polygon faces (0-based index lists)."""
    verts, faces = [], []
    with open(path) as fh:
        for line in fh:
            if line.startswith("v "):
                verts.append([float(t) for t in line.split()[1:4]])
            elif line.startswith("f "):
                faces.append([int(t.split("/")[0]) - 1 for t in line.split()[1:]])
    return np.array(verts), faces


#: The real meshes of ../shared/data/hugging, each in its hand-made cage.
HUGGING = ("armadilloman", "beast", "horse")


def hugging_asset(name: str):
    """(name, cage points, cage triangles, mesh points) of a mesh of ../shared/data/hugging;
    skips the test where it is absent. Its cage is triangulated by fans (they are
    triangles already)."""
    d = SHARED_DATA / "hugging" / name
    if not (d / "cage.obj").exists():
        pytest.skip(f"../shared/data/hugging/{name} is not available")
    cv, cf = load_obj(d / "cage.obj")
    mv, _ = load_obj(d / "mesh.obj")
    triangles = np.array([[face[0], face[k], face[k + 1]] for face in cf
                          for k in range(1, len(face) - 1)])
    return name, cv, triangles, mv


def shared_garment():
    """The shared garment asset (cage, triangles, posed cage, mesh points, mesh faces);
    skips the test where it is absent (the ``garment`` fixture of conftest.py)."""
    d = SHARED_DATA / "clothing"
    if not (d / "cage.obj").exists():
        pytest.skip("../shared/data/clothing is not available")
    cv, cf = load_obj(d / "cage.obj")
    dv, _ = load_obj(d / "cage_deformed.obj")
    mv, mf = load_obj(d / "clothing.obj")
    return cv, np.array(cf), dv, mv, mf
