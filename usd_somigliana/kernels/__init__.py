"""The compiled kernels: the only modules that import numba, each loaded on first use.

Every other layer imports its kernel module inside the function that calls it, so that
``import usd_somigliana`` compiles and loads nothing heavy; the kernels compile on their
first call, or load from numba's on-disk cache. Modules: :mod:`.rows3d` (the closed-form
Somigliana and Green rows, the winding numbers and distances of points to a cage),
:mod:`.rows2d` (their 2D counterparts), :mod:`.mean_value` (mean value coordinates in 2D
and 3D), :mod:`.deform` (the per-frame solves and products of a deformation),
:mod:`.compressed` (the products of a compressed binding), :mod:`.closest` (closest
points on triangles), :mod:`.product` (the streamed
product of dense rows) and :mod:`.reference` (the quadrature of the reference coordinates).
"""

from __future__ import annotations

#: Coefficient columns up to which a product streams the rows through the compiled kernel
#: (:func:`usd_somigliana.kernels.product.rows_times`); wider batches go to BLAS's gemm,
#: which is built for them (``benchmarks/bench_deform.py`` prints both rates; BLAS caught
#: up at a few hundred columns on the paper's scene). Batches of frames of a dense binding
#: are cut to this width.
STREAM_COLUMNS = 192


def thread_count() -> int:
    """The threads the compiled kernels run on (numba's ``NUMBA_NUM_THREADS``); loads
    numba."""
    import numba

    return max(1, int(numba.config.NUMBA_NUM_THREADS))
