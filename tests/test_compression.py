"""Compressed bindings: deformed points within the tolerance of the dense binding's, for
every kind and variant and for motions the compressor never probed; rest pose and
similarities; sizes; refusals.

The reference is always the dense binding of the same points (exact to float64 round-off),
deformed with the same options; the error is measured relative to the largest extent of
the cage's bounding box, the quantity the tolerance bounds.
"""

from __future__ import annotations

import contextlib
import itertools
import re

import numpy as np
import pytest
import tolerances as tol
from cages import icosphere, inside_points_3d

import usd_somigliana as us
from usd_somigliana import compression

TOLERANCE = 1e-5

#: How closely the far basis of a sampled leaf spans and fits the far part of the binding
#: columns, as a share of the block threshold (each block's truncation alone errs up to 1).
#: Measured: 0.001-0.002 spanned and 0.0008-0.0042 fitted on a surface's leaves in a
#: 1,000-face cage; up to 0.06 and 0.10 on the volume clusters of the test scene below.
FAR_FIT_SHARE = 0.25


def _ellipsoid(subdivisions: int = 2):
    v, f = icosphere(subdivisions)
    return v * [1.0, 0.7, 1.3], f


def _surface(n: int) -> np.ndarray:
    """A closed bumpy surface inside the ellipsoid cage (points 0.2 of its size from it)."""
    i = np.arange(n) + 0.5
    polar, azim = np.arccos(1.0 - 2.0 * i / n), np.pi * (1.0 + 5.0 ** 0.5) * i
    r = 0.8 * (1.0 + 0.05 * np.sin(5.0 * polar) * np.sin(3.0 * azim))
    d = np.c_[np.cos(azim) * np.sin(polar), np.sin(azim) * np.sin(polar), np.cos(polar)]
    return 0.95 * r[:, None] * d * [1.0, 0.7, 1.3]


def _unprobed_motions(v: np.ndarray, seed: int = 7) -> np.ndarray:
    """(4, V, 3): a 60-degree twist with a 1.6x stretch, a 75-degree bend, noise on a bend,
    and a 0.6x squash: none of them is a probe of the compressor."""
    rng = np.random.default_rng(seed)
    z = (v[:, 2] - v[:, 2].min()) / np.ptp(v[:, 2])
    out = []
    for twist, bend, stretch, noise in ((np.pi / 3, 0, 1.6, 0), (0, 1.3, 1, 0),
                                        (0.4, 0.9, 1.2, 0.03), (0, 0, 0.6, 0)):
        a = twist * z
        w = np.c_[np.cos(a) * v[:, 0] - np.sin(a) * v[:, 1],
                  np.sin(a) * v[:, 0] + np.cos(a) * v[:, 1], v[:, 2] * (1 + (stretch - 1) * z)]
        b = bend * z
        w = np.c_[w[:, 0], np.cos(b) * w[:, 1] - np.sin(b) * w[:, 2],
                  np.sin(b) * w[:, 1] + np.cos(b) * w[:, 2]]
        out.append(w + noise * rng.standard_normal(v.shape))
    return np.stack(out)


def _error(dense, compressed, frames, **options) -> float:
    extent = np.ptp(dense.cage.points, axis=0).max()
    return float(np.abs(us.deform(compressed, frames, **options)
                        - us.deform(dense, frames, **options)).max() / extent)


SOMIGLIANA_VARIANTS = [{"poisson_ratio": nu, "blend": blend, "bulge": bulge}
                       for nu in (0.0, 0.25, 0.45) for blend in (0.0, 0.5, 1.0)
                       for bulge in (0.0, 0.7, 2.0)]


@pytest.fixture(scope="module")
def scene():
    v, f = _ellipsoid(2)
    x = _surface(6000)
    return v, f, x, us.somigliana_coordinates(v, f, x)


@pytest.fixture(scope="module")
def compressed(scene):
    v, f, x, _ = scene
    return us.somigliana_coordinates(v, f, x, tolerance=TOLERANCE)


def test_somigliana_within_the_tolerance_for_every_variant_and_unprobed_motion(scene,
                                                                              compressed):
    v, _, _, dense = scene
    frames = _unprobed_motions(v)
    worst = max(_error(dense, compressed, frames, **o) for o in SOMIGLIANA_VARIANTS)
    assert worst <= TOLERANCE
    assert compressed.ratio > 1.5          # it compressed (measured: 2.2x on this scene)
    assert compressed.nbytes < compressed.dense_nbytes == dense.data.nbytes


@pytest.mark.parametrize("function", [us.green_coordinates, us.mean_value_coordinates])
def test_green_and_mean_value_within_the_tolerance(scene, function):
    v, f, x, _ = scene
    dense = function(v, f, x)
    small = function(v, f, x, tolerance=TOLERANCE)
    assert _error(dense, small, _unprobed_motions(v)) <= TOLERANCE


def test_rest_pose_and_similarities_are_reproduced_within_the_tolerance(scene, compressed):
    v, _, x, _ = scene
    extent = np.ptp(v, axis=0).max()
    rot = np.array([[0.0, -0.6, 0.8], [1.0, 0.0, 0.0], [0.0, 0.8, 0.6]])
    moved = 2.0 * v @ rot.T + [3.0, -1.0, 0.5]
    for o in SOMIGLIANA_VARIANTS[::4]:
        assert np.abs(us.deform(compressed, v, **o) - x).max() <= TOLERANCE * extent
        want = 2.0 * x @ rot.T + [3.0, -1.0, 0.5]
        assert np.abs(us.deform(compressed, moved, **o) - want).max() <= 2 * TOLERANCE * extent


def test_compressed_deform_batches_and_precisions_agree(scene, compressed):
    v, _, _, dense = scene
    frames = np.repeat(_unprobed_motions(v)[:2], 20, axis=0)        # 40 frames
    one = us.deform(compressed, frames, dtype=np.float64)
    from usd_somigliana.deform import _evaluate

    batched = _evaluate(compressed, frames, dtype=np.float64, product_bytes=2 ** 16)
    extent = np.ptp(v, axis=0).max()
    assert np.abs(one - batched).max() <= tol.FLOAT64_EVAL * extent   # other BLAS shapes
    single = us.deform(compressed, frames[0], dtype=np.float32)
    assert np.abs(single - one[0]).max() <= TOLERANCE * extent
    assert _error(dense, compressed, frames[:1]) <= TOLERANCE


def test_float32_storage_and_points_bound_outside(scene):
    v, f, x, _ = scene
    outside = np.vstack([x[:2000], 1.05 * v[:40]])                  # 40 points past the cage
    dense = us.somigliana_coordinates(v, f, outside)
    small = us.somigliana_coordinates(v, f, outside, tolerance=TOLERANCE, dtype=np.float32)
    assert small.dtype == np.float32 and small.extension is not None
    assert small.extension.index.size == dense.extension.index.size == 40
    assert _error(dense, small, _unprobed_motions(v), blend=1.0, bulge=0.7) <= TOLERANCE


def test_the_garment_asset(garment):
    cv, cf, dv, mv, _ = garment
    dense = us.somigliana_coordinates(cv, cf, mv)
    small = us.somigliana_coordinates(cv, cf, mv, tolerance=TOLERANCE)
    for o in SOMIGLIANA_VARIANTS[::3]:
        assert _error(dense, small, dv[None], **o) <= TOLERANCE


def test_real_meshes_hugging_their_cages(hugging):
    """The shared real meshes in their hand-made cages (points at a median 2.8-4% of the
    cage size from it): every fourth point, compressed with the default settings, deforms
    within the tolerance of the dense binding under motions the compressor never probed."""
    name, v, f, x = hugging
    pts = x[::4]
    dense = us.somigliana_coordinates(v, f, pts)
    small = us.somigliana_coordinates(v, f, pts, tolerance=TOLERANCE)
    frames = _unprobed_motions(v)
    for o in SOMIGLIANA_VARIANTS[::4]:
        assert _error(dense, small, frames, **o) <= TOLERANCE, (name, o)


def test_another_cage_and_volume_points():
    v, f = icosphere(1)
    x = inside_points_3d(v, f, 3000, np.random.default_rng(2))
    dense = us.somigliana_coordinates(v, f, x)
    small = us.somigliana_coordinates(v, f, x, tolerance=TOLERANCE)
    frames = _unprobed_motions(v)
    assert max(_error(dense, small, frames, **o) for o in SOMIGLIANA_VARIANTS[::2]) <= TOLERANCE


@pytest.mark.parametrize("bad", [-1e-5, float("nan"), float("inf"), 0.1, 0.5, True, "1e-5"])
def test_bad_tolerances_are_refused_naming_the_parameter(scene, bad):
    v, f, x, _ = scene
    with pytest.raises(us.ParameterError, match="tolerance"):
        us.somigliana_coordinates(v, f, x[:10], tolerance=bad)


def test_zero_tolerance_is_the_dense_binding(scene):
    v, f, x, _ = scene
    assert isinstance(us.somigliana_coordinates(v, f, x[:10], tolerance=0),
                      us.SomiglianaBinding)
    assert compression.check_tolerance(None) is None


def test_dense_rows_of_the_blocks_are_within_the_truncation(scene, compressed):
    _, _, _, dense = scene
    rows = compressed.dense_rows()
    exact = dense.data
    assert rows.shape == exact.shape
    # singular values below TRUNCATION x tolerance x the leaf's largest entry are dropped:
    # an entry moves by at most that much per dropped value, far less than the entries
    assert np.abs(rows - exact).max() <= 0.01 * np.abs(exact).max()
    assert np.abs(rows - exact).max() > 0.0            # it is not the dense binding


def test_negligible_blocks_of_rank_zero_multiply_to_zero():
    from usd_somigliana.compression import CompressedBinding

    v, f = _ellipsoid(1)
    x = _surface(50)
    dense = us.somigliana_coordinates(v, f, x)
    small = us.somigliana_coordinates(v, f, x, tolerance=TOLERANCE)
    # the same rows with one group stored at rank 0 in every leaf: its columns contribute
    # nothing, which the product must give (not uninitialised memory)
    rows = small.dense_rows()
    g0 = small.column_groups[0]
    leaves = []
    for leaf in range(len(small.leaf_widths)):
        r = small.row_order[small.leaf_starts[leaf]:small.leaf_starts[leaf + 1]]
        parts = [(0, np.zeros((len(r), 0)), np.zeros((0, len(g0))))]
        parts += [(g, rows[np.ix_(r, cols)], None)
                  for g, cols in enumerate(small.column_groups) if g]
        from usd_somigliana.compression.layout import pack_leaf as _pack

        leaves.append(_pack(parts, np.float64))
    zeroed = CompressedBinding("somigliana", dense.cage, dense.points, TOLERANCE, np.float64,
                               small.row_order, small.leaf_starts, small.column_groups,
                               leaves)
    C = np.random.default_rng(0).standard_normal((zeroed.n_columns, 5))
    want = rows.copy()
    want[:, g0] = 0.0
    assert np.allclose(zeroed.product(C, np.float64), want @ C, rtol=0, atol=tol.FLOAT64_EVAL)


def test_coefficients_zero_over_some_groups_columns_give_the_product_of_the_rest():
    # a local frame's face rows meet 3 of its 12 columns; the product skips the others per
    # group, and merges consecutive blocks that skip the same ones: every pattern (one group
    # whole, one with a single zero column, one all zero) must give rows @ C
    v, f = _ellipsoid(1)           # one vertex group, two face groups, low-rank blocks
    small = us.somigliana_coordinates(v, f, _surface(3000), tolerance=TOLERANCE)
    assert np.all(small.block_table[:, 1] >= 0) and len(small.column_groups) == 3
    rows = small.dense_rows()
    C = np.random.default_rng(1).standard_normal((small.n_columns, 12))
    C[np.concatenate(small.column_groups[1:]), :9] = 0.0     # the two face groups: merged
    C[small.column_groups[0], 2] = 0.0
    assert np.allclose(small.product(C, np.float64), rows @ C, rtol=0, atol=tol.FLOAT64_EVAL)
    C[small.column_groups[1]] = 0.0
    assert np.allclose(small.product(C, np.float64), rows @ C, rtol=0, atol=tol.FLOAT64_EVAL)


@pytest.mark.parametrize("threads", [2, 3])
def test_the_product_split_between_threads_is_the_one_thread_product(monkeypatch, threads):
    from usd_somigliana.compression import layout

    v, f = _ellipsoid(1)
    small = us.somigliana_coordinates(v, f, _surface(3000), tolerance=TOLERANCE)
    C = np.random.default_rng(2).standard_normal((small.n_columns, 12))
    one = small.product(C, np.float64)
    monkeypatch.setattr(layout, "PARALLEL_PRODUCT_BYTES", 0)
    monkeypatch.setattr(layout, "thread_count", lambda: threads)
    ranges = small._thread_ranges()
    # contiguous, covering every leaf once, one range per thread (3 leaves here)
    assert len(ranges) == threads and ranges[0][0] == 0 and ranges[-1][1] == 3
    assert all(a[1] == b[0] for a, b in itertools.pairwise(ranges))
    assert np.array_equal(small.product(C, np.float64), one)


def test_a_compressed_binding_pickles_and_deforms_the_same(scene, compressed):
    import pickle

    v = scene[0]
    frames = _unprobed_motions(v)[:1]
    before = us.deform(compressed, frames)            # builds the compiled product's lists
    again = pickle.loads(pickle.dumps(compressed))
    assert np.array_equal(us.deform(again, frames), before)


# --- the storage layout ---------------------------------------------------------------------

def test_the_layout_round_trips_exactly_and_factors_can_be_adopted(scene, compressed):
    layout = compressed.layout()
    assert set(layout) == set(compression.LAYOUT_ARRAYS)
    again = compression.CompressedBinding.from_layout(
        compressed.kind, compressed.cage, compressed.points, compressed.tolerance, layout)
    assert np.array_equal(again.dense_rows(), compressed.dense_rows())
    assert again.nbytes == compressed.nbytes
    left, right = layout["leftFactors"].copy(), layout["rightFactors"].copy()
    again.leaf_u[:] = [None] * len(again.leaf_u)         # released, as a writer does
    again.adopt_factors(left, right)
    assert np.shares_memory(again.leaf_u[0], left)
    assert np.array_equal(again.dense_rows(), compressed.dense_rows())
    with pytest.raises(ValueError, match="adopt_factors needs"):
        again.adopt_factors(left[:-1], right)


def _broken(layout, name, change):
    out = {k: v.copy() for k, v in layout.items()}
    out[name] = change(out[name])
    return out


@pytest.mark.parametrize("name, change, message", [
    ("rowOrder", lambda v: v.astype(np.float64), "must be a 1D integer array"),
    ("leftFactors", lambda v: v.astype(np.int64), "must be a 1D float array"),
    ("rowOrder", lambda v: v[:-1], "has .* entries; expected"),
    ("leafStarts", lambda v: v[::-1], "must rise from 0 to"),
    ("groupStarts", lambda v: np.append(v[:-1], v[-1] + 1), "must rise from 0 to"),
    ("columnOrder", lambda v: np.where(v == 0, -1, v), "indexes -1, outside"),
    ("blockGroups", lambda v: v[:-1], "entries; expected"),
    ("blockGroups", lambda v: np.where(np.arange(len(v)) == 1, v[0], v),
     "of leaf 0 do not list every group once"),
    ("blockRanks", lambda v: np.where(np.arange(len(v)) == 2, -2, v), "entry 2 is -2"),
    ("rightFactors", lambda v: np.append(v, 0.0), "values; the blocks need"),
])
def test_layout_problems_name_the_array_and_what_is_wrong(scene, compressed, name, change,
                                                          message):
    layout = compressed.layout()
    assert compression.layout_problems(layout, compressed.n_points,
                                       compressed.n_columns) == []
    problems = compression.layout_problems(_broken(layout, name, change),
                                           compressed.n_points, compressed.n_columns)
    assert problems and problems[0][0] == name, problems
    assert re.search(message, problems[0][1]), problems
    with pytest.raises(ValueError, match=f"compressed binding: {name}"):
        compression.CompressedBinding.from_layout(
            compressed.kind, compressed.cage, compressed.points, compressed.tolerance,
            _broken(layout, name, change))


def test_a_missing_layout_array_and_non_finite_factors_are_named(compressed):
    layout = compressed.layout()
    del layout["blockRanks"]
    assert compression.layout_problems(layout, compressed.n_points, compressed.n_columns) \
        == [("blockRanks", "is missing")]
    layout = compressed.layout()
    layout["leftFactors"][[3, 7]] = [np.nan, np.inf]
    assert compression.factor_problems(layout) == [
        ("leftFactors", "holds 2 non-finite values (first: value 3)")]


def _clusters(v: np.ndarray, n: int, rng) -> np.ndarray:
    """Two dense blobs of n points each, small against the cage: one at its centre and one
    0.14 of its extent inside its wall (near faces and far faces in the same leaves)."""
    extent = np.ptp(v, axis=0).max()
    wall = v[np.argmax(v[:, 0])]
    centres = [v.mean(axis=0), wall - [0.14 * extent, 0.0, 0.0]]
    return np.vstack([c + 0.015 * extent * rng.standard_normal((n, 3)).clip(-2, 2)
                      for c in centres])


@contextlib.contextmanager
def _sampled_outcomes():
    """Yield a list that records, for every leaf the compressor tried to build from samples,
    whether it did (True) or left it to be computed whole (False)."""
    from usd_somigliana.compression import sampled as _sampled

    built, original = [], _sampled.SampledLeaves.leaf

    def spy(self, *args, **kwargs):
        out = original(self, *args, **kwargs)
        built.append(out is not None)
        return out

    _sampled.SampledLeaves.leaf = spy
    try:
        yield built
    finally:
        _sampled.SampledLeaves.leaf = original


@pytest.fixture(scope="module")
def sampled_scene():
    """Leaves small against a 1280-face cage, so the compressor builds them from samples;
    how many leaves took that path is recorded (and checked: the scene must exercise it)."""
    v, f = _ellipsoid(3)
    x = _clusters(v, 3000, np.random.default_rng(4))
    with _sampled_outcomes() as built:
        small = {name: function(v, f, x, tolerance=TOLERANCE) for name, function in
                 (("somigliana", us.somigliana_coordinates), ("green", us.green_coordinates))}
    return v, f, x, small, built


def test_leaves_built_from_samples_are_within_the_tolerance(sampled_scene):
    """The sampled path (only the near faces and the far basis' proxies computed for every
    point, and whole rows at its fit points) keeps
    the bound for every variant and motion, against the dense binding's deformation."""
    v, f, x, small, built = sampled_scene
    assert sum(built) >= 6                  # both kinds took the path (measured: 10 of 12)
    dense = us.somigliana_coordinates(v, f, x)
    frames = np.concatenate([_unprobed_motions(v), [v]])
    worst = max(_error(dense, small["somigliana"], frames, **o)
                for o in SOMIGLIANA_VARIANTS[::2])
    assert worst <= TOLERANCE
    assert small["somigliana"].ratio > 2.0
    assert _error(us.green_coordinates(v, f, x), small["green"], frames) <= TOLERANCE


def test_a_few_far_faces_span_the_far_field_and_a_few_points_fit_it(sampled_scene):
    """What the sampled path rests on (docs/theory.md section 9), against every far face's
    terms at every point: over a leaf small against the cage, the terms of one far face per
    cell span the far part of every binding column, and the basis fitted at its pivot rows
    (and a few random points) reproduces that far part at every point."""
    from usd_somigliana.compression import leaves
    from usd_somigliana.compression import sampled as _sampled
    from usd_somigliana.coordinates import prepare_points
    from usd_somigliana.kernels.compressed import add_columns
    from usd_somigliana.kinds import kind

    v, f, x, _, _ = sampled_scene
    prepared = prepare_points(v, f, x)
    compressor = compression.build._Compressor(kind("somigliana"), prepared.cage, TOLERANCE,
                                         np.float64, prepared.geometry)
    S = compressor.sampled
    tried = 0
    for leaf in compression.leaves.kd_leaves(prepared.evaluated, compression.LEAF_POINTS):
        pts = prepared.evaluated[leaf]
        near, gap = S.near(pts)
        if near.mean() > leaves.NEAR_SHARE or len(pts) < leaves.MIN_POINTS:
            continue
        rows = S.rows(pts)
        far = np.zeros_like(rows)                   # every far face's terms, 128 at a time
        part = np.empty_like(rows)
        far_faces = np.flatnonzero(~near)
        for a in range(0, len(far_faces), 128):
            faces = far_faces[a:a + 128]
            terms = S.compute_terms(pts, faces)
            add_columns(terms, np.arange(terms.shape[1]), S.assemble[S.terms_of(faces)], part)
            far += part
        threshold = compression.TRUNCATION * TOLERANCE * np.abs(rows).max()
        rng = np.random.default_rng(0)
        proxies = S.proxies(near, gap)
        assert len(proxies) < 0.05 * len(far_faces)
        Q = _sampled._basis(S.compute_terms(pts, proxies), _sampled.BASIS_SHARE * threshold,
                            rng, {})
        assert np.abs(Q @ (Q.T @ far) - far).max() <= FAR_FIT_SHARE * threshold
        fit = S.fit_points(Q, S.check_sample(pts, rng), rng)
        assert len(fit) < 0.5 * len(pts)
        C = _sampled._fit(Q[fit], far[fit])
        assert np.abs(Q @ C - far).max() <= FAR_FIT_SHARE * threshold
        tried += 1
    assert tried >= 3


def test_sampled_and_whole_leaves_store_about_the_same(sampled_scene, monkeypatch):
    """Building leaves from samples changes how the blocks are found, not what is kept:
    the stored size is within a fifth of the one from every entry."""
    v, f, x, small, _ = sampled_scene
    monkeypatch.setattr(compression.leaves, "SAMPLED", False)
    whole = us.somigliana_coordinates(v, f, x, tolerance=TOLERANCE)
    assert abs(small["somigliana"].nbytes / whole.nbytes - 1.0) <= 0.2


def test_a_sampled_leaf_that_fails_its_check_is_computed_whole(monkeypatch):
    """Skeletons cut far too short interpolate badly: the check on the samples catches every
    such leaf, and the leaves computed whole instead keep the bound."""
    from usd_somigliana.compression import sampled as _sampled

    v, f = _ellipsoid(3)
    x = _clusters(v, 1200, np.random.default_rng(5))
    monkeypatch.setattr(_sampled, "BASIS_SHARE", 1e4)
    with _sampled_outcomes() as built:
        small = us.somigliana_coordinates(v, f, x, tolerance=TOLERANCE)
    assert built and not any(built)
    dense = us.somigliana_coordinates(v, f, x)
    assert _error(dense, small, _unprobed_motions(v), blend=1.0, bulge=0.7) <= TOLERANCE


def test_batches_built_from_samples_on_a_worker_match_the_local_bind(sampled_scene):
    """compress_batch (a cluster task: a fresh compressor per cage) builds the same sampled
    leaves as the local bind: the same structure, and deformed points within the tolerance
    (the blocks may differ by BLAS round-off between thread settings)."""
    from usd_somigliana.coordinates import prepare_points
    from usd_somigliana.kinds import kind

    v, f, x, small, _ = sampled_scene
    compression.build._WORKER_COMPRESSOR.clear()

    def elsewhere(jobs):
        for indices, points in jobs:
            yield indices, compression.compress_batch("somigliana", v, f, TOLERANCE,
                                                      np.float64, points, indices)

    spread = compression.compress(kind("somigliana"), prepare_points(v, f, x), TOLERANCE,
                                  map_batches=elsewhere)
    local = small["somigliana"]
    for name in ("rowOrder", "leafStarts", "columnOrder", "groupStarts", "blockGroups"):
        assert np.array_equal(spread.layout()[name], local.layout()[name])
    frames = _unprobed_motions(v)[:2]
    extent = np.ptp(v, axis=0).max()
    assert np.abs(us.deform(spread, frames) - us.deform(local, frames)).max() \
        <= TOLERANCE * extent
