"""The plant's per-vehicle geometry: the rotation matrix, body rates and the contact ground's forces of one
vehicle's state (layouts: `sitl.plant.layout`). `sitl.plant.dynamics` re-exports every name; its batch kernels call
these helpers."""
from __future__ import annotations

import math

from numba import njit

from sitl.plant.layout import MODEL_PAPER, NC, P_GC, P_GK, P_GMU, P_GPTS, P_GVS

# The per-vehicle helpers below return their results as tuples of floats: scratch arrays allocated inside them
# (as they were) cost an allocation and NRT reference-count calls per RK4 stage, which used to be most of the
# plant's time; with plain values LLVM inlines them into the kernels. The paper model's sines and cosines are
# computed once per stage (`_trig`, shared by the rotation matrix and the translational dynamics). The
# arithmetic, and so every result, is unchanged bit for bit.

@njit(cache=True)
def _trig(s):
    """(sin phi, cos phi, sin theta, cos theta, sin psi, cos psi) of a paper-model state."""
    return math.sin(s[3]), math.cos(s[3]), math.sin(s[4]), math.cos(s[4]), math.sin(s[5]), math.cos(s[5])


@njit(cache=True, inline="always")
def _rot_euler(trig):
    """Row-major body(FLU)->world(NWU) rotation matrix (9-tuple) of ZYX Euler angles given as `_trig`'s tuple."""
    sf, cf, st, ct, sp, cp = trig
    return (cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf,
            sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf,
            -st, ct * sf, ct * cf)


@njit(cache=True, inline="always")
def _rot_quat(w, x, y, z):
    """Row-major body(FLU)->world(NWU) rotation matrix (9-tuple) of the unit quaternion (w, x, y, z)."""
    return (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y))


@njit(cache=True)
def _rot(model, s, trig):
    """Row-major body(FLU)->world(NWU) rotation matrix of state s as a 9-tuple (`trig`: `_trig(s)`, paper model)."""
    if model == MODEL_PAPER:
        return _rot_euler(trig)
    return _rot_quat(s[6], s[7], s[8], s[9])


@njit(cache=True)
def _rotation(model, s, R):
    """Row-major body(FLU)->world(NWU) rotation matrix of state s into R (9,)."""
    r = _rot(model, s, _trig(s) if model == MODEL_PAPER else (0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    for i in range(9):
        R[i] = r[i]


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
