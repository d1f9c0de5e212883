"""The robust profile's elements (docs/robustness.md; all off in the paper profile, whose arithmetic they leave
alone): the compensated loop delay, the state and reference predicted to the time the command acts, the
translation filter's second stage and its lead (faded out by the velocity noise), the filtered attitude-command
rate, and, after the mixing, the ring buffer of achieved inputs, the rotor-lag model and the L1 predictors' inputs
(the command that acted, or the actuator model with its blend). Numba; pure over the law's state row `c`."""
from __future__ import annotations

import math

from numba import njit

from autopilot.laws.l1 import l1_predict
from autopilot.laws.layout import (B_T, B_UE, B_UP, BUF_W, C_BIDX, C_BLEND, C_BUF, C_DELAY, C_LAG, C_LPF2_P,
                                   C_LPF_E, C_LPF_P, C_RINIT, C_VNOISE, C_XHAT_E, C_XHAT_P, D_F, G_B, G_BLEND_WB, G_D,
                                   G_DELAY, G_G, G_IXX, G_IYY, G_IZZ, G_L, G_L1IN_E, G_L1IN_P, G_L1ORD_P,
                                   G_LEAD_NOISE, G_LEAD_P, G_M, G_RATE_TAU, G_TC, G_TS, G_WC,
                                   L1_INPUT_ACTUATOR, L1_INPUT_DELAYED, NBUF, NOISE_STATE, SMITH_ACTUATOR)
from autopilot.laws.noiseest import velocity_noise


@njit(cache=True, inline="always")
def _lag(a0, u, el, mv, mp):
    """First-order lag from a0 towards u held over one period (constants of `_lag_constants`): (value at the end,
    mean over the period (what a rate gains), 2/T^2 int (T - t) a dt (what an angle gains))."""
    du = a0 - u
    return u + du * el, u + du * mv, u + du * mp


@njit(cache=True, inline="always")
def _lag_constants(ts, tc):
    el = math.exp(-ts / tc)
    return el, tc / ts * (1.0 - el), 2.0 * (tc * ts - tc * tc * (1.0 - el)) / (ts * ts)


@njit(cache=True, inline="always")
def thrust_dir(ph, th, ps):
    """The body z axis in the world at Euler angles ph, th, ps: a thrust acceleration T along it accelerates the
    vehicle by T times this, less gravity (the paper's translational equations (1)-(3))."""
    cf, sf, ct, st, cp, sp = math.cos(ph), math.sin(ph), math.cos(th), math.sin(th), math.cos(ps), math.sin(ps)
    return cf * st * cp + sf * sp, cf * st * sp - sf * cp, cf * ct


@njit(cache=True, inline="always")
def delay_periods(G, c):
    """The compensated loop delay (periods): G_DELAY when configured (>= 0), else the input C_DELAY; rounded and
    clipped to 0..NBUF - 1."""
    d = G[G_DELAY] if G[G_DELAY] >= 0.0 else c[C_DELAY]
    if not d > 0.0:  # also NaN
        return 0
    nd = int(d + 0.5)
    return nd if nd < NBUF else NBUF - 1


@njit(cache=True, inline="always")
def keep_memory(c, y, g, active):
    """Start the profile's memory at hover the first step it is `active`, also when it is switched on in flight;
    mark it stopped while it is not, so that switching it on again starts afresh (y: the measurement)."""
    if not active:
        if c[C_RINIT] != 0.0:
            c[C_RINIT] = 0.0
    elif c[C_RINIT] < 0.5:
        _start_memory(c, y, g)


@njit(cache=True, _nrt=False)  # (`control._NO_NRT`)
def _start_memory(c, y, g):
    """The memory at hover: the thrust that holds the weight, no angular acceleration, the filters as they are."""
    for k in range(NBUF):
        for i in range(BUF_W):
            c[C_BUF + k * BUF_W + i] = 0.0
        c[C_BUF + k * BUF_W + B_T] = g
    c[C_LAG] = g
    for i in range(1, 4):
        c[C_LAG + i] = 0.0
    c[C_BIDX] = 0.0
    for i in range(3):
        c[C_LPF2_P + i] = c[C_LPF_P + i]
        c[C_BLEND + i] = 0.0
        c[C_VNOISE + i] = y[3 + i]
        c[C_VNOISE + 3 + i] = y[3 + i]
    c[C_VNOISE + 6] = 0.0
    c[C_RINIT] = 1.0


@njit(cache=True, inline="always")
def _advance(xs, i, p0, p1, p2, v0, v1, v2, ts, h2):
    """One period of three axes: xs[i:i+3] += rate ts + p h2 (rates xs[i+3:i+6]), then the rates += v ts."""
    xs[i] += xs[i + 3] * ts + p0 * h2
    xs[i + 1] += xs[i + 4] * ts + p1 * h2
    xs[i + 2] += xs[i + 5] * ts + p2 * h2
    xs[i + 3] += v0 * ts
    xs[i + 4] += v1 * ts
    xs[i + 5] += v2 * ts


@njit(cache=True, _nrt=False)  # (`control._NO_NRT`)
def predict_state(G, c, y, nd, model, xs):
    """The measured state y carried nd periods ahead into xs (12) with the nd newest buffered inputs (oldest
    first) and the filtered L1 disturbance estimates as constant accelerations (also for the laws without L1,
    which do not cancel the disturbance but need it to predict the state). `model`
    SMITH_INTEGRATOR: double integrators driven by u_p and the achieved u_eta; SMITH_ACTUATOR: u_eta through the
    rotor lag G_TC, and the lagged thrust along the attitude at both ends of each period (trapezoid for the
    velocity, 2:1 for the position)."""
    ts, g = G[G_TS], G[G_G]
    el, mv, mp = _lag_constants(ts, G[G_TC])
    for i in range(12):
        xs[i] = y[i]
    a0, a1, a2, a3 = c[C_LAG], c[C_LAG + 1], c[C_LAG + 2], c[C_LAG + 3]
    ip = C_LPF2_P if G[G_L1ORD_P] > 1.5 else C_LPF_P
    # the blended predictor input took its share of the acceleration out of the translation estimate: add it back
    blended = 1.0 if G[G_BLEND_WB] > 0.0 and int(G[G_L1IN_P]) == L1_INPUT_ACTUATOR else 0.0
    dp0, dp1 = c[ip] + blended * c[C_BLEND], c[ip + 1] + blended * c[C_BLEND + 1]
    dp2 = c[ip + 2] + blended * c[C_BLEND + 2]
    de0, de1, de2 = c[C_LPF_E], c[C_LPF_E + 1], c[C_LPF_E + 2]
    lagged = model == SMITH_ACTUATOR
    idx = int(c[C_BIDX])
    h2 = 0.5 * ts * ts
    nx0, ny0, nz0 = thrust_dir(xs[6], xs[7], xs[8])
    for k in range(nd, 0, -1):
        b = C_BUF + ((idx - k) % NBUF) * BUF_W
        if lagged:
            a0, tv, tp = _lag(a0, c[b + B_T], el, mv, mp)
            a1, v1, p1 = _lag(a1, c[b + B_UE], el, mv, mp)
            a2, v2, p2 = _lag(a2, c[b + B_UE + 1], el, mv, mp)
            a3, v3, p3 = _lag(a3, c[b + B_UE + 2], el, mv, mp)
        else:
            v1 = p1 = c[b + B_UE]
            v2 = p2 = c[b + B_UE + 1]
            v3 = p3 = c[b + B_UE + 2]
        _advance(xs, 6, p1 + de0, p2 + de1, p3 + de2, v1 + de0, v2 + de1, v3 + de2, ts, h2)
        if lagged:  # the thrust along the attitude at both ends of the period
            nx1, ny1, nz1 = thrust_dir(xs[6], xs[7], xs[8])
            ax, ay, az = 0.5 * tv * (nx0 + nx1), 0.5 * tv * (ny0 + ny1), 0.5 * tv * (nz0 + nz1) - g
            bx, by = tp * (2.0 * nx0 + nx1) / 3.0, tp * (2.0 * ny0 + ny1) / 3.0
            bz = tp * (2.0 * nz0 + nz1) / 3.0 - g
            nx0, ny0, nz0 = nx1, ny1, nz1
        else:
            ax = bx = c[b + B_UP]
            ay = by = c[b + B_UP + 1]
            az = bz = c[b + B_UP + 2]
        _advance(xs, 0, bx + dp0, by + dp1, bz + dp2, ax + dp0, ay + dp1, az + dp2, ts, h2)


@njit(cache=True, _nrt=False)  # (`control._NO_NRT`)
def reference_ahead(r, tau, ra):
    """The reference r (10) extrapolated tau seconds ahead into ra: second order in v_d, a_d; a_d, psi_d held."""
    for i in range(3):
        ra[i] = r[i] + tau * r[3 + i] + 0.5 * tau * tau * r[6 + i]
        ra[3 + i] = r[3 + i] + tau * r[6 + i]
        ra[6 + i] = r[6 + i]
    ra[9] = r[9]


@njit(cache=True, inline="always")
def lead_gain(G, c, vel, noise_gains):
    """The lead of the translation filter's second stage (G_LEAD_P times omega_c), faded out as the noise of the
    measured velocity vel (`autopilot.laws.noiseest`, updated here) grows to G_LEAD_NOISE."""
    if not G[G_LEAD_P] > 0.0:
        return 0.0
    share = 1.0 - velocity_noise(c[C_VNOISE:C_VNOISE + NOISE_STATE], vel, noise_gains) / G[G_LEAD_NOISE]
    return G[G_LEAD_P] * G[G_WC] * (share if share > 0.0 else 0.0)


@njit(cache=True, inline="always")
def second_stage(G, c, lead, l1_on, dh):
    """The translation L1 filter's second stage, u_L1 = -(1 + lead s) C(s)^2 d_hat, into dh[6:9] (the lead's
    derivative is the second stage's own, omega_c (first stage - second stage))."""
    el2 = math.exp(-G[G_WC] * G[G_TS])
    for i in range(3):
        c[C_LPF2_P + i] = el2 * c[C_LPF2_P + i] + (1.0 - el2) * c[C_LPF_P + i]
        dh[6 + i] = -(c[C_LPF2_P + i] + lead * (c[C_LPF_P + i] - c[C_LPF2_P + i])) if l1_on else 0.0


@njit(cache=True, inline="always")
def rate_filter_gain(G):
    """exp(-T_s / G_RATE_TAU), the pole of the filtered attitude-command rate; 0 for the raw difference."""
    return math.exp(-G[G_TS] / G[G_RATE_TAU]) if G[G_RATE_TAU] > 0.0 else 0.0


@njit(cache=True, inline="always")
def filtered_rate(pole, last, raw):
    """The attitude-command rate: the backward difference raw low-passed (pole > 0, state `last`), or raw."""
    return pole * last + (1.0 - pole) * raw if pole > 0.0 else raw


@njit(cache=True, _nrt=False)  # (`control._NO_NRT`)
def _record(G, c, d, up, ue, U2, U3, U4):
    """This period's achieved inputs into the ring buffer's next entry (what the clipping of each demanded torque
    took is what the plant does not get); returns the entry's index."""
    m, L = G[G_M], G[G_L]
    f0, f1, f2, f3 = d[D_F], d[D_F + 1], d[D_F + 2], d[D_F + 3]
    idx = int(c[C_BIDX])
    b = C_BUF + idx * BUF_W
    for i in range(3):
        c[b + B_UP + i] = up[i]
    c[b + B_T] = (f0 + f1 + f2 + f3) / m
    c[b + B_UE] = ue[0] + (L * (f3 - f1) - U2) / G[G_IXX]
    c[b + B_UE + 1] = ue[1] + (L * (f2 - f0) - U3) / G[G_IYY]
    c[b + B_UE + 2] = ue[2] + (G[G_D] / G[G_B] * (f1 + f3 - f0 - f2) - U4) / G[G_IZZ]
    c[C_BIDX] = float((idx + 1) % NBUF)
    return idx


@njit(cache=True, _nrt=False)  # (`control._NO_NRT`)
def actuated(G, kp, ke, c, d, up, ue, U2, U3, U4, nd, y, l1p, l1e, w):
    """After the mixing: this period's achieved inputs into the ring buffer, the rotor-lag model advanced with the
    inputs that acted on the measured state (nd periods old), and the L1 predictors (their constants kp, ke:
    `l1.l1_constants`) fed as G_L1IN_P / G_L1IN_E say (y: the measurement; l1p, l1e: this step's translation and
    rotation d_hat; w: scratch (3,))."""
    ts = G[G_TS]
    idx = _record(G, c, d, up, ue, U2, U3, U4)
    bo = C_BUF + ((idx - nd) % NBUF) * BUF_W  # the acting entry: this one when nd = 0
    el, mv, mp = _lag_constants(ts, G[G_TC])
    c[C_LAG], tv, _ = _lag(c[C_LAG], c[bo + B_T], el, mv, mp)
    mode_p, mode_e = int(G[G_L1IN_P]), int(G[G_L1IN_E])
    if mode_p == L1_INPUT_DELAYED:
        l1_predict(kp, c, C_XHAT_P, y, 0, c, bo + B_UP, l1p)
    elif mode_p == L1_INPUT_ACTUATOR:
        h = 0.5 * ts
        nx, ny, nz = thrust_dir(y[6] + h * y[9], y[7] + h * y[10], y[8] + h * y[11])
        w[0], w[1], w[2] = tv * nx, tv * ny, tv * nz - G[G_G]
        if G[G_BLEND_WB] > 0.0:  # below the blend bandwidth the predictor sees the command (the paper's L1)
            eb = math.exp(-G[G_BLEND_WB] * ts)
            for i in range(3):
                c[C_BLEND + i] = eb * c[C_BLEND + i] + (1.0 - eb) * (c[bo + B_UP + i] - w[i])
                w[i] += c[C_BLEND + i]
        l1_predict(kp, c, C_XHAT_P, y, 0, w, 0, l1p)
    for i in range(3):
        c[C_LAG + 1 + i], w[i], _ = _lag(c[C_LAG + 1 + i], c[bo + B_UE + i], el, mv, mp)
    if mode_e == L1_INPUT_DELAYED:
        l1_predict(ke, c, C_XHAT_E, y, 6, c, bo + B_UE, l1e)
    elif mode_e == L1_INPUT_ACTUATOR:
        l1_predict(ke, c, C_XHAT_E, y, 6, w, 0, l1e)
