"""How far hierarchical blocks could compress a binding of a real mesh hugging its cage (a
study for issue 19; prints, never asserts).

For each real mesh of ../shared/data/hugging (its cage midpoint-subdivided ``--subdivide``
times), the bound points and the cage faces are cut into cluster trees (kd splits: at most
``--leaf`` points, ``--face-leaf`` faces a leaf) and the block tree pairs them: a block is
*far* when its smaller cluster's diameter is at most ``--eta`` times the distance between
their boxes, *near* otherwise down to the leaves. Every block's rows are computed dense (the
kernels' per-face terms, assembled into the binding's vertex and face columns) and measured:

- near blocks: stored dense;
- far blocks, each on its own (an H-matrix): its numerical rank r at the compression's
  threshold (``TRUNCATION x tolerance x`` the largest entry), r (m + n) numbers or dense;
- far blocks with one basis per cluster (a uniform H-matrix, the storage nested bases
  approach): the rank k_P of all far blocks of a point cluster side by side, k_E of all
  blocks of a face cluster stacked, then sum m k_P + sum n k_E + sum over blocks k_P k_E.

The ranks are the best any method (ACA, sampling) can reach for this partition: what matters
is the share of near and far storage, not the time (this study computes every entry).
Run: python benchmarks/study_blocks.py [--assets armadilloman,beast,horse] [--subdivide 1]
     [--mesh-subdivide 0] [--eta 2] [--leaf 128] [--face-leaf 4]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from scene import HUGGING, hugging_asset

from usd_somigliana.compression.build import TRUNCATION
from usd_somigliana.geometry.cage import validate_cage
from usd_somigliana.kernels import lanes3d, rows3d

NV, NF = 10, 7


def tree(positions, index, leaf):
    p = positions[index]
    node = {"index": index, "lo": p.min(0), "hi": p.max(0), "kids": []}
    if len(index) > leaf:
        axis = int(np.argmax(node["hi"] - node["lo"]))
        order = np.argsort(p[:, axis], kind="stable")
        half = len(index) // 2
        node["kids"] = [tree(positions, index[order[:half]], leaf),
                        tree(positions, index[order[half:]], leaf)]
    return node


def diameter(node):
    return float(np.linalg.norm(node["hi"] - node["lo"]))


def gap(a, b):
    return float(np.linalg.norm(np.maximum(0.0, np.maximum(a["lo"] - b["hi"],
                                                            b["lo"] - a["hi"]))))


def pair(P, E, eta, out):
    if min(diameter(P), diameter(E)) <= eta * gap(P, E):
        out.append(("far", P, E))
    elif not P["kids"] and not E["kids"]:
        out.append(("near", P, E))
    elif E["kids"] and (not P["kids"] or diameter(E) > diameter(P)):
        for kid in E["kids"]:
            pair(P, kid, eta, out)
    else:
        for kid in P["kids"]:
            pair(kid, E, eta, out)


def assembled(cage, geometry, faces_of_cage, x, faces):
    """(m, 10 |V(E)| + 7 |E|) rows of points x for the faces E, assembled into the columns
    of the vertices they touch and their own face columns."""
    faces = np.sort(faces)
    terms = np.empty((len(x), 37 * len(faces)))
    lanes3d.somigliana_face_terms(cage, geometry, x, faces, terms)
    vertices, slot = np.unique(faces_of_cage[faces], return_inverse=True)
    slot = slot.reshape(-1, 3)
    out = np.zeros((len(x), NV * len(vertices) + NF * len(faces)))
    for i in range(len(faces)):
        for j in range(3):
            s = NV * slot[i, j]
            out[:, s:s + NV] += terms[:, NV * (3 * i + j):NV * (3 * i + j + 1)]
    out[:, NV * len(vertices):] = terms[:, 3 * NV * len(faces):]
    return out


def rank(matrix, threshold):
    if matrix.size == 0:
        return 0
    return int(np.sum(np.linalg.svd(matrix, compute_uv=False) > threshold))


def study(name, subdivisions, eta, leaf, face_leaf, tolerance, mesh_subdivisions=0):
    cv, cf, x, _ = hugging_asset(name, mesh_subdivisions, subdivisions)
    cage = validate_cage(cv, cf)
    geometry = rows3d.face_geometry(cage)
    N, V, F = len(x), cage.n_vertices, cage.n_faces
    dense = N * (NV * V + NF * F)
    start = time.perf_counter()
    blocks = []
    pair(tree(x, np.arange(N), leaf), tree(cv[cf].mean(axis=1), np.arange(F), face_leaf),
         eta, blocks)
    sample = np.empty((min(N, 200), 37 * F))
    lanes3d.somigliana_face_terms(cage, geometry, x[:: max(1, N // 200)][:200],
                                 np.arange(F), sample)
    threshold = TRUNCATION * tolerance * float(np.abs(sample).max())
    near = far_h = 0
    by_points, by_faces, far = {}, {}, []
    for kind, P, E in blocks:
        rows = assembled(cage, geometry, cf, x[P["index"]], E["index"])
        m, n = rows.shape
        if kind == "near":
            near += m * n
            continue
        r = rank(rows, threshold)
        far_h += min(m * n, r * (m + n))
        far.append((id(P), id(E), m, n))
        by_points.setdefault(id(P), []).append(rows)
        by_faces.setdefault(id(E), []).append(rows)
    k_points = {key: rank(np.hstack(parts), threshold) for key, parts in by_points.items()}
    k_faces = {key: rank(np.vstack(parts), threshold) for key, parts in by_faces.items()}
    m_of = {key: parts[0].shape[0] for key, parts in by_points.items()}
    n_of = {key: parts[0].shape[1] for key, parts in by_faces.items()}
    uniform = (sum(m_of[k] * k_points[k] for k in k_points)
               + sum(n_of[k] * k_faces[k] for k in k_faces)
               + sum(k_points[p] * k_faces[e] for p, e, _, _ in far))
    seconds = time.perf_counter() - start
    near_blocks = sum(1 for b in blocks if b[0] == "near")
    print(f"{name} (cage x{4 ** subdivisions} faces, mesh x{4 ** mesh_subdivisions}): N={N}, "
          f"V={V}, F={F}; {near_blocks} near and {len(far)} far blocks; {seconds:.1f} s")
    print(f"  stored numbers over dense: near {near / dense:.3f}; far as H-matrix "
          f"{far_h / dense:.3f} (ratio {dense / (near + far_h):.1f}x); far with a basis per "
          f"cluster {uniform / dense:.3f} (ratio {dense / (near + uniform):.1f}x)")
    print(f"  far ranks: median {np.median([k for k in k_points.values()]):.0f} per point "
          f"cluster, {np.median([k for k in k_faces.values()]):.0f} per face cluster")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--assets", default="armadilloman,beast,horse")
    ap.add_argument("--subdivide", type=int, default=1, help="cage subdivisions")
    ap.add_argument("--mesh-subdivide", type=int, default=0, help="mesh subdivisions")
    ap.add_argument("--eta", type=float, default=2.0)
    ap.add_argument("--leaf", type=int, default=128)
    ap.add_argument("--face-leaf", type=int, default=4)
    ap.add_argument("--tolerance", type=float, default=1e-5)
    args = ap.parse_args(argv)
    if not HUGGING.is_dir():
        print(f"skipped: {HUGGING} is absent")
        return 0
    for name in args.assets.split(","):
        study(name, args.subdivide, args.eta, args.leaf, args.face_leaf, args.tolerance,
              args.mesh_subdivide)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
