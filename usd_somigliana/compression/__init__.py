"""Compressed bindings: the binding rows stored as low-rank blocks, within a tolerance.

A dense binding is N x B numbers (B = nv V + nf F). Its columns are smooth functions of
the point away from the cage elements that shape them, so blocks that pair a cluster of
points with a group of cage elements have low numerical rank, near ones included (measured:
docs/theory.md section 9). This package stores the rows that way:

- the points (the ones the kernels evaluate: anchors for points bound outside) are split by
  a kd split into leaves of at most :func:`leaf_points` (:data:`LEAF_POINTS`); the cage
  vertices and faces into groups of at most :data:`GROUP_ELEMENTS` by a kd split of their
  positions, the columns of a group being all fields of its elements;
- every (leaf, group) block is stored as ``U @ Vt`` (a truncated randomized SVD whose
  singular values above ``TRUNCATION x tolerance x`` the leaf's largest entry are kept),
  or dense where that is not smaller;
- a leaf small against the cage is built from samples of its entries (:mod:`.sampled`: the
  kernels compute each face's own terms for only the faces it needs, and whole rows for a
  few points); other leaves' rows are computed by the dense kernels one leaf at a time.
  Either way the dense (N, B) matrix never exists: memory is the compressed binding plus
  one leaf's rows per thread (at most :data:`LEAF_BYTES`: wide cages get smaller leaves)
  and their factorizations, and the probe coefficients of the check (B x Q float32);
- the leaves are compressed in batches of :data:`LEAF_BATCH`, one thread per core here
  or one task per batch on a cluster (:func:`compress_batch`), with the same result;
- the blocks are held, and stored in files, as the flat arrays of :data:`LAYOUT_ARRAYS`
  (:meth:`CompressedBinding.layout`, :meth:`CompressedBinding.from_layout`).

What is bounded and how: see :func:`compress`. Every leaf is checked a posteriori against
probe motions of the cage, on its samples (a leaf built from samples) or on every one of its
points; a leaf that fails is compressed again with a ten times smaller truncation, and
stored dense after :data:`REFINEMENTS` tries.

Modules, lowest first: :mod:`.leaves` (the kd leaves and column groups, which leaves are
built from samples), :mod:`.low_rank` (the range finder, truncation, checked blocks),
:mod:`.probes` (the check's probe motions), :mod:`.threads`, :mod:`.layout` (the
:class:`CompressedBinding` and its flat arrays), :mod:`.sampled` (leaves from samples) and
:mod:`.build` (:func:`compress`, :func:`compress_batch`); beside them :mod:`.tree` and
:mod:`.nested`, the cluster tree, interaction lists, arrays, product and reference build of
a nested layout (docs/theory.md section 9, "Nested point bases"), :mod:`.nested_build`
(its compiled build) and :mod:`.nested_binding` (the :class:`NestedBinding`, its
formatVersion 3 arrays and :func:`compress_nested`, the build checked a posteriori). Importing
the package loads no compiled kernel and no scipy.linalg: they load on first use.
"""

from ..parameters import DEFAULT_TOLERANCE, MAX_TOLERANCE, check_tolerance
from .build import (
    CHECK_SHARE,
    LEAF_BATCH,
    MIN_RATIO,
    SAMPLE_LEAVES,
    TRUNCATION,
    compress,
    compress_batch,
)
from .layout import LAYOUT_ARRAYS, CompressedBinding, factor_problems, layout_problems
from .leaves import (
    GROUP_ELEMENTS,
    LEAF_BYTES,
    LEAF_POINTS,
    LeafPlan,
    builds_from_samples,
    leaf_plan,
    leaf_points,
)
from .low_rank import REFINEMENTS
from .nested_binding import (
    LAYOUTS,
    NESTED_ARRAYS,
    NestedBinding,
    compress_nested,
    nested_factor_problems,
    nested_problems,
)
from .nested_build import HEADROOM, build_subtree, level_factor

__all__ = [
    "CHECK_SHARE",
    "DEFAULT_TOLERANCE",
    "GROUP_ELEMENTS",
    "HEADROOM",
    "LAYOUTS",
    "LAYOUT_ARRAYS",
    "LEAF_BATCH",
    "LEAF_BYTES",
    "LEAF_POINTS",
    "MAX_TOLERANCE",
    "MIN_RATIO",
    "NESTED_ARRAYS",
    "REFINEMENTS",
    "SAMPLE_LEAVES",
    "TRUNCATION",
    "CompressedBinding",
    "LeafPlan",
    "NestedBinding",
    "build_subtree",
    "builds_from_samples",
    "check_tolerance",
    "compress",
    "compress_batch",
    "compress_nested",
    "factor_problems",
    "layout_problems",
    "leaf_plan",
    "leaf_points",
    "level_factor",
    "nested_factor_problems",
    "nested_problems",
]
