"""Wind for the plant: a constant mean wind plus Dryden turbulence (MIL-F-8785C, low-altitude forms).

Pure: all randomness comes from the `numpy.random.Generator` passed in; there is no I/O, clock or printing.

Frames and units. The output is the total wind velocity (mean + gust, m/s) in the paper's Z-up world frame NWU
(X north, Y west, Z up). Gust axes (u, v, w) are right-handed with w up: u horizontal along the direction the
mean wind blows TO (north when the mean wind is zero), w vertical (up), v = w x u horizontal (to the left of
the downwind direction). The gusts are zero-mean and symmetric, so these sign choices do not change statistics.

Mean wind. `mean_speed_mps` is the mean wind at the vehicle's altitude: constant in time and space, no shear
model (the paper flies at a constant 5 m). `mean_from_deg` is the direction the wind blows FROM, clockwise
from north (meteorological): from north (0 deg) gives a velocity to the south, i.e. -X in NWU; from east
(90 deg) gives +Y (west).

Turbulence, MIL-F-8785C low altitude (h < 1000 ft), h and lengths in ft inside the formulas:

    L_w = h,  L_u = L_v = h / (0.177 + 0.000823 h)^1.2
    sigma_w = 0.1 W20,  sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4
    H_u(s) = sigma_u sqrt(2 L_u / (pi V)) / (1 + (L_u/V) s)
    H_v(s) = sigma_v sqrt(L_v / (pi V)) (1 + sqrt(3) (L_v/V) s) / (1 + (L_v/V) s)^2,  H_w likewise (L_w, sigma_w)

W20 is the wind speed at 20 ft (m/s); a preset sets it to 15/30/45 kt (light/moderate/severe) but only when
`w20_mps` is 0 (an explicit `w20_mps` wins). The altitude used is max(altitude, `min_altitude_m`) (L_w = h -> 0
at the ground), clamped to 1000 ft (the top of the low-altitude forms; the MIL-HDBK-1797 medium/high-altitude
lengths are deliberately not mixed in). The frozen-turbulence speed is
V = max(airspeed, mean_speed_mps, min_airspeed_mps) (V -> 0 at hover otherwise).

Exact discretization (independent of the step dt). Every filter is kept in coordinates in which its stationary
state covariance is the identity, so the output variance is exactly sigma^2 for any dt, V and L, the state is
initialised from the stationary distribution (a standard normal draw, no warm-up) and stays stationary when V
or h change. With eps = V dt / L:

* u (first order, correlation time L/V): z+ = exp(-eps) z + sqrt(1 - exp(-2 eps)) n, u = sigma_u z.
* v, w (second order): the Jordan realisation x1' = -a x1 + x2, x2' = -a x2 + q^(1/2) white, a = V/L,
  y = a^2 (1 - sqrt(3)) x1 + sqrt(3) a x2 with q = sigma^2 / a, is exactly H(s) (the MIL-F-8785C one-sided PSD).
  Its stationary covariance P = S S^T has S = [[1/(2a^2), 0], [1/(2a), 1/(2a)]] (sigma = 1); in z = S^-1 x the
  transition is exp(A dt) mapped, M = exp(-eps) [[1 + eps, eps], [-eps, 1 - eps]], the process noise is the
  exact integral Q = S^-1 (int_0^dt e^(A t) B B^T e^(A^T t) q dt) S^-T (closed form in eps, with a series for
  small eps to avoid cancellation), factored by Cholesky, N N^T = Q, so that M M^T + N N^T = I, and the output
  is y = sigma (z1 + sqrt(3) z2) / 2.

Caching. The discretization (M, N, the AR(1) coefficients and the sigmas) depends on dt, V and h. It is
recomputed only when dt changes, or V or h (after the floors) moves by more than `RECOMPUTE_RTOL` (1 %)
relative to the values it was last computed for; in between, the cached one is used (at most a 1 % error in a
length scale or time constant, and a smaller one in sigma). Five standard normals are drawn per step.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from l1quad.config import ConfigError, param

FT_M = 0.3048                      # metres per foot
KT_MPS = 1852.0 / 3600.0           # metres per second per knot
PRESETS_W20_MPS = {"light": 15.0 * KT_MPS, "moderate": 30.0 * KT_MPS, "severe": 45.0 * KT_MPS}
PRESET_CHOICES = ("", "light", "moderate", "severe")
H_MAX_FT = 1000.0                  # top of the MIL-F-8785C low-altitude forms
RECOMPUTE_RTOL = 0.01              # relative change of V or h that triggers a new discretization

_SQRT3 = math.sqrt(3.0)


@dataclass(frozen=True)
class WindConfig:
    """Mean wind and Dryden turbulence (MIL-F-8785C low altitude). Disabled by default."""
    enabled: bool = param(False, doc="wind on; when off the wind is zero and no random numbers are drawn")
    w20_mps: float = param(0.0, 0.0, 60.0, "m/s", "wind speed at 20 ft setting the turbulence intensity; "
                           "wins over preset when non-zero")
    preset: str = dataclasses.field(default="", metadata={
        "choices": PRESET_CHOICES, "unit": "", "lo": None, "hi": None,
        "doc": "turbulence intensity preset: W20 = 15/30/45 kt (light/moderate/severe); used only when "
               "w20_mps is 0"})
    mean_speed_mps: float = param(0.0, 0.0, 60.0, "m/s", "mean wind at the vehicle altitude (constant, no shear)")
    mean_from_deg: float = param(0.0, 0.0, 360.0, "deg", "direction the mean wind blows FROM, clockwise from north")
    min_airspeed_mps: float = param(1.0, 0.1, 50.0, "m/s", "floor of the frozen-turbulence speed V of the filters")
    turbulence: bool = param(True, doc="Dryden gusts on top of the mean wind")
    min_altitude_m: float = param(3.0, 0.1, 300.0, "m", "floor of the altitude used for the length scales")

    def validate(self) -> None:
        """Raise ConfigError on a preset that is not one of PRESET_CHOICES."""
        if self.preset not in PRESET_CHOICES:
            raise ConfigError(f"preset = {self.preset!r} is not one of {', '.join(map(repr, PRESET_CHOICES))}")

    @property
    def w20_effective_mps(self) -> float:
        """W20 in m/s: `w20_mps` if non-zero, else the preset's value, else 0."""
        if self.w20_mps > 0.0:
            return float(self.w20_mps)
        return PRESETS_W20_MPS.get(self.preset, 0.0)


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


def _jk(x: float) -> tuple[float, float, float]:
    """J_k(x) = int_0^1 s^k exp(-x s) ds for k = 0, 1, 2 (x >= 0), accurate also for small x."""
    if x < 0.5:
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


def second_order_discrete(eps: float) -> tuple[float, float, float, float, float, float, float]:
    """Exact discretization of the normalized MIL-F-8785C second-order (v, w) filter over eps = V dt / L.

    Returns (m11, m12, m21, m22, n11, n21, n22): z+ = M z + N n with N lower triangular, n ~ N(0, I2), and
    M M^T + N N^T = I (the stationary covariance of z is I); the unit-sigma output is (z1 + sqrt(3) z2) / 2."""
    if eps <= 0.0:
        return 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0
    e = math.exp(-eps)
    j0, j1, j2 = _jk(2.0 * eps)
    e2 = eps * eps
    e3 = e2 * eps
    q11 = 4.0 * e3 * j2
    q12 = 4.0 * (e2 * j1 - e3 * j2)
    q22 = 4.0 * (eps * j0 - 2.0 * e2 * j1 + e3 * j2)
    n11 = math.sqrt(q11)
    n21 = q12 / n11
    n22 = math.sqrt(max(q22 - n21 * n21, 0.0))
    return e * (1.0 + eps), e * eps, -e * eps, e * (1.0 - eps), n11, n21, n22


class DrydenWind:
    """Mean wind plus Dryden gusts; `step` advances the turbulence by dt and returns the NWU wind velocity."""

    def __init__(self, cfg: WindConfig, rng: np.random.Generator):
        """`cfg` the wind configuration; `rng` the only source of random numbers (5 normals at construction to
        draw the stationary initial state, 5 per step; none when disabled or without turbulence)."""
        self.cfg = cfg
        self._rng = rng
        self._on = bool(cfg.enabled)
        self._turb = self._on and bool(cfg.turbulence) and cfg.w20_effective_mps > 0.0
        self._w20 = cfg.w20_effective_mps
        speed = float(cfg.mean_speed_mps) if self._on else 0.0
        th = math.radians(cfg.mean_from_deg)
        # blows FROM th (clockwise from north) -> TO th + 180; NED (N, E) = -W (cos th, sin th); NWU Y = -E
        self._mean = (-speed * math.cos(th), speed * math.sin(th), 0.0)
        self._mean_speed = speed
        if speed > 0.0:
            self._eu = (-math.cos(th), math.sin(th))
        else:
            self._eu = (1.0, 0.0)
        self._ev = (-self._eu[1], self._eu[0])          # z x u
        # normalized filter states (stationary covariance I)
        if self._turb:
            z = rng.standard_normal(5).tolist()
        else:
            z = [0.0] * 5
        self._zu, self._zv1, self._zv2, self._zw1, self._zw2 = z
        self._gust = (0.0, 0.0, 0.0)
        self._gust_world = (0.0, 0.0, 0.0)
        self._key = None                                 # (dt, V, h) of the cached discretization
        self._scales = dryden_scales(max(cfg.min_altitude_m, 0.0), self._w20)

    # -- telemetry -------------------------------------------------------------------------------------------
    @property
    def gust(self) -> tuple[float, float, float]:
        """Last gust (u, v, w) in m/s along the gust axes (u downwind, v = w x u, w up); zeros before a step."""
        return self._gust

    @property
    def gust_world(self) -> tuple[float, float, float]:
        """Last gust velocity in m/s in the NWU world frame (3,)."""
        return self._gust_world

    @property
    def mean_world(self) -> tuple[float, float, float]:
        """Mean wind velocity in m/s in the NWU world frame (3,)."""
        return self._mean

    @property
    def scales(self) -> tuple[float, float, float, float, float, float]:
        """(L_u, L_v, L_w) in m and (sigma_u, sigma_v, sigma_w) in m/s at the last step's altitude."""
        return self._scales

    # -- simulation ------------------------------------------------------------------------------------------
    def _discretize(self, dt: float, v: float, h: float) -> None:
        lu, lv, lw, su, sv, sw = self._scales = dryden_scales(h, self._w20)
        eu = v * dt / lu
        self._au = math.exp(-eu)
        self._bu = math.sqrt(-math.expm1(-2.0 * eu))
        self._mv = second_order_discrete(v * dt / lv)
        self._mw = second_order_discrete(v * dt / lw)
        self._su, self._sv, self._sw = su, sv, sw
        self._key = (dt, v, h)

    def step(self, dt_s: float, altitude_m: float, airspeed_mps: float) -> tuple[float, float, float]:
        """Advance by `dt_s` (s, > 0) at `altitude_m` (m above ground) and `airspeed_mps` (m/s, the vehicle's
        speed relative to the air). Returns the total wind velocity (mean + gust) in m/s, NWU world frame (3,)."""
        if not self._on:
            return (0.0, 0.0, 0.0)
        if not self._turb:
            return self._mean
        if not dt_s > 0.0:
            raise ValueError(f"dt_s must be > 0, got {dt_s}")
        cfg = self.cfg
        v = airspeed_mps if airspeed_mps > self._mean_speed else self._mean_speed
        if v < cfg.min_airspeed_mps:
            v = cfg.min_airspeed_mps
        h = altitude_m if altitude_m > cfg.min_altitude_m else cfg.min_altitude_m
        key = self._key
        if (key is None or dt_s != key[0] or abs(v - key[1]) > RECOMPUTE_RTOL * key[1]
                or abs(h - key[2]) > RECOMPUTE_RTOL * key[2]):
            self._discretize(dt_s, v, h)
        n0, n1, n2, n3, n4 = self._rng.standard_normal(5).tolist()
        zu = self._au * self._zu + self._bu * n0
        m11, m12, m21, m22, q11, q21, q22 = self._mv
        z1, z2 = self._zv1, self._zv2
        zv1 = m11 * z1 + m12 * z2 + q11 * n1
        zv2 = m21 * z1 + m22 * z2 + q21 * n1 + q22 * n2
        m11, m12, m21, m22, q11, q21, q22 = self._mw
        z1, z2 = self._zw1, self._zw2
        zw1 = m11 * z1 + m12 * z2 + q11 * n3
        zw2 = m21 * z1 + m22 * z2 + q21 * n3 + q22 * n4
        self._zu, self._zv1, self._zv2, self._zw1, self._zw2 = zu, zv1, zv2, zw1, zw2
        gu = self._su * zu
        gv = self._sv * 0.5 * (zv1 + _SQRT3 * zv2)
        gw = self._sw * 0.5 * (zw1 + _SQRT3 * zw2)
        self._gust = (gu, gv, gw)
        (ux, uy), (vx, vy) = self._eu, self._ev
        gx = gu * ux + gv * vx
        gy = gu * uy + gv * vy
        self._gust_world = (gx, gy, gw)
        mx, my, _ = self._mean
        return (mx + gx, my + gy, gw)
