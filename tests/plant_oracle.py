"""The plant's kernels as they were before the batch layout (sitl.plant.dynamics up to c451bfe): one vehicle at a time,
in plain Python (no numba), so a test can hold the structure-of-arrays kernels to the per-vehicle arithmetic bit
for bit. Python's float operations and `math` functions are the same IEEE-754 double operations and libm calls
numba compiles (without fastmath, no contraction into fused multiply-adds), so equal inputs give equal bits.
"""
from __future__ import annotations

import math

from sitl.plant.dynamics import (GROUND_CONTACT, GROUND_PAPER, MODEL_PAPER, MODEL_RIGID, NC, P_B, P_D, P_G, P_GC,
                           P_GK, P_GMU, P_GPTS, P_GREACH, P_GROUND, P_GVS, P_IXX, P_IYY, P_IZZ, P_JR, P_KDRAG,
                           P_L, P_M, P_OMAX, P_TC, P_ZCP, U_CMD, U_EFF, U_EFFD, U_FEXT, U_TEXT, U_WIND)


def _trig(s):
    """(sin phi, cos phi, sin theta, cos theta, sin psi, cos psi) of a paper-model state."""
    return math.sin(s[3]), math.cos(s[3]), math.sin(s[4]), math.cos(s[4]), math.sin(s[5]), math.cos(s[5])


def _rot(model, s, trig):
    """Row-major body(FLU)->world(NWU) rotation matrix of state s as a 9-tuple (`trig`: `_trig(s)`, paper model)."""
    if model == MODEL_PAPER:
        sf, cf, st, ct, sp, cp = trig
        return (cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf,
                sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf,
                -st, ct * sf, ct * cf)
    w, x, y, z = s[6], s[7], s[8], s[9]
    return (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y))


def _forces(model, s, u, P, trig):
    """Rotor wrench and disturbance wrench: (U1, U2, U3, U4, Omega_gyro, Fd (3, world), Td (3, body)), and the
    rotation matrix of s (9-tuple) that the drag torque needed (`trig`: `_trig(s)`, paper model)."""
    b = P[P_B]
    if model == MODEL_PAPER:
        w1, w2, w3, w4 = s[12], s[13], s[14], s[15]
    else:
        w1, w2, w3, w4 = s[13], s[14], s[15], s[16]
    f1 = u[U_EFF + 0] * b * w1 * w1
    f2 = u[U_EFF + 1] * b * w2 * w2
    f3 = u[U_EFF + 2] * b * w3 * w3
    f4 = u[U_EFF + 3] * b * w4 * w4
    L = P[P_L]
    o0 = f1 + f2 + f3 + f4
    o1 = L * (f4 - f2)
    o2 = L * (f3 - f1)
    o3 = P[P_D] * (u[U_EFFD + 1] * w2 * w2 + u[U_EFFD + 3] * w4 * w4
                   - u[U_EFFD + 0] * w1 * w1 - u[U_EFFD + 2] * w3 * w3)
    o4 = w2 + w4 - w1 - w3
    # quadratic drag on the air-relative velocity (world), applied at a centre of pressure above the CG
    if model == MODEL_PAPER:
        vx, vy, vz = s[6], s[7], s[8]
    else:
        vx, vy, vz = s[3], s[4], s[5]
    rx, ry, rz = vx - u[U_WIND], vy - u[U_WIND + 1], vz - u[U_WIND + 2]
    k = P[P_KDRAG] * math.sqrt(rx * rx + ry * ry + rz * rz)
    o5 = -k * rx + u[U_FEXT]
    o6 = -k * ry + u[U_FEXT + 1]
    o7 = -k * rz + u[U_FEXT + 2]
    # drag force in body axes for its torque r_cp x F, r_cp = (0, 0, z_cp)
    R = _rot(model, s, trig)
    fbx = R[0] * (-k * rx) + R[3] * (-k * ry) + R[6] * (-k * rz)
    fby = R[1] * (-k * rx) + R[4] * (-k * ry) + R[7] * (-k * rz)
    zcp = P[P_ZCP]
    o8 = -zcp * fby + u[U_TEXT]
    o9 = zcp * fbx + u[U_TEXT + 1]
    o10 = u[U_TEXT + 2]
    return (o0, o1, o2, o3, o4, o5, o6, o7, o8, o9, o10), R


def _body_rates(model, s, trig):
    """Body rates (p, q, r) of state s, rad/s: the rigid model's state, or the paper model's Euler rates mapped by
    omega = W(eta) eta_dot (`trig`: `_trig(s)`)."""
    if model == MODEL_PAPER:
        sf, cf, st, ct = trig[0], trig[1], trig[2], trig[3]
        dphi, dth, dpsi = s[9], s[10], s[11]
        return dphi - st * dpsi, cf * dth + sf * ct * dpsi, -sf * dth + cf * ct * dpsi
    return s[10], s[11], s[12]


def _contact(model, s, P, R, trig):
    """Ground-contact wrench of state s: (Fx, Fy, Fz) world N, (Tx, Ty, Tz) body N m, and whether any point pushes.
    Each body point r below Z = 0 (depth d) with velocity v_f = v + R (omega x r) gets N = max(0, k d - c v_fz)
    and the friction -mu N v_t / max(|v_t|, v_slip) (v_t: its horizontal velocity; linear below the slip speed,
    Coulomb above); the moment of F is r x (R^T F)."""
    iv = 6 if model == MODEL_PAPER else 3
    vx, vy, vz = s[iv], s[iv + 1], s[iv + 2]
    p, q, r = _body_rates(model, s, trig)
    k, c, mu, vslip = P[P_GK], P[P_GC], P[P_GMU], P[P_GVS]
    fx = fy = fz = tx = ty = tz = 0.0
    touching = False
    for i in range(NC):
        j = P_GPTS + 3 * i
        bx, by, bz = P[j], P[j + 1], P[j + 2]
        z = s[2] + R[6] * bx + R[7] * by + R[8] * bz
        if z >= 0.0:
            continue
        ox, oy, oz = q * bz - r * by, r * bx - p * bz, p * by - q * bx  # omega x r, body
        ux = vx + R[0] * ox + R[1] * oy + R[2] * oz
        uy = vy + R[3] * ox + R[4] * oy + R[5] * oz
        uz = vz + R[6] * ox + R[7] * oy + R[8] * oz
        n = -k * z - c * uz
        if n <= 0.0:  # the gear never pulls: a point that leaves faster than it springs back is free
            continue
        touching = True
        slip = math.sqrt(ux * ux + uy * uy)
        g = mu * n / (slip if slip > vslip else vslip)
        gx, gy = -g * ux, -g * uy
        fx += gx
        fy += gy
        fz += n
        bfx = R[0] * gx + R[3] * gy + R[6] * n
        bfy = R[1] * gx + R[4] * gy + R[7] * n
        bfz = R[2] * gx + R[5] * gy + R[8] * n
        tx += by * bfz - bz * bfy
        ty += bz * bfx - bx * bfz
        tz += bx * bfy - by * bfx
    return fx, fy, fz, tx, ty, tz, touching


def _rhs(model, s, u, P, ds):
    """State derivative ds of one vehicle; returns the `_forces` wrench (11-tuple)."""
    if model == MODEL_PAPER:
        trig = _trig(s)
    else:
        trig = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    w, R = _forces(model, s, u, P, trig)
    U1, U2, U3, U4, Og = w[0], w[1], w[2], w[3], w[4]
    m, g = P[P_M], P[P_G]
    Ixx, Iyy, Izz, Jr = P[P_IXX], P[P_IYY], P[P_IZZ], P[P_JR]
    omax, tc = P[P_OMAX], P[P_TC]
    if model == MODEL_PAPER:
        sf, cf, st, ct, sp, cp = trig
        ds[0], ds[1], ds[2] = s[6], s[7], s[8]
        ds[3], ds[4], ds[5] = s[9], s[10], s[11]
        ds[6] = (cf * st * cp + sf * sp) * U1 / m + w[5] / m
        ds[7] = (cf * st * sp - sf * cp) * U1 / m + w[6] / m
        ds[8] = (cf * ct) * U1 / m - g + w[7] / m
        pd, td, yd = s[9], s[10], s[11]
        ds[9] = td * yd * (Iyy - Izz) / Ixx - (Jr / Ixx) * td * Og + U2 / Ixx + w[8] / Ixx
        ds[10] = pd * yd * (Izz - Ixx) / Iyy + (Jr / Iyy) * pd * Og + U3 / Iyy + w[9] / Iyy
        ds[11] = td * pd * (Ixx - Iyy) / Izz + U4 / Izz + w[10] / Izz
        k0 = 12
    else:  # R: the rotation matrix of s, from _forces
        ds[0], ds[1], ds[2] = s[3], s[4], s[5]
        ds[3] = R[2] * U1 / m + w[5] / m
        ds[4] = R[5] * U1 / m + w[6] / m
        ds[5] = R[8] * U1 / m - g + w[7] / m
        qw, qx, qy, qz = s[6], s[7], s[8], s[9]
        p, q, r = s[10], s[11], s[12]
        ds[6] = 0.5 * (-qx * p - qy * q - qz * r)
        ds[7] = 0.5 * (qw * p + qy * r - qz * q)
        ds[8] = 0.5 * (qw * q + qz * p - qx * r)
        ds[9] = 0.5 * (qw * r + qx * q - qy * p)
        # I w' = tau - w x (I w) - w x (J_r Omega e3)
        hz = Jr * Og
        ds[10] = (U2 + w[8] - (q * Izz * r - r * Iyy * q) - q * hz) / Ixx
        ds[11] = (U3 + w[9] - (r * Ixx * p - p * Izz * r) + p * hz) / Iyy
        ds[12] = (U4 + w[10] - (p * Iyy * q - q * Ixx * p)) / Izz
        k0 = 13
    for i in range(4):
        c = u[U_CMD + i]
        c = 0.0 if c < 0.0 else (omax if c > omax else c)
        ds[k0 + i] = (c - s[k0 + i]) / tc
    # the ground's reaction: one compare per stage unless the contact model is on and a point can reach Z = 0;
    # added only while a point pushes, so a vehicle in the air computes exactly what it would on the paper ground
    if P[P_GROUND] == GROUND_CONTACT and s[2] <= P[P_GREACH]:
        fc = _contact(model, s, P, R, trig)
        if fc[6]:
            iv, ir = (6, 9) if model == MODEL_PAPER else (3, 10)
            ds[iv] += fc[0] / m
            ds[iv + 1] += fc[1] / m
            ds[iv + 2] += fc[2] / m
            ds[ir] += fc[3] / Ixx
            ds[ir + 1] += fc[4] / Iyy
            ds[ir + 2] += fc[5] / Izz
    return w


def _ground(model, s, P):
    """The paper's flat ground at Z = 0: a vehicle that touches it and moves down stops and sits level-free (no
    bounce)."""
    if P[P_GROUND] != GROUND_PAPER or s[2] > 0.0:
        return
    s[2] = 0.0
    iv = 6 if model == MODEL_PAPER else 3
    if s[iv + 2] < 0.0:
        s[iv] = 0.0
        s[iv + 1] = 0.0
        s[iv + 2] = 0.0
        ir = 9 if model == MODEL_PAPER else 10
        s[ir] = 0.0
        s[ir + 1] = 0.0
        s[ir + 2] = 0.0


def step(model, S, P, U, dt, nsub):  # noqa: C901 (the old kernel, kept as it was)
    """Advance every vehicle of S (n, NS) in place by dt seconds with nsub RK4 substeps, inputs U held."""
    n, ns = S.shape
    h = dt / nsub
    k1 = [0.0] * ns
    k2 = [0.0] * ns
    k3 = [0.0] * ns
    k4 = [0.0] * ns
    tmp = [0.0] * ns
    P = [float(x) for x in P]
    for v in range(n):
        s = [float(x) for x in S[v]]  # Python floats: the same doubles, without numpy's scalar overhead
        u = [float(x) for x in U[v]]
        for _ in range(nsub):
            _rhs(model, s, u, P, k1)
            for i in range(ns):
                tmp[i] = s[i] + 0.5 * h * k1[i]
            _rhs(model, tmp, u, P, k2)
            for i in range(ns):
                tmp[i] = s[i] + 0.5 * h * k2[i]
            _rhs(model, tmp, u, P, k3)
            for i in range(ns):
                tmp[i] = s[i] + h * k3[i]
            _rhs(model, tmp, u, P, k4)
            for i in range(ns):
                s[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
            if model == MODEL_RIGID:
                nq = math.sqrt(s[6] * s[6] + s[7] * s[7] + s[8] * s[8] + s[9] * s[9])
                for i in range(6, 10):
                    s[i] /= nq
            _ground(model, s, P)
        S[v] = s
