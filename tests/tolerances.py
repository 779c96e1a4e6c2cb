"""Named tolerances of the tests, each with the reason for its value.

What the tests assert about accuracy (identities, agreement with quadrature and with an
independent implementation, float32 storage and evaluation, golden baselines), each with
where its value comes from. The library's own tolerances (on-cage distance, zero area, ...)
are in ``usd_somigliana/tolerances.py``; docs/theory.md section 11 lists both.
"""

# --- closed-form coordinates and deformation ----------------------------------------------

#: Float64 identities (partition of unity, linear and affine precision) of the closed form.
#: A sum of O(F) terms of size O(1) accumulates a few hundred ulps at most; near the cage
#: individual terms grow like L/d (d = distance), so 1e-12 relative still leaves margin for
#: points down to 1e-6 of the cage size as measured.
IDENTITY_RTOL = 1e-12

#: Agreement of the closed form with the 3n^2 Gauss-Legendre reference quadrature at points
#: whose distance to the cage is at least 0.2 of the cage size: the n = 32 rule converges
#: there to better than 1e-9 (measured), far above round-off.
QUADRATURE_FAR_RTOL = 1e-8

#: The lanes kernel (kernels/lanes3d.py) against the one-point-at-a-time kernel, each stored
#: number relative to the sum of the magnitudes of the face terms it adds up (the scale of its
#: round-off: outside the cage and next to it those terms cancel): the two differ by the
#: polynomial arctangent (within 3 ulps) and by where selects replace branches and fused
#: multiply-adds fall. A face's terms come out of products with its hat gradients (1 / edge
#: length) that cancel, so a term carries more than its own ulps: measured up to 2e-13, and
#: the one-point kernel alone moved by as much between two processes (where the compiler's
#: vector loops take their scalar path depends on the arrays' addresses).
LANES_RTOL = 1e-12

#: Winding numbers of points down to 1e-6 of the cage size from it (tests/cages.py's near
#: points): the solid angle of a face the point nearly touches is ill-conditioned (its
#: determinant cancels, relative error eps / distance): measured up to 7.4e-12 off 1 over
#: 2,000 points in the dented cube and 1.2e-11 in the L prism, the same with the C
#: library's arctangent one point at a time.
WINDING_NEAR = 1e-10

#: The polynomial arctangent against the C library's, in units in the last place of the
#: result: measured 3 over 2 million pairs spread over 40 orders of magnitude.
ATAN2_ULPS = 4

#: Float32 evaluation (deformation default precision): sums of ~10V + 7F float32 products
#: of size O(1) lose about sqrt(B) * 6e-8; relative to the cage size 1e-5 is safe.
FLOAT32_EVAL = 1e-5

#: Float64 evaluation of deformations (similarity invariance, rest pose).
FLOAT64_EVAL = 1e-10

# --- 2D coordinates -----------------------------------------------------------------------

#: 2D closed form against the composite Gauss-Legendre reference (usd_somigliana.reference2d,
#: 24 nodes x 32 sub-intervals per edge) at points at least 0.02 of the polygon size from
#: it, relative to the largest field: the rule converges there to ~2e-15 (measured on the
#: square, L-shape and star), so 1e-12 leaves room for round-off and nothing for a wrong term.
QUADRATURE_2D_RTOL = 1e-12

#: 2D Somigliana at nu = 1e9 against its nu -> infinity limit T_i = phi_i I + w_i J: the
#: nu-dependent factors differ from their limits by 1/(2 (nu - 1)) = 5e-10, multiplying
#: stored fields of size up to ~10 (log-large next to a vertex at 1e-6 of the size).
NU_LIMIT_2D = 1e-8

# --- deformation --------------------------------------------------------------------------

#: 2D deformation at nu = 1e9 (through deform's private _evaluate) against the 2D Green
#: deformation it tends to: the gap is O(1/nu) times the cage motion, measured 3e-11 of the
#: polygon size for vertices moved by up to 15% of it; 1e-8 leaves margin for round-off in the
#: 1/(1 - 2 nu) traction factors, and the test checks the 1/nu rate separately.
DEFORM_NU_LIMIT_2D = 1e-8

#: A physical effect in a deformation test (bulge, Poisson ratio) must move a point by more
#: than this fraction of the cage size: 1e6 times float64 round-off, and a tenth of the
#: smallest effect measured in those tests (1.2e-3 of the size), so "visible" means visible.
VISIBLE_EFFECT = 1e-4

# --- USD bindings -------------------------------------------------------------------------

#: Unit round-off of float32: the coordinate arrays and rest points are stored as float32,
#: so a float64 value x comes back from a file within |x| 2^-24 (round to nearest).
FLOAT32_STORAGE = 2.0 ** -24

#: A farm chunk against one bake of the whole range, relative to max(1, |value|) (the
#: scenes are about the size of their cage): the chunk multiplies its frames in batches of
#: other shapes (and, on a worker, with other BLAS threads), so its float32 product sums in
#: another order. Both are within FLOAT32_EVAL of the exact product, so within twice that
#: of each other (measured: 5e-7). A wrong velocity at a chunk edge (one-sided instead of
#: central) is off by half a second difference, 0.1 or more in the test scenes.
CHUNK_ROUNDING = 2 * FLOAT32_EVAL

def difference_quotient(value_tol: float, step_seconds: float) -> float:
    """Tolerance of a difference quotient (a velocity) of two values, each within
    ``value_tol`` of its reference, taken over ``step_seconds``: the two errors add and the
    division by the step amplifies them, 2 value_tol / step. For velocities of float32
    bakes, ``value_tol`` is CHUNK_ROUNDING (two runs sum the float32 product in other
    orders, by batch shape and BLAS kernel): a quarter-frame step at 48 time codes per
    second (central difference over half a frame, 1/96 s) amplifies it 192 times."""
    return 2.0 * value_tol / step_seconds


def edge_measure(value_tol: float, shortest_edge: float) -> float:
    """Tolerance of a stretch measure (a ratio of edge lengths, or of areas: their products)
    of points each within ``value_tol`` of its reference: an edge's length moves by up to
    2 value_tol, so a length ratio by 2 value_tol / |e| relative and an area ratio by twice
    that, 4 value_tol / |e| for the shortest edge."""
    return 4.0 * value_tol / shortest_edge


#: Numbers of a golden .usda baseline (float32 values printed shortest-round-trip): a change
#: of the kernels' float64 round-off can move a stored float32 by an ulp (1.2e-7 relative);
#: 1e-6 allows a few ulps and nothing that a real change of the coordinates would give.
GOLDEN_RTOL = 1e-6

#: Absolute part of the same comparison, for values near zero in a scene of size ~1: one
#: float32 ulp of a number of size 1 is 1.2e-7.
GOLDEN_ATOL = 1e-6

# --- mean value coordinates and the reference quadrature ----------------------------------

#: Mean value coordinates (tests): partition of unity, linear and affine precision, and
#: agreement with the textbook formula evaluated in 40-digit arithmetic. Measured at most
#: 1.3e-15 over about 3000 points within 1e-14 to 1e-1 of the cage size from faces, edges,
#: vertices, extended face planes and extended edge lines of the test cages; 1e-13 leaves
#: 100x margin while the textbook float64 formula (errors up to 2e-5 there) would fail.
MVC_ROUNDOFF = 1e-13

#: The 3 n^2 reference quadrature (usd_somigliana.reference) at n = 32 and points at least
#: a quarter of an edge (0.14 of the cage diagonal) from the cage: partition of unity, linear
#: and affine precision of its Somigliana and Green coordinates, and the sphere-integral mean
#: value weights, measured at most 1.5e-14 (at nu = 0.49, where c = 2(1 + nu)/(1 - 2 nu) ~ 150
#: amplifies round-off); n = 16 leaves 1e-12 to 1e-10 there, so 1e-12 tells a converged rule
#: from one that is not.
REFERENCE_CONVERGED = 1e-12

#: Exactness of the reference rule on polynomials of degree <= 2n - 2 (n <= 8): a sum of
#: 3 n^2 positive terms, measured at most 4e-15 relative.
REFERENCE_RULE_EXACT = 1e-13

# --- USD evaluation -----------------------------------------------------------------------

#: Unit vectors (recomputed normals) stored as float32: each component is within half an ulp
#: of 1 (2^-24) of the float64 value; 2^-23 leaves room for the float64 computation's own
#: round-off.
UNIT_VECTOR_FLOAT32 = 2.0 ** -23

# --- independent check of the deformer (test_deform_independent.py) -----------------------

#: deform(..., dtype=float64) against the independent plain-numpy implementation of
#: docs/theory.md section 6 in tests/_section6.py, relative to the cage size: the same
#: formulas summed in a different order (one (N, B) x (B, 12) product about the cage centroid and a compiled 3x3
#: solve, against per-point einsums about the origin and numpy's solve). Measured at most
#: 4e-15 in 3D (3 cages x 5 deformed cages x 288 option combinations, points down to 1e-6 of
#: the size from the cage, nu up to 0.45 where 1/(1 - 2 nu) = 10 amplifies round-off), 3e-15
#: in 2D, and 6e-15 with rotation_blend="log" for faces 179.6 degrees from the global rotation;
#: 1e-10 leaves 10^4 margin while any wrong sign, constant or formula moves points by more than
#: VISIBLE_EFFECT (1e-4), as the test of the options' visible effects checks. (Not for
#: rotation_blend="cayley" within 0.01 degree of 180 degrees: there both codes lose ~1e-9 to
#: round-off amplified by the Cayley map, 1/cos^2(theta/2) ~ 1e8.)
DEFORM_INDEPENDENT = 1e-10
