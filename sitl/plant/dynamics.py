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

from sitl.plant.layout import (  # noqa: F401 (re-exported: the layout is part of this module's interface)
    MODEL_PAPER, MODEL_RIGID, MODELS, NS_PAPER, NS_RIGID, P_M, P_L, P_IXX, P_IYY, P_IZZ, P_JR, P_B, P_D, P_TC, P_G,
    P_KDRAG, P_OMAX, P_GROUND, P_ZCP, P_GK, P_GC, P_GMU, P_GVS, P_GREACH, P_GPTS, NC, NP, GROUND_NONE,
    GROUND_PAPER, GROUND_CONTACT, GROUNDS, U_CMD, U_EFF, U_EFFD, U_FEXT, U_TEXT, U_WIND, NU, T_POS, T_VEL, T_ETA,
    T_QUAT, T_RATES, T_ETAD, T_OMEGA, T_ACC, T_FDIST, T_TDIST, NT, state_size)
from sitl.plant.geometry import (  # noqa: F401 (re-exported, as the layout)
    _trig, _rot_euler, _rot_quat, _rot, _rotation, _body_rates, _contact)

# ---------------------------------------------------------------------------------------------------------------
# The batch kernels. The vehicles are integrated CHUNK at a time in structure-of-arrays scratch: flat arrays in
# which element r of vehicle j sits at r * CHUNK + j (CHUNK a compile-time constant, so LLVM sees each array as
# one block and needs a handful of overlap checks, not one per row), substeps outside and vehicles innermost.
# The inner loop of each RK4 stage is the same straight-line arithmetic for every vehicle, which LLVM vectorizes
# across vehicles. Each vehicle's operations are those of the per-vehicle code before (same order, no fastmath),
# so its bits do not depend on n. What does not vectorize has a loop of its own: the paper model's sines and
# cosines (libm calls: numba has no bit-exact vector versions here) and the contact ground's forces (only for the
# vehicles whose gear can reach the ground). error_model="numpy": float division is IEEE (numba's
# ZeroDivisionError check would stop the vectorizer); every divisor is a positive parameter or a norm.

CHUNK = 16
NZ = 26  # per-vehicle scratch of a stage: trig (6), rotation matrix (9), wrench (11)
_KERNEL = dict(cache=True, error_model="numpy")
_INLINE = dict(_KERNEL, inline="always")
# for kernels that allocate nothing and return no array: no atomic reference counts, they guard nothing (docs/speed.md)
_NO_NRT = dict(_KERNEL, _nrt=False)


@njit(**_INLINE)
def _params(P):
    """The parameters a stage reads, as values (loads from P inside the loop would need overlap checks too)."""
    return (P[P_M], P[P_L], P[P_IXX], P[P_IYY], P[P_IZZ], P[P_JR], P[P_B], P[P_D], P[P_TC], P[P_G], P[P_KDRAG],
            P[P_OMAX], P[P_ZCP])


@njit(**_INLINE)
def _lane_wrench(X, Ub, j, C, w0, iv, pp, R):
    """Rotor and disturbance wrench of vehicle j (lane stride C; rotor speeds at row w0, velocity at iv, `_params`
    pp, R its rotation matrix): (U1, U2, U3, U4, Omega_gyro, Fd (3, world), Td (3, body))."""
    b, L = pp[6], pp[1]
    w1, w2, w3, w4 = X[w0 * C + j], X[(w0 + 1) * C + j], X[(w0 + 2) * C + j], X[(w0 + 3) * C + j]
    f1 = Ub[(U_EFF + 0) * C + j] * b * w1 * w1
    f2 = Ub[(U_EFF + 1) * C + j] * b * w2 * w2
    f3 = Ub[(U_EFF + 2) * C + j] * b * w3 * w3
    f4 = Ub[(U_EFF + 3) * C + j] * b * w4 * w4
    o3 = pp[7] * (Ub[(U_EFFD + 1) * C + j] * w2 * w2 + Ub[(U_EFFD + 3) * C + j] * w4 * w4
                  - Ub[(U_EFFD + 0) * C + j] * w1 * w1 - Ub[(U_EFFD + 2) * C + j] * w3 * w3)
    # quadratic drag on the air-relative velocity (world), applied at a centre of pressure above the CG
    rx = X[iv * C + j] - Ub[U_WIND * C + j]
    ry = X[(iv + 1) * C + j] - Ub[(U_WIND + 1) * C + j]
    rz = X[(iv + 2) * C + j] - Ub[(U_WIND + 2) * C + j]
    k = pp[10] * math.sqrt(rx * rx + ry * ry + rz * rz)
    # drag force in body axes for its torque r_cp x F, r_cp = (0, 0, z_cp)
    fbx = R[0] * (-k * rx) + R[3] * (-k * ry) + R[6] * (-k * rz)
    fby = R[1] * (-k * rx) + R[4] * (-k * ry) + R[7] * (-k * rz)
    zcp = pp[12]
    return (f1 + f2 + f3 + f4, L * (f4 - f2), L * (f3 - f1), o3, w2 + w4 - w1 - w3,
            -k * rx + Ub[U_FEXT * C + j], -k * ry + Ub[(U_FEXT + 1) * C + j], -k * rz + Ub[(U_FEXT + 2) * C + j],
            -zcp * fby + Ub[U_TEXT * C + j], zcp * fbx + Ub[(U_TEXT + 1) * C + j], Ub[(U_TEXT + 2) * C + j])


@njit(**_INLINE)
def _lane_paper(X, j, C, pp, trig, w, D):
    """The paper model's eqs (1)-(6) of vehicle j into rows 0..11 of D (w: `_lane_wrench`)."""
    U1, U2, U3, U4, Og = w[0], w[1], w[2], w[3], w[4]
    m, g = pp[0], pp[9]
    Ixx, Iyy, Izz, Jr = pp[2], pp[3], pp[4], pp[5]
    sf, cf, st, ct, sp, cp = trig
    # no inner loops here or below: LLVM vectorizes innermost loops only (this loop over vehicles must be one)
    D[j], D[C + j], D[2 * C + j] = X[6 * C + j], X[7 * C + j], X[8 * C + j]
    D[3 * C + j], D[4 * C + j], D[5 * C + j] = X[9 * C + j], X[10 * C + j], X[11 * C + j]
    D[6 * C + j] = (cf * st * cp + sf * sp) * U1 / m + w[5] / m
    D[7 * C + j] = (cf * st * sp - sf * cp) * U1 / m + w[6] / m
    D[8 * C + j] = (cf * ct) * U1 / m - g + w[7] / m
    pd, td, yd = X[9 * C + j], X[10 * C + j], X[11 * C + j]
    D[9 * C + j] = td * yd * (Iyy - Izz) / Ixx - (Jr / Ixx) * td * Og + U2 / Ixx + w[8] / Ixx
    D[10 * C + j] = pd * yd * (Izz - Ixx) / Iyy + (Jr / Iyy) * pd * Og + U3 / Iyy + w[9] / Iyy
    D[11 * C + j] = td * pd * (Ixx - Iyy) / Izz + U4 / Izz + w[10] / Izz


@njit(**_INLINE)
def _lane_rigid(X, j, C, pp, R, w, D):
    """The rigid-body model (Newton-Euler, quaternion kinematics) of vehicle j into rows 0..12 of D."""
    U1, U2, U3, U4, Og = w[0], w[1], w[2], w[3], w[4]
    m, g = pp[0], pp[9]
    Ixx, Iyy, Izz, Jr = pp[2], pp[3], pp[4], pp[5]
    D[j], D[C + j], D[2 * C + j] = X[3 * C + j], X[4 * C + j], X[5 * C + j]
    D[3 * C + j] = R[2] * U1 / m + w[5] / m
    D[4 * C + j] = R[5] * U1 / m + w[6] / m
    D[5 * C + j] = R[8] * U1 / m - g + w[7] / m
    qw, qx, qy, qz = X[6 * C + j], X[7 * C + j], X[8 * C + j], X[9 * C + j]
    p, q, r = X[10 * C + j], X[11 * C + j], X[12 * C + j]
    D[6 * C + j] = 0.5 * (-qx * p - qy * q - qz * r)
    D[7 * C + j] = 0.5 * (qw * p + qy * r - qz * q)
    D[8 * C + j] = 0.5 * (qw * q + qz * p - qx * r)
    D[9 * C + j] = 0.5 * (qw * r + qx * q - qy * p)
    # I w' = tau - w x (I w) - w x (J_r Omega e3)
    hz = Jr * Og
    D[10 * C + j] = (U2 + w[8] - (q * Izz * r - r * Iyy * q) - q * hz) / Ixx
    D[11 * C + j] = (U3 + w[9] - (r * Ixx * p - p * Izz * r) + p * hz) / Iyy
    D[12 * C + j] = (U4 + w[10] - (p * Iyy * q - q * Ixx * p)) / Izz


@njit(**_INLINE)
def _lane_lag(X, Ub, j, C, k0, pp, D):
    """Each rotor's first-order lag towards its command clipped to [0, omega_max] (rows k0..k0+3 of vehicle j)."""
    omax, tc = pp[11], pp[8]
    c0, c1, c2, c3 = Ub[U_CMD * C + j], Ub[(U_CMD + 1) * C + j], Ub[(U_CMD + 2) * C + j], Ub[(U_CMD + 3) * C + j]
    c0 = 0.0 if c0 < 0.0 else (omax if c0 > omax else c0)
    c1 = 0.0 if c1 < 0.0 else (omax if c1 > omax else c1)
    c2 = 0.0 if c2 < 0.0 else (omax if c2 > omax else c2)
    c3 = 0.0 if c3 < 0.0 else (omax if c3 > omax else c3)
    D[k0 * C + j] = (c0 - X[k0 * C + j]) / tc
    D[(k0 + 1) * C + j] = (c1 - X[(k0 + 1) * C + j]) / tc
    D[(k0 + 2) * C + j] = (c2 - X[(k0 + 2) * C + j]) / tc
    D[(k0 + 3) * C + j] = (c3 - X[(k0 + 3) * C + j]) / tc


@njit(**_INLINE)
def _keep(Z, R, w, j, C):
    """Vehicle j's rotation matrix (rows 6..14 of Z, for the contact) and wrench (rows 15..25, for `observe`)."""
    Z[6 * C + j], Z[7 * C + j], Z[8 * C + j] = R[0], R[1], R[2]
    Z[9 * C + j], Z[10 * C + j], Z[11 * C + j] = R[3], R[4], R[5]
    Z[12 * C + j], Z[13 * C + j], Z[14 * C + j] = R[6], R[7], R[8]
    Z[15 * C + j], Z[16 * C + j], Z[17 * C + j], Z[18 * C + j], Z[19 * C + j] = w[0], w[1], w[2], w[3], w[4]
    Z[20 * C + j], Z[21 * C + j], Z[22 * C + j] = w[5], w[6], w[7]
    Z[23 * C + j], Z[24 * C + j], Z[25 * C + j] = w[8], w[9], w[10]


@njit(**_INLINE)
def _contact_lanes(model, X, P, Z, D, nv, C):
    """The contact ground's reaction (`_contact`) added to D for the vehicles whose gear can reach Z = 0 and
    pushes: a vehicle in the air computes exactly what it would on the paper ground."""
    m, Ixx, Iyy, Izz = P[P_M], P[P_IXX], P[P_IYY], P[P_IZZ]
    iv, ir = (6, 9) if model == MODEL_PAPER else (3, 10)
    for j in range(nv):
        if not X[2 * C + j] <= P[P_GREACH]:  # (a NaN height skips it, as before)
            continue
        trig = (Z[j], Z[C + j], Z[2 * C + j], Z[3 * C + j], Z[4 * C + j], Z[5 * C + j])
        R = (Z[6 * C + j], Z[7 * C + j], Z[8 * C + j], Z[9 * C + j], Z[10 * C + j], Z[11 * C + j],
             Z[12 * C + j], Z[13 * C + j], Z[14 * C + j])
        fc = _contact(model, X[j::C], P, R, trig)
        if fc[6]:
            D[iv * C + j] += fc[0] / m
            D[(iv + 1) * C + j] += fc[1] / m
            D[(iv + 2) * C + j] += fc[2] / m
            D[ir * C + j] += fc[3] / Ixx
            D[(ir + 1) * C + j] += fc[4] / Iyy
            D[(ir + 2) * C + j] += fc[5] / Izz


@njit(**_NO_NRT)
def _contact_chunk(model, X, P, Z, D, nv):
    """`_contact_lanes` over a chunk (a call of its own: most stages skip it)."""
    _contact_lanes(model, X, P, Z, D, nv, CHUNK)


@njit(**_NO_NRT)
def _contact_one(model, X, P, Z, D):
    """`_contact_lanes` of one vehicle in its own rows."""
    _contact_lanes(model, X, P, Z, D, 1, 1)


@njit(**_INLINE)
def _rhs_lanes(model, X, Ub, P, D, Z, nv, C):
    """State derivatives D of the nv vehicles in X (inputs Ub; element r of vehicle j at r * C + j). Z (NZ * C):
    scratch (trig, rotation, and the wrench of X afterwards). One loop per model, so that each is one straight
    body. C is a constant where this is inlined: CHUNK (`_rhs_chunk`) or 1 (one vehicle's own rows, `_rhs_one`)."""
    pp = _params(P)
    if model == MODEL_PAPER:
        for j in range(nv):  # libm calls: a loop of their own
            Z[j], Z[C + j] = math.sin(X[3 * C + j]), math.cos(X[3 * C + j])
            Z[2 * C + j], Z[3 * C + j] = math.sin(X[4 * C + j]), math.cos(X[4 * C + j])
            Z[4 * C + j], Z[5 * C + j] = math.sin(X[5 * C + j]), math.cos(X[5 * C + j])
        for j in range(nv):
            trig = (Z[j], Z[C + j], Z[2 * C + j], Z[3 * C + j], Z[4 * C + j], Z[5 * C + j])
            R = _rot_euler(trig)
            w = _lane_wrench(X, Ub, j, C, 12, 6, pp, R)
            _lane_paper(X, j, C, pp, trig, w, D)
            _lane_lag(X, Ub, j, C, 12, pp, D)
            _keep(Z, R, w, j, C)
    else:
        for j in range(nv):
            R = _rot_quat(X[6 * C + j], X[7 * C + j], X[8 * C + j], X[9 * C + j])
            w = _lane_wrench(X, Ub, j, C, 13, 3, pp, R)
            _lane_rigid(X, j, C, pp, R, w, D)
            _lane_lag(X, Ub, j, C, 13, pp, D)
            _keep(Z, R, w, j, C)
    # the ground's reaction: one compare per stage unless the contact model is on and a point can reach Z = 0 (a
    # call passes arrays, each counted: not made in flight)
    if P[P_GROUND] == GROUND_CONTACT:
        reach = P[P_GREACH]
        low = False
        for j in range(nv):
            low = low or X[2 * C + j] <= reach  # `_contact_lanes`'s test
        if low:
            if C == 1:
                _contact_one(model, X, P, Z, D)
            else:
                _contact_chunk(model, X, P, Z, D, nv)


@njit(**_NO_NRT)
def _rhs_chunk(model, X, Ub, P, D, Z, nv):
    """`_rhs_lanes` over a chunk's SoA scratch (the vehicles innermost: vectorized across them)."""
    _rhs_lanes(model, X, Ub, P, D, Z, nv, CHUNK)


@njit(**_INLINE)
def _rhs_one(model, s, u, P, d, z):
    """`_rhs_lanes` of one vehicle in its own rows: state s (NS,), inputs u (NU,), derivative d, scratch z (NZ,)."""
    _rhs_lanes(model, s, u, P, d, z, 1, 1)


@njit(**_INLINE)
def _rhs(model, X, Ub, P, D, Z, nv, C):
    """`_rhs_lanes` inlined by the (constant) lane stride C: one vehicle's own rows or a chunk's (inside
    `_substeps_chunk`)."""
    if C == 1:
        _rhs_one(model, X, Ub, P, D, Z)
    else:
        _rhs_lanes(model, X, Ub, P, D, Z, nv, CHUNK)


@njit(**_KERNEL)
def _scratch(ns):
    """SoA scratch of one chunk (flat, element r of vehicle j at r * CHUNK + j): the state X, the stage state Y,
    the four RK4 slopes K (4, ns * CHUNK), the inputs Ub, Z (NZ * CHUNK) for `_rhs_chunk`. Not zeroed (a batch
    of one would pay for it every step): `_load` clears what the flat stage loops read and no vehicle uses."""
    m = ns * CHUNK
    return np.empty(m), np.empty(m), np.empty((4, m)), np.empty(NU * CHUNK), np.empty(NZ * CHUNK)


@njit(**_INLINE)
def _load(S, U, v0, nv, X, Ub, K):
    """Vehicles 0..nv-1 of the chunk from the rows v0.. of S (n, NS) and U (n, NU); in a partial chunk that the
    stage loops sweep whole (`_stage`), the unused columns of X and K set to zero (finite, and not subnormal)."""
    for j in range(nv):
        for i in range(S.shape[1]):
            X[i * CHUNK + j] = S[v0 + j, i]
        for i in range(NU):
            Ub[i * CHUNK + j] = U[v0 + j, i]
    if 2 * nv > CHUNK and nv < CHUNK:
        for r in range(0, X.size, CHUNK):
            for j in range(r + nv, r + CHUNK):
                X[j] = 0.0
                K[0, j] = K[1, j] = K[2, j] = K[3, j] = 0.0


@njit(**_KERNEL)
def rhs(model, s, u, P, ds):
    """State derivative ds of one vehicle (see module docstring for layouts)."""
    _rhs_one(model, s, u, P, ds, np.empty(NZ))


@njit(**_INLINE)
def _stage(x, k, i, c, y, nv, C):
    """y = x + c k[i] (an RK4 stage's state): over the whole flat array (a full chunk, or one vehicle's rows), or
    the nv vehicles' columns when that is less than half of a chunk."""
    if 2 * nv > C:
        for j in range(x.size):
            y[j] = x[j] + c * k[i, j]
        return
    for j in range(nv):
        for r in range(j, x.size, C):
            y[r] = x[r] + c * k[i, r]


@njit(**_INLINE)
def _rk4_update(x, k, h6, nv, C):
    """x += h/6 (k1 + 2 k2 + 2 k3 + k4), as `_stage`."""
    if 2 * nv > C:
        for j in range(x.size):
            x[j] += h6 * (k[0, j] + 2.0 * k[1, j] + 2.0 * k[2, j] + k[3, j])
        return
    for j in range(nv):
        for r in range(j, x.size, C):
            x[r] += h6 * (k[0, r] + 2.0 * k[1, r] + 2.0 * k[2, r] + k[3, r])


@njit(**_INLINE)
def _normalize_quaternion(X, nv, C):
    """The rigid model's quaternion rows renormalized after a substep."""
    for j in range(nv):
        nq = math.sqrt(X[6 * C + j] * X[6 * C + j] + X[7 * C + j] * X[7 * C + j] + X[8 * C + j] * X[8 * C + j]
                       + X[9 * C + j] * X[9 * C + j])
        X[6 * C + j] /= nq
        X[7 * C + j] /= nq
        X[8 * C + j] /= nq
        X[9 * C + j] /= nq


@njit(**_INLINE)
def _ground_lanes(model, X, nv, C):
    """The paper's flat ground at Z = 0: a vehicle that touches it and moves down stops and sits level-free (no
    bounce). As selects, so that it vectorizes; `not z > 0` as before (a NaN height is clamped too)."""
    iv = 6 if model == MODEL_PAPER else 3
    ir = 9 if model == MODEL_PAPER else 10
    for j in range(nv):
        down = not X[2 * C + j] > 0.0
        stop = down and X[(iv + 2) * C + j] < 0.0
        X[2 * C + j] = 0.0 if down else X[2 * C + j]
        X[iv * C + j] = 0.0 if stop else X[iv * C + j]
        X[(iv + 1) * C + j] = 0.0 if stop else X[(iv + 1) * C + j]
        X[(iv + 2) * C + j] = 0.0 if stop else X[(iv + 2) * C + j]
        X[ir * C + j] = 0.0 if stop else X[ir * C + j]
        X[(ir + 1) * C + j] = 0.0 if stop else X[(ir + 1) * C + j]
        X[(ir + 2) * C + j] = 0.0 if stop else X[(ir + 2) * C + j]


@njit(**_INLINE)
def _substeps(model, X, Ub, P, h, nsub, Y, K, Z, nv, C):
    """nsub RK4 substeps of h seconds of the nv vehicles in X (lane stride C, a constant where inlined). The four
    stages are one loop, so that `_rhs` is inlined once (four copies took minutes to compile)."""
    for _ in range(nsub):
        for i in range(4):
            _rhs(model, X if i == 0 else Y, Ub, P, K[i], Z, nv, C)
            if i < 3:
                _stage(X, K, i, h if i == 2 else 0.5 * h, Y, nv, C)
        _rk4_update(X, K, h / 6.0, nv, C)
        if model == MODEL_RIGID:
            _normalize_quaternion(X, nv, C)
        if P[P_GROUND] == GROUND_PAPER:
            _ground_lanes(model, X, nv, C)


@njit(**_NO_NRT)
def _substeps_chunk(model, X, Ub, P, h, nsub, Y, K, Z, nv):
    """`_substeps` of a chunk: one call a period, its stages inlined in it. A call a stage (`_rhs_chunk`) passed
    its five arrays 40 times a period, each passage counting their references (NRT_incref and NRT_decref,
    atomic): about 6 % of the plant's time."""
    _substeps(model, X, Ub, P, h, nsub, Y, K, Z, nv, CHUNK)


# A batch of one (the simulator process, the in-process flight) is integrated in its own row of S (stride 1: no copy
# into a chunk, no loops sized for 16 lanes, the stages inlined without a call and its array references each
# stage); the same `_rhs_lanes` arithmetic, so the same bits. From two vehicles on the chunks cost no more.
N_ONE = 2


@njit(**_KERNEL)
def step(model, S, P, U, dt, nsub):
    """Advance every vehicle of S (n, NS) in place by dt seconds with nsub RK4 substeps, inputs U held."""
    n, ns = S.shape
    h = dt / nsub
    if n < N_ONE:
        Y, K, Z = np.empty(ns), np.empty((4, ns)), np.empty(NZ)
        for v in range(n):
            _substeps(model, S[v], U[v], P, h, nsub, Y, K, Z, 1, 1)
        return
    X, Y, K, Ub, Z = _scratch(ns)
    for v0 in range(0, n, CHUNK):
        nv = min(CHUNK, n - v0)
        _load(S, U, v0, nv, X, Ub, K)
        _substeps_chunk(model, X, Ub, P, h, nsub, Y, K, Z, nv)
        for j in range(nv):
            for i in range(ns):
                S[v0 + j, i] = X[i * CHUNK + j]


@njit(**_NO_NRT)
def _truth_paper(s, ds, trig, t):
    """The paper model's truth row t from its state s, derivative ds and `_trig(s)` (`observe`)."""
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
    t[T_RATES], t[T_RATES + 1], t[T_RATES + 2] = _body_rates(MODEL_PAPER, s, trig)
    for i in range(4):
        t[T_OMEGA + i] = s[12 + i]


@njit(**_NO_NRT)
def _truth_rigid(s, ds, t):
    """The rigid-body model's truth row t from its state s and derivative ds (`observe`)."""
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


@njit(**_INLINE)
def _truth_lanes(model, S, v0, nv, D, Z, T, C):
    """Truth rows v0..v0+nv-1 of T from S and the derivatives D and scratch Z of `_rhs` (lane stride C)."""
    for j in range(nv):
        s, t = S[v0 + j], T[v0 + j]
        if model == MODEL_PAPER:
            trig = (Z[j], Z[C + j], Z[2 * C + j], Z[3 * C + j], Z[4 * C + j], Z[5 * C + j])
            _truth_paper(s, D[j::C], trig, t)
        else:
            _truth_rigid(s, D[j::C], t)
        for i in range(3):
            t[T_FDIST + i] = Z[(20 + i) * C + j]  # the wrench rows 5..10 of Z[15:26]
            t[T_TDIST + i] = Z[(23 + i) * C + j]


@njit(**_KERNEL)
def observe(model, S, P, U, T):
    """Ground truth of every vehicle into T (n, NT): pos, vel, Euler (ZYX), quaternion, body rates, Euler rates,
    rotor speeds, world acceleration (with the ground's reaction: the accelerometer reads it), disturbance force
    (world, N) and torque (body, N m; without the ground's reaction); Z-up frames."""
    n, ns = S.shape
    if n < N_ONE:
        d, z = np.empty(ns), np.empty(NZ)
        for v in range(n):
            _rhs_one(model, S[v], U[v], P, d, z)
            _truth_lanes(model, S, v, 1, d, z, T, 1)
        return
    X, _, K, Ub, Z = _scratch(ns)
    _observe_chunks(model, S, P, U, T, X, K, Ub, Z)


@njit(**_NO_NRT)
def _observe_chunks(model, S, P, U, T, X, K, Ub, Z):
    """`observe` of a batch of two or more, chunk by chunk in its scratch (`_scratch`)."""
    D = K[0]
    for v0 in range(0, S.shape[0], CHUNK):
        nv = min(CHUNK, S.shape[0] - v0)
        _load(S, U, v0, nv, X, Ub, K)
        _rhs_chunk(model, X, Ub, P, D, Z, nv)
        _truth_lanes(model, S, v0, nv, D, Z, T, CHUNK)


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
