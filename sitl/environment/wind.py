"""Wind for the plant: a mean wind plus Dryden turbulence (MIL-F-8785C, low-altitude forms). docs/wind.md has the
equations, the conventions and the tests that check them.

Pure: all randomness comes from the `numpy.random.Generator` passed in; there is no I/O, clock or printing.

Frames and units. The output is the total wind velocity (mean + gust, m/s) in the paper's Z-up world frame NWU.
Gust axes (u, v, w), right-handed: u horizontal along the direction the mean wind blows TO (north without mean
wind), w up, v = w x u (to the left of downwind). The gusts are zero-mean and symmetric, so these sign choices do
not change statistics. `mean_from_deg` is where the wind blows FROM, clockwise from north: from north (0 deg) is a
velocity to the south (-X in NWU), from east (90 deg) one to the west (+Y).

Mean wind: with `mean_profile = "constant"`, `mean_speed_mps` at every altitude (no shear); with "log" it is the
wind at 20 ft, and at altitude h MIL-F-8785C's W(h) = W_20ft ln(h / z0) / ln(20 ft / z0) (z0 = `roughness_m`),
at the floored altitude max(h, `min_altitude_m`) and never below zero.

Turbulence, MIL-F-8785C low altitude (h < 1000 ft; h and the lengths in ft inside the formulas):

    L_w = h,  L_u = L_v = h / (0.177 + 0.000823 h)^1.2
    sigma_w = 0.1 W20,  sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4
    H_u(s) = sigma_u sqrt(2 L_u / (pi V)) / (1 + (L_u/V) s)
    H_v(s) = sigma_v sqrt(L_v / (pi V)) (1 + sqrt(3) (L_v/V) s) / (1 + (L_v/V) s)^2,  H_w likewise (L_w, sigma_w)

W20 (m/s) is the wind at 20 ft; a preset sets it to 15/30/45 kt (light/moderate/severe) when `w20_mps` is 0.
The altitude used is max(altitude, `min_altitude_m`), clamped to 1000 ft (MIL-HDBK-1797's other lengths are not
mixed in). The frozen-turbulence speed is V = max(airspeed, mean wind speed, `min_airspeed_mps`).

How the wind acts (`coupling`, applied by `sitl.sim`): "drag" feeds the total wind to the plant's quadratic drag
on the air-relative velocity; "channels" feeds the mean wind to that drag and the gusts to the model's own
disturbance channels d_p and d_eta, with MIL-F-8785C's angular gusts p, q, r (`sitl.environment.gusts`).

Exact discretization (independent of dt): every filter is kept in coordinates in which its stationary covariance
is the identity, so the output variance is sigma^2 for any dt, V and L, the state starts stationary (a standard
normal draw) and stays so when V or h change. With eps = V dt / L: u (first order) z+ = exp(-eps) z +
sqrt(1 - exp(-2 eps)) n, u = sigma_u z. v, w (second order): the Jordan realisation x1' = -a x1 + x2,
x2' = -a x2 + q^(1/2) white (a = V/L, q = sigma^2 / a), y = a^2 (1 - sqrt(3)) x1 + sqrt(3) a x2, is exactly H(s);
its stationary covariance is S S^T with S = [[1/(2a^2), 0], [1/(2a), 1/(2a)]] (sigma = 1); in z = S^-1 x the
transition is M = exp(-eps) [[1 + eps, eps], [-eps, 1 - eps]], the exact process noise Q (closed form in eps,
a series for small eps) is factored N N^T = Q, so M M^T + N N^T = I, and y = sigma (z1 + sqrt(3) z2) / 2.

Caching. The discretization depends on dt, V and h; it is recomputed only when dt changes, or V or h (after the
floors) moves by more than `RECOMPUTE_RTOL` (1 %) from the values it was computed for. Five standard normals are
drawn per step.

One implementation, one vehicle or many: numba kernels over explicit arrays, `advance` for one vehicle and `step`
over a leading batch axis, like `sitl.plant.dynamics`. The configuration is packed into `P` (NWP,) by `wind_params`;
each vehicle's filter state, cached discretization and last gust live in a row of `W` (n, NWS) (WS_* below).
`DrydenWind` is one vehicle with one Generator (5 normals drawn when each step is taken); `DrydenWindBatch` is n
vehicles, one Generator each, drawn ahead in blocks (`sitl.environment.normals.NormalBlocks`: the same numbers, so the
batch's wind equals the single vehicle's bit for bit).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from sitl.config import FT_M, WindConfig
from sitl.environment.normals import NormalBlocks

H_MAX_FT = 1000.0                  # top of the MIL-F-8785C low-altitude forms
RECOMPUTE_RTOL = 0.01              # relative change of V or h that triggers a new discretization

_SQRT3 = math.sqrt(3.0)

# configuration array P (NWP,): switches (1.0 / 0.0), W20, mean speed, floors, mean wind and gust axes (NWU); the
# log profile (switch, z0, 1 / ln(20 ft / z0)); the channels coupling (switch, gain k, angular switch, span b)
WP_ON, WP_TURB, WP_W20, WP_MEAN_SPEED, WP_MIN_AIRSPEED, WP_MIN_ALT, WP_MEAN, WP_EU, WP_EV = 0, 1, 2, 3, 4, 5, 6, 9, 11
WP_LOG, WP_Z0, WP_LOGDEN, WP_CHANNELS, WP_GAIN, WP_ANGULAR, WP_SPAN = 13, 14, 15, 16, 17, 18, 19
NWP = 20
# per-vehicle state row W (NWS,): normalized filter states (zu, zv1, zv2, zw1, zw2), the (dt, V, h) of the cached
# discretization (dt = 0: none yet), the u filter's AR(1) coefficients, the v and w filters' (M, N) as returned by
# `second_order_discrete`, the scales (L_u, L_v, L_w, sigma_u, sigma_v, sigma_w), the last gust (u, v, w) on the
# gust axes and the last gust in the world frame (NWU)
WS_Z, WS_KEY, WS_AU, WS_BU, WS_MV, WS_MW, WS_SCALES, WS_GUST, WS_GUST_WORLD = 0, 5, 8, 9, 10, 17, 24, 30, 33
NWS = 36


@njit(cache=True)
def dryden_scales(altitude_m: float, w20_mps: float) -> tuple[float, float, float, float, float, float]:
    """MIL-F-8785C low-altitude scales at `altitude_m` (m, used as is, clamped to (0, 1000 ft]).

    Returns (L_u, L_v, L_w) in m and (sigma_u, sigma_v, sigma_w) in m/s, as one 6-tuple."""
    h_ft = min(max(altitude_m / FT_M, 1e-9), H_MAX_FT)
    k = 0.177 + 0.000823 * h_ft
    l_w = h_ft * FT_M
    l_uv = h_ft / k ** 1.2 * FT_M
    s_w = 0.1 * w20_mps
    s_uv = s_w / k ** 0.4
    return l_uv, l_uv, l_w, s_uv, s_uv, s_w


@njit(cache=True)
def jk(x: float) -> tuple[float, float, float]:
    """J_k(x) = int_0^1 s^k exp(-x s) ds for k = 0, 1, 2 and any real x, accurate also for small |x| (a series)."""
    if abs(x) < 0.5:
        j0 = j1 = j2 = 0.0
        term = 1.0                      # (-x)^n / n!
        n = 0
        while term > 1e-18 or term < -1e-18:    # |term| <= 0.5^n / n!: at most 16 terms
            j0 += term / (n + 1)
            j1 += term / (n + 2)
            j2 += term / (n + 3)
            n += 1
            term *= -x / n
        return j0, j1, j2
    e = math.exp(-x)
    return (-math.expm1(-x) / x, (1.0 - e * (1.0 + x)) / (x * x),
            (2.0 - e * (2.0 + x * (2.0 + x))) / (x * x * x))


@njit(cache=True)
def second_order_discrete(eps: float) -> tuple[float, float, float, float, float, float, float]:
    """Exact discretization of the normalized MIL-F-8785C second-order (v, w) filter over eps = V dt / L.

    Returns (m11, m12, m21, m22, n11, n21, n22): z+ = M z + N n with N lower triangular, n ~ N(0, I2), and
    M M^T + N N^T = I (the stationary covariance of z is I); the unit-sigma output is (z1 + sqrt(3) z2) / 2."""
    if eps <= 0.0:
        return 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0
    e = math.exp(-eps)
    j0, j1, j2 = jk(2.0 * eps)
    e2 = eps * eps
    e3 = e2 * eps
    q11 = 4.0 * e3 * j2
    q12 = 4.0 * (e2 * j1 - e3 * j2)
    q22 = 4.0 * (eps * j0 - 2.0 * e2 * j1 + e3 * j2)
    n11 = math.sqrt(q11)
    n21 = q12 / n11
    n22 = math.sqrt(max(q22 - n21 * n21, 0.0))
    return e * (1.0 + eps), e * eps, -e * eps, e * (1.0 - eps), n11, n21, n22


def wind_params(cfg: WindConfig) -> np.ndarray:
    """The configuration array P (NWP,) of the kernels (indices WP_*)."""
    P = np.zeros(NWP)
    on = bool(cfg.enabled)
    speed = float(cfg.mean_speed_mps) if on else 0.0
    th = math.radians(cfg.mean_from_deg)
    # blows FROM th (clockwise from north) -> TO th + 180; NED (N, E) = -W (cos th, sin th); NWU Y = -E
    mean = (-speed * math.cos(th), speed * math.sin(th), 0.0)
    eu = (-math.cos(th), math.sin(th)) if speed > 0.0 else (1.0, 0.0)
    ev = (-eu[1], eu[0])                                 # z x u
    P[WP_ON] = 1.0 if on else 0.0
    P[WP_TURB] = 1.0 if cfg.turbulent else 0.0
    P[WP_W20] = cfg.w20_effective_mps
    P[WP_MEAN_SPEED] = speed
    P[WP_MIN_AIRSPEED] = cfg.min_airspeed_mps
    P[WP_MIN_ALT] = cfg.min_altitude_m
    P[WP_MEAN:WP_MEAN + 3] = mean
    P[WP_EU:WP_EU + 2] = eu
    P[WP_EV:WP_EV + 2] = ev
    P[WP_LOG] = 1.0 if cfg.mean_profile == "log" else 0.0
    P[WP_Z0] = cfg.roughness_m
    P[WP_LOGDEN] = 1.0 / math.log(20.0 * FT_M / cfg.roughness_m)
    P[WP_CHANNELS] = 1.0 if cfg.channels else 0.0
    P[WP_GAIN] = cfg.gain_per_s
    P[WP_ANGULAR] = 1.0 if cfg.angular_gusts else 0.0
    P[WP_SPAN] = cfg.span_m
    return P


def initial_states(P: np.ndarray, z0: np.ndarray) -> np.ndarray:
    """State rows W (n, NWS) with normalized filter states z0 (n, 5) (a standard normal draw: stationary)."""
    z0 = np.atleast_2d(z0)
    W = np.zeros((len(z0), NWS))
    W[:, WS_Z:WS_Z + 5] = z0
    W[:, WS_SCALES:WS_SCALES + 6] = dryden_scales(max(P[WP_MIN_ALT], 0.0), P[WP_W20])
    return W


@njit(cache=True, _nrt=False)  # (`sitl.sim._NO_NRT`)
def _discretize(P, w, dt, v, h):
    """Recompute vehicle w's discretization for step dt, speed v and altitude h (after the floors)."""
    lu, lv, lw, su, sv, sw = dryden_scales(h, P[WP_W20])
    w[WS_SCALES], w[WS_SCALES + 1], w[WS_SCALES + 2] = lu, lv, lw
    w[WS_SCALES + 3], w[WS_SCALES + 4], w[WS_SCALES + 5] = su, sv, sw
    eu = v * dt / lu
    w[WS_AU] = math.exp(-eu)
    w[WS_BU] = math.sqrt(-math.expm1(-2.0 * eu))
    mv = second_order_discrete(v * dt / lv)
    mw = second_order_discrete(v * dt / lw)
    for i in range(7):
        w[WS_MV + i] = mv[i]
        w[WS_MW + i] = mw[i]
    w[WS_KEY], w[WS_KEY + 1], w[WS_KEY + 2] = dt, v, h


@njit(cache=True, inline="always")
def mean_wind(P, altitude):
    """(speed, x, y) of the mean wind (m/s, NWU; its z is 0) at `altitude` (m): the constant one, or the log
    profile at the floored altitude (module docstring)."""
    if P[WP_LOG] == 0.0:
        return P[WP_MEAN_SPEED], P[WP_MEAN], P[WP_MEAN + 1]
    h = altitude if altitude > P[WP_MIN_ALT] else P[WP_MIN_ALT]
    f = math.log(h / P[WP_Z0]) * P[WP_LOGDEN]
    f = f if f > 0.0 else 0.0
    return P[WP_MEAN_SPEED] * f, P[WP_MEAN] * f, P[WP_MEAN + 1] * f


@njit(cache=True, inline="always")
def advance(P, w, noise, dt, altitude, airspeed, out):
    """One vehicle: advance state row w (NWS,) by dt (s, > 0) at `altitude` (m above ground) and `airspeed` (m/s,
    relative to the air) with the five standard normals `noise` (5,), and write the total wind velocity (mean +
    gust, m/s, NWU) into out (3,). Disabled: zero; without turbulence: the mean wind (noise unused)."""
    if P[WP_ON] == 0.0:
        out[0], out[1], out[2] = 0.0, 0.0, 0.0
        return
    mean_speed, mean_x, mean_y = mean_wind(P, altitude)
    if P[WP_TURB] == 0.0:
        out[0], out[1], out[2] = mean_x, mean_y, P[WP_MEAN + 2]
        return
    v = airspeed if airspeed > mean_speed else mean_speed
    if v < P[WP_MIN_AIRSPEED]:
        v = P[WP_MIN_AIRSPEED]
    h = altitude if altitude > P[WP_MIN_ALT] else P[WP_MIN_ALT]
    kdt, kv, kh = w[WS_KEY], w[WS_KEY + 1], w[WS_KEY + 2]
    if (kdt == 0.0 or dt != kdt or abs(v - kv) > RECOMPUTE_RTOL * kv
            or abs(h - kh) > RECOMPUTE_RTOL * kh):
        _discretize(P, w, dt, v, h)
    n0, n1, n2, n3, n4 = noise[0], noise[1], noise[2], noise[3], noise[4]
    zu = w[WS_AU] * w[WS_Z] + w[WS_BU] * n0
    o = WS_MV
    z1, z2 = w[WS_Z + 1], w[WS_Z + 2]
    zv1 = w[o] * z1 + w[o + 1] * z2 + w[o + 4] * n1
    zv2 = w[o + 2] * z1 + w[o + 3] * z2 + w[o + 5] * n1 + w[o + 6] * n2
    o = WS_MW
    z1, z2 = w[WS_Z + 3], w[WS_Z + 4]
    zw1 = w[o] * z1 + w[o + 1] * z2 + w[o + 4] * n3
    zw2 = w[o + 2] * z1 + w[o + 3] * z2 + w[o + 5] * n3 + w[o + 6] * n4
    w[WS_Z], w[WS_Z + 1], w[WS_Z + 2], w[WS_Z + 3], w[WS_Z + 4] = zu, zv1, zv2, zw1, zw2
    gu = w[WS_SCALES + 3] * zu
    gv = w[WS_SCALES + 4] * 0.5 * (zv1 + _SQRT3 * zv2)
    gw = w[WS_SCALES + 5] * 0.5 * (zw1 + _SQRT3 * zw2)
    w[WS_GUST], w[WS_GUST + 1], w[WS_GUST + 2] = gu, gv, gw
    ux, uy, vx, vy = P[WP_EU], P[WP_EU + 1], P[WP_EV], P[WP_EV + 1]
    gx = gu * ux + gv * vx
    gy = gu * uy + gv * vy
    w[WS_GUST_WORLD], w[WS_GUST_WORLD + 1], w[WS_GUST_WORLD + 2] = gx, gy, gw
    out[0], out[1], out[2] = mean_x + gx, mean_y + gy, gw


@njit(cache=True)
def step(P, W, N, dt, altitude, airspeed, out):
    """Every vehicle: `advance` row v of W (n, NWS) with noise N[v] (n, 5), altitude[v] and airspeed[v] (n,),
    total wind into out[v] (n, 3)."""
    for v in range(W.shape[0]):
        advance(P, W[v], N[v], dt, altitude[v], airspeed[v], out[v])


class DrydenWindBatch:
    """n vehicles under one wind configuration, each with its own Generator (see the module docstring)."""

    def __init__(self, cfg: WindConfig, rngs, block: int = 256):
        """`rngs`: one `numpy.random.Generator` per vehicle (5 normals from each at construction, when turbulent,
        then 5 per step, drawn `block` steps ahead; block = 1 draws each step's numbers when it is taken)."""
        self.cfg = cfg
        self.rngs = list(rngs)
        self.n = len(self.rngs)
        self.P = wind_params(cfg)
        self.turbulent = cfg.turbulent
        self._normals = NormalBlocks(self.rngs, 5, block, self.turbulent)
        self.block = self._normals.block
        self.W = initial_states(self.P, self._normals.initial())
        self.out = np.zeros((self.n, 3))

    def noise(self) -> np.ndarray:
        """The (n, 5) standard normals of the next step (zeros, and nothing drawn, without turbulence)."""
        return self._normals.next()

    def next_noise(self) -> np.ndarray:
        """The normals `noise` returns next, not taken (`sitl.environment.normals.NormalBlocks.peek`)."""
        return self._normals.peek()

    def step(self, dt_s: float, altitude_m, airspeed_mps, out=None) -> np.ndarray:
        """Advance every vehicle by dt_s at altitude_m[v] and airspeed_mps[v] (n,); returns the total wind (n, 3)
        (into `out` when given, else into an internal buffer)."""
        if not dt_s > 0.0:
            raise ValueError(f"dt_s must be > 0, got {dt_s}")
        out = self.out if out is None else out
        step(self.P, self.W, self.noise(), float(dt_s), np.asarray(altitude_m, dtype=float),
             np.asarray(airspeed_mps, dtype=float), out)
        return out


class DrydenWind:
    """Mean wind plus Dryden gusts of one vehicle; `step` advances the turbulence by dt and returns the NWU wind
    velocity. The arrays and kernels are those of the batch (`P`, `W` with n = 1, `advance`)."""

    def __init__(self, cfg: WindConfig, rng: np.random.Generator):
        """`cfg` the wind configuration; `rng` the only source of random numbers (5 normals at construction to
        draw the stationary initial state, 5 per step; none when disabled or without turbulence)."""
        self.cfg = cfg
        self._rng = rng
        self.P = wind_params(cfg)
        self._on = bool(cfg.enabled)
        self._turb = cfg.turbulent
        self._shear = cfg.mean_profile != "constant"
        self._mean = (float(self.P[WP_MEAN]), float(self.P[WP_MEAN + 1]), 0.0)
        self._alt = cfg.min_altitude_m
        z0 = rng.standard_normal(5) if self._turb else np.zeros(5)
        self.W = initial_states(self.P, z0)
        self._w = self.W[0]
        self._noise = np.zeros(5)
        self._out = np.zeros(3)

    # -- telemetry -------------------------------------------------------------------------------------------
    @property
    def gust(self) -> tuple[float, float, float]:
        """Last gust (u, v, w) in m/s along the gust axes (u downwind, v = w x u, w up); zeros before a step."""
        return tuple(self._w[WS_GUST:WS_GUST + 3].tolist())

    @property
    def gust_world(self) -> tuple[float, float, float]:
        """Last gust velocity in m/s in the NWU world frame (3,)."""
        return tuple(self._w[WS_GUST_WORLD:WS_GUST_WORLD + 3].tolist())

    @property
    def mean_world(self) -> tuple[float, float, float]:
        """Mean wind velocity in m/s in the NWU world frame (3,) at the last step's altitude."""
        if not self._shear:
            return self._mean
        _, x, y = mean_wind(self.P, float(self._alt))
        return (x, y, 0.0)

    @property
    def scales(self) -> tuple[float, float, float, float, float, float]:
        """(L_u, L_v, L_w) in m and (sigma_u, sigma_v, sigma_w) in m/s at the last step's altitude."""
        return tuple(self._w[WS_SCALES:WS_SCALES + 6].tolist())

    # -- simulation ------------------------------------------------------------------------------------------
    def step(self, dt_s: float, altitude_m: float, airspeed_mps: float) -> tuple[float, float, float]:
        """Advance by `dt_s` (s, > 0) at `altitude_m` (m above ground) and `airspeed_mps` (m/s, the vehicle's
        speed relative to the air). Returns the total wind velocity (mean + gust) in m/s, NWU world frame (3,)."""
        if not self._on:
            return (0.0, 0.0, 0.0)
        self._alt = altitude_m
        if not self._turb:
            return self.mean_world
        if not dt_s > 0.0:
            raise ValueError(f"dt_s must be > 0, got {dt_s}")
        self._rng.standard_normal(out=self._noise)
        advance(self.P, self._w, self._noise, float(dt_s), float(altitude_m), float(airspeed_mps), self._out)
        o = self._out
        return (o[0].item(), o[1].item(), o[2].item())
