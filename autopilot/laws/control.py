"""STC, NFTSTC, L1-STC and L1-NFTSTC: one control period of the cascade, for n vehicles (docs/equations.md).

`step` composes the stages of `autopilot.laws.stages` (translation, attitude command, rotation, control
allocation) and the robust profile's elements (`autopilot.laws.robust`, docs/robustness.md) over a leading batch
axis: the autopilot process calls it with n = 1, the sweeps with thousands. Pure: the controller's whole memory is
the explicit state array C. The arrays' layouts (G, C, D and their index constants, re-exported here):
`autopilot.laws.layout`, tabulated in docs/law-arrays.md; Y (n, 12) the measurement, R (n, 10) the reference,
W (n, 4) the rotor-speed commands (rad/s, within [0, omega_max]).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from autopilot.laws import robust
from autopilot.laws.layout import *  # noqa: F403 (the index constants, where the law's callers have always found them)
from autopilot.laws.layout import (C_INIT, C_WPREV, D_F, D_SAT, D_UWRENCH, G_G, G_L1IN_E, G_ROT,
    G_L1IN_P, G_L1ORD_P, G_SMITH, G_TS, L1_INPUT_COMMAND, NC, SMITH_OFF)
from autopilot.laws.l1 import l1_constants
from autopilot.laws.stages import (allocate, attitude_command, command_rates,
    rotation, seed_predictors, sliding_axis, translation)
from autopilot.laws.noiseest import noise_gains

__all__ = ["step", "new_state", "sliding_axis"]


# The per-vehicle loop takes numba's NRT off (`_nrt=False`): it allocates nothing and only reads and writes rows of
# the arrays its caller holds, so the reference counts numba keeps for each row and each inlined stage's array
# argument (about 75 atomic increments and decrements a vehicle-step, docs/speed.md) have nothing to protect. A
# callee that takes arrays is compiled so too (`robust`, `noiseest`); none returns an array.
_NO_NRT = dict(cache=True, _nrt=False)


@njit(cache=True)
def step(G, C, Y, R, W, D):
    """One control period for every vehicle: measurement Y and reference R -> rotor commands W, diagnostics D."""
    _vehicles(G, C, Y, R, W, D, np.empty(58))  # one allocation per call for every work array (views of it)


@njit(**_NO_NRT)
def _vehicles(G, C, Y, R, W, D, work):
    """`step`'s loop over the vehicles, `work` (58,) its scratch."""
    ts = G[G_TS]
    smith = int(G[G_SMITH])
    buffered = (int(G[G_L1IN_P]) != L1_INPUT_COMMAND or int(G[G_L1IN_E]) != L1_INPUT_COMMAND
                or smith != SMITH_OFF)
    robust_memory = buffered or G[G_L1ORD_P] > 1.5
    rate_pole = robust.rate_filter_gain(G)
    ngains = noise_gains(ts)
    l1p, l1e = l1_constants(G, 0, ts), l1_constants(G, G_ROT, ts)  # (each vehicle's exp of the same numbers before)
    dh, dh_kept, u_p, u_eta = work[0:9], work[9:18], work[18:21], work[21:24]
    eta_cmd, rate_cmd, acc_cmd = work[24:27], work[27:30], work[30:33]
    x_ahead, ref_ahead, scratch3 = work[33:45], work[45:55], work[55:58]
    for v in range(C.shape[0]):
        c, y, r, d = C[v], Y[v], R[v], D[v]
        nd = robust.delay_periods(G, c) if buffered else 0
        robust.keep_memory(c, y, G[G_G], robust_memory)
        x, ref = y, r  # the state and the reference the sliding terms and the linearization act on
        if smith != SMITH_OFF and nd > 0 and c[C_INIT] > 0.5:  # those at the time this step's command will act
            robust.predict_state(G, c, y, nd, smith, x_ahead)
            robust.reference_ahead(r, nd * ts, ref_ahead)
            x, ref = x_ahead, ref_ahead
        if c[C_INIT] < 0.5:
            seed_predictors(c, y)
        translation(G, l1p, c, x, ref, y, d, ngains, u_p, dh, dh_kept)
        U1 = attitude_command(G, u_p, x[8], ref[9], eta_cmd)
        command_rates(G, c, rate_pole, eta_cmd, rate_cmd, acc_cmd, d)
        U2, U3, U4 = rotation(G, l1e, c, x, y, eta_cmd, rate_cmd, acc_cmd, d, u_eta, dh)
        c[C_INIT] = 1.0
        d[D_UWRENCH], d[D_UWRENCH + 1], d[D_UWRENCH + 2], d[D_UWRENCH + 3] = U1, U2, U3, U4
        d[D_SAT] = allocate(G, U1, U2, U3, U4, d, D_F, W, v)
        for i in range(4):
            c[C_WPREV + i] = W[v, i]
        if buffered:
            robust.actuated(G, l1p, l1e, c, d, u_p, u_eta, U2, U3, U4, nd, y, dh_kept, dh, scratch3)


def new_state(n: int = 1) -> np.ndarray:
    """Controller state for n vehicles, uninitialised: the first step seeds the predictors from the measurement."""
    return np.zeros((n, NC))
