"""STC, NFTSTC, L1-STC and L1-NFTSTC with the paper's feedback linearization and rotor mixing (docs/equations.md).

One numba-compiled step over a leading batch axis (n vehicles); the autopilot process calls it with n = 1 and
the sweeps with thousands. Pure: the whole memory of the controller is the explicit state array `C`.

Arrays (float64, Z-up frames: world NWU, body FLU, ZYX Euler angles):

* `G` gains and nominal vehicle, shape (NG,), indices G_* (built by `autopilot.params.ControllerParams`).
* `C` controller state, shape (n, NC): L1 predictors, super-twisting integrals, L1 filters, previous attitude
  command (for its finite-difference rates) and the previous rotor commands (for the gyroscopic term); the robust
  profile's memory (rotor-lag model, ring buffer of achieved inputs, second filter stage, blend); and one input,
  C[:, C_DELAY], the measured loop delay (periods), which the caller writes before each step.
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

Robust elements (off in the paper profile, whose arithmetic is untouched; `autopilot.params` packs them; the
design and its analysis are in docs/robustness.md and `autopilot.margins`):

* G_RATE_TAU > 0: the attitude-command rate is the backward difference low-passed with that time constant (s),
  instead of the raw difference, which divides measurement noise by T_s;
* G_L1IN_P, G_L1IN_E: what the translation and rotation L1 state predictors are fed with (L1_INPUT_*):
  this period's command (the paper), the command that acted on the measured state (`delay` periods old: the
  link delay leaves the adaptation's loop), or that command through the nominal rotor lag G_TC (rotation) and
  the acceleration that the measured attitude gives with the lagged thrust (translation: the attitude loop's lag
  leaves it too), to which G_BLEND_WB > 0 adds the difference to the command that acted low-passed at that
  bandwidth (rad/s), so that the adaptation still makes up for the attitude loop's lag below it. Each period
  the achieved pseudo-inputs (u_p, U1/m, and u_eta less what the clipping of the rotor forces took) go into a
  ring buffer of NBUF periods;
* G_L1ORD_P = 2: the translation loop's L1 filter C(s) is (omega_c / (s + omega_c))^2, two stages, instead of one;
  G_LEAD_P > 0 (s) then leads it, u_L1 = -(1 + lead s) C(s) d_hat (2 / omega_c: no lag at low frequency), the
  lead's derivative being the second stage's own, omega_c (first stage - second stage). The lead multiplies the
  estimate's measurement noise, so it fades out as the velocity noise, estimated from the second differences of
  the measured velocity (`autopilot.noiseest`), grows to G_LEAD_NOISE (m/s per axis and sample);
* G_SMITH (SMITH_*): the sliding terms and the feedback linearization act on the state predicted `delay` periods
  ahead (the time the command will act) from the measurement, the buffered inputs (double integrators, or the
  rotor lag and the attitude) and the filtered L1 estimates, against the reference extrapolated to that time
  (second order in v_d, a_d); D_EP, D_EV, D_EE then hold the errors of that predicted state.

`delay` is the compensated loop delay in control periods: D_up + D_down, a command acting that many periods after
the state it answers. It is G_DELAY when G_DELAY >= 0 (configured), else the input C[:, C_DELAY] the caller
writes each step (measured on the link, e.g. `autopilot.delay`); rounded and clipped to 0..NBUF - 1.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .noiseest import NOISE_STATE, noise_gains, velocity_noise

# gains: translation loop 0..8, rotation loop 9..17 (same layout), then the nominal vehicle, then options
G_SL, G_ALPHA, G_BETA, G_LAM, G_MU, G_K1, G_K2, G_AS, G_WC = range(9)
G_ROT = 9
G_M, G_L, G_IXX, G_IYY, G_IZZ, G_JR, G_B, G_D, G_G, G_OMAX, G_TS = range(18, 29)
G_SURFACE, G_L1, G_FF, G_UZMIN = range(29, 33)
G_RATE_TAU, G_L1IN_P, G_L1IN_E, G_SMITH, G_TC, G_DELAY, G_L1ORD_P, G_BLEND_WB, G_LEAD_P, G_LEAD_NOISE = range(33, 43)
NG = 43

L1_INPUT_COMMAND, L1_INPUT_DELAYED, L1_INPUT_ACTUATOR = 0, 1, 2
SMITH_OFF, SMITH_INTEGRATOR, SMITH_ACTUATOR = 0, 1, 2

SURFACE_LINEAR = 0
SURFACE_NFT = 1

# controller state (C_DELAY is an input: the measured loop delay, periods)
(C_XHAT_P, C_XHAT_E, C_NU_P, C_NU_E, C_LPF_P, C_LPF_E, C_ETAD, C_ETADD, C_INIT,
 C_WPREV) = 0, 6, 12, 15, 18, 21, 24, 27, 30, 31
C_RINIT, C_DELAY, C_LAG, C_BIDX, C_LPF2_P, C_BLEND, C_VNOISE = 35, 36, 37, 41, 42, 45, 48
C_BUF = C_VNOISE + NOISE_STATE  # the ring buffer follows the noise estimate's state
NBUF = 32  # periods of achieved-wrench history: compensates loop delays up to NBUF - 1 periods
BUF_W = 7  # per period: u_p (m/s^2, 3), thrust acceleration U1/m (m/s^2), achieved u_eta (rad/s^2, 3)
B_UP, B_T, B_UE = 0, 3, 4
NC = C_BUF + NBUF * BUF_W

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


@njit(cache=True, inline="always")
def _lag(a0, u, el, mv, mp):
    """First-order lag from a0 towards u held over one period (constants of `_lag_constants`): (value at the end,
    mean over the period (what a rate gains), 2/T^2 int (T - t) a dt (what an angle gains))."""
    du = a0 - u
    return u + du * el, u + du * mv, u + du * mp


@njit(cache=True)
def _lag_constants(ts, tc):
    el = math.exp(-ts / tc)
    return el, tc / ts * (1.0 - el), 2.0 * (tc * ts - tc * tc * (1.0 - el)) / (ts * ts)


@njit(cache=True, inline="always")
def _thrust_dir(ph, th, ps):
    """The body z axis in the world at Euler angles ph, th, ps: a thrust acceleration T along it accelerates the
    vehicle by T times this, less gravity (the paper's translational equations (1)-(3))."""
    cf, sf, ct, st, cp, sp = math.cos(ph), math.sin(ph), math.cos(th), math.sin(th), math.cos(ps), math.sin(ps)
    return cf * st * cp + sf * sp, cf * st * sp - sf * cp, cf * ct


@njit(cache=True)
def _delay_periods(G, c):
    """The compensated loop delay (periods): G_DELAY when configured (>= 0), else the input C_DELAY."""
    d = G[G_DELAY] if G[G_DELAY] >= 0.0 else c[C_DELAY]
    if not d > 0.0:  # also NaN
        return 0
    nd = int(d + 0.5)
    return nd if nd < NBUF else NBUF - 1


@njit(cache=True, inline="always")
def _advance(xs, i, p0, p1, p2, v0, v1, v2, ts, h2):
    """One period of three axes: xs[i:i+3] += rate ts + p h2 (rates xs[i+3:i+6]), then the rates += v ts."""
    xs[i] += xs[i + 3] * ts + p0 * h2
    xs[i + 1] += xs[i + 4] * ts + p1 * h2
    xs[i + 2] += xs[i + 5] * ts + p2 * h2
    xs[i + 3] += v0 * ts
    xs[i + 4] += v1 * ts
    xs[i + 5] += v2 * ts


@njit(cache=True)
def _carry(G, c, y, nd, model, xs):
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
    bl = 1.0 if G[G_BLEND_WB] > 0.0 and int(G[G_L1IN_P]) == L1_INPUT_ACTUATOR else 0.0
    dpx, dpy, dpz = c[ip] + bl * c[C_BLEND], c[ip + 1] + bl * c[C_BLEND + 1], c[ip + 2] + bl * c[C_BLEND + 2]
    de0, de1, de2 = c[C_LPF_E], c[C_LPF_E + 1], c[C_LPF_E + 2]
    lagged = model == SMITH_ACTUATOR
    idx = int(c[C_BIDX])
    h2 = 0.5 * ts * ts
    nx0, ny0, nz0 = _thrust_dir(xs[6], xs[7], xs[8])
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
            nx1, ny1, nz1 = _thrust_dir(xs[6], xs[7], xs[8])
            ax, ay, az = 0.5 * tv * (nx0 + nx1), 0.5 * tv * (ny0 + ny1), 0.5 * tv * (nz0 + nz1) - g
            bx, by = tp * (2.0 * nx0 + nx1) / 3.0, tp * (2.0 * ny0 + ny1) / 3.0
            bz = tp * (2.0 * nz0 + nz1) / 3.0 - g
            nx0, ny0, nz0 = nx1, ny1, nz1
        else:
            ax = bx = c[b + B_UP]
            ay = by = c[b + B_UP + 1]
            az = bz = c[b + B_UP + 2]
        _advance(xs, 0, bx + dpx, by + dpy, bz + dpz, ax + dpx, ay + dpy, az + dpz, ts, h2)


@njit(cache=True)
def _actuated(G, c, d, up, ue, U2, U3, U4, nd, y, l1p, l1e, w):
    """After the mixing: this period's achieved inputs into the ring buffer, the rotor-lag model advanced with the
    inputs that acted on the measured state (nd periods old), and the L1 predictors fed as G_L1IN_P / G_L1IN_E say
    (y: the measurement; l1p, l1e: this step's translation and rotation d_hat; w: scratch (3,))."""
    ts, m, L = G[G_TS], G[G_M], G[G_L]
    f0, f1, f2, f3 = d[D_F], d[D_F + 1], d[D_F + 2], d[D_F + 3]
    idx = int(c[C_BIDX])
    b = C_BUF + idx * BUF_W
    bo = C_BUF + ((idx - nd) % NBUF) * BUF_W  # the acting entry: this one when nd = 0
    for i in range(3):
        c[b + B_UP + i] = up[i]
    c[b + B_T] = (f0 + f1 + f2 + f3) / m
    # what clipping took from each demanded torque is what the plant does not get
    c[b + B_UE] = ue[0] + (L * (f3 - f1) - U2) / G[G_IXX]
    c[b + B_UE + 1] = ue[1] + (L * (f2 - f0) - U3) / G[G_IYY]
    c[b + B_UE + 2] = ue[2] + (G[G_D] / G[G_B] * (f1 + f3 - f0 - f2) - U4) / G[G_IZZ]
    c[C_BIDX] = float((idx + 1) % NBUF)
    el, mv, mp = _lag_constants(ts, G[G_TC])
    c[C_LAG], tv, _ = _lag(c[C_LAG], c[bo + B_T], el, mv, mp)
    mode_p, mode_e = int(G[G_L1IN_P]), int(G[G_L1IN_E])
    if mode_p == L1_INPUT_DELAYED:
        _l1_predict(G, 0, c, C_XHAT_P, y[0:3], y[3:6], c[bo + B_UP:bo + B_UP + 3], l1p, ts)
    elif mode_p == L1_INPUT_ACTUATOR:
        h = 0.5 * ts
        nx, ny, nz = _thrust_dir(y[6] + h * y[9], y[7] + h * y[10], y[8] + h * y[11])
        w[0], w[1], w[2] = tv * nx, tv * ny, tv * nz - G[G_G]
        if G[G_BLEND_WB] > 0.0:  # below the blend bandwidth the predictor sees the command (the paper's L1)
            eb = math.exp(-G[G_BLEND_WB] * ts)
            for i in range(3):
                c[C_BLEND + i] = eb * c[C_BLEND + i] + (1.0 - eb) * (c[bo + B_UP + i] - w[i])
                w[i] += c[C_BLEND + i]
        _l1_predict(G, 0, c, C_XHAT_P, y[0:3], y[3:6], w, l1p, ts)
    for i in range(3):
        c[C_LAG + 1 + i], w[i], _ = _lag(c[C_LAG + 1 + i], c[bo + B_UE + i], el, mv, mp)
    if mode_e == L1_INPUT_DELAYED:
        _l1_predict(G, G_ROT, c, C_XHAT_E, y[6:9], y[9:12], c[bo + B_UE:bo + B_UE + 3], l1e, ts)
    elif mode_e == L1_INPUT_ACTUATOR:
        _l1_predict(G, G_ROT, c, C_XHAT_E, y[6:9], y[9:12], w, l1e, ts)


@njit(cache=True)
def step(G, C, Y, R, W, D):  # noqa: C901 - the cascade in one kernel until issue #21 item 2 splits it into stages
    """One control period for every vehicle: measurement Y and reference R -> rotor commands W, diagnostics D."""
    n = C.shape[0]
    ts = G[G_TS]
    surface = int(G[G_SURFACE])
    l1_on = G[G_L1] > 0.5
    ff = int(G[G_FF])
    m, g, L, b, dcoef = G[G_M], G[G_G], G[G_L], G[G_B], G[G_D]
    Ixx, Iyy, Izz, Jr = G[G_IXX], G[G_IYY], G[G_IZZ], G[G_JR]
    fmax = b * G[G_OMAX] * G[G_OMAX]
    in_p = int(G[G_L1IN_P])
    in_e = int(G[G_L1IN_E])
    smith = int(G[G_SMITH])
    buffered = in_p != L1_INPUT_COMMAND or in_e != L1_INPUT_COMMAND or smith != SMITH_OFF
    ef = math.exp(-ts / G[G_RATE_TAU]) if G[G_RATE_TAU] > 0.0 else 0.0
    ngains = noise_gains(ts)
    scratch = np.empty(52)  # one allocation per call for every work array (views of it)
    dh = scratch[0:9]
    dhp = scratch[9:18]
    up = scratch[18:21]
    ue = scratch[21:24]
    eta_d = scratch[24:27]
    xs = scratch[27:39]
    rr = scratch[39:49]
    sc3 = scratch[49:52]
    for v in range(n):
        c = C[v]
        y = Y[v]
        r = R[v]
        d = D[v]
        nd = _delay_periods(G, c) if buffered else 0
        if not (buffered or G[G_L1ORD_P] > 1.5):
            if c[C_RINIT] != 0.0:
                c[C_RINIT] = 0.0  # so that switching the robust profile on again starts its memory afresh
        elif c[C_RINIT] < 0.5:
            # the robust profile's memory starts at hover (the thrust that holds the weight, no angular
            # acceleration), also when the profile is switched on in flight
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
        x, rx = y, r  # the state and the reference the sliding terms and the linearization act on
        if smith != SMITH_OFF and nd > 0 and c[C_INIT] > 0.5:
            # the state and the reference at the time this step's command will act
            _carry(G, c, y, nd, smith, xs)
            tau = nd * ts
            for i in range(3):
                rr[i] = r[i] + tau * r[3 + i] + 0.5 * tau * tau * r[6 + i]
                rr[3 + i] = r[3 + i] + tau * r[6 + i]
                rr[6 + i] = r[6 + i]
            rr[9] = r[9]
            x, rx = xs, rr
        pos = x[0:3]
        vel = x[3:6]
        eta = x[6:9]
        etad = x[9:12]
        mpos = y[0:3]  # the L1 loops compare their predictors with the measurement itself
        mvel = y[3:6]
        if c[C_INIT] < 0.5:
            for i in range(6):
                c[C_XHAT_P + i] = y[i]
                c[C_XHAT_E + i] = y[6 + i]
        # ---- translation loop
        for i in range(3):
            e = pos[i] - rx[i]
            ed = vel[i] - rx[3 + i]
            sig, ueq, ust, nun = sliding_axis(surface, G, 0, e, ed, rx[6 + i], c[C_NU_P + i], ts)
            c[C_NU_P + i] = nun
            d[D_EP + i] = e
            d[D_EV + i] = ed
            d[D_SIGP + i] = sig
            d[D_UEQP + i] = ueq
            d[D_USTP + i] = ust
            up[i] = ueq + ust
        _l1_loop(G, 0, c, C_XHAT_P, C_LPF_P, mpos, mvel, up, l1_on, ts, dh)
        if G[G_L1ORD_P] > 1.5:  # a second filter stage, led as far as the velocity noise allows
            el2 = math.exp(-G[G_WC] * ts)
            lead = 0.0
            if G[G_LEAD_P] > 0.0:
                share = 1.0 - velocity_noise(c[C_VNOISE:C_VNOISE + NOISE_STATE], mvel, ngains) / G[G_LEAD_NOISE]
                lead = G[G_LEAD_P] * G[G_WC] * (share if share > 0.0 else 0.0)
            for i in range(3):
                c[C_LPF2_P + i] = el2 * c[C_LPF2_P + i] + (1.0 - el2) * c[C_LPF_P + i]
                dh[6 + i] = -(c[C_LPF2_P + i] + lead * (c[C_LPF_P + i] - c[C_LPF2_P + i])) if l1_on else 0.0
        for i in range(3):
            up[i] += dh[6 + i]
            d[D_UL1P + i] = dh[6 + i]
            d[D_DHP + i] = dh[i]
        if in_p != L1_INPUT_COMMAND:  # advanced after the mixing, with the input that acted
            for i in range(9):
                dhp[i] = dh[i]
        else:
            _l1_predict(G, 0, c, C_XHAT_P, mpos, mvel, up, dh, ts)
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
        eta_d[0], eta_d[1], eta_d[2] = ph_d, th_d, rx[9]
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
            if ef > 0.0:  # the backward difference low-passed (its state: the last rate, C_ETADD)
                rate_d = ef * c[C_ETADD + i] + (1.0 - ef) * rate_d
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
        _l1_loop(G, G_ROT, c, C_XHAT_E, C_LPF_E, y[6:9], y[9:12], ue, l1_on, ts, dh)
        for i in range(3):
            ue[i] += dh[6 + i]
            d[D_UL1E + i] = dh[6 + i]
            d[D_DHE + i] = dh[i]
        if in_e == L1_INPUT_COMMAND:
            _l1_predict(G, G_ROT, c, C_XHAT_E, y[6:9], y[9:12], ue, dh, ts)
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
        if buffered:
            _actuated(G, c, d, up, ue, U2, U3, U4, nd, y, dhp, dh, sc3)


def new_state(n: int = 1) -> np.ndarray:
    """Controller state for n vehicles, uninitialised: the first step seeds the predictors from the measurement."""
    return np.zeros((n, NC))
