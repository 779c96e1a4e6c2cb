"""The per-frame product: the streamed kernel and BLAS against the exact product.

Every way the rows meet a batch's coefficients (the compiled kernel for narrow batches, BLAS
for wide ones, rows in one array or in several side by side) must agree with the exact
product within the rounding of a B-term dot product in the rows' precision: the classical
bound ``B u sum_j |a_j| |c_j|`` (u the unit round-off), whatever the order of the sums.
"""

from __future__ import annotations

import numpy as np
import pytest

from usd_somigliana.binding.objects import rows_product
from usd_somigliana.kernels import STREAM_COLUMNS
from usd_somigliana.kernels.product import rows_times


def _dot_bound(parts, c) -> np.ndarray:
    """B u sum_j |a_j||c_j| per (row, column): the rounding bound of any summation order."""
    rows = np.hstack([p.astype(np.float64) for p in parts])
    u = np.finfo(c.dtype).eps / 2
    return rows.shape[1] * u * (np.abs(rows) @ np.abs(c.astype(np.float64)))


def _exact(parts, c) -> np.ndarray:
    return np.hstack([p.astype(np.float64) for p in parts]) @ c.astype(np.float64)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("n, widths, k", [
    (1000, (300, 150), 12),        # a local frame: 12 columns, two stored arrays
    (1001, (450,), 3),             # a global frame; rows not a multiple of the block of four
    (7, (5, 0), 4),                # a mean value binding has no face columns; k % 3 == 1
    (10, (13, 2), 5),              # k % 3 == 2
    (3, (9,), 3),                  # fewer rows than one block
    (500, (200, 100), STREAM_COLUMNS),
    (500, (200, 100), STREAM_COLUMNS + 1),     # BLAS from here
])
def test_every_product_is_the_exact_one_within_dot_product_rounding(dtype, n, widths, k):
    rng = np.random.default_rng(n + k)
    parts = [rng.standard_normal((n, w)).astype(dtype) for w in widths]
    c = rng.standard_normal((sum(widths), k)).astype(dtype)
    got = rows_product([(p, 0, p.shape[1]) for p in parts], c)
    assert got.dtype == dtype and got.shape == (n, k) and got.flags.c_contiguous
    assert np.all(np.abs(got - _exact(parts, c)) <= _dot_bound(parts, c))


def test_ranges_of_one_array_and_zero_coefficient_blocks_are_products_of_their_parts():
    # one stacked array cut into two column ranges (the stored vertex and face fields), the
    # second meeting only some columns (as the local variant's face rows do): the columns
    # it skips get the first range's product alone
    rng = np.random.default_rng(4)
    for dtype in (np.float32, np.float64):
        data = rng.standard_normal((101, 70)).astype(dtype)
        c = rng.standard_normal((70, 12)).astype(dtype)
        c[40:, :9] = 0.0
        parts = [(data, 0, 40), (data, 40, 30)]
        got = rows_product(parts, c)
        assert np.all(np.abs(got - _exact([data], c)) <= _dot_bound([data], c))
        wide = np.repeat(c, 20, axis=1)            # the BLAS path over the same ranges
        assert np.all(np.abs(rows_product(parts, wide) - _exact([data], wide))
                      <= _dot_bound([data], wide))


def test_three_ranges_of_one_array_each_meeting_other_columns():
    # runs pair up for the one-pass kernel (first and second range), the third goes alone
    rng = np.random.default_rng(5)
    for dtype in (np.float32, np.float64):
        data = rng.standard_normal((37, 90)).astype(dtype)
        c = rng.standard_normal((90, 12)).astype(dtype)
        c[30:60, :6] = 0.0
        c[60:, 3:] = 0.0
        parts = [(data, 0, 30), (data, 30, 30), (data, 60, 30)]
        got = rows_product(parts, c)
        assert np.all(np.abs(got - _exact([data], c)) <= _dot_bound([data], c))


def test_the_kernel_adds_into_the_columns_it_is_given():
    rng = np.random.default_rng(3)
    a, ct = rng.standard_normal((9, 20)), rng.standard_normal((4, 20))
    out = np.ones((9, 6))
    columns = np.array([5, 0, 3, 2])
    rows_times(a, 0, ct, columns, out, 0.0)
    want = np.ones((9, 6))
    want[:, columns] += a @ ct.T
    bound = 20 * np.finfo(float).eps / 2 * (np.abs(a) @ np.abs(ct.T)) + np.finfo(float).eps
    assert np.all(np.abs(out[:, columns] - want[:, columns]) <= bound)
    assert np.array_equal(out[:, [1, 4]], np.ones((9, 2)))


def test_the_kernel_propagates_nan_and_infinity_as_blas_does():
    a = np.ones((8, 6))
    a[1, 2], a[6, 0] = np.nan, np.inf
    ct = np.ones((3, 6))
    out = np.zeros((8, 3))
    rows_times(a, 0, ct, np.arange(3), out, 0.0)
    assert np.isnan(out[1]).all() and np.isposinf(out[6]).all()
    assert np.isfinite(np.delete(out, [1, 6], axis=0)).all()


def test_a_binding_with_no_points_or_no_columns_gives_an_empty_or_zero_product():
    assert rows_product([(np.zeros((0, 4)), 0, 4)], np.ones((4, 3))).shape == (0, 3)
    assert not rows_product([(np.zeros((5, 0)), 0, 0)], np.ones((0, 3))).any()
