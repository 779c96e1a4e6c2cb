"""Cage motion: what each deformed frame of a cage does, face by face and vertex by vertex.

This module owns the per-frame analysis of a deformed cage that the Somigliana deformation
needs (docs/theory.md section 6, steps 1-7): the global similarity fit (Umeyama), the face
rotations (polar or first-edge frames) blended with the global one, the vertex rotations
averaged around each vertex, the tangent stretches, the bulge measures (solid angle or
swept volume) and normal stretches, the traction magnitudes and their force balance; and
the face normals and stretches of the Green deformation. Everything is vectorized over
frames, faces and vertices; the rest-shape quantities it reuses are cached properties of
the cage (:class:`usd_somigliana.geometry.cage.Cage`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry.mesh import (
    apply_per_face,
    cross,
    dot,
    normal_angles_2d,
    normal_solid_angles,
    perpendicular,
    triangle_normals,
    unit,
)
from ..geometry.rotations import (
    edge_frames,
    exp_rotation,
    from_gibbs_vector,
    gibbs_vector,
    log_rotation,
    polar_rotation,
    raise_cayley_singular,
    rotation_2d,
    wrap_angle,
)
from ..util import tolerances as tol

__all__ = [
    "FrameQuantities",
    "frame_quantities",
    "green_face_terms",
    "swept_volumes",
    "umeyama",
]


@dataclass
class FrameQuantities:
    """The cage quantities of a batch of frames (docs/theory.md section 6, steps 1-7).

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
        with np.errstate(over="ignore"):
            eta = lam * np.exp(bulge * beta)
        if not np.isfinite(eta).all():
            fr, k = (int(i) for i in np.argwhere(~np.isfinite(eta))[0])
            raise ValueError(f"bulge {bulge:g} makes the normal stretch of face {k} overflow at "
                             f"frame {fr} (gamma beta = {bulge * beta[fr, k]:.3g}, beta from "
                             f"the {bulge_type} measure); use a smaller bulge")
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
    faces, rest, n0 = cage.faces, cage.points, cage.normals
    E1 = rest[faces[:, 1]] - rest[faces[:, 0]]
    E2 = rest[faces[:, 2]] - rest[faces[:, 0]]
    e1 = frames[:, faces[:, 1]] - frames[:, faces[:, 0]]
    e2 = frames[:, faces[:, 2]] - frames[:, faces[:, 0]]
    normals, dbl = triangle_normals(e1, e2)
    # A face collapsed to zero area has no normal: keep the globally rotated rest normal.
    fallback = np.einsum("fab,kb->fka", Rg, n0)
    n = np.where(dbl[..., None] > 0.0, normals, fallback)
    ratio = dbl / (2.0 * cage.areas)                       # A / A0
    F0 = edge_frames(E1, n0)
    Fd = edge_frames(e1, n)
    if face_rotation != "polar":
        r = Fd @ np.swapaxes(F0, -1, -2)                   # the first-edge rotations
    else:
        # G = [e1 e2 n] [E1 E2 n0]^-1 maps the rest tangent plane onto the deformed one and n0
        # to n: in the first-edge frames it is diag(A, 1), A the 2x2 tangent map, so its polar
        # rotation is the first-edge rotation turned in the deformed plane by the angle of
        # A's polar factor, atan2(A10 - A01, A00 + A11) (A has det A / A0 > 0). Its singular
        # values are sigma1, sigma2 and 1, and (sigma1 + sigma2)^2 = |A|^2 + 2 det A is the
        # squared length of (A00 + A11, A10 - A01).
        cos, sin = _tangent_polar(E1, E2, e1, e2, F0, Fd)
        norm = np.hypot(cos, sin)
        lam_loc = 0.5 * norm
        safe = np.where(norm > 0.0, norm, 1.0)
        cos, sin = np.where(norm > 0.0, cos / safe, 1.0), sin / safe
        t, w = Fd[..., 0], Fd[..., 1]
        turned = np.stack([cos[..., None] * t + sin[..., None] * w,
                           cos[..., None] * w - sin[..., None] * t, Fd[..., 2]], axis=-1)
        r = turned @ np.swapaxes(F0, -1, -2)
        flat = ~(dbl > tol.FLAT_FACE_SINE * np.linalg.norm(e1, axis=-1)
                 * np.linalg.norm(e2, axis=-1))   # no reliable plane: the SVD's polar of G
        if flat.any():
            G = np.stack([e1, e2, n], axis=-1)[flat] @ np.broadcast_to(
                cage.rest_frame_inverse, flat.shape + (3, 3))[flat]
            r[flat] = polar_rotation(G)
            lam_loc[flat] = 0.5 * np.sqrt(np.maximum(np.einsum("kab,kab->k", G, G) - 1.0
                                                     + 2.0 * ratio[flat], 0.0))
    rel = np.swapaxes(Rg, -1, -2)[:, None] @ r
    W = cage.vertex_face_average
    if rotation_blend == "log":
        a = blend * log_rotation(rel)
        Rf = Rg[:, None] @ exp_rotation(a)
        Rv = Rg[:, None] @ exp_rotation(apply_per_face(W, a))
    else:
        q = blend * gibbs_vector(rel)
        Rf = Rg[:, None] @ from_gibbs_vector(q)
        Rv = Rg[:, None] @ from_gibbs_vector(apply_per_face(W, q))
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


def _tangent_polar(E1, E2, e1, e2, F0, Fd):
    """(A00 + A11, A10 - A01) of the tangent map A of each face in its first-edge frames.

    In the rest frame F0 (u along E1, v = n0 x u) the rest edges are [[|E1|, E2.u],
    [0, E2.v]], in the deformed frame Fd (t, w) the deformed ones [[|e1|, e2.t], [0, e2.w]],
    and A maps the first onto the second: A = p P^-1, upper triangular.
    """
    L0 = dot(E1, F0[..., 0])
    E2u, E2v = dot(E2, F0[..., 0]), dot(E2, F0[..., 1])
    a00 = dot(e1, Fd[..., 0]) / L0
    a01 = (dot(e2, Fd[..., 0]) - a00 * E2u) / E2v
    a11 = dot(e2, Fd[..., 1]) / E2v
    return a00 + a11, -a01


def _rotations_2d(poly, frames, Rg, sg, blend, rotation_blend):
    """Edge rotations, vertex rotations and tangent stretches (2D); rotations as angles."""
    faces, rest = poly.faces, poly.points
    E = rest[faces[:, 1]] - rest[faces[:, 0]]
    e = frames[:, faces[:, 1]] - frames[:, faces[:, 0]]
    theta_g = np.arctan2(Rg[:, 1, 0], Rg[:, 0, 0])
    theta = np.arctan2(E[:, 0] * e[..., 1] - E[:, 1] * e[..., 0], dot(E, e))
    rel = wrap_angle(theta - theta_g[:, None])
    W = poly.vertex_face_average
    if rotation_blend == "log":
        a = blend * rel
        av = apply_per_face(W, a[..., None])[..., 0]
    else:
        half = 0.5 * rel
        bad = np.cos(half) ** 2 <= 0.25 * tol.CAYLEY_SINGULAR
        if bad.any():
            raise_cayley_singular(np.argwhere(bad)[0])
        g = blend * np.tan(half)
        a = 2.0 * np.arctan(g)
        av = 2.0 * np.arctan(apply_per_face(W, g[..., None])[..., 0])
    Rf = rotation_2d(theta_g[:, None] + a)
    Rv = rotation_2d(theta_g[:, None] + av)
    lam_loc = np.linalg.norm(e, axis=-1) / poly.lengths
    lam = blend * lam_loc + (1.0 - blend) * sg[:, None]
    return Rf, Rv, lam


def _solid_angle_change(cage, frames) -> np.ndarray:
    """beta_k = (Omega_k - Omega0_k) / (4 pi), Omega the solid angle of the vertex normals."""
    omega = normal_solid_angles(cage.faces, cage.vertex_face_measures, frames)
    return (omega - cage.rest_normal_angles) / (4.0 * np.pi)


def _normal_angle_change(poly, frames) -> np.ndarray:
    """2D: beta_k = wrap(theta_k - theta0_k) / (2 pi), theta the angle between the normals."""
    theta = normal_angles_2d(poly.faces, poly.vertex_face_measures, frames)
    return wrap_angle(theta - poly.rest_normal_angles) / (2.0 * np.pi)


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
        vol = vol + dot(p1, cross(p2, p3))
    return vol / 6.0


def _balance(s: np.ndarray, measure: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Closest s (weighted by the rest areas) with sum_k A0_k s_k g_k = 0; g (f, F, d)."""
    G = np.einsum("k,fka,fkb->fab", measure, g, g)
    net = np.einsum("k,fk,fka->fa", measure, s, g)
    lam = np.einsum("fab,fb->fa", np.linalg.pinv(G), net)
    return s - np.einsum("fka,fa->fk", g, lam)




def green_face_terms(cage, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Deformed unit face normals (f, F, d) and the Lipman et al. stretch factors (f, F)."""
    faces = cage.faces
    rest = cage.points
    if frames.shape[-1] == 3:
        u = frames[:, faces[:, 1]] - frames[:, faces[:, 0]]
        v = frames[:, faces[:, 2]] - frames[:, faces[:, 0]]
        U = rest[faces[:, 1]] - rest[faces[:, 0]]
        W = rest[faces[:, 2]] - rest[faces[:, 0]]
        normals, _ = triangle_normals(u, v)
        num = (dot(u, u) * dot(W, W) - 2.0 * dot(u, v) * dot(U, W)
               + dot(v, v) * dot(U, U))
        stretch = np.sqrt(np.maximum(num, 0.0)) / (np.sqrt(8.0) * cage.areas)
    else:
        e = frames[:, faces[:, 1]] - frames[:, faces[:, 0]]
        length = np.linalg.norm(e, axis=-1)
        normals = unit(perpendicular(e))
        stretch = length / cage.lengths
    return normals, stretch
