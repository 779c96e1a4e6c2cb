"""Per-frame cage deformation: Somigliana (corotational), Green and mean value bindings.

This module owns everything that happens once per frame, given a binding and the deformed
cage (SCIENCE.md section 6): the global similarity fit, the face and vertex rotations and
their blending in the Lie algebra, the tangent and normal stretches (bulge), the tractions
and their force balance, and the evaluation of the deformed points.

The evaluation is one matrix product per batch of frames. Every sum of section 6 is linear
in the stored, Poisson-ratio-independent binding numbers (the layout of
:mod:`usd_somigliana.coordinates`), with coefficients that depend only on the frame. So a
frame is a (B, 12) coefficient matrix (B = 10 V + 7 F in 3D, 5 V + 4 F in 2D; 9 entries of
the 3x3 system matrix sum_i R_i T_i R_i^T and 3 of the right-hand side), a batch of frames is
(B, 12 frames), the binding rows (N, B) multiply it in one product, and N batched 3x3 solves
finish the frame. The global variant (blend = 0) needs no solve and only 3 columns per frame.
Per-frame work outside the product is O(V + F) and vectorized over faces, vertices and
frames; nothing loops over points or cage elements in Python.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import tolerances as tol
from .coordinates import (
    GreenBinding,
    MeanValueBinding,
    SomiglianaBinding,
    check_blend,
    check_bulge,
    check_poisson_ratio,
)

__all__ = ["deform"]

BULGE_TYPES = ("solid_angle", "swept_volume")
FACE_ROTATIONS = ("polar", "first_edge")
ROTATION_BLENDS = ("log", "cayley")

#: Upper bound on the size of one product's result (N x columns x itemsize): frames are
#: batched into products of at most this many bytes (at least one frame per product). 64 MB
#: holds ~34 frames of the paper's scene (39k points) in float32, where the product is already
#: compute bound (wider batches gain less than 5% per frame, measured).
PRODUCT_BYTES = 64 * 2 ** 20


# ----------------------------------------------------------------------------------------
# public entry point
# ----------------------------------------------------------------------------------------

def deform(binding, deformed_cage_points, *, poisson_ratio: float = 0.0, bulge: float = 0.0,
           blend: float = 1.0, bulge_type: str = "solid_angle", force_balance: bool = True,
           face_rotation: str = "polar", rotation_blend: str = "log",
           dtype=np.float32) -> np.ndarray:
    """Deform bound points with a deformed cage (one frame or a batch of frames).

    Parameters
    ----------
    binding : SomiglianaBinding, GreenBinding or MeanValueBinding
        The coordinates of the points (3D or 2D, dispatched on ``binding.dim``).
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
    dtype : {numpy.float32, numpy.float64}, default numpy.float32
        Precision of the (N, B) x (B, 12) product. float32 halves the memory traffic (the per
        frame cost) and matches USD's float32 points; the solves are always float64. float32
        results agree with float64 to about ``tolerances.FLOAT32_EVAL`` times the cage size at
        nu = 0.3 (the error grows like 1/(1 - 2 nu): the traction terms cancel more as
        nu -> 0.5). The first float32 call on a binding caches an (N, B) float32 copy.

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
    Elasticity-Derived Approach for Cage Deformation", SIGGRAPH 2023 (SCIENCE.md section 6):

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
    >>> bool(np.allclose(deform(b, v, dtype=np.float64), b.points))
    True
    >>> moved = deform(b, 2.0 * v + [1.0, 0.0, 0.0], poisson_ratio=0.45, bulge=0.5)
    >>> bool(np.allclose(moved, 2.0 * b.points + [1.0, 0.0, 0.0], atol=1e-4))
    True
    """
    _check_binding(binding)
    frames, single = _check_cage_frames(deformed_cage_points, binding)
    nu = check_poisson_ratio(poisson_ratio)
    gamma = check_bulge(bulge)
    alpha = check_blend(blend)
    _check_choice(bulge_type, "bulge_type", BULGE_TYPES)
    _check_choice(face_rotation, "face_rotation", FACE_ROTATIONS)
    _check_choice(rotation_blend, "rotation_blend", ROTATION_BLENDS)
    if not isinstance(force_balance, (bool, np.bool_)):
        raise ValueError(  # noqa: TRY004 (every input failure is a ValueError)
            f"force_balance must be a bool; got {force_balance!r}")
    dt = _check_dtype(dtype)
    out = _evaluate(binding, frames, poisson_ratio=nu, bulge=gamma, blend=alpha,
                    bulge_type=bulge_type, force_balance=bool(force_balance),
                    face_rotation=face_rotation, rotation_blend=rotation_blend, dtype=dt)
    return out[0] if single else out


# ----------------------------------------------------------------------------------------
# validation
# ----------------------------------------------------------------------------------------

def _check_binding(binding) -> None:
    if not isinstance(binding, (SomiglianaBinding, GreenBinding, MeanValueBinding)):
        # ValueError, not TypeError: every input failure of deform is a ValueError (API rule)
        raise ValueError(  # noqa: TRY004
            "binding must be a SomiglianaBinding, GreenBinding or MeanValueBinding; "
            f"got {type(binding).__name__}")
    if binding.dim not in (2, 3):
        raise ValueError(f"binding must be 2D or 3D; got points of dimension {binding.dim}")


def _check_cage_frames(points, binding) -> tuple[np.ndarray, bool]:
    """(V, d) or (frames, V, d) finite numbers -> ((frames, V, d) float64, single)."""
    V, d = binding.cage.n_vertices, binding.dim
    arr = np.asarray(points)
    if arr.ndim not in (2, 3) or arr.shape[-2:] != (V, d):
        raise ValueError(f"deformed_cage_points must be ({V}, {d}) or (frames, {V}, {d}) "
                         f"floats for the bound cage; got shape {arr.shape}")
    if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise ValueError(f"deformed_cage_points must be floats; got dtype {arr.dtype}")
    single = arr.ndim == 2
    arr = np.ascontiguousarray(arr[None] if single else arr, dtype=np.float64)
    bad = ~np.isfinite(arr).all(axis=-1)
    if bad.any():
        fr, vi = np.argwhere(bad)[0]
        where = f"vertex {vi}" if single else f"frame {fr}, vertex {vi}"
        raise ValueError(f"deformed_cage_points must be finite; {int(bad.sum())} vertices are "
                         f"not (first: {where})")
    return arr, single


def _check_choice(value, name: str, choices: tuple[str, ...]) -> None:
    if not isinstance(value, str) or value not in choices:
        raise ValueError(f"{name} must be one of {', '.join(map(repr, choices))}; "
                         f"got {value!r}")


def _check_dtype(dtype) -> np.dtype:
    try:
        dt = np.dtype(dtype)
    except TypeError:
        raise ValueError(f"dtype must be numpy.float32 or numpy.float64; got {dtype!r}") from None
    if dt not in (np.dtype(np.float32), np.dtype(np.float64)):
        raise ValueError(f"dtype must be numpy.float32 or numpy.float64; got {dtype!r}")
    return dt


# ----------------------------------------------------------------------------------------
# evaluation (no validation: the private entry point used by deform and by tests)
# ----------------------------------------------------------------------------------------

def _evaluate(binding, frames: np.ndarray, *, poisson_ratio: float = 0.0, bulge: float = 0.0,
              blend: float = 1.0, bulge_type: str = "solid_angle", force_balance: bool = True,
              face_rotation: str = "polar", rotation_blend: str = "log", dtype=np.float32,
              product_bytes: int = PRODUCT_BYTES) -> np.ndarray:
    """Deform with validated inputs; ``frames`` is (frames, V, d) float64.

    Skips every check of :func:`deform`, so that tests can probe limits the public API
    refuses (e.g. poisson_ratio -> infinity in 2D). Returns (frames, N, d) float64.
    """
    from . import _deform_kernels as dk

    dtype = np.dtype(dtype)
    n_frames = frames.shape[0]
    out = np.empty((n_frames, binding.n_points, binding.dim))
    if n_frames == 0 or binding.n_points == 0:
        return out
    if isinstance(binding, SomiglianaBinding):
        local = blend > 0.0
        d = binding.dim
        ncol = d * d + d if local else d
        data = binding.stacked(dtype)
        # per frame: the product's columns, and ~32 doubles per binding column of scratch
        # for the coefficient matrix (R_i G_j R_i^T for every vertex field)
        step = _frames_per_product(binding.n_points * ncol * dtype.itemsize,
                                   32 * 8 * data.shape[1], product_bytes)
        for a in range(0, n_frames, step):
            b = min(n_frames, a + step)
            fq = frame_quantities(binding.cage, frames[a:b], poisson_ratio=poisson_ratio,
                                  bulge=bulge, blend=blend, bulge_type=bulge_type,
                                  force_balance=force_balance, face_rotation=face_rotation,
                                  rotation_blend=rotation_blend)
            C = coefficient_matrix(binding.cage, frames[a:b], fq, poisson_ratio)
            P = data @ C.astype(dtype)                    # the one product of this batch
            if not local:
                dk.rotate_frames(P, np.ascontiguousarray(fq.Rg), fq.center, out[a:b])
            elif d == 3:
                dk.solve_frames_3d(P, fq.center, out[a:b])
            else:
                dk.solve_frames_2d(P, fq.center, out[a:b])
        return out
    if isinstance(binding, GreenBinding):
        return _evaluate_green(binding, frames, dtype, product_bytes)
    return _evaluate_mean_value(binding, frames, dtype, product_bytes)


def _frames_per_product(result_bytes: int, scratch_bytes: int, product_bytes: int) -> int:
    """Frames per product so that neither its result nor the per-frame scratch of the batch
    exceeds ``product_bytes`` (at least one frame)."""
    return max(1, int(product_bytes) // max(1, result_bytes, scratch_bytes))


def _weights(binding, name: str, dtype: np.dtype) -> np.ndarray:
    """``binding.<name>`` in ``dtype`` (a copy kept with the binding when it differs)."""
    return binding.as_dtype(name, dtype)


def _evaluate_green(binding: GreenBinding, frames: np.ndarray, dtype: np.dtype,
                    product_bytes: int) -> np.ndarray:
    center = frames.mean(axis=1)
    normals, stretch = _green_face_terms(binding.cage, frames)
    cv = frames - center[:, None, :]                       # (f, V, d)
    cf = stretch[..., None] * normals                      # (f, F, d)
    phi = _weights(binding, "vertex_weights", dtype)
    psi = _weights(binding, "face_weights", dtype)
    return _linear_products([phi, psi], [cv, cf], center, dtype, product_bytes)


def _evaluate_mean_value(binding: MeanValueBinding, frames: np.ndarray, dtype: np.dtype,
                         product_bytes: int) -> np.ndarray:
    center = frames.mean(axis=1)
    w = _weights(binding, "vertex_weights", dtype)
    return _linear_products([w], [frames - center[:, None, :]], center, dtype, product_bytes)


def _linear_products(weights, coefs, center, dtype, product_bytes) -> np.ndarray:
    """center + sum_j weights[j] @ coefs[j], batched over frames: (frames, N, d)."""
    from . import _deform_kernels as dk

    n_frames, d = center.shape
    n = weights[0].shape[0]
    out = np.empty((n_frames, n, d))
    rows = sum(c.shape[1] for c in coefs)
    step = _frames_per_product(n * d * dtype.itemsize, 4 * 8 * rows * d, product_bytes)
    eye = np.broadcast_to(np.eye(d), (n_frames, d, d))
    for a in range(0, n_frames, step):
        b = min(n_frames, a + step)
        acc = None
        for w, c in zip(weights, coefs):
            cols = np.ascontiguousarray(c[a:b].transpose(1, 0, 2).reshape(c.shape[1], -1),
                                        dtype=dtype)
            if acc is None:
                acc = w @ cols
            else:
                acc += w @ cols
        dk.rotate_frames(acc, np.ascontiguousarray(eye[a:b]), center[a:b], out[a:b])
    return out


def _green_face_terms(cage, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Deformed unit face normals (f, F, d) and the Lipman et al. stretch factors (f, F)."""
    faces = cage.faces
    rest = cage.points
    if frames.shape[-1] == 3:
        u = frames[:, faces[:, 1]] - frames[:, faces[:, 0]]
        v = frames[:, faces[:, 2]] - frames[:, faces[:, 0]]
        U = rest[faces[:, 1]] - rest[faces[:, 0]]
        W = rest[faces[:, 2]] - rest[faces[:, 0]]
        cr = np.cross(u, v)
        normals = _unit(cr)
        num = (_dot(u, u) * _dot(W, W) - 2.0 * _dot(u, v) * _dot(U, W)
               + _dot(v, v) * _dot(U, U))
        stretch = np.sqrt(np.maximum(num, 0.0)) / (np.sqrt(8.0) * cage.areas)
    else:
        e = frames[:, faces[:, 1]] - frames[:, faces[:, 0]]
        length = np.linalg.norm(e, axis=-1)
        normals = _unit(np.stack([e[..., 1], -e[..., 0]], axis=-1))
        stretch = length / cage.lengths
    return normals, stretch


# ----------------------------------------------------------------------------------------
# per-frame quantities
# ----------------------------------------------------------------------------------------

@dataclass
class FrameQuantities:
    """The cage quantities of a batch of frames (SCIENCE.md section 6, steps 1-7).

    Attributes
    ----------
    center : (f, d) float64 array
        Deformed cage centroid (the evaluation origin).
    Rg : (f, d, d) float64 array
        Global rotation of the similarity fit.
    sg : (f,) float64 array
        Global scale of the similarity fit.
    tg : (f, d) float64 array
        Global translation: the fitted cage is ``sg Rg v + tg``.
    Rf : (f, F, d, d) float64 array
        Blended face rotations R_k.
    Rv : (f, V, d, d) float64 array
        Vertex rotations R_i.
    stretch : (f, F) float64 array
        Tangent stretch lambda_k.
    beta : (f, F) float64 array
        Bulge measure beta_k (0 when bulge is 0).
    eta : (f, F) float64 array
        Normal stretch eta_k = lambda_k exp(gamma beta_k).
    traction : (f, F) float64 array
        Traction magnitudes s_k, after the force balance when it is on.
    local : bool
        False for the global variant (blend = 0).
    """

    center: np.ndarray
    Rg: np.ndarray
    sg: np.ndarray
    tg: np.ndarray
    Rf: np.ndarray
    Rv: np.ndarray
    stretch: np.ndarray
    beta: np.ndarray
    eta: np.ndarray
    traction: np.ndarray
    local: bool


def frame_quantities(cage, frames: np.ndarray, *, poisson_ratio: float, bulge: float,
                     blend: float, bulge_type: str = "solid_angle", force_balance: bool = True,
                     face_rotation: str = "polar", rotation_blend: str = "log"
                     ) -> FrameQuantities:
    """Rotations, stretches and tractions of deformed cages (no input validation).

    Parameters
    ----------
    cage : Cage or Polygon
        The validated rest cage.
    frames : (f, V, d) float64 array
        Deformed cage vertices per frame.
    poisson_ratio, bulge, blend, bulge_type, force_balance, face_rotation, rotation_blend
        As in :func:`deform` (not validated here).

    Returns
    -------
    FrameQuantities
    """
    dim = frames.shape[-1]
    nu = float(poisson_ratio)
    local = blend > 0.0
    center, Rg, sg, tg = umeyama(cage.points, frames)
    faces = cage.faces
    nf = faces.shape[0]
    n_frames = frames.shape[0]
    rest_measure = cage.areas if dim == 3 else cage.lengths
    if not local:                                         # every rotation is R_g, lambda s_g
        Rf = np.broadcast_to(Rg[:, None], (n_frames, nf, dim, dim))
        Rv = np.broadcast_to(Rg[:, None], (n_frames, cage.n_vertices, dim, dim))
        lam = np.repeat(sg[:, None], nf, axis=1)
    elif dim == 3:
        Rf, Rv, lam = _rotations_3d(cage, frames, Rg, sg, blend, face_rotation, rotation_blend)
    else:
        Rf, Rv, lam = _rotations_2d(cage, frames, Rg, sg, blend, rotation_blend)
    if bulge > 0.0:
        if bulge_type == "swept_volume":
            beta = _swept(cage, frames, Rg, sg, tg)
        elif dim == 3:
            beta = _solid_angle_change(cage, frames)
        else:
            beta = _normal_angle_change(cage, frames)
        eta = lam * np.exp(bulge * beta)
    else:
        beta = np.zeros((n_frames, nf))
        eta = lam.copy()
    s = 2.0 * ((1.0 - nu) * eta + (dim - 1) * nu * lam) / (1.0 - 2.0 * nu)
    if force_balance:
        s = _balance(s, rest_measure, np.einsum("fkab,kb->fka", Rf, cage.normals))
    return FrameQuantities(center=center, Rg=Rg, sg=sg, tg=tg, Rf=Rf, Rv=Rv, stretch=lam,
                           beta=beta, eta=eta, traction=s, local=local)


def umeyama(rest: np.ndarray, frames: np.ndarray):
    """Closest similarity (Umeyama 1991) from the rest cage to each deformed cage.

    Parameters
    ----------
    rest : (V, d) float array
    frames : (f, V, d) float array

    Returns
    -------
    center : (f, d) deformed centroids
    R : (f, d, d) rotations (det +1)
    s : (f,) scales
    t : (f, d) translations, so that ``s R rest + t`` is the fitted cage.

    Notes
    -----
    The rest means are computed here, on every call, from ``rest``.
    """
    mu0 = rest.mean(axis=0)
    mu = frames.mean(axis=1)
    a = rest - mu0
    b = frames - mu[:, None, :]
    cov = np.einsum("fvi,vj->fij", b, a) / rest.shape[0]
    U, S, Wt = np.linalg.svd(cov)
    sign = np.sign(np.linalg.det(U) * np.linalg.det(Wt))
    sign[sign == 0] = 1.0
    D = np.ones(S.shape)
    D[:, -1] = sign
    R = (U * D[:, None, :]) @ Wt
    var0 = np.einsum("vi,vi->", a, a) / rest.shape[0]
    s = (S * D).sum(axis=1) / var0
    t = mu - s[:, None] * (R @ mu0)
    return mu, R, s, t


def _rotations_3d(cage, frames, Rg, sg, blend, face_rotation, rotation_blend):
    """Face rotations R_k, vertex rotations R_i and tangent stretches lambda_k (3D)."""
    V = cage.n_vertices
    faces, rest, n0 = cage.faces, cage.points, cage.normals
    E1 = rest[faces[:, 1]] - rest[faces[:, 0]]
    E2 = rest[faces[:, 2]] - rest[faces[:, 0]]
    e1 = frames[:, faces[:, 1]] - frames[:, faces[:, 0]]
    e2 = frames[:, faces[:, 2]] - frames[:, faces[:, 0]]
    cr = np.cross(e1, e2)
    dbl = np.linalg.norm(cr, axis=-1)
    # A face collapsed to zero area has no normal: keep the globally rotated rest normal.
    fallback = np.einsum("fab,kb->fka", Rg, n0)
    n = np.where(dbl[..., None] > 0.0, cr / np.where(dbl > 0.0, dbl, 1.0)[..., None], fallback)
    ratio = dbl / (2.0 * cage.areas)                       # A / A0
    if face_rotation == "polar":
        rest_inv = cage.derived("rest_frame_inverse",
                                lambda: np.linalg.inv(np.stack([E1, E2, n0], axis=-1)))
        G = np.stack([e1, e2, n], axis=-1) @ rest_inv
        r = polar_rotation(G)
        # G maps the rest tangent plane onto the deformed one and n0 to n, so its singular
        # values are sigma1, sigma2 and 1: |tF|^2 = |G|^2 - 1 and det tF = A / A0.
        tf2 = np.einsum("fkab,fkab->fk", G, G) - 1.0
        lam_loc = 0.5 * np.sqrt(np.maximum(tf2 + 2.0 * ratio, 0.0))
    else:
        F0 = _edge_frames(E1, n0)
        Fd = _edge_frames(e1, n)
        r = Fd @ np.swapaxes(F0, -1, -2)
    rel = np.swapaxes(Rg, -1, -2)[:, None] @ r
    W = cage.derived("vertex_face_weights",
                     lambda: _vertex_face_weights(cage.faces, cage.areas, V))
    if rotation_blend == "log":
        a = blend * log_rotation(rel)
        Rf = Rg[:, None] @ exp_rotation(a)
        Rv = Rg[:, None] @ exp_rotation(_vertex_average(W, a))
    else:
        q = blend * gibbs_vector(rel)
        Rf = Rg[:, None] @ from_gibbs_vector(q)
        Rv = Rg[:, None] @ from_gibbs_vector(_vertex_average(W, q))
    if face_rotation == "first_edge":
        # The authors' tangent gradient: deformed edges taken back by the blended rotation and
        # expressed in the rest face frame, times the inverse rest edge matrix.
        T0 = F0[..., :2]                                   # (F, 3, 2)
        Dm = np.einsum("kai,kab->kib", T0, np.stack([E1, E2], axis=-1))
        Ds = np.einsum("kai,fkba,fkbc->fkic", T0, Rf, np.stack([e1, e2], axis=-1))
        tF = Ds @ np.linalg.inv(Dm)
        lam_loc = 0.5 * np.sqrt(np.einsum("fkab,fkab->fk", tF, tF) + 2.0 * ratio)
    lam = blend * lam_loc + (1.0 - blend) * sg[:, None]
    return Rf, Rv, lam


def _rotations_2d(poly, frames, Rg, sg, blend, rotation_blend):
    """Edge rotations, vertex rotations and tangent stretches (2D); rotations as angles."""
    V = poly.n_vertices
    faces, rest = poly.faces, poly.points
    E = rest[faces[:, 1]] - rest[faces[:, 0]]
    e = frames[:, faces[:, 1]] - frames[:, faces[:, 0]]
    theta_g = np.arctan2(Rg[:, 1, 0], Rg[:, 0, 0])
    theta = np.arctan2(E[:, 0] * e[..., 1] - E[:, 1] * e[..., 0], _dot(E, e))
    rel = wrap_angle(theta - theta_g[:, None])
    W = poly.derived("vertex_face_weights",
                     lambda: _vertex_face_weights(faces, poly.lengths, V))
    if rotation_blend == "log":
        a = blend * rel
        av = _vertex_average(W, a[..., None])[..., 0]
    else:
        half = 0.5 * rel
        bad = np.cos(half) ** 2 <= 0.25 * tol.CAYLEY_SINGULAR
        if bad.any():
            _raise_cayley(np.argwhere(bad)[0])
        g = blend * np.tan(half)
        a = 2.0 * np.arctan(g)
        av = 2.0 * np.arctan(_vertex_average(W, g[..., None])[..., 0])
    Rf = rotation_2d(theta_g[:, None] + a)
    Rv = rotation_2d(theta_g[:, None] + av)
    lam_loc = np.linalg.norm(e, axis=-1) / poly.lengths
    lam = blend * lam_loc + (1.0 - blend) * sg[:, None]
    return Rf, Rv, lam


def _raise_cayley(where) -> None:
    fr, k = (int(i) for i in where)
    raise ValueError(f"rotation_blend='cayley' is singular: face {k} of frame {fr} is rotated "
                     f"by 180 degrees relative to the global rotation; use rotation_blend='log'")


def _solid_angle_change(cage, frames) -> np.ndarray:
    """beta_k = (Omega_k - Omega0_k) / (4 pi), Omega the solid angle of the vertex normals."""
    V = cage.n_vertices
    faces = cage.faces
    rest = cage.points[None]
    # rest-area weights, not normalised
    inc = cage.derived("vertex_face_matrix", lambda: _vertex_face_matrix(faces, cage.areas, V))
    omega = _normal_solid_angles(faces, inc, frames)
    omega0 = cage.derived("rest_normal_solid_angles",
                          lambda: _normal_solid_angles(faces, inc, rest))
    return (omega - omega0) / (4.0 * np.pi)


def _normal_solid_angles(faces, inc, X) -> np.ndarray:
    """Solid angle of the spherical triangle of each face's three unit vertex normals
    (vertex normals: the face cross products averaged with the incidence matrix ``inc``)."""
    cr = np.cross(X[:, faces[:, 1]] - X[:, faces[:, 0]], X[:, faces[:, 2]] - X[:, faces[:, 1]])
    nv = _unit(_vertex_average(inc, cr))
    a, b, c = nv[:, faces[:, 0]], nv[:, faces[:, 1]], nv[:, faces[:, 2]]
    det = np.abs(_dot(a, np.cross(b, c)))
    la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
    den = la * lb * lc + _dot(a, b) * lc + _dot(a, c) * lb + _dot(b, c) * la
    return 2.0 * np.arctan2(det, den)


def _normal_angle_change(poly, frames) -> np.ndarray:
    """2D: beta_k = wrap(theta_k - theta0_k) / (2 pi), theta the angle between the normals."""
    faces, V = poly.faces, poly.n_vertices

    def angles(X):
        e = X[:, faces[:, 1]] - X[:, faces[:, 0]]
        perp = np.stack([e[..., 1], -e[..., 0]], axis=-1)  # outward, length |e|
        nv = _unit(_vertex_average(_vertex_face_matrix(faces, poly.lengths, V), perp))
        a, b = nv[:, faces[:, 0]], nv[:, faces[:, 1]]
        return np.arctan2(a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0], _dot(a, b))

    return wrap_angle(angles(frames) - angles(poly.points[None])) / (2.0 * np.pi)


def _swept(cage, frames, Rg, sg, tg) -> np.ndarray:
    """beta_k = signed volume (area) swept between each deformed face and the fitted face,
    over the rest cage volume (area)."""
    faces = cage.faces
    reg = sg[:, None, None] * np.einsum("fab,vb->fva", Rg, cage.points) + tg[:, None, :]
    if frames.shape[-1] == 3:
        return swept_volumes(frames, reg, faces) / cage.volume
    x0, x1 = frames[:, faces[:, 0]], frames[:, faces[:, 1]]
    r0, r1 = reg[:, faces[:, 0]], reg[:, faces[:, 1]]
    o = 0.5 * (x0 + x1)
    quad = [x0 - o, x1 - o, r1 - o, r0 - o]
    area = 0.0
    for j in range(4):
        a, b = quad[j], quad[(j + 1) % 4]
        area = area + 0.5 * (a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0])
    return area / cage.area


def swept_volumes(deformed: np.ndarray, registered: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Signed volume between each deformed face and its registered copy.

    Parameters
    ----------
    deformed, registered : (f, V, 3) float arrays
        Deformed cage and the similarity-fitted rest cage.
    faces : (F, 3) int array

    Returns
    -------
    (f, F) float64 array
        Volume of the closed surface made of the deformed face, the registered face reversed
        and the three side quads (each split into two triangles); positive when the deformed
        face lies outside the registered one.
    """
    v = [deformed[:, faces[:, j]] for j in range(3)]
    r = [registered[:, faces[:, j]] for j in range(3)]
    o = (v[0] + v[1] + v[2]) / 3.0                        # local origin against cancellation
    v = [x - o for x in v]
    r = [x - o for x in r]
    tris = [(v[0], v[1], v[2]), (r[2], r[1], r[0])]
    for p1, p2, p3, p4 in ((v[2], v[1], r[1], r[2]), (v[0], v[2], r[2], r[0]),
                           (v[1], v[0], r[0], r[1])):
        tris += [(p1, p2, p3), (p3, p4, p1)]
    vol = 0.0
    for p1, p2, p3 in tris:
        vol = vol + _dot(p1, np.cross(p2, p3))
    return vol / 6.0


def _balance(s: np.ndarray, measure: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Closest s (weighted by the rest areas) with sum_k A0_k s_k g_k = 0; g (f, F, d)."""
    G = np.einsum("k,fka,fkb->fab", measure, g, g)
    net = np.einsum("k,fk,fka->fa", measure, s, g)
    lam = np.einsum("fab,fb->fa", np.linalg.pinv(G), net)
    return s - np.einsum("fka,fa->fk", g, lam)


# ----------------------------------------------------------------------------------------
# the coefficient matrix
# ----------------------------------------------------------------------------------------

def field_bases(dim: int, poisson_ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """The constant matrices that turn the stored fields into T_i and K_k.

    T_i = sum_j data_vertex[i, j] Gv[j] and K_k = sum_j data_face[k, j] Gf[j] for the stored
    layout of :mod:`usd_somigliana.coordinates`.

    Returns
    -------
    Gv : (10, 3, 3) or (5, 2, 2) float64 array
    Gf : (7, 3, 3) or (4, 2, 2) float64 array
    """
    nu = float(poisson_ratio)
    c1 = (1.0 - 2.0 * nu) / (2.0 * (1.0 - nu))
    e = 1.0 / (2.0 * (1.0 - nu))
    d = dim
    I = np.eye(d)

    def sym(a, b):
        m = np.zeros((d, d))
        m[a, b] = m[b, a] = 1.0
        return m

    if d == 3:
        pairs = [(0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)]
        skews = [skew(np.eye(3)[j]) for j in range(3)]
        Gv = np.stack([c1 * I] + [c1 * k for k in skews] + [-e * sym(a, b) for a, b in pairs])
        Gf = np.stack([I] + [-e * sym(a, b) for a, b in pairs])
    else:
        pairs = [(0, 0), (1, 1), (0, 1)]
        J = np.array([[0.0, -1.0], [1.0, 0.0]])
        a2 = (3.0 - 4.0 * nu) / (4.0 * (1.0 - nu))
        Gv = np.stack([c1 * I, c1 * J] + [-e * sym(a, b) for a, b in pairs])
        Gf = np.stack([a2 * I] + [e * sym(a, b) for a, b in pairs])
    return Gv, Gf


def coefficient_matrix(cage, frames: np.ndarray, fq: FrameQuantities,
                       poisson_ratio: float) -> np.ndarray:
    """The (B, ncol * frames) matrix that the binding rows multiply.

    Parameters
    ----------
    cage : Cage or Polygon
    frames : (f, V, d) float64 array
        Deformed cage vertices.
    fq : FrameQuantities
        From :func:`frame_quantities` for the same frames.
    poisson_ratio : float

    Returns
    -------
    (B, ncol * f) float64 array
        Rows in the stored layout (per vertex its fields, then per face its fields); for frame
        j, columns ``j * ncol : (j + 1) * ncol``. Local (fq.local): ncol = d^2 + d, the row-major
        entries of sum_i R_i T_i R_i^T then sum_i R_i T_i R_i^T (v~_i - c) + sum_k R_k K_k s_k n0_k.
        Global: ncol = d, the entries of sum_i T_i R_g^T (v~_i - c) + sum_k K_k s_k n0_k.
    """
    d = frames.shape[-1]
    n_frames = frames.shape[0]
    Gv, Gf = field_bases(d, poisson_ratio)
    n0 = cage.normals
    u = frames - fq.center[:, None, :]
    Gn = np.einsum("jab,kb->kja", Gf, n0)                 # (F, nf, d): Gf_j n0_k
    s = fq.traction[..., None, None]
    if fq.local:
        RG = np.einsum("fvab,jbc->fvjac", fq.Rv, Gv)
        RGR = np.einsum("fvjac,fvdc->fvjad", RG, fq.Rv)   # R_i G_j R_i^T
        cv = np.concatenate([RGR.reshape(RGR.shape[:3] + (d * d,)),
                             np.einsum("fvjad,fvd->fvja", RGR, u)], axis=-1)
        rhs_f = s * np.einsum("fkab,kjb->fkja", fq.Rf, Gn)
        cf = np.concatenate([np.zeros(rhs_f.shape[:3] + (d * d,)), rhs_f], axis=-1)
    else:
        ul = np.einsum("fba,fvb->fva", fq.Rg, u)          # R_g^T (v~ - c)
        cv = np.einsum("jab,fvb->fvja", Gv, ul)
        cf = s * Gn[None]
    ncol = cv.shape[-1]
    C = np.concatenate([cv.reshape(n_frames, -1, ncol), cf.reshape(n_frames, -1, ncol)], axis=1)
    return np.ascontiguousarray(C.transpose(1, 0, 2).reshape(C.shape[1], n_frames * ncol))


# ----------------------------------------------------------------------------------------
# rotations
# ----------------------------------------------------------------------------------------

def skew(w: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 3, 3) cross-product matrices [w]_x."""
    w = np.asarray(w, dtype=np.float64)
    out = np.zeros(w.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -w[..., 2], w[..., 1]
    out[..., 1, 0], out[..., 1, 2] = w[..., 2], -w[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -w[..., 1], w[..., 0]
    return out


def log_rotation(R: np.ndarray) -> np.ndarray:
    """Rotation vectors of (..., 3, 3) rotations, accurate at every angle up to pi.

    Below 90 degrees the axis comes from the skew part; beyond it from the symmetric part
    (R + R^T)/2 - cos(theta) I = (1 - cos(theta)) k k^T, which stays well conditioned at
    180 degrees. At 180 degrees (skew part below ``tolerances.LOG_MAP_PI``) the sign of the
    axis is canonical (largest component positive), so that neighbouring faces turned by
    exactly 180 degrees agree.
    """
    tr = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]
    c = np.clip(0.5 * (tr - 1.0), -1.0, 1.0)
    v = 0.5 * np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0],
                        R[..., 1, 0] - R[..., 0, 1]], axis=-1)
    s = np.linalg.norm(v, axis=-1)
    theta = np.arctan2(s, c)
    factor = np.where(s > 0.0, theta / np.where(s > 0.0, s, 1.0), 1.0)
    omega = v * factor[..., None]
    wide = c < 0.0
    if wide.any():
        Rw, vw, cw, tw = R[wide], v[wide], c[wide], theta[wide]
        B = 0.5 * (Rw + np.swapaxes(Rw, -1, -2)) - cw[:, None, None] * np.eye(3)
        j = np.argmax(np.diagonal(B, axis1=-2, axis2=-1), axis=-1)
        k = B[np.arange(B.shape[0]), :, j]
        k = k / np.linalg.norm(k, axis=-1)[:, None]
        flip = (_dot(k, vw) < 0.0) & (np.linalg.norm(vw, axis=-1) > tol.LOG_MAP_PI)
        k[flip] *= -1.0
        omega[wide] = tw[:, None] * k
    return omega


def exp_rotation(w: np.ndarray) -> np.ndarray:
    """Rotations (..., 3, 3) of rotation vectors (..., 3) (Rodrigues' formula)."""
    th = np.linalg.norm(w, axis=-1)
    small = th < 1e-4
    ths = np.where(small, 1.0, th)
    a = np.where(small, 1.0 - th * th / 6.0, np.sin(ths) / ths)
    half = np.where(small, 0.5 - th * th / 24.0, 2.0 * (np.sin(0.5 * ths) / ths) ** 2)
    K = skew(w)
    return np.eye(3) + a[..., None, None] * K + half[..., None, None] * (K @ K)


def gibbs_vector(R: np.ndarray) -> np.ndarray:
    """Cayley (Gibbs) vectors tan(theta/2) k of (..., 3, 3) rotations.

    The Cayley map of the authors' code, cay(M) = (I - M)(I + M)^-1, sends a rotation with
    Gibbs vector q to the skew matrix -[q]_x and back, so cay(blend cay(R)) is the rotation
    of Gibbs vector blend q. Raises ValueError at 180 degrees, where it is singular.
    """
    den = 1.0 + R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]
    bad = den <= tol.CAYLEY_SINGULAR
    if bad.any():
        _raise_cayley(np.argwhere(bad)[0][-2:])
    v = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0],
                  R[..., 1, 0] - R[..., 0, 1]], axis=-1)
    return v / den[..., None]


def from_gibbs_vector(q: np.ndarray) -> np.ndarray:
    """Rotations (..., 3, 3) of Gibbs vectors (..., 3)."""
    K = skew(q)
    f = 2.0 / (1.0 + _dot(q, q))
    return np.eye(3) + f[..., None, None] * (K + K @ K)


def polar_rotation(M: np.ndarray) -> np.ndarray:
    """Rotation factor (det +1) of the polar decomposition of (..., 3, 3) matrices."""
    U, _, Vt = np.linalg.svd(M)
    R = U @ Vt
    neg = np.linalg.det(R) < 0.0
    if neg.any():
        U[neg, :, -1] *= -1.0
        R[neg] = U[neg] @ Vt[neg]
    return R


def rotation_2d(theta: np.ndarray) -> np.ndarray:
    """(...,) angles -> (..., 2, 2) rotation matrices."""
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([np.stack([c, -s], axis=-1), np.stack([s, c], axis=-1)], axis=-2)


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Wrap angles to (-pi, pi]."""
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


def _edge_frames(t: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Frames [unit(t), n x unit(t), n] as columns: (..., 3, 3)."""
    t = _unit(t)
    return np.stack([t, np.cross(n, t), n], axis=-1)


# ----------------------------------------------------------------------------------------
# small helpers
# ----------------------------------------------------------------------------------------

def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("...i,...i->...", a, b)


def _unit(x: np.ndarray) -> np.ndarray:
    """Normalise along the last axis; zero vectors stay zero."""
    n = np.linalg.norm(x, axis=-1, keepdims=True)
    return x / np.where(n > 0.0, n, 1.0)


def _vertex_face_matrix(faces: np.ndarray, weights: np.ndarray, V: int):
    """Sparse (V, F) incidence with entry weights[f] where face f uses vertex i."""
    from scipy.sparse import csr_matrix

    F, k = faces.shape
    return csr_matrix((np.repeat(weights, k), (faces.ravel(), np.repeat(np.arange(F), k))),
                      shape=(V, F))


def _vertex_face_weights(faces: np.ndarray, weights: np.ndarray, V: int):
    """Row-normalised incidence: the weighted average over the faces around each vertex."""
    from scipy.sparse import diags

    inc = _vertex_face_matrix(faces, weights, V)
    return diags(1.0 / np.asarray(inc.sum(axis=1)).ravel()) @ inc


def _vertex_average(W, a: np.ndarray) -> np.ndarray:
    """Apply the sparse (V, F) matrix W to per-face vectors a (f, F, k) -> (f, V, k)."""
    f, F, k = a.shape
    flat = np.ascontiguousarray(a.transpose(1, 0, 2)).reshape(F, f * k)
    return np.asarray(W @ flat).reshape(W.shape[0], f, k).transpose(1, 0, 2)
