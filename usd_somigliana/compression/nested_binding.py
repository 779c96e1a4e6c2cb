"""The nested binding: a :class:`.nested.NestedLayout` that takes a binding's place, its flat
storage arrays (formatVersion 3, docs/schema.md) and their checks, and :func:`compress_nested`,
which builds one and checks it a posteriori.

The numerical core: numpy, no pxr.
"""

from __future__ import annotations

import numpy as np

from ..kinds import kind as kind_entry
from ..util.progress import make_progress
from ..util.text import seconds_text
from .build import CHECK_SHARE
from .layout import factor_problems
from .low_rank import REFINE_FACTOR, REFINEMENTS
from .nested import NestedLayout
from .nested_build import HEADROOM, OverBudget, build
from .probes import probe_coefficients
from .tree import PointTree

#: The storage arrays of a nested binding, integer arrays first, then the three float
#: arrays (``*Factors``):
#:
#: - ``rowOrder`` (N,): the points in tree order (a permutation of 0..N-1);
#: - ``nodeRanges`` (2 n,): per node (breadth first, the root first) the start and stop of
#:   its range of ``rowOrder``;
#: - ``nodeChildren`` (2 n,): per node its two children, or -1, -1 for a leaf; the first
#:   child holds the first half of its parent's range, the second the rest;
#: - ``skeletonSizes`` (n,): k per node, 1 <= k <= r (r: its points at a leaf, its
#:   children's k summed above);
#: - ``pivots`` (sum r,): per node a permutation of 0..r-1, the skeleton's rows first;
#: - ``coupledStarts`` (n + 1,), ``coupledColumns``: per node the sorted binding columns
#:   its couplings meet;
#: - ``nearStarts`` (n + 1,), ``nearColumns``: per node the sorted binding columns its near
#:   block meets (none above the leaves);
#: - ``interpolationFactors``: per node its ((r - k) x k) interpolation rows, row-major;
#: - ``couplingFactors``: per node its (k x c) couplings, row-major;
#: - ``nearFactors``: per leaf its (r x n) near values, row-major, its rows in range order.
NESTED_ARRAYS = ("rowOrder", "nodeRanges", "nodeChildren", "skeletonSizes", "pivots",
                 "coupledStarts", "coupledColumns", "nearStarts", "nearColumns",
                 "interpolationFactors", "couplingFactors", "nearFactors")

_FACTORS = NESTED_ARRAYS[9:]

#: The layouts a compressed bind may store (``layout=``, ``bind --layout``): "auto", dense or
#: the flat blocks of formatVersion 2 as the estimate chooses; "nested", the nested layout
#: of formatVersion 3 (Somigliana coordinates).
LAYOUTS = ("auto", "nested")


class NestedBinding:
    """Binding rows stored as a nested layout (docs/theory.md section 9, "Nested point
    bases"); takes the place of a dense binding of its kind everywhere a binding goes.

    Attributes
    ----------
    kind : {"somigliana"}
    cage : Cage
    points : (N, 3) float64 array
    tolerance : float
        The bound the layout was made and checked for (see :func:`compress_nested`).
    layout : NestedLayout
    extension : Extension or None
        The points bound outside, on or in an overlap of the cage, as in dense bindings.
    checked_error : float or None
        The largest displacement error the bind's check measured, over the cage's largest
        extent (:func:`compress_nested`); None for a binding read from its arrays.
    """

    checked_error = None

    #: Marks a compressed binding for :func:`usd_somigliana.kinds.kind_of`.
    is_compressed = True

    def __init__(self, kind: str, cage, points, tolerance: float, layout: NestedLayout,
                 extension=None):
        self.kind, self.cage, self.points = kind, cage, points
        self.tolerance, self.layout, self.extension = float(tolerance), layout, extension

    @property
    def dim(self) -> int:
        return 3

    @property
    def n_points(self) -> int:
        return self.points.shape[0]

    @property
    def n_columns(self) -> int:
        return self.layout.width

    @property
    def dtype(self) -> np.dtype:
        return self.layout.couplings.dtype

    @property
    def nbytes(self) -> int:
        """Bytes of the stored numbers: the factors in their dtype, the indices as int32
        (as a layer stores them)."""
        return int(sum(a.nbytes if name in _FACTORS else 4 * a.size
                       for name, a in self.arrays().items()))

    @property
    def dense_nbytes(self) -> int:
        return int(self.n_points * self.n_columns * self.dtype.itemsize)

    @property
    def ratio(self) -> float:
        return self.dense_nbytes / max(1, self.nbytes)

    @property
    def depth(self) -> int:
        """The tree's depth (0: the root is a leaf)."""
        return int(self.layout.tree.depth.max(initial=0))

    @property
    def shares(self) -> dict:
        """The stored factors by part, as shares of them: near (the leaves' dense blocks)
        and far (the interpolations and couplings)."""
        numbers = self.layout.stored_numbers
        total = max(1, sum(numbers.values()))
        return {"near": numbers["near"] / total,
                "far": (numbers["interpolation"] + numbers["couplings"]) / total}

    def __repr__(self) -> str:
        c = self.cage
        return (f"NestedBinding({self.kind}, N={self.n_points}, V={c.n_vertices}, "
                f"F={c.n_faces}, tolerance={self.tolerance:g}, depth {self.depth}, "
                f"{self.nbytes / 2**20:.1f} MiB, {self.ratio:.1f}x smaller than dense)")

    def product(self, coefficients: np.ndarray, dtype) -> np.ndarray:
        """The rows times coefficients, (N, B) @ (B, k) -> (N, k) in ``dtype``: one pass down
        the tree (:func:`usd_somigliana.kernels.nested.nested_product`), sums of the stored
        precision's dot products in float64, written in ``dtype`` (no float64 copy of the
        result: a float32 batch of eight local frames held twice its result before)."""
        nv, _ = kind_entry(self.kind).field_counts(3)
        return self.layout.product(np.asarray(coefficients, dtype=np.float64),
                                   split=nv * self.cage.n_vertices, dtype=dtype)

    def dense_rows(self) -> np.ndarray:
        """(N, B) float64: the rows the layout holds (for checks; allocates N B numbers)."""
        B = self.n_columns
        out = np.empty((self.n_points, B))
        for a in range(0, B, 64):
            eye = np.zeros((B, min(64, B - a)))
            eye[np.arange(a, a + eye.shape[1]), np.arange(eye.shape[1])] = 1.0
            out[:, a:a + eye.shape[1]] = self.layout.product(eye)
        return out

    def arrays(self) -> dict:
        """The storage arrays (:data:`NESTED_ARRAYS`), name -> flat numpy array."""
        lay, t = self.layout, self.layout.tree
        return {
            "rowOrder": t.order, "nodeRanges": np.stack([t.start, t.stop], axis=1).ravel(),
            "nodeChildren": t.children.ravel(), "skeletonSizes": lay.skeleton,
            "pivots": lay.pivots, "coupledStarts": lay.coupled_offsets,
            "coupledColumns": lay.coupled, "nearStarts": lay.near_column_offsets,
            "nearColumns": lay.near_columns, "interpolationFactors": lay.interpolation,
            "couplingFactors": lay.couplings, "nearFactors": lay.near}

    @classmethod
    def from_arrays(cls, kind: str, cage, points: np.ndarray, tolerance: float,
                    arrays: dict, *, dtype=None, extension=None) -> NestedBinding:
        """A binding from the flat arrays of :data:`NESTED_ARRAYS` (see :meth:`arrays`); the
        factors are viewed, not copied, where they already have ``dtype`` (default: theirs).

        Raises
        ------
        ValueError
            If the arrays do not form a nested layout of ``len(points)`` points and the
            kind's columns on ``cage`` (:func:`nested_problems`: every problem, each naming
            its array).
        """
        nv, nf = kind_entry(kind).field_counts(3)
        width = nv * cage.n_vertices + nf * cage.n_faces
        problems = nested_problems(arrays, len(points), width)
        if problems:
            raise ValueError("nested binding: " + "; ".join(f"{name} {why}"
                                                              for name, why in problems))
        ints = {name: np.asarray(arrays[name], dtype=np.int64) for name in NESTED_ARRAYS[:9]}
        floats = {}
        for name in _FACTORS:
            a = np.asarray(arrays[name]).ravel()
            want = np.float64 if name == "interpolationFactors" else dtype
            floats[name] = a if want is None else np.asarray(a, dtype=want)
        return cls(kind, cage, np.asarray(points, dtype=np.float64), tolerance,
                   _layout(ints, floats, width), extension)


def _tree(ints: dict) -> PointTree:
    ranges = ints["nodeRanges"].reshape(-1, 2)
    children = ints["nodeChildren"].reshape(-1, 2)
    n = len(ranges)
    parent = np.full(n, -1, dtype=np.int64)
    depth = np.zeros(n, dtype=np.int64)
    for i in range(n):                            # breadth first: a parent before its children
        if children[i, 0] >= 0:
            parent[children[i]] = i
            depth[children[i]] = depth[i] + 1
    box = np.zeros((n, 3))
    return PointTree(ints["rowOrder"], ranges[:, 0].copy(), ranges[:, 1].copy(), children,
                     parent, depth, box, box)


def _sizes(ints: dict) -> tuple[np.ndarray, np.ndarray]:
    """(rows r, skeleton k) per node from the stored ranges, children and skeleton sizes."""
    ranges = ints["nodeRanges"].reshape(-1, 2)
    children = ints["nodeChildren"].reshape(-1, 2)
    k = ints["skeletonSizes"]
    r = ranges[:, 1] - ranges[:, 0]
    inner = children[:, 0] >= 0
    r = np.where(inner, k[np.maximum(children[:, 0], 0)] + k[np.maximum(children[:, 1], 0)], r)
    return r, k


def _offsets(sizes: np.ndarray) -> np.ndarray:
    return np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)


def _layout(ints: dict, floats: dict, width: int) -> NestedLayout:
    r, k = _sizes(ints)
    c = np.diff(ints["coupledStarts"])
    m = np.diff(ints["nearStarts"])
    return NestedLayout(_tree(ints), width, k, r, _offsets(r), ints["pivots"],
                        _offsets((r - k) * k), floats["interpolationFactors"],
                        ints["coupledStarts"], ints["coupledColumns"], _offsets(k * c),
                        floats["couplingFactors"], ints["nearStarts"], ints["nearColumns"],
                        _offsets(r * m), floats["nearFactors"])


def _types(a: dict) -> list[tuple[str, str]]:
    problems = []
    for name in NESTED_ARRAYS:
        want = np.integer if name not in _FACTORS else np.floating
        if a[name].ndim != 1 or not (a[name].size == 0 or np.issubdtype(a[name].dtype, want)):
            kind = "integer" if want is np.integer else "float"
            problems.append((name, (f"must be a 1D {kind} array; got {a[name].dtype} "
                                   f"{a[name].shape}")))
    return problems


def _tree_problems(a: dict, n_points: int) -> list[tuple[str, str]]:
    """The tree's arrays: the row permutation, the ranges and the children."""
    order = a["rowOrder"]
    if order.size != n_points:
        return [("rowOrder", f"has {order.size} entries; expected {n_points}")]
    if n_points and (order.min() < 0 or order.max() >= n_points
                     or np.any(np.bincount(order, minlength=n_points) != 1)):
        return [("rowOrder", f"is not a permutation of 0..{n_points - 1}")]
    ranges, children = a["nodeRanges"], a["nodeChildren"]
    if ranges.size < 2 or ranges.size % 2:
        return [("nodeRanges", (f"must hold a start and a stop per node; got {ranges.size} "
                               f"entries"))]
    n = ranges.size // 2
    if children.size != 2 * n:
        return [("nodeChildren", (f"has {children.size} entries; expected {2 * n} (2 per "
                                 f"node)"))]
    ranges, children = ranges.reshape(n, 2), children.reshape(n, 2)
    if ranges[0, 0] != 0 or ranges[0, 1] != n_points:
        return [("nodeRanges", (f"must give the root 0..{n_points}; got "
                               f"{ranges[0].tolist()}"))]
    leaf = children[:, 0] < 0
    if np.any(leaf != (children[:, 1] < 0)):
        return [("nodeChildren", "must give a node two children or none")]
    inner = np.flatnonzero(~leaf)
    c = children[inner]
    if c.size and (c.min() <= 0 or c.max() >= n or np.any(c <= inner[:, None])
                   or np.any(np.bincount(c.ravel(), minlength=n)[1:] != 1)):
        return [("nodeChildren", ("must list every node but the root once, each after its "
                                 "parent"))]
    if c.size and np.any((ranges[c[:, 0], 0] != ranges[inner, 0])
                         | (ranges[c[:, 0], 1] != ranges[c[:, 1], 0])
                         | (ranges[c[:, 1], 1] != ranges[inner, 1])):
        return [("nodeRanges", "must split each node's range between its two children")]
    if np.any(ranges[leaf, 1] <= ranges[leaf, 0]) and n_points:
        return [("nodeRanges", "must give every leaf a point")]
    return []


def _starts_problems(a: dict, name: str, columns: str, n: int, width: int) -> list:
    starts, cols = a[name], a[columns]
    if starts.size != n + 1 or starts[0] != 0 or np.any(np.diff(starts) < 0) \
            or starts[-1] != cols.size:
        return [(name, (f"must rise from 0 to the {cols.size} entries of {columns} in "
                       f"{n + 1} entries; got {starts.size}"))]
    if cols.size and (cols.min() < 0 or cols.max() >= width):
        return [(columns, f"indexes a column outside 0..{width - 1}")]
    rises = np.diff(cols) > 0
    row_start = np.zeros(cols.size, dtype=bool)
    row_start[starts[:-1][starts[:-1] < cols.size]] = True
    if cols.size > 1 and np.any(~rises & ~row_start[1:]):
        return [(columns, "must list each node's columns sorted, each once")]
    return []


def nested_problems(arrays: dict, n_points: int, width: int) -> list[tuple[str, str]]:
    """What keeps flat arrays from being a nested binding (:data:`NESTED_ARRAYS`) of
    ``n_points`` rows and ``width`` columns: [(array name, what is wrong)], empty when they
    form one. Checks presence, types, the tree (a permutation of the points, ranges split
    between two children, breadth-first order), the skeleton sizes, each node's pivots (a
    permutation of its rows), the sorted column lists and the factors' lengths; not the
    factors' values (:func:`nested_factor_problems`)."""
    missing = [name for name in NESTED_ARRAYS if arrays.get(name) is None]
    if missing:
        return [(name, "is missing") for name in missing]
    a = {name: np.asarray(arrays[name]) for name in NESTED_ARRAYS}
    problems = _types(a) or _tree_problems(a, n_points)
    if problems:
        return problems
    a = {name: (v.astype(np.int64) if name not in _FACTORS else v) for name, v in a.items()}
    n = a["nodeRanges"].size // 2
    k = a["skeletonSizes"]
    if k.size != n:
        return [("skeletonSizes", f"has {k.size} entries; expected {n} (one per node)")]
    r, _ = _sizes(a)
    if np.any(k < 1) or np.any(k > r):
        i = int(np.flatnonzero((k < 1) | (k > r))[0])
        return [("skeletonSizes", (f"of node {i} is {int(k[i])}: from 1 to its {int(r[i])} "
                                  f"rows"))]
    pivots = a["pivots"]
    if pivots.size != r.sum():
        return [("pivots", f"has {pivots.size} entries; the nodes' rows need {int(r.sum())}")]
    node = np.repeat(np.arange(n), r)
    if pivots.size and (pivots.min() < 0 or np.any(pivots >= r[node])
                        or np.any(np.bincount(_offsets(r)[node] + pivots,
                                              minlength=pivots.size) != 1)):
        return [("pivots", "must give each node a permutation of its rows")]
    problems = (_starts_problems(a, "coupledStarts", "coupledColumns", n, width)
                + _starts_problems(a, "nearStarts", "nearColumns", n, width))
    if problems:
        return problems
    c, m = np.diff(a["coupledStarts"]), np.diff(a["nearStarts"])
    leaf = a["nodeChildren"].reshape(-1, 2)[:, 0] < 0
    if np.any(m[~leaf]):
        return [("nearStarts", "gives near columns to a node that is not a leaf")]
    for name, size in (("interpolationFactors", int(((r - k) * k).sum())),
                       ("couplingFactors", int((k * c).sum())),
                       ("nearFactors", int((r * m).sum()))):
        if a[name].size != size:
            problems.append((name, f"has {a[name].size} values; the nodes need {size}"))
    return problems


def nested_factor_problems(arrays: dict, slice_size: int = 1 << 24) -> list[tuple[str, str]]:
    """[(array name, what is wrong)] for the nested factors holding NaN or infinite values
    (:func:`.layout.factor_problems` on the three ``*Factors`` arrays)."""
    return factor_problems(arrays, slice_size, names=_FACTORS)


#: Points the a-posteriori check of a nested binding computes exactly, at least (and one in
#: CHECK_STRIDE of the points where that is more).
CHECK_POINTS = 2000
CHECK_STRIDE = 64

#: The skeletons' first cut, as a share of the tolerance (docs/theory.md section 9): 0.01
#: passed the check at the first try on every shared asset (1.3e-6 to 2.7e-6 of the extent
#: at a 1e-5 tolerance, the check allowing half); 0.03 kept 7% fewer numbers on the beast in
#: its cage but failed the horse's check, whose second try then cost more than 0.01's first.
TRUNCATION = 0.01


def compress_nested(entry, prepared, tolerance: float, *, dtype=np.float32, progress=None,
                    label: str = "nested bind", why: list | None = None,
                    budget: float | None = None, budget_name: str = "allowed",
                    timings: dict | None = None, map_subtrees=None) -> NestedBinding | None:
    """Build the nested layout of prepared points and check it a posteriori.

    What is bounded: on the checked points (:data:`CHECK_POINTS` or one in
    :data:`CHECK_STRIDE`, at random, seeded), for every probe motion and variant of the
    flat compression's check (:func:`.build.compress`), the displacement the stored
    numbers' errors make is at most ``CHECK_SHARE x tolerance x`` the cage's largest
    extent, against the exact float64 rows: the numbers as stored, their rounding to
    ``dtype`` included (the interpolations stay float64: see
    :func:`.nested_build.build`). A layout that fails is built again with ten times
    smaller skeleton cuts, at most :data:`.low_rank.REFINEMENTS` times, then given up
    (None; ``why`` says so), as it is for no points.

    Parameters
    ----------
    entry : CoordinateKind
        The Somigliana kind.
    prepared : PreparedPoints
        From :func:`usd_somigliana.coordinates.prepare_points`.
    tolerance : float in (0, MAX_TOLERANCE)
    dtype : {numpy.float32, numpy.float64}
        Storage of the couplings and near blocks (the interpolations are float64).
    progress : bool or callable(done, total), optional
    why : list, optional
        Receives, when the build gives up, why (a clause after "its coordinates").
    budget : float > 0, optional
        Seconds the whole may take: each build is given what is left of it and gives up
        (None, ``why`` says so) where its first leaves predict more
        (:func:`.nested_build.build`, :class:`.nested_build.OverBudget`). None: no limit.
    budget_name : str, default "allowed"
        What the budget is, as the words after its seconds in ``why`` ("the 21 s allowed").
    map_subtrees : callable(jobs), optional
        Builds the subtrees elsewhere (:func:`.nested_build.build`): the same layout.
    timings : dict, optional
        Gets the last build's seconds (``"setup"``, ``"leaves"``, ``"build"``: see
        :func:`.nested_build.build`) and the whole's (``"total"``, the check included).
    """
    import time

    started = time.perf_counter()
    cage, pts = prepared.cage, prepared.evaluated
    if len(pts) == 0:                 # nothing to share: a dense binding of no rows
        if why is not None:
            why.append("are empty")
        return None
    nv, nf = entry.field_counts(3)
    width = nv * cage.n_vertices + nf * cage.n_faces
    probes = probe_coefficients(entry.name, cage, [np.arange(width)])[0].astype(np.float64)
    weights = np.abs(probes).max(axis=1)
    allowed = CHECK_SHARE * tolerance * float(np.ptp(cage.points, axis=0).max())
    n = len(pts)
    checked = np.sort(np.random.default_rng(0).choice(
        n, min(n, max(CHECK_POINTS, n // CHECK_STRIDE)), replace=False))
    target = None                           # the checked points' exact products, once built
    extent = float(np.ptp(cage.points, axis=0).max())
    truncation, error = TRUNCATION, np.inf
    for attempt in range(REFINEMENTS + 1):
        report = make_progress(progress, n, f"{label} (try {attempt + 1})" if attempt else label)
        left = None if budget is None else budget - (time.perf_counter() - started)
        try:
            layout = build(entry, cage, prepared.geometry, pts, tolerance, truncation, weights,
                           progress=lambda done, total, r=report: r(n * done // total),
                           dtype=dtype, budget=left, timings=timings,
                           map_subtrees=map_subtrees)
        except OverBudget as over:
            if why is not None:
                why.append(f"would take about {seconds_text(budget - left + over.predicted)} to "
                           f"build and check, more than {1 / HEADROOM:.0%} of the "
                           f"{seconds_text(budget)} {budget_name} (judged on its first "
                           f"{over.leaves:,} leaves)")
            return None
        finally:
            report.close()
        if target is None:
            target = _exact_products(entry, cage, prepared.geometry, pts[checked], probes)
        error = _checked_error(layout, probes, checked, target)
        if timings is not None:
            timings["total"] = time.perf_counter() - started
        if error <= allowed:
            binding = NestedBinding(entry.name, cage, prepared.points, tolerance, layout,
                                    prepared.extension)
            binding.checked_error = error / extent
            return binding
        truncation /= REFINE_FACTOR
    if why is not None:
        why.append(f"left an error of {error / allowed * CHECK_SHARE:.2g} of the tolerance "
                   f"after {REFINEMENTS} refinements")
    return None


#: Rows of the checked points computed at a time (float64): their products with the probes
#: are kept, the rows not. All at once, a million points' 15,625 checked rows on a 1,664-face
#: cage (19,988 numbers each) took 2.5 GB, twice the binding they check.
CHECK_ROWS_BYTES = 64 << 20


def _exact_products(entry, cage, geometry, points: np.ndarray, probes: np.ndarray) -> np.ndarray:
    """The exact rows of ``points`` times ``probes`` (width, P): (len(points), P) float64,
    the rows computed a block of at most :data:`CHECK_ROWS_BYTES` at a time."""
    width = probes.shape[0]
    step = max(1, CHECK_ROWS_BYTES // (8 * max(1, width)))
    out = np.empty((len(points), probes.shape[1]))
    rows = np.empty((min(step, len(points)), width))
    for a in range(0, len(points), step):
        b = min(len(points), a + step)
        entry.rows(cage, geometry, points[a:b], rows[:b - a])
        out[a:b] = rows[:b - a] @ probes
    return out


def _checked_error(layout: NestedLayout, probes: np.ndarray, checked: np.ndarray,
                   target: np.ndarray) -> float:
    """The largest difference of the layout's product with the probes from ``target`` at
    the ``checked`` points, the probes 12 columns at a time (a pass over the layout each)."""
    error = 0.0
    for a in range(0, probes.shape[1], 12):
        got = layout.product(probes[:, a:a + 12])[checked]
        error = max(error, float(np.abs(got - target[:, a:a + 12]).max(initial=0.0)))
    return error
