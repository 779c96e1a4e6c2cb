"""The compiled quadrature of the reference coordinates (:mod:`usd_somigliana.reference`):
raw moments per (point, face, corner) of a triangle rule on every face."""

from __future__ import annotations

import math

import numba as nb


@nb.njit(parallel=True, cache=True)
def moments_kernel(cage_points, cage_faces, normals, areas, hats, wref, points, full,
                    a_out, b_out, c_out, p_out, q_out):
    """Raw quadrature moments per (point, face, corner); see :func:`usd_somigliana.reference._moments` for their
    meaning."""
    n = points.shape[0]
    nf = cage_faces.shape[0]
    nq = hats.shape[0]
    for ip in nb.prange(n):
        x0, x1, x2 = points[ip, 0], points[ip, 1], points[ip, 2]
        for f in range(nf):
            i0, i1, i2 = cage_faces[f, 0], cage_faces[f, 1], cage_faces[f, 2]
            # corners relative to x: y - x = h0 e0 + h1 e1 + h2 e2 (the hats sum to 1)
            e00 = cage_points[i0, 0] - x0
            e01 = cage_points[i0, 1] - x1
            e02 = cage_points[i0, 2] - x2
            e10 = cage_points[i1, 0] - x0
            e11 = cage_points[i1, 1] - x1
            e12 = cage_points[i1, 2] - x2
            e20 = cage_points[i2, 0] - x0
            e21 = cage_points[i2, 1] - x1
            e22 = cage_points[i2, 2] - x2
            n0, n1, n2 = normals[f, 0], normals[f, 1], normals[f, 2]
            area = areas[f]
            sp = 0.0
            a0 = a1 = a2 = 0.0
            if not full:
                for q in range(nq):
                    h0, h1, h2 = hats[q, 0], hats[q, 1], hats[q, 2]
                    r0 = h0 * e00 + h1 * e10 + h2 * e20
                    r1 = h0 * e01 + h1 * e11 + h2 * e21
                    r2 = h0 * e02 + h1 * e12 + h2 * e22
                    ir = 1.0 / math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
                    w = wref[q] * ir
                    sp += w
                    ga = w * ir * ir * (r0 * n0 + r1 * n1 + r2 * n2)
                    a0 += h0 * ga
                    a1 += h1 * ga
                    a2 += h2 * ga
                p_out[ip, f] = area * sp
                a_out[ip, f, 0] = area * a0
                a_out[ip, f, 1] = area * a1
                a_out[ip, f, 2] = area * a2
                continue
            # full: per corner k, b_k (3) and c_k (6); per face q (6)
            b00 = b01 = b02 = b10 = b11 = b12 = b20 = b21 = b22 = 0.0
            c00 = c01 = c02 = c03 = c04 = c05 = 0.0
            c10 = c11 = c12 = c13 = c14 = c15 = 0.0
            c20 = c21 = c22 = c23 = c24 = c25 = 0.0
            q0 = q1 = q2 = q3 = q4 = q5 = 0.0
            for q in range(nq):
                h0, h1, h2 = hats[q, 0], hats[q, 1], hats[q, 2]
                r0 = h0 * e00 + h1 * e10 + h2 * e20
                r1 = h0 * e01 + h1 * e11 + h2 * e21
                r2 = h0 * e02 + h1 * e12 + h2 * e22
                ir = 1.0 / math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
                w = wref[q] * ir
                sp += w
                gb = w * ir * ir
                ga = gb * (r0 * n0 + r1 * n1 + r2 * n2)
                gc = ga * ir * ir
                a0 += h0 * ga
                a1 += h1 * ga
                a2 += h2 * ga
                v0, v1, v2 = gb * r0, gb * r1, gb * r2
                b00 += h0 * v0
                b01 += h0 * v1
                b02 += h0 * v2
                b10 += h1 * v0
                b11 += h1 * v1
                b12 += h1 * v2
                b20 += h2 * v0
                b21 += h2 * v1
                b22 += h2 * v2
                s0, s1, s2 = r0 * r0, r1 * r1, r2 * r2
                s3, s4, s5 = r0 * r1, r0 * r2, r1 * r2
                q0 += gb * s0
                q1 += gb * s1
                q2 += gb * s2
                q3 += gb * s3
                q4 += gb * s4
                q5 += gb * s5
                g = h0 * gc
                c00 += g * s0
                c01 += g * s1
                c02 += g * s2
                c03 += g * s3
                c04 += g * s4
                c05 += g * s5
                g = h1 * gc
                c10 += g * s0
                c11 += g * s1
                c12 += g * s2
                c13 += g * s3
                c14 += g * s4
                c15 += g * s5
                g = h2 * gc
                c20 += g * s0
                c21 += g * s1
                c22 += g * s2
                c23 += g * s3
                c24 += g * s4
                c25 += g * s5
            p_out[ip, f] = area * sp
            a_out[ip, f, 0] = area * a0
            a_out[ip, f, 1] = area * a1
            a_out[ip, f, 2] = area * a2
            b_out[ip, f, 0, 0] = area * b00
            b_out[ip, f, 0, 1] = area * b01
            b_out[ip, f, 0, 2] = area * b02
            b_out[ip, f, 1, 0] = area * b10
            b_out[ip, f, 1, 1] = area * b11
            b_out[ip, f, 1, 2] = area * b12
            b_out[ip, f, 2, 0] = area * b20
            b_out[ip, f, 2, 1] = area * b21
            b_out[ip, f, 2, 2] = area * b22
            c_out[ip, f, 0, 0] = area * c00
            c_out[ip, f, 0, 1] = area * c01
            c_out[ip, f, 0, 2] = area * c02
            c_out[ip, f, 0, 3] = area * c03
            c_out[ip, f, 0, 4] = area * c04
            c_out[ip, f, 0, 5] = area * c05
            c_out[ip, f, 1, 0] = area * c10
            c_out[ip, f, 1, 1] = area * c11
            c_out[ip, f, 1, 2] = area * c12
            c_out[ip, f, 1, 3] = area * c13
            c_out[ip, f, 1, 4] = area * c14
            c_out[ip, f, 1, 5] = area * c15
            c_out[ip, f, 2, 0] = area * c20
            c_out[ip, f, 2, 1] = area * c21
            c_out[ip, f, 2, 2] = area * c22
            c_out[ip, f, 2, 3] = area * c23
            c_out[ip, f, 2, 4] = area * c24
            c_out[ip, f, 2, 5] = area * c25
            q_out[ip, f, 0] = area * q0
            q_out[ip, f, 1] = area * q1
            q_out[ip, f, 2] = area * q2
            q_out[ip, f, 3] = area * q3
            q_out[ip, f, 4] = area * q4
            q_out[ip, f, 5] = area * q5
