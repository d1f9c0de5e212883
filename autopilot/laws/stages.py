"""The stages of the cascade that `autopilot.laws.control.step` composes, PX4's split: translation (the position loop),
attitude command, rotation (the attitude loop) and control allocation (the mixer). Numba; each stage is pure over
the law's state row `c` and writes its part of the diagnostics row `d`. The equations: docs/equations.md.
"""
from __future__ import annotations

import math

from numba import njit

from autopilot.laws import robust
from autopilot.laws.l1 import l1_estimate, l1_predict
from autopilot.laws.layout import (C_ETAD, C_ETADD, C_INIT, C_LPF_E, C_LPF_P, C_NU_E, C_NU_P, C_WPREV, C_XHAT_E,
                                   C_XHAT_P, D_DHE, D_DHP, D_EE, D_EP, D_ETAD, D_ETADOT, D_EV, D_SIGE, D_SIGP,
                                   D_UEQE, D_UEQP, D_UL1E, D_UL1P, D_USTE, D_USTP, G_ALPHA, G_B, G_BETA, G_D, G_FF,
                                   G_G, G_IXX, G_IYY, G_IZZ, G_JR, G_K1, G_K2, G_L, G_L1, G_L1IN_E, G_L1IN_P,
                                   G_L1ORD_P, G_LAM, G_M, G_MU, G_OMAX, G_ROT, G_SL, G_SURFACE, G_TS, G_UZMIN,
                                   L1_INPUT_COMMAND, SURFACE_LINEAR)


@njit(cache=True, inline="always")
def _sgn(x):
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


@njit(cache=True, inline="always")
def _spow(x, p):
    """|x|^p sgn(x), 0 at x = 0 (p > 0 is required by the parameter ranges)."""
    if x == 0.0:
        return 0.0
    return math.copysign(math.pow(abs(x), p), x)


@njit(cache=True, inline="always")
def _wrap(a):
    """An angle difference into [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@njit(cache=True, inline="always")
def sliding_axis(surface, G, loop, e, ed, acc_d, nu, ts):
    """One axis of STC (linear surface) or NFTSTC, gains at G[loop]: returns (sigma, u_eq, u_st, nu_next)."""
    if surface == SURFACE_LINEAR:
        sl = G[loop + G_SL]
        sigma = sl * e + ed
        ueq = -sl * ed + acc_d
    else:
        al, be, la, mu = G[loop + G_ALPHA], G[loop + G_BETA], G[loop + G_LAM], G[loop + G_MU]
        sigma = e + al * _spow(e, la) + be * _spow(ed, mu)
        ae = abs(e)
        grow = 1.0 + al * la * (math.pow(ae, la - 1.0) if ae > 0.0 else 0.0)
        ueq = -grow * _spow(ed, 2.0 - mu) / (be * mu) + acc_d
    ust = -G[loop + G_K1] * _spow(sigma, 0.5) + nu
    nu_next = nu - G[loop + G_K2] * _sgn(sigma) * ts
    return sigma, ueq, ust, nu_next


@njit(cache=True, inline="always")
def seed_predictors(c, y):
    """The first step's L1 state predictors: the measurement y itself."""
    for i in range(6):
        c[C_XHAT_P + i] = y[i]
        c[C_XHAT_E + i] = y[6 + i]


@njit(cache=True, inline="always")
def translation(G, l1k, c, x, ref, y, d, noise_gains, u_p, dh, dh_kept):
    """The position loop: sliding surface and super-twisting per axis on the state x (12) against the reference ref
    (10), the L1 adaptation (its constants l1k: `l1.l1_constants` of loop 0) on the measurement y (its filter in
    two stages with the robust profile's G_L1ORD_P = 2). u_p (3) <- the pseudo-input u_eq + u_st + u_L1; dh (9) <-
    d_hat_m, d_hat_um, u_L1, which go into dh_kept when the predictor is advanced after the mixing
    (`robust.actuated`), else advanced here."""
    ts = G[G_TS]
    surface = int(G[G_SURFACE])
    l1_on = G[G_L1] > 0.5
    for i in range(3):
        e = x[i] - ref[i]
        ed = x[3 + i] - ref[3 + i]
        sig, ueq, ust, nun = sliding_axis(surface, G, 0, e, ed, ref[6 + i], c[C_NU_P + i], ts)
        c[C_NU_P + i] = nun
        d[D_EP + i] = e
        d[D_EV + i] = ed
        d[D_SIGP + i] = sig
        d[D_UEQP + i] = ueq
        d[D_USTP + i] = ust
        u_p[i] = ueq + ust
    l1_estimate(l1k, c, C_XHAT_P, C_LPF_P, y, 0, l1_on, dh)  # on the measurement itself
    if G[G_L1ORD_P] > 1.5:  # a second filter stage, led as far as the velocity noise allows
        robust.second_stage(G, c, robust.lead_gain(G, c, y[3:6], noise_gains), l1_on, dh)
    for i in range(3):
        u_p[i] += dh[6 + i]
        d[D_UL1P + i] = dh[6 + i]
        d[D_DHP + i] = dh[i]
    if int(G[G_L1IN_P]) != L1_INPUT_COMMAND:
        for i in range(9):
            dh_kept[i] = dh[i]
    else:
        l1_predict(l1k, c, C_XHAT_P, y, 0, u_p, 0, dh)


@njit(cache=True, inline="always")
def attitude_command(G, u_p, psi, psi_cmd, eta_cmd):
    """Feedback linearization of the translation: the thrust U1 (returned) and the attitude command eta_cmd (3)
    that give the pseudo-input u_p (3) at yaw psi, U_Z floored at G_UZMIN m g; yaw commanded psi_cmd."""
    m, g = G[G_M], G[G_G]
    ux, uy = m * u_p[0], m * u_p[1]
    uz = m * (u_p[2] + g)
    uzmin = G[G_UZMIN] * m * g
    if uz < uzmin:
        uz = uzmin
    thrust = math.sqrt(ux * ux + uy * uy + uz * uz)
    cps, sps = math.cos(psi), math.sin(psi)
    th_d = math.atan((ux * cps + uy * sps) / uz)
    ph_d = math.atan(math.cos(th_d) * (ux * sps - uy * cps) / uz)
    eta_cmd[0], eta_cmd[1], eta_cmd[2] = ph_d, th_d, psi_cmd
    return thrust


@njit(cache=True, inline="always")
def command_rates(G, c, pole, eta_cmd, rate_cmd, acc_cmd, d):
    """The attitude command's rate and acceleration (G_FF: 0 none, 1 rate, 2 both) by backward differences from
    the previous command (yaw wrapped), the rate low-passed with `pole` (`robust.rate_filter_gain`); the first
    step starts from the command itself, at rest."""
    ts = G[G_TS]
    ff = int(G[G_FF])
    if c[C_INIT] < 0.5:
        for i in range(3):
            c[C_ETAD + i] = eta_cmd[i]
            c[C_ETADD + i] = 0.0
    for i in range(3):
        diff = eta_cmd[i] - c[C_ETAD + i]
        if i == 2:
            diff = _wrap(diff)
        rate = robust.filtered_rate(pole, c[C_ETADD + i], diff / ts if ff >= 1 else 0.0)
        acc_cmd[i] = (rate - c[C_ETADD + i]) / ts if ff >= 2 else 0.0
        rate_cmd[i] = rate
        c[C_ETAD + i] = eta_cmd[i]
        c[C_ETADD + i] = rate
        d[D_ETAD + i] = eta_cmd[i]
        d[D_ETADOT + i] = rate


@njit(cache=True, inline="always")
def rotation(G, l1k, c, x, y, eta_cmd, rate_cmd, acc_cmd, d, u_eta, dh):
    """The attitude loop: sliding surface and super-twisting per axis on the angles and rates of x (12) against the
    command, the L1 adaptation (constants l1k, of loop G_ROT) on the measurement y, then the feedback linearization
    of the rotation with the previous rotor commands' gyroscopic term. u_eta (3) <- the pseudo-input; dh (9) <- as
    `translation`'s; returns the body torques (U2, U3, U4)."""
    ts = G[G_TS]
    surface = int(G[G_SURFACE])
    for i in range(3):
        e = x[6 + i] - eta_cmd[i]
        if i == 2:
            e = _wrap(e)
        ed = x[9 + i] - rate_cmd[i]
        sig, ueq, ust, nun = sliding_axis(surface, G, G_ROT, e, ed, acc_cmd[i], c[C_NU_E + i], ts)
        c[C_NU_E + i] = nun
        d[D_SIGE + i] = sig
        d[D_UEQE + i] = ueq
        d[D_USTE + i] = ust
        d[D_EE + i] = e
        u_eta[i] = ueq + ust
    # the rotation predictor works on unwrapped yaw relative to the measurement: use eta as measured
    l1_estimate(l1k, c, C_XHAT_E, C_LPF_E, y, 6, G[G_L1] > 0.5, dh)
    for i in range(3):
        u_eta[i] += dh[6 + i]
        d[D_UL1E + i] = dh[6 + i]
        d[D_DHE + i] = dh[i]
    if int(G[G_L1IN_E]) == L1_INPUT_COMMAND:
        l1_predict(l1k, c, C_XHAT_E, y, 6, u_eta, 0, dh)
    Ixx, Iyy, Izz, Jr = G[G_IXX], G[G_IYY], G[G_IZZ], G[G_JR]
    rotor_sum = c[C_WPREV + 1] + c[C_WPREV + 3] - c[C_WPREV] - c[C_WPREV + 2]  # Omega of the gyroscopic term
    phi_rate, theta_rate, psi_rate = x[9], x[10], x[11]
    U2 = Ixx * (u_eta[0] - theta_rate * psi_rate * (Iyy - Izz) / Ixx + (Jr / Ixx) * theta_rate * rotor_sum)
    U3 = Iyy * (u_eta[1] - phi_rate * psi_rate * (Izz - Ixx) / Iyy - (Jr / Iyy) * phi_rate * rotor_sum)
    U4 = Izz * (u_eta[2] - theta_rate * phi_rate * (Ixx - Iyy) / Izz)
    return U2, U3, U4


@njit(cache=True, inline="always")
def allocate(G, U1, U2, U3, U4, forces, at, omega, v):
    """Control allocation: the wrench (U1 N; U2, U3, U4 N m) -> rotor forces forces[at:at+4] (N) and speeds
    omega[v, 0:4] (rad/s) by the inverse of the mixing map, forces clipped to [0, b omega_max^2], a yaw demand beyond
    the rotors' headroom reduced first (as PX4's and ArduPilot's mixers do) so that thrust, roll and pitch keep their
    authority. Returns how many rotors' demanded force (the plain inverse) was out of range."""
    b, L, dcoef = G[G_B], G[G_L], G[G_D]
    fmax = b * G[G_OMAX] * G[G_OMAX]
    yaw_part = b * U4 / (4.0 * dcoef)
    # thrust + roll/pitch share of each rotor; the yaw share enters rotors 2, 4 with +, rotors 1, 3 with -
    g0 = U1 / 4.0 - U3 / (2.0 * L)
    g1 = U1 / 4.0 - U2 / (2.0 * L)
    g2 = U1 / 4.0 + U3 / (2.0 * L)
    g3 = U1 / 4.0 + U2 / (2.0 * L)
    sat = 0.0
    for f in (g0 - yaw_part, g1 + yaw_part, g2 - yaw_part, g3 + yaw_part):
        if f < 0.0 or f > fmax:
            sat += 1.0
    if sat > 0.0:  # |yaw_part| down to the largest that keeps every rotor's clipped share inside [0, fmax]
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
        forces[at + i] = f
        omega[v, i] = math.sqrt(f / b)
    return sat
