"""The L1 adaptive element of one loop (3 axes): the piecewise-constant adaptation, its low-pass filter and the
state predictor (docs/equations.md, "L1 adaptation"). Numba; pure over the law's state row `c`."""
from __future__ import annotations

import math

from numba import njit

from autopilot.laws.layout import G_AS, G_WC


@njit(cache=True, inline="always")
def l1_constants(G, loop, ts):
    """The constants of the loop whose gains start at G[loop], the same for every vehicle (computed once a step,
    `autopilot.laws.control._vehicles`): (a = A_s's pole, e^{-a Ts}, the adaptation's gain Phi^-1 e^{A_s Ts} for
    A_s = -a I, the filter's e^{-omega_c Ts}, Phi = (1 - e^{-a Ts}) / a)."""
    a = G[loop + G_AS]
    ea = math.exp(-a * ts)
    return a, ea, a * ea / (1.0 - ea), math.exp(-G[loop + G_WC] * ts), (1.0 - ea) / a


@njit(cache=True, inline="always")
def l1_estimate(k, c, xhat, lpf, y, at, l1_on, dh):
    """The estimates of the loop of constants k (`l1_constants`), predictor at c[xhat:], filter at c[lpf:], against
    the measured positions y[at:at+3] and rates y[at+3:at+6]: dh[0:3] = d_hat_m, dh[3:6] = d_hat_um,
    dh[6:9] = u_L1 (0 when not l1_on)."""
    kgain, el = k[2], k[3]
    for i in range(3):
        xt_p = c[xhat + i] - y[at + i]
        xt_v = c[xhat + 3 + i] - y[at + 3 + i]
        dm = -kgain * xt_v  # matched: velocity rows of B-bar^-1
        dum = -kgain * xt_p  # unmatched: position rows
        c[lpf + i] = el * c[lpf + i] + (1.0 - el) * dm
        dh[i] = dm
        dh[3 + i] = dum
        dh[6 + i] = -c[lpf + i] if l1_on else 0.0


@njit(cache=True, inline="always")
def l1_predict(k, c, xhat, y, at, u, u_at, dh):
    """Advance the state predictor of the loop of constants k (`l1_constants`) over T_s exactly, measurement
    (y[at:at+6]) and input (u[u_at:u_at+3]) held: xhat+ = e^{-a Ts} xhat + Phi w."""
    a, ea, phi = k[0], k[1], k[4]
    for i in range(3):
        wp = y[at + 3 + i] + dh[3 + i] + a * y[at + i]
        wv = u[u_at + i] + dh[i] + a * y[at + 3 + i]
        c[xhat + i] = ea * c[xhat + i] + phi * wp
        c[xhat + 3 + i] = ea * c[xhat + 3 + i] + phi * wv
