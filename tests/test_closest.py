"""The compiled closest points on triangles against the same Voronoi regions in numpy, and
against the least distance over a dense sampling of each triangle."""

from __future__ import annotations

import numpy as np
import tolerances as tol
from cages import icosphere
from numpy.testing import assert_allclose

from usd_somigliana.binding.extension import closest_points


def _dot(a, b):
    return np.einsum("...i,...i->...", a, b)


def numpy_closest(p, tri):
    """(M, F, 3) closest point of every triangle to every point: the regions of the
    vertices, the edges and the face written with masks (an independent form)."""
    p = p[:, None, :]
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    ab, ac = b - a, c - a
    ap, bp, cp = p - a, p - b, p - c
    d1, d2, d3, d4 = _dot(ab, ap), _dot(ac, ap), _dot(ab, bp), _dot(ac, bp)
    d5, d6 = _dot(ab, cp), _dot(ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = 1.0 / (va + vb + vc)
        out = a + ab * (vb * denom)[..., None] + ac * (vc * denom)[..., None]
        regions = [
            ((d1 <= 0) & (d2 <= 0), np.broadcast_to(a, out.shape)),
            ((d3 >= 0) & (d4 <= d3), np.broadcast_to(b, out.shape)),
            ((d6 >= 0) & (d5 <= d6), np.broadcast_to(c, out.shape)),
            ((vc <= 0) & (d1 >= 0) & (d3 <= 0), a + ab * (d1 / (d1 - d3))[..., None]),
            ((vb <= 0) & (d2 >= 0) & (d6 <= 0), a + ac * (d2 / (d2 - d6))[..., None]),
            ((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0),
             b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)))[..., None]),
        ]
    done = np.zeros(out.shape[:-1], bool)
    for mask, value in regions:
        take = mask & ~done
        out = np.where(take[..., None], value, out)
        done |= take
    return out


def test_closest_points_match_the_regions_in_numpy_on_a_cage_and_random_triangles():
    rng = np.random.default_rng(5)
    v, f = icosphere(2)
    sets = [v[f], rng.uniform(-1, 1, (60, 3, 3))]
    for tri in sets:
        size = float(np.ptp(tri.reshape(-1, 3), axis=0).max())
        p = rng.uniform(-1.5, 1.5, (400, 3)) * size / 2
        p[:40] = tri[:40].mean(axis=1) + 1e-9 * size          # next to face centres
        p[40:80] = tri[:40, 0]                                 # on vertices
        q, face = closest_points(p, tri)
        ref = numpy_closest(p, tri)
        d_ref = np.linalg.norm(ref - p[:, None], axis=2)
        assert_allclose(np.linalg.norm(q - p, axis=1), d_ref.min(axis=1), rtol=0,
                        atol=tol.FLOAT64_EVAL * size)
        assert_allclose(d_ref[np.arange(len(p)), face], d_ref.min(axis=1), rtol=0,
                        atol=tol.FLOAT64_EVAL * size)


def test_closest_points_are_no_farther_than_any_sample_of_the_triangles():
    """The distance found is at most that of any point of a 40 x 40 barycentric sampling of
    every triangle, and within the sampling's spacing of the least sample distance."""
    rng = np.random.default_rng(6)
    tri = rng.uniform(-1, 1, (25, 3, 3))
    tri[0, 2] = tri[0, 0] + 0.5 * (tri[0, 1] - tri[0, 0])     # a degenerate one
    p = rng.uniform(-2, 2, (200, 3))
    q, _ = closest_points(p, tri)
    n = 40
    a, b = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    keep = a + b <= n
    u, w = a[keep] / n, b[keep] / n
    samples = (tri[:, None, 0] * (1 - u - w)[None, :, None] + tri[:, None, 1] * u[None, :, None]
               + tri[:, None, 2] * w[None, :, None]).reshape(-1, 3)
    d_samples = np.linalg.norm(samples[None] - p[:, None], axis=2).min(axis=1)
    d = np.linalg.norm(q - p, axis=1)
    assert (d <= d_samples + 1e-12).all()
    spacing = 2.0 * np.sqrt(12.0) / n                         # the longest edge over n
    assert (d_samples - d <= spacing).all()
