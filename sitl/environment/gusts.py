"""The Dryden turbulence as the model's own disturbance channels d_p, d_eta, with MIL-F-8785C's angular gusts.

The paper writes its plant as p'' = u_p + d_p, eta'' = u_eta + d_eta and plots the wind as D_p = m d_p and
D_eta = I d_eta. With `WindConfig.coupling = "channels"` the Dryden outputs enter there (`channel_wrench`):

    d_p   = k v_gust            (m/s^2, world NWU; v_gust the translational gust of `sitl.environment.wind`, m/s)
    d_eta = k R^T omega_gust    (rad/s^2, body FLU; omega_gust the angular gust below, rad/s, world NWU)

applied as the force m d_p and the body torque I d_eta (so the paper model's eta'' gains exactly d_eta). The mean
wind is not a disturbance channel: it acts through the plant's quadratic drag on the air-relative velocity (as in
the "drag" coupling) and sets the frozen-turbulence speed V. The gain k (`gain_per_s`, 1/s) is the unit
conversion: a vehicle whose air-relative velocity relaxes with a linear (rotor) drag of time constant tau sees
m v' = ... + (m / tau) (v_air - v), i.e. a gust acceleration v_gust / tau, and likewise an angular damping of time
constant tau turns the air's rotation rate into an angular acceleration omega_gust / tau; k = 1/tau, the same for
both. k = 1 s^-1 feeds the Dryden outputs in as the numbers a turbulence block produces.

Angular gusts (MIL-F-8785C, low altitude, b = `span_m`), on the gust axes of `sitl.environment.wind` (u downwind,
v = w x u, w up), the vehicle moving upwind through frozen turbulence at the speed V:

    p (about u):  H_p(s) = sigma_w sqrt(0.8 / V) (pi / (4 b))^(1/6) / (L_w^(1/3) (1 + (4 b / (pi V)) s))
    q (about v):  H_q(s) = +(s / V) / (1 + (4 b / (pi V)) s) H_w(s)       (q = -dw/dx, x along u)
    r (about w):  H_r(s) = -(s / V) / (1 + (3 b / (pi V)) s) H_v(s)       (r = +dv/dx)

p is driven by its own noise (sigma_p^2 = 0.1 pi^2 sigma_w^2 (pi / (4 b))^(1/3) / (b L_w^(2/3))); q and r are
filters of the very w and v gusts of `sitl.environment.wind` (the same noise), so their correlation with the gusts is
the spec's. The signs are those of a rigid rotation of the air (the spec leaves them to the axis convention).

Exact discretization. In the normalized time tau = a t (a = V/L) the w filter of `sitl.environment.wind` is z' =
[[0, 1], [-1, -2]] z + [0, 2] white with unit stationary covariance and y = h z, h = (1/2, sqrt(3)/2). The lag
l' = c (y - l) of q (c = pi V / (4 b)) becomes dl/dtau = rho (h z - l) with rho = c / a = pi L_w / (4 b),
independent of V, and q = sigma_w (pi / (4 b)) (y - l) (r: rho = pi L_v / (3 b), gain sigma_v pi / (3 b)).
The stationary cross-covariance of (z, l) solves (A - rho I) p = -rho h^T: p = rho / (1 + rho)^2
((2 + rho + sqrt 3) / 2, (rho sqrt 3 - 1) / 2), E[l^2] = h p = rho (1 + 2 rho) / (2 (1 + rho)^2), so
l = p z + d z3 with d^2 = h p - |p|^2 and z3 ~ N(0, 1) independent of z: the joint state (z1, z2, z3) has unit
covariance, as in `sitl.environment.wind`. Over a step eps = V dt / L, z3+ = m3 . (z1, z2, z3) + l3 . (n_1, n_2, n_own),
with m3 the third row of T^-1 exp(eps A3) T (T the map to (z, l), A3 the 3 x 3 system; closed form) and l3 the
third row of the Cholesky factor of I - M M^T whose leading block is the w filter's own N: the first two rows are
exactly the w filter's update, untouched. p is a first-order filter like u. The discretization follows the w
filter's cache (`sitl.environment.wind` key (dt, V, h)).

Random numbers: the angular gusts draw 3 normals per step (p, q's and r's own innovations), and 3 for the
stationary initial state, from a Generator of their own (`AngularGusts`: stream "wind.angular" of the seed), so
switching them on does not move the translational gusts' draws.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from l1quad.netem import stream
from sitl.plant import dynamics as dyn
from sitl.environment import wind as dryden
from sitl.environment.normals import NormalBlocks

_SQRT3 = math.sqrt(3.0)
RATES_STREAM = "wind.angular"

# per-vehicle row WA (NWA,): normalized states (zp, zq3, zr3), the (dt, V, h) of the cached discretization, p's
# AR(1) coefficients and sigma_p, q's and r's lag rows (m31, m32, m33, l31, l32, l33, p1, p2, d, gain), the last
# rates (p, q, r) on the gust axes and in the world frame (NWU)
WA_Z, WA_KEY, WA_P, WA_Q, WA_R, WA_RATES, WA_RATES_WORLD = 0, 3, 6, 9, 19, 29, 32
NWA = 35


@njit(cache=True)
def lag_transition(eps, rho):
    """Third row (F31, F32, F33) of exp(eps A3), A3 = [[0, 1, 0], [-1, -2, 0], [rho h, -rho]]: with the w filter's
    transition M(s) = exp(-s) [[1 + s, s], [-s, 1 - s]], F3j = int_0^eps exp(-rho (eps - s)) rho (h M(s))_j ds and
    h M(s) = exp(-s) (1/2 + c s, sqrt(3)/2 + c s), c = (1 - sqrt 3) / 2, in closed form."""
    j0, j1, _ = dryden.jk((rho - 1.0) * eps)
    k = rho * math.exp(-eps) * eps
    ramp = 0.5 * (1.0 - _SQRT3) * eps * (j0 - j1)
    return k * (0.5 * j0 + ramp), k * (0.5 * _SQRT3 * j0 + ramp), math.exp(-rho * eps)


@njit(cache=True)
def lag_stationary(rho):
    """(p1, p2, d) of the lag l = p . z + d z3 in stationarity (module docstring), rho > 0."""
    k = rho / ((1.0 + rho) * (1.0 + rho))
    p1 = 0.5 * k * (2.0 + rho + _SQRT3)
    p2 = 0.5 * k * (rho * _SQRT3 - 1.0)
    s = rho * (1.0 + 2.0 * rho) / (2.0 * (1.0 + rho) * (1.0 + rho))
    return p1, p2, math.sqrt(max(s - p1 * p1 - p2 * p2, 0.0))


@njit(cache=True)
def lag_row(eps, rho, m11, m12, m21, m22, n11, n21, n22):
    """(m31, m32, m33, l31, l32, l33, p1, p2, d): the normalized lag state's update over eps = V dt / L given the
    second-order filter's (M, N) of `sitl.environment.wind.second_order_discrete` (module docstring)."""
    p1, p2, d = lag_stationary(rho)
    f31, f32, m33 = lag_transition(eps, rho)
    m31 = (f31 + m33 * p1 - (p1 * m11 + p2 * m21)) / d
    m32 = (f32 + m33 * p2 - (p1 * m12 + p2 * m22)) / d
    q02 = -(m11 * m31 + m12 * m32)
    q12 = -(m21 * m31 + m22 * m32)
    q22 = 1.0 - (m31 * m31 + m32 * m32 + m33 * m33)
    l31 = q02 / n11
    l32 = (q12 - n21 * l31) / n22 if n22 > 0.0 else 0.0
    l33 = math.sqrt(max(q22 - l31 * l31 - l32 * l32, 0.0))
    return m31, m32, m33, l31, l32, l33, p1, p2, d


@njit(cache=True)
def sigma_p(sigma_w, l_w, span):
    """MIL-F-8785C's RMS roll gust (rad/s) for sigma_w (m/s), L_w (m) and span b (m)."""
    return sigma_w * math.sqrt(0.1 * math.pi ** 2 * (math.pi / (4.0 * span)) ** (1.0 / 3.0)
                               / (span * l_w ** (2.0 / 3.0)))


@njit(cache=True, _nrt=False)  # (`sitl.sim._NO_NRT`)
def _set_lag(wa, o, w, mo, eps, rho, gain):
    """Lag row at offset o of wa for the second-order filter whose (M, N) sit at offset mo of w."""
    row = lag_row(eps, rho, w[mo], w[mo + 1], w[mo + 2], w[mo + 3], w[mo + 4], w[mo + 5], w[mo + 6])
    for i in range(9):
        wa[o + i] = row[i]
    wa[o + 9] = gain


@njit(cache=True, _nrt=False)  # (`sitl.sim._NO_NRT`)
def _discretize_rates(P, wa, w):
    """Vehicle row wa's discretization for the translational row w's current (dt, V, h) and scales."""
    dt, v, h = w[dryden.WS_KEY], w[dryden.WS_KEY + 1], w[dryden.WS_KEY + 2]
    lv, lw = w[dryden.WS_SCALES + 1], w[dryden.WS_SCALES + 2]
    sv, sw = w[dryden.WS_SCALES + 4], w[dryden.WS_SCALES + 5]
    b = P[dryden.WP_SPAN]
    ep = math.pi * v * dt / (4.0 * b)
    wa[WA_P], wa[WA_P + 1], wa[WA_P + 2] = math.exp(-ep), math.sqrt(-math.expm1(-2.0 * ep)), sigma_p(sw, lw, b)
    _set_lag(wa, WA_Q, w, dryden.WS_MW, v * dt / lw, math.pi * lw / (4.0 * b), sw * math.pi / (4.0 * b))
    _set_lag(wa, WA_R, w, dryden.WS_MV, v * dt / lv, math.pi * lv / (3.0 * b), -sv * math.pi / (3.0 * b))
    wa[WA_KEY], wa[WA_KEY + 1], wa[WA_KEY + 2] = dt, v, h


@njit(cache=True, inline="always")
def _lag_step(wa, o, z3, z1, z2, na, nb, nown):
    """z3+ of the lag row at offset o from the filter's states before the step and its two noises."""
    return (wa[o] * z1 + wa[o + 1] * z2 + wa[o + 2] * z3 + wa[o + 3] * na + wa[o + 4] * nb + wa[o + 5] * nown)


@njit(cache=True, inline="always")
def _lag_out(wa, o, z3, z1, z2):
    """q or r (rad/s) from the filter's new states and the lag's: gain (y - l)."""
    y = 0.5 * (z1 + _SQRT3 * z2)
    lag = wa[o + 6] * z1 + wa[o + 7] * z2 + wa[o + 8] * z3
    return wa[o + 9] * (y - lag)


@njit(cache=True, inline="always")
def advance(P, w, wa, noise, noise_a, dt, altitude, airspeed, out):
    """`sitl.environment.wind.advance` (row w, noise (5,), wind into out (3,)) and, with the angular gusts on, row wa
    (NWA,) with its own normals noise_a (3,): the rates (p, q, r) on the gust axes and in the world frame (rad/s)."""
    zv1, zv2, zw1, zw2 = w[dryden.WS_Z + 1], w[dryden.WS_Z + 2], w[dryden.WS_Z + 3], w[dryden.WS_Z + 4]
    dryden.advance(P, w, noise, dt, altitude, airspeed, out)
    if P[dryden.WP_ANGULAR] == 0.0:
        return
    k = dryden.WS_KEY
    if wa[WA_KEY] != w[k] or wa[WA_KEY + 1] != w[k + 1] or wa[WA_KEY + 2] != w[k + 2]:
        _discretize_rates(P, wa, w)
    zp = wa[WA_P] * wa[WA_Z] + wa[WA_P + 1] * noise_a[0]
    zq = _lag_step(wa, WA_Q, wa[WA_Z + 1], zw1, zw2, noise[3], noise[4], noise_a[1])
    zr = _lag_step(wa, WA_R, wa[WA_Z + 2], zv1, zv2, noise[1], noise[2], noise_a[2])
    wa[WA_Z], wa[WA_Z + 1], wa[WA_Z + 2] = zp, zq, zr
    z = dryden.WS_Z
    rp = wa[WA_P + 2] * zp
    rq = _lag_out(wa, WA_Q, zq, w[z + 3], w[z + 4])
    rr = _lag_out(wa, WA_R, zr, w[z + 1], w[z + 2])
    wa[WA_RATES], wa[WA_RATES + 1], wa[WA_RATES + 2] = rp, rq, rr
    ux, uy, vx, vy = P[dryden.WP_EU], P[dryden.WP_EU + 1], P[dryden.WP_EV], P[dryden.WP_EV + 1]
    wa[WA_RATES_WORLD] = rp * ux + rq * vx
    wa[WA_RATES_WORLD + 1] = rp * uy + rq * vy
    wa[WA_RATES_WORLD + 2] = rr


@njit(cache=True)
def step(P, W, WA, N, NA, dt, altitude, airspeed, out):
    """Every vehicle: `advance` rows W[v], WA[v] with N[v] (n, 5), NA[v] (n, 3), altitude[v], airspeed[v] (n,),
    total wind into out[v] (n, 3)."""
    for v in range(W.shape[0]):
        advance(P, W[v], WA[v], N[v], NA[v], dt, altitude[v], airspeed[v], out[v])


@njit(cache=True, inline="always")
def channel_wrench(model, s, u, PP, P, w, wa):
    """The channels coupling into the plant input row u (`sitl.plant.dynamics` U_*) of state s: the mean wind at s's
    altitude into U_WIND (the drag's air), m k v_gust added to U_FEXT (world, N) and I k R^T omega_gust to U_TEXT
    (body, N m). PP: the plant parameters (NP,); P, w, wa: the wind's configuration and this vehicle's rows."""
    _, mx, my = dryden.mean_wind(P, s[2])
    u[dyn.U_WIND], u[dyn.U_WIND + 1], u[dyn.U_WIND + 2] = mx, my, 0.0
    k = P[dryden.WP_GAIN]
    km = k * PP[dyn.P_M]
    g = dryden.WS_GUST_WORLD
    u[dyn.U_FEXT] += km * w[g]
    u[dyn.U_FEXT + 1] += km * w[g + 1]
    u[dyn.U_FEXT + 2] += km * w[g + 2]
    if P[dryden.WP_ANGULAR] == 0.0:
        return
    trig = dyn._trig(s) if model == dyn.MODEL_PAPER else (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    R = dyn._rot(model, s, trig)
    o = WA_RATES_WORLD
    wx, wy, wz = wa[o], wa[o + 1], wa[o + 2]
    u[dyn.U_TEXT] += k * PP[dyn.P_IXX] * (R[0] * wx + R[3] * wy + R[6] * wz)
    u[dyn.U_TEXT + 1] += k * PP[dyn.P_IYY] * (R[1] * wx + R[4] * wy + R[7] * wz)
    u[dyn.U_TEXT + 2] += k * PP[dyn.P_IZZ] * (R[2] * wx + R[5] * wy + R[8] * wz)


class AngularGusts:
    """The angular-gust rows WA (n, NWA) of n vehicles and their normals: one Generator per vehicle, stream
    "wind.angular" of its seed (`l1quad.netem.stream`), 3 normals at construction and 3 per step, drawn `block`
    steps ahead. Inactive (`cfg.angular_gusts` false): zero rows, no Generator, nothing drawn."""

    def __init__(self, cfg: dryden.WindConfig, seeds, block: int = 256):
        self.active = cfg.angular_gusts
        self.n = len(list(seeds))
        rngs = [stream(int(s), RATES_STREAM) for s in seeds] if self.active else [None] * self.n
        self._normals = NormalBlocks(rngs, 3, block, self.active)
        self.WA = np.zeros((self.n, NWA))
        self.WA[:, WA_Z:WA_Z + 3] = self._normals.initial()

    def noise(self) -> np.ndarray:
        """The (n, 3) normals of the next step (zeros without angular gusts)."""
        return self._normals.next()

    def next_noise(self) -> np.ndarray:
        """The normals `noise` returns next, not taken (`sitl.environment.normals.NormalBlocks.peek`)."""
        return self._normals.peek()

    def rates(self) -> np.ndarray:
        """(n, 3) last rates (p, q, r), rad/s, on the gust axes."""
        return self.WA[:, WA_RATES:WA_RATES + 3]

    def rates_world(self) -> np.ndarray:
        """(n, 3) last angular gust, rad/s, NWU."""
        return self.WA[:, WA_RATES_WORLD:WA_RATES_WORLD + 3]
