"""Named numerical tolerances of the library, each with the reason for its value.

Every tolerance the package's code uses lives here, so that a change of precision is made in
one place and reviewed with its justification. The tolerances that only the tests use (the
accuracy the tests assert) live with them, in ``tests/tolerances.py``; docs/theory.md
section 11 lists both.
"""

# --- cages and query points (cage.py, coordinates.py) -------------------------------------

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

#: A cage face whose height (twice its area over its longest edge) is below this fraction of
#: the cage size is degenerate at float32 precision, the precision USD stores points in:
#: rounding moves a vertex by up to 6e-8 of its coordinates, so such a face's normal is known
#: to no better than about 6e-8 / 1e-5 rad (0.3 degrees) and its integrals are made of
#: round-off. ZERO_AREA (float64 round-off) can never catch it on float32 points. The USD
#: bind refuses such cages and ``check`` reports them (a face collapsed onto a line, of area
#: 7.5e-9 against a median of 0.28, passed every earlier check).
THIN_FACE = 1e-5

#: A cage quad or n-gon whose vertices stray from its best-fit plane by more than this
#: fraction of its diameter gets a note at bind: it is triangulated by a fan from its first
#: vertex, and the fan's fold then shapes the deformation noticeably (choosing the other
#: diagonal of a quad bent by 5% moves the surface by about 5% of the quad's size there).
NONPLANAR_FACE = 0.05

#: ``check`` warns (and ``check --strict`` fails) when a binding holds points bound outside
#: the cage farther than this fraction of the cage size from it: a hand-made cage that misses
#: a fingertip by 1% of its size is worth a look, while the anchors of points just outside or
#: on the cage (round-off, a touching vertex) are not. Points in an overlap always warn.
OUTSIDE_WARN = 0.01

# --- mean value coordinates (kernels/mean_value.py) -----------------------------------------------------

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
#: relative; above it the cancellation-free formulation of kernels/mean_value.py stays at round-off
#: (measured against 40-digit arithmetic down to 1e-14 of the size from such planes/lines).
MVC_SKIP_SOLID_ANGLE = 1e-15

# --- rotations (geometry/rotations.py, deformation/cage_motion.py) ---------------------------------------------

#: rotation_blend="cayley" refuses a face whose rotation relative to the global one has
#: 1 + tr(R) = 4 cos^2(theta/2) below this, i.e. within ~1e-6 rad of 180 degrees: there the
#: Cayley (Gibbs) vector tan(theta/2) k is ~1e6 and beyond it round-off decides its sign.
CAYLEY_SINGULAR = 1e-12

#: A deformed face whose edges from its first corner are closer to parallel than this sine
#: (|e1 x e2| below it times |e1| |e2|) has no reliable plane: its computed normal is off by
#: up to the rounding of the cross product over its length (1e-16 / 1e-8 = 1e-8 here), too far
#: for the polar rotation's closed form in the face's frames, so the face takes the SVD's
#: polar factor of its G instead (docs/theory.md section 6, step 2).
FLAT_FACE_SINE = 1e-8

#: The log map takes the sign of the rotation axis from the skew part (R - R^T)/2 = sin(theta) k
#: only when |sin(theta)| exceeds this; below it (within 1e-12 rad of 180 degrees, where the
#: skew part is round-off of size 1e-16) the axis sign is canonical, so that faces turned by
#: exactly 180 degrees agree instead of averaging +pi k and -pi k to zero.
LOG_MAP_PI = 1e-12

# --- binding validators (usd/validation.py) -----------------------------------------------

#: RestPoseValidator warns when a bound prim's (or its cage's) world points at bind time are
#: farther than this fraction of their size (bounding-box diagonal or largest coordinate,
#: whichever is larger) from the stored float32 rest points. Storage rounds by 2^-24 of a
#: coordinate and the world transform adds a few float64 ulps, so 1e-5 ignores round-off and
#: still catches an edit of 0.001% of the size (well below anything visible).
REST_POSE_EDITED = 1e-5

# --- USD evaluation and baking (usd/evaluate.py, usd/bake.py) -----------------------------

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
