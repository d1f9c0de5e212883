"""STC, NFTSTC, L1-STC and L1-NFTSTC with the paper's feedback linearization and rotor mixing (docs/equations.md).

One numba-compiled step over a leading batch axis (n vehicles); the autopilot process calls it with n = 1 and
the sweeps with thousands. Pure: the whole memory of the controller is the explicit state array `C`.

Arrays (float64, Z-up frames: world NWU, body FLU, ZYX Euler angles):

* `G` gains and nominal vehicle, shape (NG,), indices G_* (built by `autopilot.params.ControllerParams`).
* `C` controller state, shape (n, NC): L1 predictors, super-twisting integrals, L1 filters, previous attitude
  command (for its finite-difference rates) and the previous rotor commands (for the gyroscopic term).
* `Y` measurement, shape (n, 12): position (m), velocity (m/s), Euler angles (rad), Euler-angle rates (rad/s).
* `R` reference, shape (n, 10): p_d (m), v_d (m/s), a_d (m/s^2), psi_d (rad).
* `W` output rotor-speed commands, shape (n, 4), rad/s, within [0, omega_max].
* `D` diagnostics, shape (n, ND), indices D_* (errors, sliding variables, control parts, L1 estimates, wrench).

Choices where the paper is silent (docs/equations.md): nu of the super-twisting term by explicit Euler at T_s;
the attitude-command rates by backward differences (G_FF: 0 none, 1 rate only, 2 rate and acceleration);
U_Z floored at G_UZMIN * m g so that the attitude command stays defined; rotor forces clipped to
[0, b omega_max^2] with yaw given the lowest priority (a yaw demand beyond the rotors' headroom is reduced
before any rotor is clipped, so that thrust, roll and pitch keep their authority), and the rotors whose demanded
force was out of range counted in D_SAT; the L1 state predictor integrated exactly over T_s
with the measurement held (zero-order hold), the adaptation law evaluated at each sample.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

# gains: translation loop 0..8, rotation loop 9..17 (same layout), then the nominal vehicle, then options
G_SL, G_ALPHA, G_BETA, G_LAM, G_MU, G_K1, G_K2, G_AS, G_WC = range(9)
G_ROT = 9
G_M, G_L, G_IXX, G_IYY, G_IZZ, G_JR, G_B, G_D, G_G, G_OMAX, G_TS = range(18, 29)
G_SURFACE, G_L1, G_FF, G_UZMIN = range(29, 33)
NG = 33

SURFACE_LINEAR = 0
SURFACE_NFT = 1

# controller state
(C_XHAT_P, C_XHAT_E, C_NU_P, C_NU_E, C_LPF_P, C_LPF_E, C_ETAD, C_ETADD, C_INIT,
 C_WPREV) = 0, 6, 12, 15, 18, 21, 24, 27, 30, 31
NC = 35

# diagnostics
(D_EP, D_EV, D_SIGP, D_SIGE, D_UEQP, D_USTP, D_UL1P, D_UEQE, D_USTE, D_UL1E, D_DHP, D_DHE, D_UWRENCH, D_ETAD,
 D_ETADOT, D_EE, D_F, D_SAT) = (0, 3, 6, 9, 12, 15, 18, 21, 24, 27, 30, 33, 36, 40, 43, 46, 49, 53)
ND = 54


@njit(cache=True, inline="always")
def _sgn(x):
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


@njit(cache=True, inline="always")
def _spow(x, p):
    """|x|^p sgn(x), 0 at x = 0 (p > 0 is required by the parameter ranges)."""
    if x == 0.0:
        return 0.0
    return math.copysign(math.pow(abs(x), p), x)


@njit(cache=True)
def sliding_axis(surface, G, o, e, ed, acc_d, nu, ts):
    """One axis of STC (linear surface) or NFTSTC: returns (sigma, u_eq, u_st, nu_next)."""
    if surface == SURFACE_LINEAR:
        sl = G[o + G_SL]
        sigma = sl * e + ed
        ueq = -sl * ed + acc_d
    else:
        al, be, la, mu = G[o + G_ALPHA], G[o + G_BETA], G[o + G_LAM], G[o + G_MU]
        sigma = e + al * _spow(e, la) + be * _spow(ed, mu)
        ae = abs(e)
        grow = 1.0 + al * la * (math.pow(ae, la - 1.0) if ae > 0.0 else 0.0)
        ueq = -grow * _spow(ed, 2.0 - mu) / (be * mu) + acc_d
    ust = -G[o + G_K1] * _spow(sigma, 0.5) + nu
    nu_next = nu - G[o + G_K2] * _sgn(sigma) * ts
    return sigma, ueq, ust, nu_next


@njit(cache=True)
def _l1_loop(G, o, c, ix, ilpf, pos, vel, u_nom, l1_on, ts, dh_out):
    """L1 piecewise-constant adaptation for one loop (3 axes). Returns nothing; writes u_L1 into u_nom's
    companion via dh_out: dh_out[0:3] = d_hat_m, dh_out[3:6] = d_hat_um, dh_out[6:9] = u_L1."""
    a = G[o + G_AS]
    ea = math.exp(-a * ts)
    kgain = a * ea / (1.0 - ea)  # Phi^-1 exp(A_s Ts) for A_s = -a I
    el = math.exp(-G[o + G_WC] * ts)
    for i in range(3):
        xt_p = c[ix + i] - pos[i]
        xt_v = c[ix + 3 + i] - vel[i]
        dm = -kgain * xt_v  # matched: velocity rows of B-bar^-1
        dum = -kgain * xt_p  # unmatched: position rows
        c[ilpf + i] = el * c[ilpf + i] + (1.0 - el) * dm
        dh_out[i] = dm
        dh_out[3 + i] = dum
        dh_out[6 + i] = -c[ilpf + i] if l1_on else 0.0


@njit(cache=True)
def _l1_predict(G, o, c, ix, pos, vel, u, dh, ts):
    """Advance the state predictor over T_s exactly, measurement and inputs held: xhat+ = e^{-a Ts} xhat + Phi w."""
    a = G[o + G_AS]
    ea = math.exp(-a * ts)
    phi = (1.0 - ea) / a
    for i in range(3):
        wp = vel[i] + dh[3 + i] + a * pos[i]
        wv = u[i] + dh[i] + a * vel[i]
        c[ix + i] = ea * c[ix + i] + phi * wp
        c[ix + 3 + i] = ea * c[ix + 3 + i] + phi * wv


@njit(cache=True)
def step(G, C, Y, R, W, D):
    """One control period for every vehicle: measurement Y and reference R -> rotor commands W, diagnostics D."""
    n = C.shape[0]
    ts = G[G_TS]
    surface = int(G[G_SURFACE])
    l1_on = G[G_L1] > 0.5
    ff = int(G[G_FF])
    m, g, L, b, dcoef = G[G_M], G[G_G], G[G_L], G[G_B], G[G_D]
    Ixx, Iyy, Izz, Jr = G[G_IXX], G[G_IYY], G[G_IZZ], G[G_JR]
    fmax = b * G[G_OMAX] * G[G_OMAX]
    dh = np.empty(9)
    up = np.empty(3)
    ue = np.empty(3)
    eta_d = np.empty(3)
    for v in range(n):
        c = C[v]
        y = Y[v]
        r = R[v]
        d = D[v]
        pos = y[0:3]
        vel = y[3:6]
        eta = y[6:9]
        etad = y[9:12]
        if c[C_INIT] < 0.5:
            for i in range(6):
                c[C_XHAT_P + i] = y[i]
                c[C_XHAT_E + i] = y[6 + i]
        # ---- translation loop
        for i in range(3):
            e = pos[i] - r[i]
            ed = vel[i] - r[3 + i]
            sig, ueq, ust, nun = sliding_axis(surface, G, 0, e, ed, r[6 + i], c[C_NU_P + i], ts)
            c[C_NU_P + i] = nun
            d[D_EP + i] = e
            d[D_EV + i] = ed
            d[D_SIGP + i] = sig
            d[D_UEQP + i] = ueq
            d[D_USTP + i] = ust
            up[i] = ueq + ust
        _l1_loop(G, 0, c, C_XHAT_P, C_LPF_P, pos, vel, up, l1_on, ts, dh)
        for i in range(3):
            up[i] += dh[6 + i]
            d[D_UL1P + i] = dh[6 + i]
            d[D_DHP + i] = dh[i]
        _l1_predict(G, 0, c, C_XHAT_P, pos, vel, up, dh, ts)
        # ---- feedback linearization: thrust and attitude command
        ux, uy = m * up[0], m * up[1]
        uz = m * (up[2] + g)
        uzmin = G[G_UZMIN] * m * g
        if uz < uzmin:
            uz = uzmin
        U1 = math.sqrt(ux * ux + uy * uy + uz * uz)
        psi = eta[2]
        cps, sps = math.cos(psi), math.sin(psi)
        th_d = math.atan((ux * cps + uy * sps) / uz)
        ph_d = math.atan(math.cos(th_d) * (ux * sps - uy * cps) / uz)
        eta_d[0], eta_d[1], eta_d[2] = ph_d, th_d, r[9]
        if c[C_INIT] < 0.5:
            for i in range(3):
                c[C_ETAD + i] = eta_d[i]
                c[C_ETADD + i] = 0.0
        # ---- rotation loop
        for i in range(3):
            rate_d = (eta_d[i] - c[C_ETAD + i]) / ts if ff >= 1 else 0.0
            if i == 2:
                dpsi = eta_d[2] - c[C_ETAD + 2]
                dpsi = (dpsi + math.pi) % (2.0 * math.pi) - math.pi
                rate_d = dpsi / ts if ff >= 1 else 0.0
            acc_d = (rate_d - c[C_ETADD + i]) / ts if ff >= 2 else 0.0
            e = eta[i] - eta_d[i]
            if i == 2:
                e = (e + math.pi) % (2.0 * math.pi) - math.pi
            ed = etad[i] - rate_d
            sig, ueq, ust, nun = sliding_axis(surface, G, G_ROT, e, ed, acc_d, c[C_NU_E + i], ts)
            c[C_NU_E + i] = nun
            c[C_ETAD + i] = eta_d[i]
            c[C_ETADD + i] = rate_d
            d[D_SIGE + i] = sig
            d[D_UEQE + i] = ueq
            d[D_USTE + i] = ust
            d[D_ETAD + i] = eta_d[i]
            d[D_ETADOT + i] = rate_d
            d[D_EE + i] = e
            ue[i] = ueq + ust
        # the rotation predictor works on unwrapped yaw relative to the measurement: use eta as measured
        _l1_loop(G, G_ROT, c, C_XHAT_E, C_LPF_E, eta, etad, ue, l1_on, ts, dh)
        for i in range(3):
            ue[i] += dh[6 + i]
            d[D_UL1E + i] = dh[6 + i]
            d[D_DHE + i] = dh[i]
        _l1_predict(G, G_ROT, c, C_XHAT_E, eta, etad, ue, dh, ts)
        c[C_INIT] = 1.0
        og = c[C_WPREV + 1] + c[C_WPREV + 3] - c[C_WPREV] - c[C_WPREV + 2]
        pd, td, yd = etad[0], etad[1], etad[2]
        U2 = Ixx * (ue[0] - td * yd * (Iyy - Izz) / Ixx + (Jr / Ixx) * td * og)
        U3 = Iyy * (ue[1] - pd * yd * (Izz - Ixx) / Iyy - (Jr / Iyy) * pd * og)
        U4 = Izz * (ue[2] - td * pd * (Ixx - Iyy) / Izz)
        d[D_UWRENCH], d[D_UWRENCH + 1], d[D_UWRENCH + 2], d[D_UWRENCH + 3] = U1, U2, U3, U4
        # ---- rotor mixing (inverse of the U-map), clipped to what the rotors can give
        yaw_part = b * U4 / (4.0 * dcoef)
        # thrust + roll/pitch share of each rotor; the yaw share enters rotors 2, 4 with +, rotors 1, 3 with -
        g0 = U1 / 4.0 - U3 / (2.0 * L)
        g1 = U1 / 4.0 - U2 / (2.0 * L)
        g2 = U1 / 4.0 + U3 / (2.0 * L)
        g3 = U1 / 4.0 + U2 / (2.0 * L)
        # D_SAT counts the rotors whose *demanded* force (plain inverse mix) is outside [0, fmax]
        sat = 0.0
        for f in (g0 - yaw_part, g1 + yaw_part, g2 - yaw_part, g3 + yaw_part):
            if f < 0.0 or f > fmax:
                sat += 1.0
        # Yaw-deprioritised desaturation (FIX, rigid-body L1-NFTSTC divergence): the yaw torque of this vehicle
        # is weak (d/b = 0.02 m "arm", at most 2 d omega_max^2 = 1.28 N m), and a yaw demand that exceeds it used
        # to be clipped per rotor, which drives rotors 1, 3 to 0 and 2, 4 to fmax and so leaves *no* roll/pitch
        # torque (U2 = U3 = 0): the attitude then runs away. As in common multirotor mixers (PX4's
        # MultirotorMixer adds yaw last with the remaining headroom; ArduPilot's AP_MotorsMatrix sacrifices yaw
        # first), |yaw_part| is reduced to the largest value that keeps every rotor inside [0, fmax] given the
        # thrust/roll/pitch share, then all rotors are clipped as before. Identical to plain clipping whenever
        # nothing saturates (the paper plant in Scenario 1 never does).
        if sat > 0.0:
            sy = 1.0 if yaw_part >= 0.0 else -1.0
            ylim = abs(yaw_part)
            for k, gk in enumerate((g0, g1, g2, g3)):
                gk = 0.0 if gk < 0.0 else (fmax if gk > fmax else gk)
                up_room = (k == 1 or k == 3) == (sy > 0.0)  # does the yaw share push this rotor up?
                room = fmax - gk if up_room else gk
                if room < ylim:
                    ylim = room
            yaw_part = sy * ylim
        for i, f in enumerate((g0 - yaw_part, g1 + yaw_part, g2 - yaw_part, g3 + yaw_part)):
            if not f >= 0.0:  # also NaN (inf - inf at absurd inputs): no thrust rather than NaN commands
                f = 0.0
            elif f > fmax:
                f = fmax
            d[D_F + i] = f
            w = math.sqrt(f / b)
            W[v, i] = w
            c[C_WPREV + i] = w
        d[D_SAT] = sat


def new_state(n: int = 1) -> np.ndarray:
    """Controller state for n vehicles, uninitialised: the first step seeds the predictors from the measurement."""
    return np.zeros((n, NC))
