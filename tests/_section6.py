"""An independent plain-numpy reference for docs/theory.md section 6 (Somigliana deformation, 3D).

Written from the text of docs/theory.md sections 2, 3 and 6 only, without reading
``usd_somigliana/deform.py``, so that ``tests/test_deform_independent.py`` compares two
independent implementations. It is slow on purpose: every per-face and per-vertex quantity is
an explicit loop, and the evaluation is an einsum over points and over the 3x3 weights
T_i (``binding.vertex_matrices(nu)``) and K_k (``binding.face_matrices(nu)``) of every vertex
and face. The rotation
log / exp are written here too (the tests check them against :mod:`scipy.spatial.transform`).

Public names: :func:`reference_deform` (the whole of section 6), and the pieces it is made of
(:func:`umeyama`, :func:`face_rotations`, :func:`vertex_rotations`, :func:`tangent_stretch`,
:func:`bulge_measure`, :func:`tractions`, :func:`balance_forces`, :func:`evaluate`).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "balance_forces",
    "bulge_measure",
    "cayley",
    "evaluate",
    "exp_so3",
    "face_rotations",
    "log_so3",
    "reference_deform",
    "tangent_stretch",
    "tractions",
    "umeyama",
    "vertex_rotations",
]


# --- small helpers -----------------------------------------------------------------------

def _unit(a):
    return a / np.linalg.norm(a)


def _skew(w):
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def log_so3(R):
    """Rotation vector (3,) of a rotation matrix, angle in [0, pi].

    theta = atan2(|sin|, cos) with sin(theta) k = vee((R - R^T)/2) and cos(theta) = (tr R - 1)/2;
    near pi the axis comes from the symmetric part (1 - cos) k k^T = (R + R^T)/2 - cos I, its
    sign from the skew part.
    """
    sv = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    c = 0.5 * (np.trace(R) - 1.0)
    s = np.sqrt(sv @ sv)
    theta = np.arctan2(s, c)
    if theta < 1e-8:
        return sv * (1.0 + theta * theta / 6.0)
    if theta < np.pi - 1e-4:
        return sv * (theta / s)
    kk = 0.5 * (R + R.T) - c * np.eye(3)
    j = int(np.argmax(np.diag(kk)))
    k = kk[:, j] / np.sqrt(kk[j, j] * (1.0 - c))
    k = k / np.sqrt(k @ k)
    if k @ sv < 0:
        k = -k
    return theta * k


def exp_so3(w):
    """Rotation matrix of a rotation vector (Rodrigues)."""
    w = np.asarray(w, float)
    theta = np.sqrt(w @ w)
    if theta < 1e-12:
        return np.eye(3) + _skew(w)
    K = _skew(w / theta)
    return np.eye(3) + np.sin(theta) * K + (1.0 - np.cos(theta)) * (K @ K)


def cayley(M):
    """cay(M) = (I - M)(I + M)^-1: rotation <-> skew matrix (an involution)."""
    eye = np.eye(3)
    return (eye - M) @ np.linalg.inv(eye + M)


def _cross(a, b):
    """Cross product of two 3-vectors (np.cross is slow on single vectors)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


def _geometry(points, faces):
    """Per face: edge vectors e1 = v1 - v0, e2 = v2 - v0, unit normal, area (F,)."""
    p0, p1, p2 = points[faces[:, 0]], points[faces[:, 1]], points[faces[:, 2]]
    cr = np.cross(p1 - p0, p2 - p1)  # = e1 x e2, length 2A
    area = 0.5 * np.linalg.norm(cr, axis=1)
    return p1 - p0, p2 - p0, cr / (2.0 * area[:, None]), area


def _volume(points, faces):
    return sum(points[i] @ _cross(points[j], points[k]) for i, j, k in faces) / 6.0


# --- section 6, step by step ------------------------------------------------------------

def umeyama(rest, deformed):
    """Similarity (R_g, s_g, t_g) minimising sum |s R v_i + t - v~_i|^2 (Umeyama 1991).

    The means of both the rest and the deformed cage are computed here, per call.
    """
    mu_r, mu_d = rest.mean(0), deformed.mean(0)
    xr, xd = rest - mu_r, deformed - mu_d
    n = len(rest)
    cov = xd.T @ xr / n
    U, D, Wt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Wt) < 0:
        S[2, 2] = -1.0
    R = U @ S @ Wt
    var_r = (xr ** 2).sum() / n
    s = np.trace(np.diag(D) @ S) / var_r
    t = mu_d - s * R @ mu_r
    return R, s, t


def _local_face_rotations(rest, deformed, faces, kind):
    """Unblended per-face rotations r_k."""
    E1, E2, N0, _ = _geometry(rest, faces)
    e1, e2, n, _ = _geometry(deformed, faces)
    out = []
    for k in range(len(faces)):
        if kind == "polar":
            M = np.column_stack([e1[k], e2[k], n[k]]) @ np.linalg.inv(
                np.column_stack([E1[k], E2[k], N0[k]]))
            U, _, Wt = np.linalg.svd(M)
            r = U @ Wt
            if np.linalg.det(r) < 0:  # cannot happen for a non-flipped face; be explicit
                raise ValueError("improper polar rotation")
        elif kind == "first_edge":
            t0, t = _unit(E1[k]), _unit(e1[k])
            F0 = np.column_stack([t0, _cross(N0[k], t0), N0[k]])
            F = np.column_stack([t, _cross(n[k], t), n[k]])
            r = F @ F0.T
        else:
            raise ValueError(kind)
        out.append(r)
    return np.array(out)


def face_rotations(rest, deformed, faces, R_g, blend, face_rotation, rotation_blend):
    """Blended face rotations R_k (F, 3, 3): R_g exp(blend log(R_g^T r_k)) or the Cayley form."""
    r = _local_face_rotations(rest, deformed, faces, face_rotation)
    out = []
    for rk in r:
        rel = R_g.T @ rk
        if rotation_blend == "log":
            out.append(R_g @ exp_so3(blend * log_so3(rel)))
        elif rotation_blend == "cayley":
            out.append(R_g @ cayley(blend * cayley(rel)))
        else:
            raise ValueError(rotation_blend)
    return np.array(out)


def vertex_rotations(rest, faces, R_faces, R_g, rotation_blend):
    """R_i: rest-area-weighted Lie-algebra average of the adjacent faces' R_k around R_g."""
    _, _, _, A0 = _geometry(rest, faces)
    if rotation_blend == "log":
        rel = [log_so3(R_g.T @ Rk) for Rk in R_faces]
    else:
        rel = [cayley(R_g.T @ Rk) for Rk in R_faces]
    rel = np.array(rel)
    out = []
    for i in range(len(rest)):
        around = np.nonzero((faces == i).any(axis=1))[0]  # the faces touching vertex i
        acc = np.tensordot(A0[around], rel[around], axes=1) / A0[around].sum()
        out.append(R_g @ (exp_so3(acc) if rotation_blend == "log" else cayley(acc)))
    return np.array(out)


def tangent_stretch(rest, deformed, faces, R_faces, face_rotation):
    """lambda_loc (F,): the tangent scale of each face.

    "polar": (sigma_1 + sigma_2)/2 of the 2x2 tangent deformation gradient, written in any
    orthonormal tangent frames of the rest and deformed face. "first_edge": the Reference-parity
    formula, tF = Ds Dm0 with the blended R_k and sqrt(|tF|_F^2 + 2 A/A0)/2.
    """
    E1, E2, N0, A0 = _geometry(rest, faces)
    e1, e2, n, A = _geometry(deformed, faces)
    out = []
    for k in range(len(faces)):
        if face_rotation == "polar":
            a0 = _unit(E1[k] + 0.3 * E2[k])  # deliberately not the first edge
            b0 = _cross(N0[k], a0)
            a = _unit(e2[k])
            b = _cross(n[k], a)
            Dm = np.array([[a0 @ E1[k], a0 @ E2[k]], [b0 @ E1[k], b0 @ E2[k]]])
            Ds = np.array([[a @ e1[k], a @ e2[k]], [b @ e1[k], b @ e2[k]]])
            sv = np.linalg.svd(Ds @ np.linalg.inv(Dm), compute_uv=False)
            out.append(0.5 * (sv[0] + sv[1]))
        else:
            t0 = _unit(E1[k])
            F0 = np.column_stack([t0, _cross(N0[k], t0), N0[k]])
            Ds = F0[:, :2].T @ R_faces[k].T @ np.column_stack([e1[k], e2[k]])
            Dm = F0[:, :2].T @ np.column_stack([E1[k], E2[k]])
            tF = Ds @ np.linalg.inv(Dm)
            out.append(0.5 * np.sqrt((tF ** 2).sum() + 2.0 * A[k] / A0[k]))
    return np.array(out)


def _vertex_normals(points, faces, A0):
    """normalize(sum over adjacent faces of A0_f (v1 - v0) x (v2 - v1))."""
    acc = np.zeros((len(points), 3))
    for k, (i, j, l) in enumerate(faces):
        cr = _cross(points[j] - points[i], points[l] - points[j])
        for v in (i, j, l):
            acc[v] += A0[k] * cr
    return acc / np.linalg.norm(acc, axis=1)[:, None]


def _solid_angle(a, b, c):
    det = a @ _cross(b, c)
    den = 1.0 + a @ b + b @ c + c @ a
    return 2.0 * np.arctan2(abs(det), den)


def _swept_volume(p, q):
    """Signed volume between the deformed face p (3 x 3) and the registered face q."""
    tris = [(p[0], p[1], p[2]), (q[2], q[1], q[0])]
    for quad in ((p[2], p[1], q[1], q[2]), (p[0], p[2], q[2], q[0]), (p[1], p[0], q[0], q[1])):
        tris += [(quad[0], quad[1], quad[2]), (quad[2], quad[3], quad[0])]
    return sum(t1 @ _cross(t2, t3) for t1, t2, t3 in tris) / 6.0


def bulge_measure(rest, deformed, faces, bulge_type, similarity):
    """beta_k (F,) of the normal stretch eta_k = lambda_k exp(gamma beta_k)."""
    _, _, _, A0 = _geometry(rest, faces)
    if bulge_type == "solid_angle":
        n0 = _vertex_normals(rest, faces, A0)
        n = _vertex_normals(deformed, faces, A0)
        out = [(_solid_angle(*n[f]) - _solid_angle(*n0[f])) / (4.0 * np.pi) for f in faces]
    elif bulge_type == "swept_volume":
        R_g, s_g, t_g = similarity
        reg = s_g * rest @ R_g.T + t_g
        V0 = _volume(rest, faces)
        out = [_swept_volume(deformed[f], reg[f]) / V0 for f in faces]
    else:
        raise ValueError(bulge_type)
    return np.array(out)


def tractions(lam, eta, nu):
    """s_k = 2 [(1 - nu) eta_k + 2 nu lambda_k] / (1 - 2 nu) (3D)."""
    return 2.0 * ((1.0 - nu) * eta + 2.0 * nu * lam) / (1.0 - 2.0 * nu)


def balance_forces(s, A0, R_faces, n0):
    """s - B^-1 A^T (A B^-1 A^T)^-1 A s, a_k = A0_k R_k n0_k the columns of A, B = diag(A0)."""
    A = np.column_stack([A0[k] * R_faces[k] @ n0[k] for k in range(len(s))])
    Binv = np.diag(1.0 / A0)
    return s - Binv @ A.T @ np.linalg.solve(A @ Binv @ A.T, A @ s)


def evaluate(T, K, deformed, n0, s, R_g, R_faces, R_vertices, use_global):
    """Section 6 step 8 for every point p, summing explicitly over vertices i and faces k.

    global: x~ = R_g [sum_i T_i R_g^T v~_i + sum_k K_k R_g^T tau_k], tau_k = s_k R_k n0_k;
    local:  x~ = (sum_i R_i T_i R_i^T)^-1 [sum_i R_i T_i R_i^T v~_i + sum_k R_k K_k s_k n0_k].
    """
    if use_global:
        tau = np.einsum("k,kab,kb->ka", s, R_faces, n0)
        inner = (np.einsum("piab,ib->pa", T, deformed @ R_g)      # rows R_g^T v~_i
                 + np.einsum("pkab,kb->pa", K, tau @ R_g))        # rows R_g^T tau_k
        return inner @ R_g.T
    return _local_formula(T, K, deformed, s[:, None] * n0, R_faces, R_vertices)


def _local_formula(T, K, deformed, sn0, R_faces, R_vertices):
    """(sum_i R_i T_i R_i^T)^-1 [sum_i R_i T_i R_i^T v~_i + sum_k R_k K_k s_k n0_k], any d."""
    RTR = R_vertices[None] @ T @ np.swapaxes(R_vertices, -1, -2)[None]   # (N, V, d, d)
    M = RTR.sum(axis=1)
    rhs = (np.einsum("piab,ib->pa", RTR, deformed)
           + np.einsum("pkab,kb->pa", R_faces[None] @ K, sn0))
    return np.linalg.solve(M, rhs[..., None])[..., 0]


def reference_deform(binding, deformed, *, poisson_ratio=0.0, bulge=0.0, blend=1.0,
                     bulge_type="solid_angle", force_balance=True, face_rotation="polar",
                     rotation_blend="log", matrices=None, cache=None, return_parts=False):
    """The whole of docs/theory.md section 6 for one frame of a 3D Somigliana binding.

    Parameters
    ----------
    binding : SomiglianaBinding (3D)
    deformed : (V, 3) float array
        Deformed cage vertices.
    poisson_ratio, bulge, blend, bulge_type, force_balance, face_rotation, rotation_blend
        As in :func:`usd_somigliana.deform`.
    matrices : ((N, V, 3, 3), (N, F, 3, 3)) arrays, optional
        ``binding.vertex_matrices(nu)`` and ``binding.face_matrices(nu)``, if already computed.
    cache : dict, optional
        Memo of the frame quantities (similarity, rotations, stretches, bulge measures), keyed
        by the options they depend on; reuse one dict only for the same binding and
        ``deformed`` (it only saves time).
    return_parts : bool
        Also return a dict of the intermediate quantities.

    Returns
    -------
    (N, 3) float64 array (and the dict when ``return_parts``).
    """
    nu = float(poisson_ratio)
    rest = np.asarray(binding.cage_points, float)
    faces = np.asarray(binding.cage_faces)
    deformed = np.asarray(deformed, float)
    memo = {} if cache is None else cache

    def get(key, make):
        if key not in memo:
            memo[key] = make()
        return memo[key]

    _, _, n0, A0 = get("rest", lambda: _geometry(rest, faces))
    R_g, s_g, t_g = get("similarity", lambda: umeyama(rest, deformed))
    rkey = (blend, face_rotation, rotation_blend)
    R_f = get(("R_faces",) + rkey, lambda: face_rotations(
        rest, deformed, faces, R_g, blend, face_rotation, rotation_blend))
    R_v = get(("R_vertices",) + rkey, lambda: vertex_rotations(
        rest, faces, R_f, R_g, rotation_blend))
    lam_loc = get(("lambda_loc",) + rkey, lambda: tangent_stretch(
        rest, deformed, faces, R_f, face_rotation))
    beta = get(("beta", bulge_type), lambda: bulge_measure(
        rest, deformed, faces, bulge_type, (R_g, s_g, t_g)))

    lam = blend * lam_loc + (1.0 - blend) * s_g
    eta = lam * np.exp(bulge * beta)
    s = tractions(lam, eta, nu)
    s_unbalanced = s.copy()
    if force_balance:
        s = balance_forces(s, A0, R_f, n0)

    if matrices is None:
        matrices = (binding.vertex_matrices(nu), binding.face_matrices(nu))
    T, K = matrices
    x = evaluate(T, K, deformed, n0, s, R_g, R_f, R_v, use_global=(blend == 0))
    if return_parts:
        return x, {"R_g": R_g, "s_g": s_g, "t_g": t_g, "R_faces": R_f, "R_vertices": R_v,
                   "lambda_loc": lam_loc, "lam": lam, "beta": beta, "eta": eta,
                   "s_unbalanced": s_unbalanced, "s": s}
    return x


# --- 2D ----------------------------------------------------------------------------------
#
# docs/theory.md gives the 2D specifics only in passing ("in 2D both are the rotation of the edge",
# the 2D bulge angle, d - 1 = 1 in s_k). Where it is silent this takes the analogue of the 3D
# text, each named where it is used: the tangent stretch is |e~| / |e| (the 1x1 tangent
# gradient), vertex normals are normalize(sum over the two edges of L0_e J^T e~_e) (the current
# edge vector turned outward, length L, weighted by the rest length), the swept area is the
# signed area of (v~0, v~1, r1, r0), and force balance weighs by rest lengths.

def _rot2(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s], [s, c]])


def _angle2(R):
    """The angle in (-pi, pi] of a 2x2 rotation."""
    return np.arctan2(R[1, 0] - R[0, 1], R[0, 0] + R[1, 1])


def _cayley2(M):
    eye = np.eye(2)
    return (eye - M) @ np.linalg.inv(eye + M)


def _edges2(points):
    e = np.roll(points, -1, axis=0) - points
    length = np.linalg.norm(e, axis=1)
    return e, length, np.c_[e[:, 1], -e[:, 0]] / length[:, None]  # outward for CCW


def umeyama_2d(rest, deformed):
    """2D Umeyama similarity (R_g, s_g, t_g), means computed per call."""
    mu_r, mu_d = rest.mean(0), deformed.mean(0)
    xr, xd = rest - mu_r, deformed - mu_d
    n = len(rest)
    U, D, Wt = np.linalg.svd(xd.T @ xr / n)
    S = np.eye(2)
    if np.linalg.det(U) * np.linalg.det(Wt) < 0:
        S[1, 1] = -1.0
    R = U @ S @ Wt
    s = np.trace(np.diag(D) @ S) / ((xr ** 2).sum() / n)
    return R, s, mu_d - s * R @ mu_r


def _rotations_2d(rest, deformed, R_g, blend, rotation_blend):
    """Blended edge rotations R_k and vertex rotations R_i (rest-length weighted), 2D."""
    V = len(rest)
    E, L0, _ = _edges2(rest)
    e, _, _ = _edges2(deformed)
    R_f, rel = [], []
    for k in range(V):
        r_k = _rot2(np.arctan2(e[k, 1], e[k, 0]) - np.arctan2(E[k, 1], E[k, 0]))
        if rotation_blend == "log":
            R_f.append(R_g @ _rot2(blend * _angle2(R_g.T @ r_k)))
            rel.append(_angle2(R_g.T @ R_f[-1]))
        else:
            R_f.append(R_g @ _cayley2(blend * _cayley2(R_g.T @ r_k)))
            rel.append(_cayley2(R_g.T @ R_f[-1]))
    R_v = []
    for i in range(V):
        around = (i - 1) % V, i  # the edges ending and starting at vertex i
        acc = sum(L0[k] * rel[k] for k in around) / sum(L0[k] for k in around)
        R_v.append(R_g @ (_rot2(acc) if rotation_blend == "log" else _cayley2(acc)))
    return np.array(R_f), np.array(R_v)


def _bulge_2d(rest, deformed, bulge_type, similarity):
    """beta_k (V,): angle change of the endpoint normals over 2 pi, or swept area / area."""
    V = len(rest)
    _, L0, _ = _edges2(rest)
    if bulge_type == "solid_angle":
        def normals(p):
            ee, _, _ = _edges2(p)
            acc = np.zeros((V, 2))
            for k in range(V):
                for i in (k, (k + 1) % V):
                    acc[i] += L0[k] * np.array([ee[k, 1], -ee[k, 0]])
            return acc / np.linalg.norm(acc, axis=1)[:, None]

        def angles(nv):
            out = []
            for k in range(V):
                a, b = nv[k], nv[(k + 1) % V]
                out.append(np.arctan2(a[0] * b[1] - a[1] * b[0], a @ b))
            return np.array(out)

        d = angles(normals(deformed)) - angles(normals(rest))
        d = np.pi - np.mod(np.pi - d, 2.0 * np.pi)  # wrapped to (-pi, pi]
        return d / (2.0 * np.pi)
    R_g, s_g, t_g = similarity
    reg = s_g * rest @ R_g.T + t_g

    def area(poly):
        x, y = poly[:, 0], poly[:, 1]
        return 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)

    rest_area = area(rest)
    return np.array([area(np.array([deformed[k], deformed[(k + 1) % V], reg[(k + 1) % V],
                                    reg[k]])) / rest_area for k in range(V)])


def reference_deform_2d(binding, deformed, *, poisson_ratio=0.0, bulge=0.0, blend=1.0,
                        bulge_type="solid_angle", force_balance=True, face_rotation="polar",
                        rotation_blend="log", matrices=None, cache=None, return_parts=False):
    """docs/theory.md section 6 for one frame of a 2D Somigliana binding (see the note above).

    Parameters and Returns as :func:`reference_deform`, with (V, 2) cages and (N, 2) points;
    ``face_rotation`` is accepted and, as the text says, changes nothing in 2D.
    """
    nu = float(poisson_ratio)
    rest = np.asarray(binding.cage_points, float)
    deformed = np.asarray(deformed, float)
    memo = {} if cache is None else cache

    def get(key, make):
        if key not in memo:
            memo[key] = make()
        return memo[key]

    _, L0, n0 = _edges2(rest)
    _, L, _ = _edges2(deformed)
    R_g, s_g, t_g = get("similarity", lambda: umeyama_2d(rest, deformed))
    R_f, R_v = get(("rotations", blend, rotation_blend),
                   lambda: _rotations_2d(rest, deformed, R_g, blend, rotation_blend))
    beta = get(("beta", bulge_type),
               lambda: _bulge_2d(rest, deformed, bulge_type, (R_g, s_g, t_g)))
    lam = blend * (L / L0) + (1.0 - blend) * s_g
    eta = lam * np.exp(bulge * beta)
    s = 2.0 * ((1.0 - nu) * eta + nu * lam) / (1.0 - 2.0 * nu)
    if force_balance:
        A = np.column_stack([L0[k] * R_f[k] @ n0[k] for k in range(len(s))])
        Binv = np.diag(1.0 / L0)
        s = s - Binv @ A.T @ np.linalg.solve(A @ Binv @ A.T, A @ s)

    if matrices is None:
        matrices = (binding.vertex_matrices(nu), binding.face_matrices(nu))
    T, K = matrices
    if blend == 0:
        tau = np.einsum("k,kab,kb->ka", s, R_f, n0)
        x = (np.einsum("piab,ib->pa", T, deformed @ R_g)
             + np.einsum("pkab,kb->pa", K, tau @ R_g)) @ R_g.T
    else:
        x = _local_formula(T, K, deformed, s[:, None] * n0, R_f, R_v)
    if return_parts:
        return x, {"R_g": R_g, "s_g": s_g, "t_g": t_g, "R_faces": R_f, "R_vertices": R_v,
                   "lam": lam, "beta": beta, "eta": eta, "s": s}
    return x
