"""The noise of a velocity measurement, estimated on line from its second differences (numba; pure over its state).

For white noise n of standard deviation sigma, n_k - 2 n_(k-1) + n_(k-2) has variance 6 sigma^2, while a velocity
the vehicle actually flies changes that second difference by T_s^2 times its jerk (1e-4 of it at 100 Hz): the two
are orders of magnitude apart. The robust profile's translation filter leads its estimate only as far as this
noise allows (`autopilot.laws.control`, G_LEAD_P).

State: `autopilot.laws.layout.NOISE` (the last two velocities, newest first, and the variance estimate).
"""
from __future__ import annotations

import math

from numba import njit

from autopilot.laws.layout import NOISE

_LAST, _BEFORE, _VAR = NOISE.offsets("vel_last", "vel_before", "variance")
RISE_S, FALL_S = 0.05, 1.0  # a noise that starts is answered at once, one that stops is trusted slowly


@njit(cache=True)
def noise_gains(ts):
    """(rising, falling) smoothing gains of `velocity_noise` for a sample period ts (s)."""
    return 1.0 - math.exp(-ts / RISE_S), 1.0 - math.exp(-ts / FALL_S)


@njit(cache=True, _nrt=False)  # (`control._NO_NRT`)
def velocity_noise(state, vel, gains):
    """Update `state` with the next measured velocity vel (m/s, 3); return the noise estimate (m/s per axis and
    sample): the second differences' variance / 6, pooled over the axes, low-passed with `noise_gains` (rising
    within RISE_S, falling over FALL_S: it rides on the noise's peaks, which is conservative)."""
    r2 = 0.0
    for i in range(3):
        r = vel[i] - 2.0 * state[_LAST + i] + state[_BEFORE + i]
        r2 += r * r
        state[_BEFORE + i] = state[_LAST + i]
        state[_LAST + i] = vel[i]
    var = r2 / 18.0
    est = state[_VAR]
    est += (gains[0] if var > est else gains[1]) * (var - est)
    state[_VAR] = est
    return math.sqrt(est)
