"""The nested layout (usd_somigliana.compression.nested) and its two builds (the reference
one node at a time, the compiled one a level at a time): the product against the dense
rows, exact where the skeletons keep every row and within the tolerance where they are cut,
on a volume of points and on a surface hugging the cage."""

from __future__ import annotations

import numpy as np
import pytest
from cages import icosphere, inside_points_3d

from usd_somigliana.compression import nested, nested_build
from usd_somigliana.compression.probes import probe_coefficients
from usd_somigliana.geometry.cage import validate_cage
from usd_somigliana.kernels import rows3d
from usd_somigliana.kinds import kind

TOLERANCE = 1e-5

#: A cut of 1e-12 of the tolerance keeps every row the far values need: the product then
#: equals the dense rows' to float64 round-off of the interpolations (measured 2.1e-15 to
#: 2.3e-15 of the largest value; cut at 0.01, the probes erred 4.1e-7 to 4.4e-7 of the
#: extent).
EXACT_RTOL = 1e-9

#: The share of the tolerance the probes' errors may take (the compression check's).
CHECK_SHARE = 0.5


def _scene(surface: bool):
    v, f = icosphere(2)
    v = v * [1.0, 0.8, 1.2]
    if surface:                                   # a bumpy surface 2-10% of the size inside
        rng = np.random.default_rng(5)
        d = rng.standard_normal((2500, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        r = 0.93 + 0.04 * np.sin(5 * d[:, 0]) * np.cos(4 * d[:, 1])
        x = d * r[:, None] * [1.0, 0.8, 1.2]
    else:
        x = inside_points_3d(v, f, 2500, np.random.default_rng(9))
    cage = validate_cage(v, f)
    entry = kind("somigliana")
    nv, nf = entry.field_counts(3)
    width = nv * cage.n_vertices + nf * cage.n_faces
    probes = probe_coefficients(entry.name, cage, [np.arange(width)])[0].astype(np.float64)
    geometry = rows3d.face_geometry(cage)
    dense = np.empty((len(x), probes.shape[0]))
    entry.rows(cage, geometry, x, dense)
    return entry, cage, geometry, x, probes, dense


BUILDS = {"reference": nested.reference_build, "compiled": nested_build.build}


@pytest.fixture(scope="module", params=[False, True], ids=["volume", "surface"])
def scene(request):
    return _scene(request.param)


@pytest.mark.parametrize("build", list(BUILDS))
def test_uncut_skeletons_give_the_dense_rows(scene, build):
    entry, cage, geometry, x, probes, dense = scene
    weights = np.abs(probes).max(axis=1)
    layout = BUILDS[build](entry, cage, geometry, x, TOLERANCE, 1e-12, weights)
    c = np.random.default_rng(1).standard_normal((dense.shape[1], 3))
    want = dense @ c
    got = layout.product(c)
    assert np.abs(got - want).max() <= EXACT_RTOL * np.abs(want).max()


@pytest.mark.parametrize("build", list(BUILDS))
def test_cut_skeletons_stay_within_the_tolerance(scene, build):
    entry, cage, geometry, x, probes, dense = scene
    weights = np.abs(probes).max(axis=1)
    pairs = [0]
    layout = BUILDS[build](entry, cage, geometry, x, TOLERANCE, 0.01, weights, counter=pairs)
    extent = float(np.ptp(cage.points, axis=0).max())
    error = np.abs(layout.product(probes) - dense @ probes).max() / extent
    assert error <= CHECK_SHARE * TOLERANCE
    stored = sum(layout.stored_numbers.values())
    assert 0 < stored < dense.size and pairs[0] > 0
    assert layout.skeleton.min() >= 1 and np.all(layout.skeleton <= layout.rows)


def test_product_checks_its_coefficients(scene):
    entry, cage, geometry, x, probes, _ = scene
    layout = nested.reference_build(entry, cage, geometry, x[:100], TOLERANCE, 0.01,
                                    np.abs(probes).max(axis=1))
    with pytest.raises(ValueError, match="c must be"):
        layout.product(np.zeros((3, 3)))


def test_the_builds_store_the_same_parts(scene):
    """The compiled build samples a far vertex on its computed faces only: its skeletons
    differ a little from the reference's, its stored numbers by a few percent at most (the
    near blocks are the same columns)."""
    entry, cage, geometry, x, probes, _ = scene
    weights = np.abs(probes).max(axis=1)
    ref = nested.reference_build(entry, cage, geometry, x, TOLERANCE, 0.01, weights)
    fast = nested_build.build(entry, cage, geometry, x, TOLERANCE, 0.01, weights)
    np.testing.assert_array_equal(fast.near_columns, ref.near_columns)
    np.testing.assert_array_equal(fast.coupled_offsets, ref.coupled_offsets)
    assert fast.stored_numbers["near"] == ref.stored_numbers["near"]
    total = sum(fast.stored_numbers.values())
    assert abs(total / sum(ref.stored_numbers.values()) - 1) < 0.05


def test_compiled_build_reports_and_refuses(scene):
    entry, cage, geometry, x, probes, _ = scene
    weights = np.abs(probes).max(axis=1)
    done = []
    layout = nested_build.build(entry, cage, geometry, x[:300], TOLERANCE, 0.01, weights,
                                progress=lambda d, total: done.append((d, total)))
    levels = int(layout.tree.depth.max()) + 1
    assert done == [(d, levels) for d in range(1, levels + 1)]
    with pytest.raises(ValueError, match=r"weights must be \("):
        nested_build.build(entry, cage, geometry, x[:300], TOLERANCE, 0.01, weights[:-1])
    with pytest.raises(ValueError, match="Somigliana rows only; got kind 'green'"):
        nested_build.build(kind("green"), cage, geometry, x[:300], TOLERANCE, 0.01, weights)


@pytest.mark.parametrize("n", [40, 3000])
def test_subtrees_built_elsewhere_give_the_same_layout(scene, n):
    """A build whose subtrees come from ``map_subtrees`` (each through build_subtree, as a
    cluster's task runs it, here in reverse order) stores exactly the numbers of the build
    made here alone; a tree shallower than the split sends its root."""
    entry, cage, geometry, x, probes, _ = scene
    weights = np.abs(probes).max(axis=1)
    here = nested_build.build(entry, cage, geometry, x[:n], TOLERANCE, 0.01, weights,
                              dtype=np.float32)
    sent = []

    def elsewhere(jobs):
        sent.extend(job[8] for job in jobs)
        for job in reversed(jobs):
            yield nested_build.build_subtree(*job)

    spread = nested_build.build(entry, cage, geometry, x[:n], TOLERANCE, 0.01, weights,
                                dtype=np.float32, map_subtrees=elsewhere)
    depth = int(here.tree.depth.max())
    assert sorted(sent) == list(np.flatnonzero(
        here.tree.depth == min(depth, nested_build.SUBTREE_DEPTH)))
    for field in ("skeleton", "rows", "pivots", "interpolation", "coupled", "couplings",
                  "near_columns", "near", "coupling_offsets", "near_offsets"):
        np.testing.assert_array_equal(getattr(spread, field), getattr(here, field), field)
    with pytest.raises(ValueError, match="not with map_subtrees"):
        nested_build.build(entry, cage, geometry, x[:n], TOLERANCE, 0.01, weights,
                           budget=10.0, map_subtrees=elsewhere)


@pytest.mark.parametrize("n", [150, 3000])
def test_sketched_skeletons_interpolate_within_their_cut(n):
    """On rows whose spectrum falls from 1 to 1e-12, the skeleton of the exact QR and of
    the sketch (used where A is wide and tall) both give the other rows within a few times
    the cut; the sketch keeps a few more rows (its cut is SKETCH_CUT of the exact one)."""
    rng = np.random.default_rng(3)
    r = 100
    U = np.linalg.qr(rng.standard_normal((r, r)))[0]
    V = np.linalg.qr(rng.standard_normal((n, r)))[0]
    A = (U * np.logspace(0, -12, r)) @ V.T
    cut = 1e-7
    sigma = np.linalg.svd(A, compute_uv=False)
    for ident, share in ((nested.interpolative, 1.0),
                         (nested.sketched_interpolative, nested.SKETCH_CUT)):
        pivots, T = ident(A, cut)
        k = T.shape[1]
        residual = np.linalg.norm(A[pivots[k:]] - T @ A[pivots[:k]], axis=1).max()
        assert residual <= 10 * cut
        assert 0.5 * share * cut < sigma[k - 1]         # no row kept needlessly
    again = nested.sketched_interpolative(A, cut)
    np.testing.assert_array_equal(again[0], pivots)      # the same sketch every time


@pytest.mark.parametrize("n", [150, 3000])
def test_a_skeleton_from_a_nodes_columns_is_the_one_from_their_copy(n):
    """The build takes a node's skeleton from its rows' far columns in place
    (:func:`.nested.columns_interpolative`, the columns scaled as they are read), its near
    block and couplings gathered in their dtype (``kernels.nested.gathered``): the same
    numbers, to the bit, as copying the columns out first, sketched (3,000 columns) or not
    (150)."""
    from usd_somigliana.kernels.nested import gathered

    rng = np.random.default_rng(5)
    r = 60
    values = (rng.standard_normal((r, 8)) @ rng.standard_normal((8, n + 40))
              + 1e-12 * rng.standard_normal((r, n + 40)))
    columns = np.sort(rng.choice(n + 40, n, replace=False))
    scale = rng.uniform(0.5, 2.0, n)
    copied = nested.sketched_interpolative(values[:, columns] * scale, 1e-7)
    in_place = nested.columns_interpolative(values, columns, scale, 1e-7)
    for a, b in zip(copied, in_place, strict=True):
        np.testing.assert_array_equal(a, b)
    assert 8 <= in_place[1].shape[1] < r
    rows = rng.permutation(r)[:17]
    for dtype in (np.float32, np.float64):
        out = gathered(values, rows, columns, np.empty((17, n), dtype))
        np.testing.assert_array_equal(out, values[rows][:, columns].astype(dtype))


#: A float32 layout's product against its float64 one, relative to the largest value: the
#: rounding of every stored number and of the dot products' sums (measured 1.7e-7 to 2.2e-7).
FLOAT32_RTOL = 2e-6


@pytest.mark.parametrize("q", [3, 12])
def test_a_float32_layout_multiplies_like_its_float64_one(scene, q):
    import dataclasses

    entry, cage, geometry, x, probes, dense = scene
    layout = nested_build.build(entry, cage, geometry, x, TOLERANCE, 0.01,
                                np.abs(probes).max(axis=1))
    single = dataclasses.replace(layout, **{k: getattr(layout, k).astype(np.float32)
                                            for k in ("interpolation", "couplings", "near")})
    c = np.random.default_rng(2).standard_normal((dense.shape[1], q))
    want = layout.product(c)
    got = single.product(c)
    assert got.dtype == np.float64
    assert np.abs(got - want).max() <= FLOAT32_RTOL * np.abs(want).max()


def test_the_public_function_gives_a_checked_nested_binding(scene):
    import usd_somigliana as us

    _entry, cage, _geometry, x, _probes, _dense = scene
    binding = us.somigliana_coordinates(cage.points, cage.faces, x, tolerance=TOLERANCE,
                                        layout="nested")
    assert isinstance(binding, us.compression.NestedBinding)
    assert binding.checked_error <= CHECK_SHARE * TOLERANCE
    extent = float(np.ptp(cage.points, axis=0).max())
    exact = us.somigliana_coordinates(cage.points, cage.faces, x)
    moved = cage.points * [1.0, 1.3, 0.9]
    for options in ({"blend": 0.0}, {"blend": 1.0, "bulge": 1.0}):
        want = us.deform(exact, moved, **options)
        assert np.abs(us.deform(binding, moved, **options) - want).max() <= TOLERANCE * extent
    with pytest.raises(us.ParameterError, match="^layout "):
        us.somigliana_coordinates(cage.points, cage.faces, x[:10], tolerance=TOLERANCE,
                                  layout="flat")


def test_the_product_skips_the_coefficients_zero_on_the_face_columns(scene):
    """A local frame's face fields meet 3 of its 12 columns: split at the first face column,
    the product skips the other 9 there (and any column zero on the vertex columns), with
    the same result to the sums' round-off."""
    entry, cage, geometry, x, probes, dense = scene
    layout = nested_build.build(entry, cage, geometry, x, TOLERANCE, 0.01,
                                np.abs(probes).max(axis=1))
    split = entry.field_counts(3)[0] * cage.n_vertices
    c = np.random.default_rng(4).standard_normal((dense.shape[1], 13))
    c[split:, 3:12] = 0.0
    c[:split, 12] = 0.0
    want = layout.product(c)
    assert np.abs(layout.product(c, split=split) - want).max() <= 1e-12 * np.abs(want).max()


@pytest.mark.parametrize("subtrees", [0, 1, 10**9], ids=["all", "one-a-run", "none"])
def test_the_product_goes_depth_first_from_any_depth(scene, monkeypatch, subtrees):
    """The product goes through subtrees depth first from the first depth with enough nodes
    (:data:`usd_somigliana.compression.nested.SUBTREES` per thread) and level by level above
    it. From the root, from the first depth with a node per thread, or never: each node's
    sums are the same, so are the results, to the last bit."""
    entry, cage, geometry, x, probes, dense = scene
    layout = nested_build.build(entry, cage, geometry, x, TOLERANCE, 0.01,
                                np.abs(probes).max(axis=1))
    assert layout.tree.depth.max() >= 4           # subtrees below levels above
    split = entry.field_counts(3)[0] * cage.n_vertices
    c = np.random.default_rng(6).standard_normal((dense.shape[1], 12))
    c[split:, :9] = 0.0
    want = layout.product(c, split=split)
    monkeypatch.setattr(nested, "SUBTREES", subtrees)
    assert np.array_equal(layout.product(c, split=split), want)


def test_one_compiled_product_writes_float32_and_float64_results(scene):
    """A float32 result is the float64 one rounded once, and both come from the same
    compiled product: asking for the other dtype compiles nothing more (a first deform
    after a bind's check had compiled it again, 15-17 s). Another dtype is refused."""
    from usd_somigliana.kernels.nested import nested_product

    entry, cage, geometry, x, probes, dense = scene
    layout = nested_build.build(entry, cage, geometry, x, TOLERANCE, 0.01,
                                np.abs(probes).max(axis=1), dtype=np.float32)
    c = np.random.default_rng(8).standard_normal((dense.shape[1], 3))
    wide = layout.product(c, dtype=np.float64)
    compiled = set(nested_product.signatures)
    narrow = layout.product(c, dtype=np.float32)
    assert set(nested_product.signatures) == compiled
    assert narrow.dtype == np.float32 and wide.dtype == np.float64
    np.testing.assert_array_equal(narrow, wide.astype(np.float32))
    with pytest.raises(ValueError, match="dtype must be float32 or float64"):
        layout.product(c, dtype=np.float16)


@pytest.mark.parametrize("n", [0, 1, 2, 33])
def test_few_points_or_none_bind_nested_or_dense_and_deform_exactly(n):
    """A single leaf keeps every column near and every row in its skeleton (exact); no
    points at all give the dense, empty binding."""
    import usd_somigliana as us

    v, f = icosphere(1)
    x = np.random.default_rng(0).uniform(-0.3, 0.3, (n, 3))
    binding = us.somigliana_coordinates(v, f, x, tolerance=TOLERANCE, layout="nested")
    assert isinstance(binding, us.compression.NestedBinding) == (n > 0)
    moved = v * [1.0, 1.2, 1.0]
    want = us.deform(us.somigliana_coordinates(v, f, x), moved)
    got = us.deform(binding, moved)
    assert got.shape == (n, 3)
    assert np.abs(got - want).max(initial=0.0) <= EXACT_RTOL * max(1.0, np.abs(want).max(initial=0))
