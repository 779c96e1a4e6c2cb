"""Per-frame evaluation of each binding kind: one matrix product per batch of frames.

Every sum of the deformation formulas (docs/theory.md section 6) is linear in the stored,
Poisson-ratio-independent binding numbers (the layout of :mod:`usd_somigliana.binding.objects`),
with coefficients that depend only on the frame. So a frame is a (B, 12) coefficient matrix
(B = 10 V + 7 F in 3D, 5 V + 4 F in 2D; 9 entries of the 3x3 system matrix
sum_i R_i T_i R_i^T and 3 of the right-hand side), a batch of frames is (B, 12 frames), the
binding rows (N, B) multiply it in one product, and N batched 3x3 solves finish the frame.
The global variant (blend = 0) needs no solve and only 3 columns per frame; Green and mean
value bindings are linear in their coefficients too. Per-frame work outside the product is
O(V + F) and vectorized over faces, vertices and frames; nothing loops over points or cage
elements in Python. Inputs are not validated here: :func:`usd_somigliana.deform` does that.
"""

from __future__ import annotations

import numpy as np

from ..geometry.rotations import skew
from ..kernels import STREAM_COLUMNS
from ..util.signals import check_terminated
from .cage_motion import FrameQuantities, frame_quantities, green_face_terms

__all__ = [
    "PRODUCT_BYTES",
    "coefficient_matrix",
    "evaluate_green",
    "evaluate_mean_value",
    "evaluate_somigliana",
    "field_bases",
]

#: Upper bound on the size of one product's result (N x columns x itemsize): frames are
#: batched into products of at most this many bytes (at least one frame per product). 64 MB
#: holds ~34 frames of the paper's scene (39k points) in float32, where the product is already
#: compute bound (``benchmarks/bench_deform.py`` prints the time per frame).
PRODUCT_BYTES = 64 * 2 ** 20


def evaluate_somigliana(binding, frames: np.ndarray, *,
                        poisson_ratio: float, bulge: float, blend: float, bulge_type: str,
                        force_balance: bool, face_rotation: str, rotation_blend: str,
                        dtype: np.dtype, product_bytes: int = PRODUCT_BYTES) -> np.ndarray:
    """Somigliana deformation of (f, V, d) frames with validated inputs; (f, N, d) float64.

    Per batch of frames (at most ``product_bytes`` of product result or coefficient scratch):
    the cage analysis (:func:`usd_somigliana.deformation.cage_motion.frame_quantities`), the coefficient
    matrix, one ``(N, B) @ (B, ncol frames)`` product in ``dtype``, and the compiled
    rotations (global) or 3x3 / 2x2 solves (local) about the deformed cage centroid.
    """
    from ..kernels import deform as dk  # numba: imported on first use, as the kernels

    n_frames = frames.shape[0]
    out = np.empty((n_frames, binding.n_points, binding.dim))
    if n_frames == 0 or binding.n_points == 0:
        return out
    local = blend > 0.0
    d = binding.dim
    ncol = d * d + d if local else d
    # per frame: the product's columns, and ~32 doubles per binding column of scratch
    # for the coefficient matrix (R_i G_j R_i^T for every vertex field)
    step = _frames_per_product(binding.n_points * ncol * dtype.itemsize,
                               32 * 8 * binding.n_columns, product_bytes, binding, ncol)
    for a in range(0, n_frames, step):
        check_terminated()
        b = min(n_frames, a + step)
        fq = frame_quantities(binding.cage, frames[a:b], poisson_ratio=poisson_ratio,
                              bulge=bulge, blend=blend, bulge_type=bulge_type,
                              force_balance=force_balance, face_rotation=face_rotation,
                              rotation_blend=rotation_blend)
        C = coefficient_matrix(binding.cage, frames[a:b], fq, poisson_ratio)
        P = binding.product(C, dtype)                 # the one product of this batch
        if not local:
            dk.rotate_frames(P, np.ascontiguousarray(fq.Rg), fq.center, out[a:b])
        elif d == 3:
            dk.solve_frames_3d(P, fq.center, out[a:b])
        else:
            dk.solve_frames_2d(P, fq.center, out[a:b])
    return out


def _frames_per_product(result_bytes: int, scratch_bytes: int, product_bytes: int,
                        binding=None, columns: int = 1) -> int:
    """Frames per product so that neither its result nor the per-frame scratch of the batch
    exceeds ``product_bytes`` (at least one frame); for a dense ``binding``, also so that
    the product's ``columns`` per frame stay within
    :data:`usd_somigliana.kernels.STREAM_COLUMNS`, where the streamed kernel beats
    BLAS's gemm."""
    step = max(1, int(product_bytes) // max(1, result_bytes, scratch_bytes))
    if binding is not None and not getattr(type(binding), "is_compressed", False):
        step = min(step, max(1, STREAM_COLUMNS // max(1, columns)))
    return step


def evaluate_green(binding, frames: np.ndarray, *, dtype: np.dtype,
                   product_bytes: int = PRODUCT_BYTES) -> np.ndarray:
    """Green deformation x~ = sum_i phi_i v~_i + sum_t psi_t s_t n~_t of (f, V, d) frames
    (validated inputs); (f, N, d) float64."""
    center = frames.mean(axis=1)
    normals, stretch = green_face_terms(binding.cage, frames)
    cv = frames - center[:, None, :]                       # (f, V, d)
    cf = stretch[..., None] * normals                      # (f, F, d)
    return _linear_products(binding, [cv, cf], center, dtype, product_bytes)


def evaluate_mean_value(binding, frames: np.ndarray, *, dtype: np.dtype,
                        product_bytes: int = PRODUCT_BYTES) -> np.ndarray:
    """Mean value deformation x~ = sum_i w_i v~_i of (f, V, d) frames (validated inputs);
    (f, N, d) float64."""
    center = frames.mean(axis=1)
    return _linear_products(binding, [frames - center[:, None, :]], center, dtype,
                            product_bytes)


def _linear_products(binding, coefs, center, dtype, product_bytes) -> np.ndarray:
    """center + the binding's rows times the stacked coefficients, batched over frames:
    (frames, N, d). ``coefs`` are (f, V, d) vertex and (f, F, d) face coefficients, in the
    order of the stored fields."""
    from ..kernels import deform as dk

    n_frames, d = center.shape
    n = binding.n_points
    out = np.empty((n_frames, n, d))
    rows = sum(c.shape[1] for c in coefs)
    step = _frames_per_product(n * d * dtype.itemsize, 4 * 8 * rows * d, product_bytes,
                               binding, d)
    eye = np.broadcast_to(np.eye(d), (n_frames, d, d))
    for a in range(0, n_frames, step):
        check_terminated()
        b = min(n_frames, a + step)
        C = np.concatenate([c[a:b].transpose(1, 0, 2).reshape(c.shape[1], -1) for c in coefs])
        acc = binding.product(C, dtype)
        dk.rotate_frames(acc, np.ascontiguousarray(eye[a:b]), center[a:b], out[a:b])
    return out


def field_bases(dim: int, poisson_ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """The constant matrices that turn the stored fields into T_i and K_k.

    T_i = sum_j data_vertex[i, j] Gv[j] and K_k = sum_j data_face[k, j] Gf[j] for the stored
    layout of :mod:`usd_somigliana.binding.objects`.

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


def _conjugated_bases(R: np.ndarray, Gv: np.ndarray) -> np.ndarray:
    """R G_j R^T (..., 10, 3, 3) for rotations R (..., 3, 3) and the 3D vertex bases Gv of
    :func:`field_bases`, from R's columns r_a: G_0 = c I stays c I, G_j = c [e_j]_x becomes
    c [r_j]_x, and G = -e sym(a, b) becomes -e (r_a r_b^T + r_b r_a^T) (r_a r_a^T for a = b);
    the coefficients c and -e are read off Gv. Equal to the products to round-off, for R
    orthogonal with det +1 (tests/test_deform.py)."""
    c1, e = Gv[0, 0, 0], -Gv[4, 0, 0]
    out = np.empty(R.shape[:-2] + (10, 3, 3))
    out[..., 0, :, :] = c1 * np.eye(3)
    cols = np.swapaxes(R, -1, -2)                          # (..., 3 columns, 3)
    for j in range(3):
        w = c1 * cols[..., j, :]
        out[..., 1 + j, 0, 0] = out[..., 1 + j, 1, 1] = out[..., 1 + j, 2, 2] = 0.0
        out[..., 1 + j, 0, 1], out[..., 1 + j, 1, 0] = -w[..., 2], w[..., 2]
        out[..., 1 + j, 0, 2], out[..., 1 + j, 2, 0] = w[..., 1], -w[..., 1]
        out[..., 1 + j, 1, 2], out[..., 1 + j, 2, 1] = -w[..., 0], w[..., 0]
    ia, ib = np.array([0, 1, 2, 0, 0, 1]), np.array([0, 1, 2, 1, 2, 2])
    ra, rb = cols[..., ia, :], cols[..., ib, :]            # (..., 6, 3)
    outer = ra[..., :, None] * rb[..., None, :]
    half = np.where((ia == ib)[:, None, None], 0.5, 1.0)
    out[..., 4:, :, :] = -e * half * (outer + np.swapaxes(outer, -1, -2))
    return out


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
        RGR = _conjugated_bases(fq.Rv, Gv) if d == 3 else np.einsum(
            "fvab,jbc,fvdc->fvjad", fq.Rv, Gv, fq.Rv)     # R_i G_j R_i^T
        cv = np.concatenate([RGR.reshape(RGR.shape[:3] + (d * d,)),
                             (RGR @ u[:, :, None, :, None])[..., 0]], axis=-1)
        rhs_f = s * (fq.Rf[:, :, None] @ Gn[None, ..., None])[..., 0]
        cf = np.concatenate([np.zeros(rhs_f.shape[:3] + (d * d,)), rhs_f], axis=-1)
    else:
        ul = np.einsum("fba,fvb->fva", fq.Rg, u)          # R_g^T (v~ - c)
        cv = np.einsum("jab,fvb->fvja", Gv, ul)
        cf = s * Gn[None]
    ncol = cv.shape[-1]
    C = np.concatenate([cv.reshape(n_frames, -1, ncol), cf.reshape(n_frames, -1, ncol)], axis=1)
    return np.ascontiguousarray(C.transpose(1, 0, 2).reshape(C.shape[1], n_frames * ncol))
