"""Per-frame cage deformation: the validated public entry point for every binding kind.

:func:`deform` checks a binding, the deformed cage (one frame or a batch) and the evaluation
parameters (:mod:`usd_somigliana.parameters`), then evaluates the binding's kind
(:mod:`usd_somigliana.kinds`): the Somigliana deformation analyses each frame of the cage
(:mod:`usd_somigliana.deformation.cage_motion`) and evaluates the points with one matrix product per batch
of frames (:mod:`usd_somigliana.deformation.evaluation`); Green and mean value bindings are linear in
the cage.
"""

from __future__ import annotations

import numpy as np

from .binding.extension import face_gradients
from .deformation.evaluation import PRODUCT_BYTES
from .kinds import kind_of
from .parameters import DEFORM_PARAMETERS
from .util.checks import ParameterError, check_dtype

__all__ = ["deform"]


def deform(binding, deformed_cage_points, *, poisson_ratio: float = 0.0, bulge: float = 0.0,
           blend: float = 1.0, bulge_type: str = "solid_angle", force_balance: bool = True,
           face_rotation: str = "polar", rotation_blend: str = "log",
           dtype=None) -> np.ndarray:
    """Deform bound points with a deformed cage (one frame or a batch of frames).

    Parameters
    ----------
    binding : SomiglianaBinding, GreenBinding, MeanValueBinding or CompressedBinding
        The coordinates of the points (3D or 2D, dispatched on ``binding.dim``); a
        compressed binding (``tolerance=`` of the coordinate functions) deforms within its
        tolerance of the dense one, with the same options.
    deformed_cage_points : (V, d) or (frames, V, d) float array
        The deformed cage vertices, in the order of the bound cage; finite.
    poisson_ratio : float in (-1, 0.5), default 0.0
        The Poisson ratio nu; 0.5 itself (incompressible) is singular and refused. It is an
        evaluation-time parameter: no rebind is needed. In the global variant values near
        0.5 preserve volume better under stretching. In the local variant nu multiplies the
        differences between the faces' tangent stretches (by 2(1 + nu)/(1 - 2 nu)), so on a
        bent limb a higher nu adds volume and shows the cage faces (measured on the demo
        limb at a 75 degree bend: volume -2% at nu = 0, +9% at 0.3, +56% at 0.45): hence the
        default 0 with the default blend 1.
    bulge : float >= 0, default 0.0
        The bulge factor gamma of the paper: the normal stretch is
        eta = lambda exp(gamma beta). 0 disables bulging. (The authors' code takes sigma with
        gamma = sigma^2.)
    blend : float in [0, 1], default 1.0
        0 is the global variant (one similarity for the whole cage, exactly similarity
        invariant, no solve), 1 the fully local (corotational) one; in between, the face
        rotations and tangent stretches are blended between the global and the local ones.
    bulge_type : {"solid_angle", "swept_volume"}, default "solid_angle"
        "solid_angle" (the paper): beta is the change of the solid angle of the face's vertex
        normals over 4 pi (in 2D, the change of the signed angle between the edge's endpoint
        normals over 2 pi). "swept_volume" (the authors' code's default): beta is the signed
        volume (area in 2D) swept between the face and the same face on the similarity-fitted
        cage, over the rest cage volume (area).
    force_balance : bool, default True
        Project the traction magnitudes to the closest (rest-area weighted) set with zero net
        force, sum_k A0_k s_k R_k n0_k = 0.
    face_rotation : {"polar", "first_edge"}, default "polar"
        "polar": the rotation of the polar decomposition of the face's deformation gradient,
        which does not depend on the vertex order of the face. "first_edge": the frame
        [first edge, n x first edge, n] of the authors' code, with its tangent-stretch
        formula (for reference parity). In 2D both are the rotation of the edge.
    rotation_blend : {"log", "cayley"}, default "log"
        "log": blend and average rotations as rotation vectors (exact at any angle, including
        180 degrees). "cayley": the Cayley map of the authors' code, singular at 180 degrees:
        a face turned by 180 degrees relative to the global rotation raises ValueError.
        ``face_rotation="first_edge", rotation_blend="cayley"`` reproduces the published code.
    dtype : {numpy.float32, numpy.float64}, optional
        Precision of the (N, B) x (B, 12) product; by default the binding's own storage
        precision (numpy's convention: a float64 binding is evaluated in float64, a float32
        binding, as USD stores them, in float32); the solves are always float64. float64
        doubles the memory traffic, which is the per-frame cost (``benchmarks/bench_deform.py``
        prints both), and is exact to float64
        round-off; float32 results agree with float64 to about 1e-5 times the cage size at
        nu = 0.3 (``FLOAT32_EVAL`` of tests/tolerances.py; the error grows like
        1/(1 - 2 nu): the traction terms cancel more as nu -> 0.5). A precision other than the binding's makes one
        converted copy of the binding on the first call, kept with it for later calls.

    Returns
    -------
    (N, d) or (frames, N, d) float64 array
        The deformed points; (frames, N, d) when ``deformed_cage_points`` is 3-dimensional.

    Raises
    ------
    ValueError
        If ``binding`` is not a binding; ``deformed_cage_points`` is not (V, d) or
        (frames, V, d) for the bound cage, or not finite; ``poisson_ratio`` is not in
        (-1, 0.5) (NaN included); ``bulge`` is not finite and >= 0; ``blend`` is not in
        [0, 1]; ``bulge_type``, ``face_rotation`` or ``rotation_blend`` is not one of its
        choices; ``force_balance`` is not a bool; ``dtype`` is not float32 or float64; or
        ``rotation_blend="cayley"`` meets a face rotated by 180 degrees.

    Notes
    -----
    Somigliana bindings follow Chen, de Goes and Desbrun, "Somigliana Coordinates: an
    Elasticity-Derived Approach for Cage Deformation", SIGGRAPH 2023 (docs/theory.md
    section 6):

    - global (blend = 0): x~ = R_g [sum_i T_i R_g^T v~_i + sum_k K_k s_k n0_k];
    - local: x~ = (sum_i R_i T_i R_i^T)^-1 [sum_i R_i T_i R_i^T v~_i + sum_k R_k K_k s_k n0_k],

    with R_g, s_g the Umeyama similarity fit of the cage (rest means computed per call),
    R_k = R_g exp(blend log(R_g^T r_k)), R_i the rest-area weighted Lie-algebra average of the
    face rotations around vertex i, lambda_k = blend lambda_loc + (1 - blend) s_g with
    lambda_loc = (sigma_1 + sigma_2)/2 of the face's tangent deformation gradient,
    eta_k = lambda_k exp(gamma beta_k) and s_k = 2 [(1 - nu) eta_k + (d - 1) nu lambda_k] /
    (1 - 2 nu). Both formulas are evaluated relative to the deformed cage centroid c
    (x~ = c + ..., with v~_i - c in place of v~_i), which is the same map because
    sum_i T_i = I inside the cage, and which keeps float32 errors proportional to the cage
    size rather than to its distance from the origin. At rest the points come back, and a
    similarity of the cage moves them by the same similarity.

    How nu acts: the displacement part sum_i T_i v~_i tends to a divergence-free (Stokes)
    field as nu -> 0.5, so in the global variant a larger nu makes non-similar cage motions
    change the enclosed volume less. In the local variant the per-face stretches lambda_k
    enter the tractions with the factor 1/(1 - 2 nu): where the cage stretches non-uniformly
    (bends, squeezes) that factor amplifies the differences between faces as nu -> 0.5, and
    results at nu >= 0.4 can be far from volume preserving. That is the method's behaviour
    (the reference options show it too), not a numerical failure; prefer small blend values
    with large nu.

    Frames are evaluated in batches, one product per batch, with at most ``PRODUCT_BYTES``
    (64 MB) of product result per batch: 34 frames of a 39,000-point binding in float32.

    The 3D solid angle uses |det| of the three vertex normals, as the authors' code does, so a
    saddle or concave patch counts like a convex one; in 2D the angle between the endpoint
    normals is signed.

    Green bindings deform as x~ = sum_i phi_i v~_i + sum_t psi_t s_t n~_t (Lipman, Levin and
    Cohen-Or 2008), n~_t the deformed unit normals and s_t the face stretch: in 3D
    s = sqrt(|u~|^2 |v|^2 - 2 (u~.v~)(u.v) + |v~|^2 |u|^2) / (sqrt(8) A) with u, v the rest and
    u~, v~ the deformed edge vectors of the face and A its rest area; in 2D s = |e~| / |e|.
    Mean value bindings deform linearly, x~ = sum_i w_i v~_i. For both, ``poisson_ratio``,
    ``bulge``, ``blend``, ``bulge_type``, ``force_balance``, ``face_rotation`` and
    ``rotation_blend`` are validated, then ignored (they have no meaning there); ``dtype``
    applies.

    Examples
    --------
    >>> import numpy as np
    >>> from usd_somigliana import deform, somigliana_coordinates
    >>> v = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    >>> f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
    ...               [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    >>> b = somigliana_coordinates(v, f, [[0.5, 0.5, 0.5], [0.2, 0.3, 0.4]])
    >>> bool(np.allclose(deform(b, v), b.points))
    True
    >>> moved = deform(b, 2.0 * v + [1.0, 0.0, 0.0], poisson_ratio=0.45, bulge=0.5)
    >>> bool(np.allclose(moved, 2.0 * b.points + [1.0, 0.0, 0.0], atol=1e-4))
    True
    """
    entry = kind_of(binding)
    if binding.dim not in (2, 3):
        raise ParameterError("binding", f"must be 2D or 3D; got points of dimension "
                                        f"{binding.dim}")
    frames, single = _check_cage_frames(deformed_cage_points, binding)
    given = {"poisson_ratio": poisson_ratio, "bulge": bulge, "blend": blend,
             "bulge_type": bulge_type, "force_balance": force_balance,
             "face_rotation": face_rotation, "rotation_blend": rotation_blend}
    values = {p.name: p.check(given[p.name]) for p in DEFORM_PARAMETERS}
    dt = binding.dtype if dtype is None else check_dtype(dtype)
    out = _evaluate_kind(entry, binding, frames, values, dt, PRODUCT_BYTES)
    return out[0] if single else out


def _check_cage_frames(points, binding) -> tuple[np.ndarray, bool]:
    """(V, d) or (frames, V, d) finite numbers -> ((frames, V, d) float64, single)."""
    V, d = binding.cage.n_vertices, binding.dim
    arr = np.asarray(points)
    name = "deformed_cage_points"
    if arr.ndim not in (2, 3) or arr.shape[-2:] != (V, d):
        raise ParameterError(name, f"must be ({V}, {d}) or (frames, {V}, {d}) floats for the "
                                   f"bound cage; got shape {arr.shape}")
    if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise ParameterError(name, f"must be floats; got dtype {arr.dtype}")
    single = arr.ndim == 2
    arr = np.ascontiguousarray(arr[None] if single else arr, dtype=np.float64)
    bad = ~np.isfinite(arr).all(axis=-1)
    if bad.any():
        fr, vi = np.argwhere(bad)[0]
        where = f"vertex {vi}" if single else f"frame {fr}, vertex {vi}"
        raise ParameterError(name, f"must be finite; {int(bad.sum())} vertices are not "
                                   f"(first: {where})")
    return arr, single


def _evaluate_kind(entry, binding, frames, values: dict, dtype: np.dtype,
                   product_bytes: int) -> np.ndarray:
    used = {name: values[name] for name in entry.parameters}
    out = entry.evaluate(binding, frames, dtype=np.dtype(dtype), product_bytes=product_bytes,
                         **used)
    extension = getattr(binding, "extension", None)
    if extension is not None:
        # x~ = f(anchor) + G_k (x - anchor): the anchors' rows gave f(anchor)

        G = face_gradients(binding.cage, frames, extension.face)
        out[:, extension.index] += np.einsum("fkab,kb->fka", G, extension.offset)
    return out


def _evaluate(binding, frames: np.ndarray, *, poisson_ratio: float = 0.0, bulge: float = 0.0,
              blend: float = 1.0, bulge_type: str = "solid_angle", force_balance: bool = True,
              face_rotation: str = "polar", rotation_blend: str = "log", dtype=np.float32,
              product_bytes: int = PRODUCT_BYTES) -> np.ndarray:
    """Deform with validated inputs; ``frames`` is (frames, V, d) float64.

    Skips every check of :func:`deform`, so that tests can probe limits the public API
    refuses (e.g. poisson_ratio -> infinity in 2D). Returns (frames, N, d) float64.
    """
    values = {"poisson_ratio": poisson_ratio, "bulge": bulge, "blend": blend,
              "bulge_type": bulge_type, "force_balance": force_balance,
              "face_rotation": face_rotation, "rotation_blend": rotation_blend}
    return _evaluate_kind(kind_of(binding), binding, frames, values, dtype, product_bytes)
