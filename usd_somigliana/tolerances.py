"""Named numerical tolerances, each with the reason for its value.

Every tolerance used by the library or the tests lives here, so that a change of
precision is made in one place and reviewed with its justification.
"""

# --- library ---------------------------------------------------------------------------

#: Relative zero-area threshold for cage faces: a face whose area is below this fraction of
#: the squared bounding-box diagonal has no well-defined normal (its normal would be made of
#: round-off), so the cage is refused.
ZERO_AREA = 1e-14

#: A query point closer than this fraction of the cage's bounding-box diagonal to a cage face
#: counts as "on the cage" and is refused: the coordinates are singular on the cage. The
#: closed form stays exact far below the 1e-6 the API promises; 1e-10 leaves round-off room.
ON_CAGE = 1e-10

#: Winding-number acceptance: inside a closed outward cage the winding number is 1 and outside
#: it is 0, exactly in exact arithmetic. A point is inside when |w - 1| < INSIDE_WINDING.
#: Anything in between (0.25 < w < 0.75 etc.) means a point on the cage or a broken cage.
INSIDE_WINDING = 0.25

# --- tests -----------------------------------------------------------------------------

#: Float64 identities (partition of unity, linear and affine precision) of the closed form.
#: A sum of O(F) terms of size O(1) accumulates a few hundred ulps at most; near the cage
#: individual terms grow like L/d (d = distance), so 1e-12 relative still leaves margin for
#: points down to 1e-6 of the cage size as measured.
IDENTITY_RTOL = 1e-12

#: Agreement of the closed form with the 3n^2 Gauss-Legendre reference quadrature at points
#: whose distance to the cage is at least 0.2 of the cage size: the n = 32 rule converges
#: there to better than 1e-9 (measured), far above round-off.
QUADRATURE_FAR_RTOL = 1e-8

#: Float32 evaluation (deformation default precision): sums of ~10V + 7F float32 products
#: of size O(1) lose about sqrt(B) * 6e-8; relative to the cage size 1e-5 is safe.
FLOAT32_EVAL = 1e-5

#: Float64 evaluation of deformations (similarity invariance, rest pose).
FLOAT64_EVAL = 1e-10

# --- mean value coordinates (usd_somigliana/_mvc.py) ------------------------------------

#: A query point closer than this fraction of the cage size to a cage vertex gets that
#: vertex's indicator as its mean value coordinates. Closer than that, u = (p - x)/|p - x|
#: is made of round-off; the exact coordinates differ from the indicator by O(distance).
MVC_VERTEX = 1e-14

#: A point that sees a face under a solid angle within 2 * MVC_ON_CAGE of 2 pi (it is in the
#: face, inside it) gets the face's barycentric coordinates; one that sees an edge under an
#: angle within MVC_ON_CAGE of pi (it is on the edge) gets the linear interpolation along
#: the edge. Both angles are ~distance / size, so this is a distance of ~1e-14 of the face
#: size, where the limit values are exact to O(1e-14).
MVC_ON_CAGE = 1e-14

#: A face seen under a solid angle below this is skipped: the point is in the face's plane
#: outside it, or on the line of one of its edges, where the triple product of the formula
#: vanishes (0/0). The face's exact weights are O(solid angle), so skipping costs ~1e-15
#: relative; above it the cancellation-free formulation of _mvc.py stays at round-off
#: (measured against 40-digit arithmetic down to 1e-14 of the size from such planes/lines).
MVC_SKIP_SOLID_ANGLE = 1e-15

# --- 2D coordinates (usd_somigliana/coordinates2d.py) ----------------------------------

#: 2D closed form against the composite Gauss-Legendre reference (usd_somigliana.reference2d,
#: 24 nodes x 32 sub-intervals per edge) at points at least 0.02 of the polygon size from
#: it, relative to the largest field: the rule converges there to ~2e-15 (measured on the
#: square, L-shape and star), so 1e-12 leaves room for round-off and nothing for a wrong term.
QUADRATURE_2D_RTOL = 1e-12

#: 2D Somigliana at nu = 1e9 against its nu -> infinity limit T_i = phi_i I + w_i J: the
#: nu-dependent factors differ from their limits by 1/(2 (nu - 1)) = 5e-10, multiplying
#: stored fields of size up to ~10 (log-large next to a vertex at 1e-6 of the size).
NU_LIMIT_2D = 1e-8

# --- deformation (usd_somigliana/deform.py) ---------------------------------------------

#: rotation_blend="cayley" refuses a face whose rotation relative to the global one has
#: 1 + tr(R) = 4 cos^2(theta/2) below this, i.e. within ~1e-6 rad of 180 degrees: there the
#: Cayley (Gibbs) vector tan(theta/2) k is ~1e6 and beyond it round-off decides its sign.
CAYLEY_SINGULAR = 1e-12

#: The log map takes the sign of the rotation axis from the skew part (R - R^T)/2 = sin(theta) k
#: only when |sin(theta)| exceeds this; below it (within 1e-12 rad of 180 degrees, where the
#: skew part is round-off of size 1e-16) the axis sign is canonical, so that faces turned by
#: exactly 180 degrees agree instead of averaging +pi k and -pi k to zero.
LOG_MAP_PI = 1e-12

#: 2D deformation at nu = 1e9 (through deform's private _evaluate) against the 2D Green
#: deformation it tends to: the gap is O(1/nu) times the cage motion, measured 3e-11 of the
#: polygon size for vertices moved by up to 15% of it; 1e-8 leaves margin for round-off in the
#: 1/(1 - 2 nu) traction factors, and the test checks the 1/nu rate separately.
DEFORM_NU_LIMIT_2D = 1e-8

#: A physical effect in a deformation test (bulge, Poisson ratio) must move a point by more
#: than this fraction of the cage size: 1e6 times float64 round-off, and a tenth of the
#: smallest effect measured in those tests (1.2e-3 of the size), so "visible" means visible.
VISIBLE_EFFECT = 1e-4

# --- USD bindings (usd_somigliana/usd/binding.py) ----------------------------------------

#: Unit round-off of float32: the coordinate arrays and rest points are stored as float32,
#: so a float64 value x comes back from a file within |x| 2^-24 (round to nearest).
FLOAT32_STORAGE = 2.0 ** -24

#: Numbers of a golden .usda baseline (float32 values printed shortest-round-trip): a change
#: of the kernels' float64 round-off can move a stored float32 by an ulp (1.2e-7 relative);
#: 1e-6 allows a few ulps and nothing that a real change of the coordinates would give.
GOLDEN_RTOL = 1e-6

#: Absolute part of the same comparison, for values near zero in a scene of size ~1: one
#: float32 ulp of a number of size 1 is 1.2e-7.
GOLDEN_ATOL = 1e-6

# --- binding validators (usd_somigliana/usd/validation.py) -------------------------------

#: RestPoseValidator warns when a bound prim's (or its cage's) world points at bind time are
#: farther than this fraction of their size (bounding-box diagonal or largest coordinate,
#: whichever is larger) from the stored float32 rest points. Storage rounds by 2^-24 of a
#: coordinate and the world transform adds a few float64 ulps, so 1e-5 ignores round-off and
#: still catches an edit of 0.001% of the size (well below anything visible).
REST_POSE_EDITED = 1e-5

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

# --- USD evaluation (usd_somigliana/usd/evaluate.py) ------------------------------------

#: A world transform whose 3x3 part has |det| below this times the product of its row norms
#: is refused as singular (a zero scale, often used to hide a prim): mapping deformed points
#: back to local space would amplify round-off by about 1 / (this ratio), and by infinity at 0.
SINGULAR_TRANSFORM = 1e-12

#: Two face-vertices of one point belong to the same smooth group when the cosine of the angle
#: between their input faceVarying normals is at least this (1 degree). Exporters write the
#: same normal to every face-vertex of a smooth vertex (equal up to float32 round-off, 1e-7),
#: while hard edges split them by the dihedral angle, far above 1 degree in practice; so the
#: recomputed normals keep the input's hard edges.
FACE_VARYING_SMOOTH_COS = 0.9998476951563913

#: Unit vectors (recomputed normals) stored as float32: each component is within half an ulp
#: of 1 (2^-24) of the float64 value; 2^-23 leaves room for the float64 computation's own
#: round-off.
UNIT_VECTOR_FLOAT32 = 2.0 ** -23

# --- independent check of the deformer (tests/test_deform_independent.py) ----------------

#: deform(..., dtype=float64) against the independent plain-numpy implementation of docs/theory.md
#: section 6 in tests/_section6.py, relative to the cage size: the same formulas summed in a
#: different order (one (N, B) x (B, 12) product about the cage centroid and a compiled 3x3
#: solve, against per-point einsums about the origin and numpy's solve). Measured at most
#: 4e-15 in 3D (3 cages x 5 deformed cages x 288 option combinations, points down to 1e-6 of
#: the size from the cage, nu up to 0.45 where 1/(1 - 2 nu) = 10 amplifies round-off), 3e-15
#: in 2D, and 6e-15 with rotation_blend="log" for faces 179.6 degrees from the global rotation;
#: 1e-10 leaves 10^4 margin while any wrong sign, constant or formula moves points by more than
#: VISIBLE_EFFECT (1e-4), as the test of the options' visible effects checks. (Not for
#: rotation_blend="cayley" within 0.01 degree of 180 degrees: there both codes lose ~1e-9 to
#: round-off amplified by the Cayley map, 1/cos^2(theta/2) ~ 1e8.)
DEFORM_INDEPENDENT = 1e-10
