"""How a compression cuts points into leaves and cage elements into column groups,
and which leaves are built from samples: cheap geometry, no binding computed."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..kinds import kind

#: Points per leaf at most (the rows one kernel call computes).
LEAF_POINTS = 1024


#: Bytes of a leaf's float64 rows at most: in wide cages leaves hold fewer points than
#: LEAF_POINTS, so that a leaf's working set (its rows, the blocks' factorizations kept for
#: its refinements, its stored blocks) does not grow with the cage. 1,024 rows of a
#: 1,000-face Somigliana cage are 94 MiB (their leaves keep 1,024 points); of a 20,480-face
#: cage 1.9 GiB a leaf, held once per thread (68 points a leaf now).
LEAF_BYTES = 128 << 20


#: Points per leaf at least, however wide the rows.
MIN_LEAF_POINTS = 32


#: Cage vertices or faces per column group at most.
GROUP_ELEMENTS = 64


#: Leaves of the Somigliana and Green kinds are built from sampled entries (module
#: :mod:`usd_somigliana.compression.sampled`), computing only the faces they need; False
#: computes every entry.
SAMPLED = True


#: A face is near a leaf when its centroid is closer than (its radius + NEAR leaf radii) to
#: the leaf's box centre.
NEAR = 3.0


#: Leaves with more than this share of the faces near are computed whole: near a third
#: of the faces, building from samples stops being faster than computing the leaf whole
#: (``benchmarks/bench_scale.py`` counts the sampled leaves and times the bind).
NEAR_SHARE = 0.3


#: Leaves with fewer points are computed whole (the samples would be most of them).
MIN_POINTS = 256


def face_spheres(cage) -> tuple[np.ndarray, np.ndarray]:
    """(F, 3) centroids and (F,) radii (their largest corner distance) of the cage's faces."""
    corners = cage.points[cage.faces]                                      # (F, 3, 3)
    centroids = corners.mean(axis=1)
    return centroids, np.linalg.norm(corners - centroids[:, None], axis=2).max(axis=1)


def near_faces(centroids: np.ndarray, radii: np.ndarray,
               x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(F,) bool: the faces near the leaf at ``x`` (centroid within its radius + NEAR leaf
    radii of the leaf's box centre), and (F,) the faces' gaps (centroid distance less
    radius) to that centre."""
    lo, hi = x.min(axis=0), x.max(axis=0)
    centre, radius = 0.5 * (lo + hi), 0.5 * float(np.linalg.norm(hi - lo))
    gap = np.linalg.norm(centroids - centre, axis=1) - radii
    return gap < NEAR * radius, gap


def samples_kind(entry) -> bool:
    """Whether leaves of this kind (a :class:`usd_somigliana.kinds.CoordinateKind`) may be
    built from samples: :data:`SAMPLED`, and rows that are sums of per-face terms."""
    return bool(SAMPLED and entry.face_terms is not None)


def from_samples(n_points: int, near_share: float) -> bool:
    """Whether a leaf of ``n_points`` with this share of the faces near it is built from
    samples (before its check: one that fails it is computed whole)."""
    return n_points >= MIN_POINTS and near_share <= NEAR_SHARE and near_share < 1.0


def kd_leaves(positions: np.ndarray, size: int) -> list[np.ndarray]:
    """Index sets of at most ``size`` positions, by cutting the longest box side. Each cut
    leaves a whole number of full sets on one side (the nearest to halving), so all sets
    but one are full: ceil(n / size) of them."""
    out, todo = [], [np.arange(len(positions))]
    while todo:
        idx = todo.pop()
        if len(idx) <= size:
            out.append(idx)
            continue
        p = positions[idx]
        axis = int(np.argmax(np.ptp(p, axis=0)))
        order = np.argsort(p[:, axis], kind="stable")
        cut = size * (-(-len(idx) // size) // 2)
        todo += [idx[order[cut:]], idx[order[:cut]]]
    return out


def leaf_points(width: int) -> int:
    """Points per leaf at most for rows of ``width`` numbers: :data:`LEAF_POINTS`, fewer
    where their float64 rows would exceed :data:`LEAF_BYTES` (at least
    :data:`MIN_LEAF_POINTS`)."""
    return min(LEAF_POINTS, max(MIN_LEAF_POINTS, LEAF_BYTES // (8 * max(1, width))))


@dataclass(frozen=True)
class LeafPlan:
    """How :func:`compress` cuts points into leaves and columns into groups, and how far
    apart they are (:func:`leaf_plan`): what an estimate of the compressed binding's size
    and time reads (:func:`usd_somigliana.estimate.estimate_bind`).

    Attributes
    ----------
    points : (L,) int array
        Points per leaf.
    near_share : (L,) float array
        The share of the cage's faces near each leaf (the test of :func:`from_samples`).
    sampled : (L,) bool array
        Whether each leaf is built from samples (before its check; one that fails it is
        computed whole).
    flatness : (L,) float array
        sqrt(smallest / largest eigenvalue) of each leaf's point covariance: 0 for points
        on a plane, 1 for a round blob.
    separation : (L, G) float32 array
        Per leaf and column group, the sum of their radii (half box diagonals; a face
        group's grown by its largest face radius) over the distance between their box
        centres: below 1 they are apart, above it they overlap.
    columns : (G,) int array
        Columns per group (vertex groups, then face groups).
    """

    points: np.ndarray
    near_share: np.ndarray
    sampled: np.ndarray
    flatness: np.ndarray
    separation: np.ndarray
    columns: np.ndarray


def leaf_plan(kind_name: str, cage, points: np.ndarray) -> LeafPlan:
    """The leaves and groups :func:`compress` would make of ``points`` in ``cage``, and
    their geometry (:class:`LeafPlan`), computing nothing of the binding. ``points`` are
    the ones the kernels evaluate (a bind's own points serve for an estimate); ``cage`` a
    validated :class:`usd_somigliana.geometry.cage.Cage`. Cheap: a kd split of the points, then
    per leaf a covariance and one distance per face and per group."""
    nv, nf = kind(kind_name).field_counts(3)
    width = nv * cage.n_vertices + nf * cage.n_faces
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    centroids, radii = face_spheres(cage)
    centres, reach, columns = [], [], []
    for elements, positions, _, fields, grow in element_groups(cage, nv, nf, centroids,
                                                                 radii):
        lo, hi = positions[elements].min(axis=0), positions[elements].max(axis=0)
        centres.append(0.5 * (lo + hi))
        reach.append(0.5 * float(np.linalg.norm(hi - lo)) + (grow[elements].max()
                                                               if grow is not None else 0.0))
        columns.append(fields * len(elements))
    leaves = kd_leaves(points, leaf_points(width)) if len(points) else []
    counts, shares, flat = [], [], []
    separation = np.zeros((len(leaves), len(columns)), dtype=np.float32)
    for i, leaf in enumerate(leaves):
        x = points[leaf]
        share = float(near_faces(centroids, radii, x)[0].mean())
        lo, hi = x.min(axis=0), x.max(axis=0)
        gap = np.linalg.norm(np.asarray(centres) - 0.5 * (lo + hi), axis=1)
        separation[i] = (0.5 * np.linalg.norm(hi - lo) + np.asarray(reach)) / np.maximum(
            gap, 1e-300)
        spread = np.linalg.eigvalsh(np.cov(x.T)) if len(x) > 1 else np.zeros(3)
        flat.append(float(np.sqrt(max(spread[0], 0.0) / spread[2])) if spread[2] > 0 else 0.0)
        counts.append(len(leaf))
        shares.append(share)
    return LeafPlan(
        points=np.asarray(counts, dtype=np.int64), near_share=np.asarray(shares),
        sampled=np.array([builds_from_samples(kind_name, m, a) for m, a in zip(counts, shares)],
                         dtype=bool),
        flatness=np.asarray(flat), separation=separation,
        columns=np.asarray(columns, dtype=np.int64))


def element_groups(cage, nv: int, nf: int, centroids=None, radii=None):
    """Yield (element indices, their positions, their first column, columns per element,
    per-element growth of the group's radius or None) of each column group: kd cells of
    at most GROUP_ELEMENTS vertices, then (when ``nf``) of face centroids."""
    for leaf in kd_leaves(cage.points, GROUP_ELEMENTS):
        yield np.sort(leaf), cage.points, 0, nv, None
    if nf:
        if centroids is None:
            centroids = cage.points[cage.faces].mean(axis=1)
        for leaf in kd_leaves(centroids, GROUP_ELEMENTS):
            yield np.sort(leaf), centroids, nv * cage.n_vertices, nf, radii


def builds_from_samples(kind_name: str, n_points: int, near_share: float) -> bool:
    """Whether a leaf of ``n_points`` of this kind, with this share of the cage's faces
    near it, is built from samples (before its check), or computed whole."""
    return bool(samples_kind(kind(kind_name)) and from_samples(n_points, near_share))


def column_groups(cage, nv: int, nf: int) -> list[np.ndarray]:
    """The column index sets of the element groups (vertex groups, then face groups)."""
    return [(first + fields * elements[:, None] + np.arange(fields)).ravel()
            for elements, _, first, fields, _ in element_groups(cage, nv, nf)]
