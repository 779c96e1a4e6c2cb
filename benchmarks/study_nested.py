"""How far nested point bases could compress a binding of a real mesh hugging its cage (a
study for issue 19; prints, never asserts).

The layout studied is :mod:`usd_somigliana.compression.nested`, bases on the points' side
only, built by its reference build (plain Python over the tree's nodes: its time is not the
method's) and multiplied by its compiled product. A kd tree cuts the points (leaves of at
most ``--leaf``); a face is far from a node when the distance from the node's box centre to
the triangle, less half the box diagonal, exceeds the diagonal over ``--eta``, a vertex
when all its faces are (:mod:`usd_somigliana.compression.tree`). A leaf stores its near
columns dense; every node keeps a skeleton of its rows (an interpolative decomposition, cut
where its pivoted QR's diagonal falls below ``--truncation x tolerance x`` the cage's
largest extent, on far columns weighted by the largest probe coefficient each meets) and
the skeleton's rows on the columns first far at it. The far columns shaping a skeleton are
its own, its parent's and grandparent's first-far faces and the nearest far face per kd
cell of face centroids; ``--all-far`` takes every far face instead, a check of that
choice. The study counts the (point, face) pairs the build computes (each with all its
per-face terms) against a dense bind's N x F.

For each asset it prints the stored numbers per point by part (near, interpolation,
couplings) and the ratio to dense; what the couplings would take each stored as its own
truncated SVD (an estimate of what compressing them on the cage's side could give, without
nested face bases); the pairs computed; and the largest deformed-point error over the
compression check's probe motions (every variant) on ``--sample`` points against their
exact rows, over the cage's largest extent.
Run: python benchmarks/study_nested.py [--assets beast] [--mesh-subdivide 1]
     [--cage-subdivide 1] [--leaf 32] [--eta 1] [--truncation 0.01] [--all-far]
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

from usd_somigliana.compression.nested import reference_build
from usd_somigliana.compression.probes import probe_coefficients
from usd_somigliana.geometry.cage import validate_cage
from usd_somigliana.kernels import rows3d
from usd_somigliana.kinds import kind


def probe_matrix(entry, cage) -> np.ndarray:
    """(B, Q) float64: the compression check's probe coefficients of every binding column
    (one column group holding them all)."""
    nv, nf = entry.field_counts(3)
    width = nv * cage.n_vertices + nf * cage.n_faces
    return probe_coefficients(entry.name, cage, [np.arange(width)])[0].astype(np.float64)


def coupling_ranks(layout, weights: np.ndarray, cut: float) -> int:
    """Numbers the couplings would take each stored as its truncated SVD (weighted as the
    skeletons are, cut at the same threshold) where that is smaller: an estimate of what
    compressing them on the cage's side could give without nested face bases."""
    total = 0
    for i in range(layout.tree.n_nodes):
        cols = layout.coupled[layout.coupled_offsets[i]:layout.coupled_offsets[i + 1]]
        k = int(layout.skeleton[i])
        if len(cols) == 0:
            continue
        G = layout.couplings[layout.coupling_offsets[i]:layout.coupling_offsets[i + 1]]
        s = np.linalg.svd(G.reshape(k, len(cols)) * weights[cols], compute_uv=False)
        r = int(np.sum(s > cut))
        total += min(G.size, r * (k + len(cols)))
    return total


def study(args, name):
    cv, cf, x, _ = hugging_asset(name, args.mesh_subdivide, args.cage_subdivide)
    cage = validate_cage(cv, cf)
    entry = kind("somigliana")
    geometry = rows3d.face_geometry(cage)
    probes = probe_matrix(entry, cage)
    weights = np.abs(probes).max(axis=1)
    N, F, width = len(x), cage.n_faces, probes.shape[0]
    extent = float(np.ptp(cage.points, axis=0).max())
    pairs = [0]
    start = time.perf_counter()
    layout = reference_build(entry, cage, geometry, x, args.tolerance, args.truncation,
                             weights, leaf=args.leaf, eta=args.eta, all_far=args.all_far,
                             counter=pairs)
    seconds = time.perf_counter() - start
    parts = layout.stored_numbers
    dense = N * width
    sample = np.sort(np.random.default_rng(1).choice(N, min(N, args.sample), replace=False))
    exact = np.empty((len(sample), width))
    entry.rows(cage, geometry, x[sample], exact)
    error = np.abs(layout.product(probes)[sample] - exact @ probes).max() / extent
    print(f"{name} (mesh x{4 ** args.mesh_subdivide}, cage x{4 ** args.cage_subdivide}): "
          f"N={N}, V={cage.n_vertices}, F={F}; leaf {args.leaf}, eta {args.eta:g}, truncation "
          f"{args.truncation:g}{', all far faces shape' if args.all_far else ''}; "
          f"{layout.tree.n_nodes} nodes, {seconds:.0f} s in Python")
    shares = ", ".join(f"{k} {v / N:.0f}" for k, v in parts.items())
    print(f"  stored numbers per point: {shares} (dense {width}): "
          f"{dense / sum(parts.values()):.2f}x smaller")
    low = coupling_ranks(layout, weights, args.truncation * args.tolerance * extent)
    print(f"  the couplings each as its truncated SVD: {low / N:.0f} per point, "
          f"{dense / (sum(parts.values()) - parts['couplings'] + low):.2f}x smaller in all")
    print(f"  (point, face) pairs computed: {pairs[0] / N:.0f} per point, "
          f"{pairs[0] / (N * F):.2f} x a dense bind's")
    print(f"  largest probe error on {len(sample)} points: {error:.2e} of the cage's extent "
          f"(tolerance {args.tolerance:g}; the compression's check allows half)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--assets", default="beast")
    ap.add_argument("--mesh-subdivide", type=int, default=1)
    ap.add_argument("--cage-subdivide", type=int, default=1)
    ap.add_argument("--leaf", type=int, default=32)
    ap.add_argument("--eta", type=float, default=1.0)
    ap.add_argument("--truncation", type=float, default=0.01)
    ap.add_argument("--tolerance", type=float, default=1e-5)
    ap.add_argument("--sample", type=int, default=2000)
    ap.add_argument("--all-far", action="store_true")
    args = ap.parse_args(argv)
    if not HUGGING.is_dir():
        print(f"skipped: {HUGGING} is absent")
        return 0
    for name in args.assets.split(","):
        study(args, name)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
