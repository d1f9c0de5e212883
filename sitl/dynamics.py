"""Quadrotor plant: the paper's model (1)-(6) and a rigid-body model, both with first-order rotor lag, RK4.

Frames: the paper's Z-up world (NWU: X north, Y west, Z up) and body FLU; MAVLink conversion is in
`l1quad.frames`, never here. Rotors in the "+" layout of the paper: 1 front (+x), 2 right (-y), 3 back (-x),
4 left (+y); 1 and 3 spin one way, 2 and 4 the other, so that U2 = L (f4 - f2), U3 = L (f3 - f1),
U4 = d (eff2 W2^2 + eff4 W4^2 - eff1 W1^2 - eff3 W3^2) / ... (drag torque), and the rotor gyroscopic momentum is
J_r * Omega * e3 with Omega = W2 + W4 - W1 - W3.

The kernels are numba-compiled loops over a leading batch axis (n vehicles): one implementation serves the single
vehicle of the simulator process (n = 1) and the sweeps. Arrays, all float64:

* `S` state, shape (n, NS_PAPER) or (n, NS_RIGID):
  paper: [X Y Z (m), phi theta psi (rad), Xd Yd Zd (m/s), phid thetad psid (rad/s), W1..W4 (rad/s)]
  rigid: [X Y Z (m), Xd Yd Zd (m/s), qw qx qy qz (body FLU -> world NWU), p q r (rad/s, body FLU), W1..W4]
* `P` plant parameters, shape (NP,), indices P_* below (SI units); P[P_GROUND] selects the ground (GROUNDS):
  none, the paper's clamp at Z = 0 (`_ground`, after every substep), or the landing-gear contact (`_contact`: NC
  body points, P_GPTS.., each a spring-damper normal force and regularized Coulomb friction, docs/ground.md).
* `U` inputs held over the step, shape (n, NU): rotor-speed commands (rad/s, 4), thrust effectiveness (4, 1 =
  healthy), drag-torque effectiveness (4), external force (N, world, 3), external torque (N m, body, 3),
  wind velocity (m/s, world, 3).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

MODEL_PAPER = 0
MODEL_RIGID = 1
MODELS = {"paper": MODEL_PAPER, "rigid-body": MODEL_RIGID}

NS_PAPER = 16
NS_RIGID = 17

# parameter indices
P_M, P_L, P_IXX, P_IYY, P_IZZ, P_JR, P_B, P_D, P_TC, P_G, P_KDRAG, P_OMAX, P_GROUND, P_ZCP = range(14)
# ground contact: stiffness (N/m) and damping (N s/m) per point, friction coefficient, slip speed (m/s) below which
# friction is linear, reach (m: no point is farther from the CG), then NC body points (x, y, z in m, FLU)
P_GK, P_GC, P_GMU, P_GVS, P_GREACH, P_GPTS = range(14, 20)
NC = 8  # four landing-gear feet, then the four arm tips (a vehicle that tipped over lies on its arms)
NP = P_GPTS + 3 * NC

# ground models (P[P_GROUND])
GROUND_NONE, GROUND_PAPER, GROUND_CONTACT = 0.0, 1.0, 2.0
GROUNDS = {"contact": GROUND_CONTACT, "paper": GROUND_PAPER, "none": GROUND_NONE}

# input indices
U_CMD, U_EFF, U_EFFD, U_FEXT, U_TEXT, U_WIND = 0, 4, 8, 12, 15, 18
NU = 21

# truth (observation) indices
T_POS, T_VEL, T_ETA, T_QUAT, T_RATES, T_ETAD, T_OMEGA, T_ACC, T_FDIST, T_TDIST = 0, 3, 6, 9, 13, 16, 19, 23, 26, 29
NT = 32


def state_size(model: int) -> int:
    """Length of one vehicle's state vector for `model`."""
    return NS_PAPER if model == MODEL_PAPER else NS_RIGID


# The per-vehicle helpers below return their results as tuples of floats: scratch arrays allocated inside them
# (as they were) cost an allocation and NRT reference-count calls per RK4 stage, which used to be most of the
# plant's time; with plain values LLVM inlines them into the kernels. The paper model's sines and cosines are
# computed once per stage (`_trig`, shared by the rotation matrix and the translational dynamics). The
# arithmetic, and so every result, is unchanged bit for bit.

@njit(cache=True)
def _trig(s):
    """(sin phi, cos phi, sin theta, cos theta, sin psi, cos psi) of a paper-model state."""
    return math.sin(s[3]), math.cos(s[3]), math.sin(s[4]), math.cos(s[4]), math.sin(s[5]), math.cos(s[5])


@njit(cache=True)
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


@njit(cache=True)
def _rotation(model, s, R):
    """Row-major body(FLU)->world(NWU) rotation matrix of state s into R (9,)."""
    r = _rot(model, s, _trig(s) if model == MODEL_PAPER else (0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    for i in range(9):
        R[i] = r[i]


@njit(cache=True, fastmath=False)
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


@njit(cache=True)
def _body_rates(model, s, trig):
    """Body rates (p, q, r) of state s, rad/s: the rigid model's state, or the paper model's Euler rates mapped by
    omega = W(eta) eta_dot (`trig`: `_trig(s)`)."""
    if model == MODEL_PAPER:
        sf, cf, st, ct = trig[0], trig[1], trig[2], trig[3]
        dphi, dth, dpsi = s[9], s[10], s[11]
        return dphi - st * dpsi, cf * dth + sf * ct * dpsi, -sf * dth + cf * ct * dpsi
    return s[10], s[11], s[12]


@njit(cache=True)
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


@njit(cache=True)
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


@njit(cache=True)
def rhs(model, s, u, P, ds):
    """State derivative ds of one vehicle (see module docstring for layouts)."""
    _rhs(model, s, u, P, ds)


@njit(cache=True)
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


@njit(cache=True)
def step(model, S, P, U, dt, nsub):
    """Advance every vehicle of S (n, NS) in place by dt seconds with nsub RK4 substeps, inputs U held."""
    n, ns = S.shape
    h = dt / nsub
    k1 = np.empty(ns)
    k2 = np.empty(ns)
    k3 = np.empty(ns)
    k4 = np.empty(ns)
    tmp = np.empty(ns)
    for v in range(n):
        s = S[v]
        u = U[v]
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


@njit(cache=True)
def observe(model, S, P, U, T):
    """Ground truth of every vehicle into T (n, NT): pos, vel, Euler (ZYX), quaternion, body rates, Euler rates,
    rotor speeds, world acceleration (with the ground's reaction: the accelerometer reads it), disturbance force
    (world, N) and torque (body, N m; without the ground's reaction); Z-up frames."""
    n = S.shape[0]
    ds = np.empty(S.shape[1])
    for v in range(n):
        s = S[v]
        t = T[v]
        w = _rhs(model, s, U[v], P, ds)  # also the _forces wrench of s
        if model == MODEL_PAPER:
            phi, th, psi = s[3], s[4], s[5]
            for i in range(3):
                t[T_POS + i] = s[i]
                t[T_VEL + i] = s[6 + i]
                t[T_ETA + i] = s[3 + i]
                t[T_ETAD + i] = s[9 + i]
                t[T_ACC + i] = ds[6 + i]
            cr, sr = math.cos(phi / 2), math.sin(phi / 2)
            cp, sp = math.cos(th / 2), math.sin(th / 2)
            cy, sy = math.cos(psi / 2), math.sin(psi / 2)
            t[T_QUAT] = cr * cp * cy + sr * sp * sy
            t[T_QUAT + 1] = sr * cp * cy - cr * sp * sy
            t[T_QUAT + 2] = cr * sp * cy + sr * cp * sy
            t[T_QUAT + 3] = cr * cp * sy - sr * sp * cy
            # body rates consistent with the Euler rates: omega = W(eta) eta_dot
            t[T_RATES], t[T_RATES + 1], t[T_RATES + 2] = _body_rates(model, s, _trig(s))
            for i in range(4):
                t[T_OMEGA + i] = s[12 + i]
        else:
            qw, qx, qy, qz = s[6], s[7], s[8], s[9]
            phi = math.atan2(2 * (qw * qx + qy * qz), 1 - 2 * (qx * qx + qy * qy))
            sn = 2 * (qw * qy - qz * qx)
            sn = 1.0 if sn > 1.0 else (-1.0 if sn < -1.0 else sn)
            th = math.asin(sn)
            psi = math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
            p, q, r = s[10], s[11], s[12]
            ct = math.cos(th)
            ct = ct if abs(ct) > 1e-6 else 1e-6
            tt = math.sin(th) / ct
            sf, cf = math.sin(phi), math.cos(phi)
            for i in range(3):
                t[T_POS + i] = s[i]
                t[T_VEL + i] = s[3 + i]
                t[T_ACC + i] = ds[3 + i]
                t[T_RATES + i] = s[10 + i]
            t[T_ETA], t[T_ETA + 1], t[T_ETA + 2] = phi, th, psi
            t[T_ETAD] = p + sf * tt * q + cf * tt * r
            t[T_ETAD + 1] = cf * q - sf * r
            t[T_ETAD + 2] = (sf * q + cf * r) / ct
            for i in range(4):
                t[T_QUAT + i] = s[6 + i]
                t[T_OMEGA + i] = s[13 + i]
        for i in range(3):
            t[T_FDIST + i] = w[5 + i]
            t[T_TDIST + i] = w[8 + i]


def initial_state(model: int, pos=(0.0, 0.0, 0.0), yaw: float = 0.0, rotor_radps: float = 0.0) -> np.ndarray:
    """One vehicle at rest at `pos` (m, Z-up) with heading `yaw` (rad) and all rotors at `rotor_radps`."""
    s = np.zeros(state_size(model))
    s[0:3] = pos
    if model == MODEL_PAPER:
        s[5] = yaw
        s[12:16] = rotor_radps
    else:
        s[6] = math.cos(yaw / 2)
        s[9] = math.sin(yaw / 2)
        s[13:17] = rotor_radps
    return s


def healthy_inputs(n: int = 1) -> np.ndarray:
    """Inputs (n, NU): no command, all rotors fully effective, no disturbance, calm air."""
    U = np.zeros((n, NU))
    U[:, U_EFF:U_EFF + 4] = 1.0
    U[:, U_EFFD:U_EFFD + 4] = 1.0
    return U
