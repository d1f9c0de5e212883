"""Dryden wind (sitl.environment.wind): exact discretization, statistics, frames, reproducibility and configuration."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from l1quad.config import ConfigError, build
from sitl.config import FT_M, KT_MPS, PRESETS_W20_MPS, WindConfig, Z0_TERMINAL_M
from sitl.environment.wind import (WS_GUST, WS_KEY, DrydenWind, DrydenWindBatch, dryden_scales, mean_wind,
                                   second_order_discrete, wind_params)

from numerics import dot_atol, expm_atol, roundings

SEED = 20250878


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(SEED)


def gusts(wind: DrydenWind, n: int, dt: float, h: float, v: float) -> np.ndarray:
    """(n, 3) gust components (u, v, w) after each of n steps."""
    out = np.empty((n, 3))
    step = wind.step
    for i in range(n):
        step(dt, h, v)
        out[i] = wind.gust
    return out


def rms(x: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(x * x, axis=0))


def autocorr(x: np.ndarray, lag: int) -> float:
    x = x - x.mean()
    return float(np.dot(x[:-lag], x[lag:]) / (len(x) - lag) / np.mean(x * x))


# -- the discretization itself (deterministic) --------------------------------------------------------------------

@settings(max_examples=200, deadline=None)
@given(st.floats(min_value=1e-9, max_value=200.0))
def test_second_order_keeps_unit_stationary_covariance(eps):
    m11, m12, m21, m22, n11, n21, n22 = second_order_discrete(eps)
    M = np.array([[m11, m12], [m21, m22]])
    N = np.array([[n11, 0.0], [n21, n22]])
    # N's closed forms (q11, q12, q22) carry jk's cancellation (<= 11x at x = 0.5) over ~6 operations, on the unit
    # covariance, and M M^T + N N^T rounds 2-term dot products of entries <= 1
    err = np.abs(M @ M.T + N @ N.T - np.eye(2))
    assert np.all(err <= roundings(64) + dot_atol((M, M.T), (N, N.T))), err
    assert n11 >= 0 and n22 >= 0


VAN_LOAN_EPS = [1e-6, 1e-3, 0.05, 0.3, 0.7, 2.0]


def van_loan_reference(eps):
    """(M, atol_M, Q, atol_Q): the normalized filter's transition and noise covariance over eps from a numerical
    Van Loan discretization of its Jordan realisation (a = 1, sigma = 1), each with the error expm can guarantee
    (`expm_atol` of the block matrix, normwise: it resolves Q's entries to ~3e-14, not q11 ~ eps^3 at eps = 1e-6),
    carried through the products and the similarity S (cond(S), ||S^-1||^2)."""
    from scipy.linalg import expm
    a, h, q = 1.0, eps, 1.0
    A = np.array([[-a, 1.0], [0.0, -a]])
    BBt = np.array([[0.0, 0.0], [0.0, q]])
    C = np.block([[-A, BBt], [np.zeros((2, 2)), A.T]]) * h
    E = expm(C)
    phi = E[2:, 2:].T
    qd = phi @ E[:2, 2:]
    S = np.array([[1 / (2 * a * a), 0.0], [1 / (2 * a), 1 / (2 * a)]])
    Si = np.linalg.inv(S)
    dE, nphi = expm_atol(C), np.linalg.norm(phi)
    tol_m = np.linalg.cond(S) * (dE + roundings(4, nphi))
    tol_q = np.linalg.norm(Si) ** 2 * (nphi * dE + roundings(4, nphi * np.linalg.norm(E[:2, 2:])))
    return Si @ phi @ S, tol_m, Si @ qd @ Si.T, tol_q


def _filter(d):
    m11, m12, m21, m22, n11, n21, n22 = d
    return np.array([[m11, m12], [m21, m22]]), np.array([[n11, 0.0], [n21, n22]])


@pytest.mark.parametrize("eps", VAN_LOAN_EPS)
def test_second_order_matches_van_loan(eps):
    """Closed form vs. a numerical Van Loan discretization of the Jordan realisation (a = 1, sigma = 1)."""
    a = 1.0
    S = np.array([[1 / (2 * a * a), 0.0], [1 / (2 * a), 1 / (2 * a)]])
    SSt = np.array([[1 / (4 * a**4), 1 / (4 * a**3)], [1 / (4 * a**3), 1 / (2 * a * a)]])
    assert_allclose(S @ S.T, SSt, rtol=roundings(2))       # products of powers of 2: exact, 2 EPS for the sums
    M_ref, tol_m, Q_ref, tol_q = van_loan_reference(eps)
    M, N = _filter(second_order_discrete(eps))
    assert_allclose(M, M_ref, rtol=0, atol=tol_m)                                 # van_loan_reference
    # + the closed form's own relative rounding: jk's cancellation (<= 11x at x = 0.5) over ~6 operations
    assert_allclose(N @ N.T, Q_ref, rtol=roundings(64), atol=tol_q)


WRONG_FILTER = {
    "step 1 ppm long": lambda eps: second_order_discrete(eps * (1 + 1e-6)),
    "noise without n21": lambda eps: (*second_order_discrete(eps)[:5], 0.0,
                                      math.hypot(*second_order_discrete(eps)[5:])),
}


@pytest.mark.parametrize("wrong", WRONG_FILTER)
@pytest.mark.parametrize("eps", VAN_LOAN_EPS)
def test_van_loan_oracle_rejects_a_wrong_discretization(eps, wrong):
    """The tolerances above still reject a discretization for a step 1 ppm long, or a noise factor that drops the
    correlation of the two states' noises (keeping the second state's variance), at every step."""
    M_ref, tol_m, Q_ref, tol_q = van_loan_reference(eps)
    M, N = _filter(WRONG_FILTER[wrong](eps))
    excess = max(np.max(np.abs(M - M_ref) - tol_m),
                 np.max(np.abs(N @ N.T - Q_ref) - tol_q - roundings(64) * np.abs(Q_ref)))
    assert excess > 0.0


def test_second_order_autocorrelation_is_mil_f_8785c():
    """c M^k c^T equals the lateral/vertical Dryden autocorrelation (1 - tau/(2T)) exp(-tau/T) exactly."""
    eps = 0.04
    m11, m12, m21, m22, *_ = second_order_discrete(eps)
    M = np.array([[m11, m12], [m21, m22]])
    c = np.array([0.5, math.sqrt(3) / 2])
    for k in (0, 1, 10, 25, 50, 120):
        tau = k * eps
        # k products of M (entries <= 1, 2 roundings per entry each), the dot products with c and exp: 2 k + 8
        assert c @ np.linalg.matrix_power(M, k) @ c == pytest.approx((1 - tau / 2) * math.exp(-tau),
                                                                 abs=roundings(2 * k + 8))


def test_low_altitude_scales():
    h_ft = 5.0 / FT_M
    lu, lv, lw, su, sv, sw = dryden_scales(5.0, 10.0)
    k = 0.177 + 0.000823 * h_ft
    assert lw == pytest.approx(5.0)
    assert lu == lv == pytest.approx(h_ft / k**1.2 * FT_M)
    assert sw == pytest.approx(1.0)
    assert su == sv == pytest.approx(1.0 / k**0.4)
    # at the top of the low-altitude forms (1000 ft) all lengths and sigmas meet; clamped above
    lu, lv, lw, su, sv, sw = dryden_scales(1000 * FT_M, 10.0)
    assert lu == pytest.approx(lw) and su == pytest.approx(sw)
    assert dryden_scales(2000 * FT_M, 10.0) == pytest.approx(dryden_scales(1000 * FT_M, 10.0))


# -- statistics of the simulated gusts ----------------------------------------------------------------------------

def test_rms_equals_sigma(rng):
    cfg = WindConfig(enabled=True, preset="moderate", mean_speed_mps=8.0, mean_from_deg=45.0)
    wind = DrydenWind(cfg, rng)
    # a long step and a fast airspeed give nearly independent samples: 1e5 samples, RMS std ~0.3 %
    g = gusts(wind, 100_000, 1.0, 5.0, 50.0)
    sig = np.array(wind.scales[3:])
    assert sig[2] == pytest.approx(0.1 * 30 * KT_MPS)
    assert rms(g) == pytest.approx(sig, rel=0.02)
    assert (np.abs(g.mean(axis=0)) < 0.02 * sig).all()


def test_rms_independent_of_step(rng):
    """Same RMS at dt = 1 ms and 10 ms (short length scales near the ground make both runs span many L/V)."""
    cfg = WindConfig(enabled=True, w20_mps=10.0, min_altitude_m=0.1)
    h, v = 0.1, 50.0
    res = {}
    for dt in (0.001, 0.01):
        wind = DrydenWind(cfg, rng)
        res[dt] = rms(gusts(wind, 150_000, dt, h, v))
        sig = np.array(wind.scales[3:])
        assert res[dt] == pytest.approx(sig, rel=0.03), dt
    assert res[0.001] == pytest.approx(res[0.01], rel=0.04)


def test_u_autocorrelation_at_l_over_v(rng):
    cfg = WindConfig(enabled=True, w20_mps=10.0)
    h, v, lag = 5.0, 20.0, 20
    lu, lv, lw = dryden_scales(h, 10.0)[:3]
    wind = DrydenWind(cfg, rng)
    g = gusts(wind, 200_000, lu / v / lag, h, v)      # L_u / V is exactly `lag` steps
    assert autocorr(g[:, 0], lag) == pytest.approx(math.exp(-1.0), abs=0.03)
    assert autocorr(g[:, 0], 2 * lag) == pytest.approx(math.exp(-2.0), abs=0.03)
    # v shares L_u: its autocorrelation at L/V is (1 - 1/2) exp(-1)
    assert autocorr(g[:, 1], lag) == pytest.approx(0.5 * math.exp(-1.0), abs=0.03)


def test_stationary_from_the_first_step():
    """No warm-up transient: the first sample of many independent instances already has RMS sigma."""
    cfg = WindConfig(enabled=True, w20_mps=10.0)
    rng = np.random.default_rng(SEED)
    first = np.empty((8000, 3))
    for i in range(len(first)):
        wind = DrydenWind(cfg, rng)
        wind.step(0.01, 5.0, 0.0)
        first[i] = wind.gust
    assert rms(first) == pytest.approx(np.array(wind.scales[3:]), rel=0.04)


# -- frames, speed floor, reproducibility, switches ---------------------------------------------------------------

def test_mean_wind_direction_convention():
    calm = np.random.default_rng(0)
    w = DrydenWind(WindConfig(enabled=True, turbulence=False, mean_speed_mps=10.0, mean_from_deg=0.0), calm)
    assert w.step(0.01, 5.0, 0.0) == pytest.approx((-10.0, 0.0, 0.0), abs=roundings(4, 10))   # N->S; cos, sin, *
    w = DrydenWind(WindConfig(enabled=True, turbulence=False, mean_speed_mps=10.0, mean_from_deg=90.0), calm)
    assert w.step(0.01, 5.0, 0.0) == pytest.approx((0.0, 10.0, 0.0), abs=roundings(4, 10))    # E->W (+Y); same
    w = DrydenWind(WindConfig(enabled=True, turbulence=False, mean_speed_mps=10.0, mean_from_deg=270.0), calm)
    assert w.step(0.01, 5.0, 0.0) == pytest.approx((0.0, -10.0, 0.0), abs=roundings(4, 10))   # same


@pytest.mark.parametrize("from_deg", [0.0, 90.0, 210.0])
def test_gust_axes(rng, from_deg):
    cfg = WindConfig(enabled=True, w20_mps=10.0, mean_speed_mps=5.0, mean_from_deg=from_deg)
    wind = DrydenWind(cfg, rng)
    th = math.radians(from_deg)
    e_u = np.array([-math.cos(th), math.sin(th)])
    e_v = np.array([-e_u[1], e_u[0]])                   # z x u
    for _ in range(10):
        total = np.array(wind.step(0.01, 5.0, 3.0))
        gu, gv, gw = wind.gust
        gx, gy, gz = wind.gust_world
        scale = 5.0 + np.abs(wind.gust).sum()           # the rotation to the world and back: ~6 roundings on it
        assert total == pytest.approx(np.array(wind.mean_world) + np.array(wind.gust_world), abs=roundings(6, scale))
        assert np.dot([gx, gy], e_u) == pytest.approx(gu, abs=roundings(6, scale))
        assert np.dot([gx, gy], e_v) == pytest.approx(gv, abs=roundings(6, scale))
        assert gz == gw


def test_zero_mean_wind_u_along_north(rng):
    wind = DrydenWind(WindConfig(enabled=True, w20_mps=10.0, mean_from_deg=123.0), rng)
    wind.step(0.01, 5.0, 0.0)
    gu, gv, gw = wind.gust
    assert wind.gust_world == pytest.approx((gu, gv, gw))       # u north (+X), v = z x u west (+Y)


def test_speed_floor_and_mean_speed():
    """V = max(airspeed, mean speed, floor): below the floor or below the mean wind the airspeed does not matter."""
    def run(cfg, airspeed):
        w = DrydenWind(cfg, np.random.default_rng(7))
        return [w.step(0.01, 5.0, airspeed) for _ in range(50)]
    cfg = WindConfig(enabled=True, w20_mps=10.0, min_airspeed_mps=1.0)
    assert run(cfg, 0.0) == run(cfg, 0.7) == run(cfg, 1.0)
    assert run(cfg, 0.0) != run(cfg, 3.0)
    cfg = WindConfig(enabled=True, w20_mps=10.0, mean_speed_mps=6.0)
    assert run(cfg, 0.0) == run(cfg, 5.9) == run(cfg, 6.0)
    assert run(cfg, 0.0) != run(cfg, 12.0)


def test_reproducible_for_a_seed():
    cfg = WindConfig(enabled=True, preset="light", mean_speed_mps=3.0)
    a = DrydenWind(cfg, np.random.default_rng(42))
    b = DrydenWind(cfg, np.random.default_rng(42))
    c = DrydenWind(cfg, np.random.default_rng(43))
    sa = [a.step(0.01, 5.0, 1.0) for _ in range(200)]
    sb = [b.step(0.01, 5.0, 1.0) for _ in range(200)]
    sc = [c.step(0.01, 5.0, 1.0) for _ in range(200)]
    assert sa == sb
    assert sa != sc


def test_disabled_is_zero_and_draws_nothing(rng):
    before = rng.bit_generator.state
    wind = DrydenWind(WindConfig(enabled=False, preset="severe", mean_speed_mps=10.0), rng)
    for _ in range(100):
        assert wind.step(0.01, 5.0, 2.0) == (0.0, 0.0, 0.0)
    assert wind.gust == (0.0, 0.0, 0.0)
    assert rng.bit_generator.state == before


def test_no_turbulence_is_mean_only_and_draws_nothing(rng):
    before = rng.bit_generator.state
    wind = DrydenWind(WindConfig(enabled=True, turbulence=False, preset="severe", mean_speed_mps=4.0), rng)
    out = {wind.step(0.01, 5.0, 2.0) for _ in range(100)}
    assert len(out) == 1
    assert rng.bit_generator.state == before


def test_bad_step_rejected(rng):
    wind = DrydenWind(WindConfig(enabled=True, w20_mps=5.0), rng)
    with pytest.raises(ValueError):
        wind.step(0.0, 5.0, 1.0)


# -- MIL-F-8785C mean wind profile -------------------------------------------------------------------------------

@pytest.mark.parametrize("h_m, z0_m", [(20 * FT_M, Z0_TERMINAL_M), (5.0, Z0_TERMINAL_M), (50.0, 2.0 * FT_M)])
def test_log_profile(h_m, z0_m):
    """W(h) = W_20ft ln(h / z0) / ln(20 ft / z0), along the mean-wind direction; the 20-ft value is the setting."""
    cfg = WindConfig(enabled=True, turbulence=False, mean_speed_mps=10.0, mean_from_deg=90.0, mean_profile="log",
                     roughness_m=z0_m)
    want = 10.0 * math.log(h_m / z0_m) / math.log(20 * FT_M / z0_m)
    speed, x, y = mean_wind(wind_params(cfg), h_m)
    assert (speed, x, y) == pytest.approx((want, 0.0, want), abs=roundings(8, want))   # E: to +Y; 2 logs, /, *, cos
    w = DrydenWind(cfg, np.random.default_rng(0))
    assert w.step(0.01, h_m, 0.0) == pytest.approx((0.0, want, 0.0), abs=roundings(8, want))    # as above
    assert w.mean_world == pytest.approx((0.0, want, 0.0), abs=roundings(8, want))


def test_log_profile_floor_and_constant_profile():
    """Below min_altitude_m the profile holds its value there; the constant profile ignores the altitude."""
    log = wind_params(WindConfig(enabled=True, mean_speed_mps=8.0, mean_profile="log", min_altitude_m=3.0))
    assert mean_wind(log, 0.0) == mean_wind(log, 3.0)
    assert mean_wind(log, 3.0)[0] == pytest.approx(8.0 * math.log(3.0 / Z0_TERMINAL_M)
                                                   / math.log(20 * FT_M / Z0_TERMINAL_M))
    const = wind_params(WindConfig(enabled=True, mean_speed_mps=8.0))
    assert mean_wind(const, 0.5) == mean_wind(const, 90.0) == pytest.approx((8.0, -8.0, 0.0))


def test_log_profile_sets_the_frozen_turbulence_speed(rng):
    """With the profile the mean speed at the altitude, not the 20-ft value, is the floor of V."""
    cfg = WindConfig(enabled=True, w20_mps=10.0, mean_speed_mps=10.0, mean_profile="log")
    wind = DrydenWind(cfg, rng)
    wind.step(0.01, 5.0, 0.0)
    assert wind.W[0, WS_KEY + 1] == pytest.approx(mean_wind(wind.P, 5.0)[0])
    assert wind.W[0, WS_KEY + 1] < 10.0


@pytest.mark.parametrize("preset, knots", [("light", 15.0), ("moderate", 30.0), ("severe", 45.0)])
def test_preset_intensities(preset, knots):
    """MIL-F-8785C low altitude: sigma_w = 0.1 W20 with W20 = 15 / 30 / 45 kt."""
    cfg = WindConfig(enabled=True, preset=preset)
    sw = dryden_scales(5.0, cfg.w20_effective_mps)[5]
    assert sw == pytest.approx(0.1 * knots * KT_MPS, rel=roundings(4))      # two products each side


# -- one implementation for one vehicle and for a batch ------------------------------------------------------------

@pytest.mark.parametrize("block", [1, 7, 256])
def test_batch_equals_single_vehicles_bit_for_bit(block):
    """n vehicles, one Generator each, drawing ahead in blocks: each equals a DrydenWind on its seed exactly,
    also when the altitude and airspeed (and so the cached discretization) differ per vehicle and step."""
    cfg = WindConfig(enabled=True, preset="moderate", mean_speed_mps=4.0, mean_from_deg=30.0)
    seeds = [3, 4, 5, 6, 7]
    singles = [DrydenWind(cfg, np.random.default_rng(s)) for s in seeds]
    batch = DrydenWindBatch(cfg, [np.random.default_rng(s) for s in seeds], block=block)
    drive = np.random.default_rng(0)
    for k in range(300):
        alt = 2.0 + 8.0 * drive.random(len(seeds))
        air = 12.0 * drive.random(len(seeds))
        dt = 0.01 if k % 50 else 0.02
        out = batch.step(dt, alt, air)
        for i, w in enumerate(singles):
            assert tuple(out[i]) == w.step(dt, float(alt[i]), float(air[i]))
            assert tuple(batch.W[i, WS_GUST:WS_GUST + 3]) == w.gust


def test_batch_without_turbulence_draws_nothing():
    rngs = [np.random.default_rng(s) for s in (1, 2)]
    before = [g.bit_generator.state for g in rngs]
    batch = DrydenWindBatch(WindConfig(enabled=True, turbulence=False, mean_speed_mps=10.0), rngs)
    out = batch.step(0.01, np.full(2, 5.0), np.zeros(2))
    assert out == pytest.approx(np.array([[-10.0, 0.0, 0.0]] * 2), abs=roundings(4, 10))   # speed * cos, sin
    assert [g.bit_generator.state for g in rngs] == before
    with pytest.raises(ValueError):
        batch.step(0.0, np.full(2, 5.0), np.zeros(2))


# -- configuration ------------------------------------------------------------------------------------------------

def test_preset_and_w20_precedence():
    assert WindConfig(preset="light").w20_effective_mps == pytest.approx(7.72, abs=0.01)
    assert WindConfig(preset="moderate").w20_effective_mps == pytest.approx(15.43, abs=0.01)
    assert WindConfig(preset="severe").w20_effective_mps == pytest.approx(23.15, abs=0.01)
    assert WindConfig(preset="severe", w20_mps=3.0).w20_effective_mps == 3.0         # explicit w20 wins
    assert WindConfig().w20_effective_mps == 0.0
    assert set(PRESETS_W20_MPS) == {"light", "moderate", "severe"}


def test_config_validation():
    cfg = build(WindConfig, {"enabled": True, "preset": "moderate", "mean_speed_mps": 5}, "test.toml")
    assert cfg.mean_speed_mps == 5.0 and isinstance(cfg.mean_speed_mps, float)
    with pytest.raises(ConfigError, match="preset"):
        build(WindConfig, {"preset": "hurricane"}, "test.toml")
    with pytest.raises(ConfigError, match="w20_mps"):
        build(WindConfig, {"w20_mps": 61.0}, "test.toml")
    with pytest.raises(ConfigError, match="min_airspeed_mps"):
        build(WindConfig, {"min_airspeed_mps": 0.0}, "test.toml")
    with pytest.raises(ConfigError, match="unknown key"):
        build(WindConfig, {"gusty": True}, "test.toml")
    with pytest.raises(ConfigError, match="coupling"):
        build(WindConfig, {"coupling": "magic"}, "test.toml")
    with pytest.raises(ConfigError, match="mean_profile"):
        build(WindConfig, {"mean_profile": "power"}, "test.toml")
    with pytest.raises(ConfigError, match="coupling"):
        WindConfig(coupling="magic").validate()
