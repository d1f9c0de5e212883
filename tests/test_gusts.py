"""MIL-F-8785C angular gusts and the disturbance-channel coupling (sitl.gusts): the exact discretization against
scipy, the simulated variances, spectra and correlation lengths against the spec's PSDs, and the wrench the plant
receives against p'' = u_p + d_p, eta'' = u_eta + d_eta."""
from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy import integrate, linalg, signal

from sitl import dynamics as dyn
from sitl import gusts
from sitl import wind as dryden
from sitl.sim import SimBatch, SimConfig
from sitl.vehicle import load_vehicle
from sitl.wind import DrydenWindBatch, WindConfig

SEED = 8785
A3 = lambda rho: np.array([[0.0, 1.0, 0.0], [-1.0, -2.0, 0.0],  # noqa: E731
                           [0.5 * rho, 0.5 * math.sqrt(3) * rho, -rho]])
B3 = np.array([[0.0], [2.0], [0.0]])


@pytest.fixture
def seeds() -> list[int]:
    return list(range(SEED, SEED + 48))


# -- the discretization itself (deterministic) --------------------------------------------------------------------

@pytest.mark.parametrize("rho", [0.05, 0.7, 1.0, 3.9, 38.0, 400.0])
def test_lag_stationary_solves_lyapunov(rho):
    """(p, d) of the lag in stationarity from scipy's continuous Lyapunov solver on the joint (w filter, lag)."""
    P = linalg.solve_continuous_lyapunov(A3(rho), -B3 @ B3.T)
    assert_allclose(P[:2, :2], np.eye(2), atol=1e-10)
    p1, p2, d = gusts.lag_stationary(rho)
    assert_allclose([p1, p2, p1 * p1 + p2 * p2 + d * d], [P[0, 2], P[1, 2], P[2, 2]], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("eps, rho", [(1e-4, 3.9), (2e-3, 0.3), (0.02, 3.9), (0.02, 38.0), (0.3, 1.0), (0.3, 1.2),
                                      (1.5, 8.0), (0.4, 0.01), (2.0, 0.2), (0.05, 400.0)])
def test_lag_row_is_the_exact_discretization(eps, rho):
    """Transition and noise of the normalized lag state against expm and a Van Loan integral (scipy), and the
    joint state stays at unit covariance (M M^T + L L^T = I)."""
    m = dryden.second_order_discrete(eps)
    row = gusts.lag_row(eps, rho, *m)
    p1, p2, d = gusts.lag_stationary(rho)
    T = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [p1, p2, d]])
    F = linalg.expm(A3(rho) * eps)
    assert_allclose(gusts.lag_transition(eps, rho), F[2], rtol=1e-12, atol=1e-15)
    assert_allclose(row[0:3], np.linalg.solve(T, F @ T)[2], rtol=1e-9, atol=1e-13)
    E = linalg.expm(np.block([[-A3(rho), B3 @ B3.T], [np.zeros((3, 3)), A3(rho).T]]) * eps)
    Q = np.linalg.solve(T, np.linalg.solve(T, E[3:, 3:].T @ E[:3, 3:]).T)   # T^-1 Q T^-T
    M = np.array([[m[0], m[1], 0.0], [m[2], m[3], 0.0], row[0:3]])
    L = np.array([[m[4], 0.0, 0.0], [m[5], m[6], 0.0], row[3:6]])
    assert_allclose(L @ L.T, Q, atol=1e-10)
    assert_allclose(M @ M.T + L @ L.T, np.eye(3), atol=1e-12)


# -- the spec's spectra --------------------------------------------------------------------------------------------

def psd_spec(name, w, V, b, scales):
    """MIL-F-8785C one-sided PSD (per rad/s, integral over [0, inf) = variance) of component `name` at w."""
    lu, lv, lw, su, sv, sw = scales

    def second(sig, L):
        x = (L * w / V) ** 2
        return sig ** 2 * L / (math.pi * V) * (1 + 3 * x) / (1 + x) ** 2
    if name == "u":
        return su ** 2 * 2 * lu / (math.pi * V) / (1 + (lu * w / V) ** 2)
    if name == "v":
        return second(sv, lv)
    if name == "w":
        return second(sw, lw)
    if name == "p":
        corner = 1 + (4 * b * w / (math.pi * V)) ** 2
        return sw ** 2 * 0.8 / V * (math.pi / (4 * b)) ** (1 / 3) / lw ** (2 / 3) / corner
    if name == "q":
        return (w / V) ** 2 / (1 + (4 * b * w / (math.pi * V)) ** 2) * second(sw, lw)
    return (w / V) ** 2 / (1 + (3 * b * w / (math.pi * V)) ** 2) * second(sv, lv)


def variance_spec(name, V, b, scales):
    return integrate.quad(lambda w: psd_spec(name, w, V, b, scales), 0, np.inf, limit=400)[0]


def simulate(cfg, seeds, steps, dt, h, airspeed):
    """(steps, n, 6): gusts (u, v, w) on the gust axes and rates (p, q, r) after each step, n = len(seeds)."""
    wind = DrydenWindBatch(cfg, [np.random.default_rng(s) for s in seeds], block=512)
    ang = gusts.AngularGusts(cfg, seeds, block=512)
    n = len(seeds)
    alt, air, out = np.full(n, h), np.full(n, airspeed), np.zeros((n, 3))
    rec = np.empty((steps, n, 6))
    for k in range(steps):
        gusts.step(wind.P, wind.W, ang.WA, wind.noise(), ang.noise(), dt, alt, air, out)
        rec[k, :, 0:3] = wind.W[:, dryden.WS_GUST:dryden.WS_GUST + 3]
        rec[k, :, 3:6] = ang.rates()
    return rec, wind.W[0, dryden.WS_SCALES:dryden.WS_SCALES + 6].copy()


CHANNELS = WindConfig(enabled=True, coupling="channels", w20_mps=10.0, mean_speed_mps=8.0, span_m=1.0)


def test_rate_variances_are_the_spec_integrals():
    """sigma_p (closed form), sigma_q^2 = sigma_w^2 (pi/4b)^2 (2 + 3 rho) / (2 (1 + rho)^2) (the module's
    normalization) and sigma_r^2 against the numerical integral of the spec's PSDs."""
    V, b = 8.0, 1.0
    scales = dryden.dryden_scales(5.0, 10.0)
    lu, lv, lw, su, sv, sw = scales
    assert gusts.sigma_p(sw, lw, b) ** 2 == pytest.approx(variance_spec("p", V, b, scales), rel=1e-8)
    for name, rho, sig, c in (("q", math.pi * lw / (4 * b), sw, math.pi / (4 * b)),
                              ("r", math.pi * lv / (3 * b), sv, math.pi / (3 * b))):
        closed = sig ** 2 * c ** 2 * (2 + 3 * rho) / (2 * (1 + rho) ** 2)
        assert closed == pytest.approx(variance_spec(name, V, b, scales), rel=1e-6), name


def test_simulated_variances_spectra_and_cross_correlations(seeds):
    """48 vehicles x 200 s at dt = 10 ms, V = 8 m/s (the mean wind), h = 5 m: variances of u, v, w, p, q, r within
    4 standard errors (across vehicles) of sigma^2, Welch PSDs within 10 % of the spec's in octave bands over
    0.1-6.4 Hz, and the sign and size of E[w q] and E[v r] (q follows w, r opposes v)."""
    V, b, dt = 8.0, 1.0, 0.01
    rec, scales = simulate(CHANNELS, seeds, 20_000, dt, 5.0, 0.0)
    x = rec.reshape(-1, 6)
    names = ("u", "v", "w", "p", "q", "r")
    want = np.array([variance_spec(nm, V, b, scales) for nm in names])
    per_vehicle = np.mean(rec * rec, axis=0)                       # (n, 6): independent estimates
    se = per_vehicle.std(axis=0, ddof=1) / math.sqrt(len(seeds))
    assert np.all(np.abs(per_vehicle.mean(axis=0) - want) < 4 * se), (per_vehicle.mean(axis=0), want, se)
    assert_allclose(per_vehicle.mean(axis=0), want, rtol=0.1)
    f, S = signal.welch(rec, fs=1 / dt, nperseg=8192, axis=0)      # (freq, n, 6), one-sided per Hz
    S = S.mean(axis=1)
    edges = 0.1 * 2.0 ** np.arange(0, 7)    # octaves 0.1 .. 6.4 Hz (from 8 bins up: the window's bias < 2 %)
    for j, nm in enumerate(names):
        for lo, hi in zip(edges[:-1], edges[1:]):
            sel = (f >= lo) & (f < hi)
            spec = np.mean([2 * math.pi * psd_spec(nm, 2 * math.pi * fk, V, b, scales) for fk in f[sel]])
            assert S[sel, j].mean() == pytest.approx(spec, rel=0.10), (nm, lo)
    lu, lv, lw, su, sv, sw = scales
    for gust, rate, rho, gain in ((2, 4, math.pi * lw / (4 * b), sw * math.pi / (4 * b)),
                                  (1, 5, math.pi * lv / (3 * b), -sv * math.pi / (3 * b))):
        s = rho * (1 + 2 * rho) / (2 * (1 + rho) ** 2)            # E[y l] = E[l^2] in the normalized state
        want = scales[3 + gust] * gain * (1 - s)
        assert np.mean(x[:, gust] * x[:, rate]) == pytest.approx(want, rel=0.08)


def test_roll_gust_correlation_time(seeds):
    """p is first order: its autocorrelation at tau = 4 b / (pi V) is exp(-1) (the spec's corner pi V / (4 b))."""
    V, b = 8.0, 1.0
    tau = 4 * b / (math.pi * V)
    lag = 20
    rec, _ = simulate(CHANNELS, seeds[:16], 12_000, tau / lag, 5.0, 0.0)
    p = rec[:, :, 3]
    for k, want in ((lag, math.exp(-1.0)), (2 * lag, math.exp(-2.0))):
        r = np.mean(p[:-k] * p[k:]) / np.mean(p * p)
        assert r == pytest.approx(want, abs=0.02)


def test_rates_stationary_from_the_first_step_and_across_a_speed_change():
    """No warm-up and no transient when V changes (sigma_p, sigma_q, sigma_r do not depend on V): 4000 vehicles,
    RMS after one step at V = 1 m/s and 40 steps after a jump to V = 12 m/s."""
    cfg = WindConfig(enabled=True, coupling="channels", w20_mps=10.0, min_airspeed_mps=1.0)
    seeds = list(range(4000))
    wind = DrydenWindBatch(cfg, [np.random.default_rng(s) for s in seeds], block=64)
    ang = gusts.AngularGusts(cfg, seeds, block=64)
    n = len(seeds)
    alt, out = np.full(n, 5.0), np.zeros((n, 3))
    scales = dryden.dryden_scales(5.0, 10.0)
    want = np.sqrt([variance_spec(nm, 1.0, 1.0, scales) for nm in ("p", "q", "r")])
    for k in range(41):
        air = np.full(n, 1.0 if k == 0 else 12.0)
        gusts.step(wind.P, wind.W, ang.WA, wind.noise(), ang.noise(), 0.01, alt, air, out)
        if k in (0, 40):
            assert_allclose(np.sqrt(np.mean(ang.rates() ** 2, axis=0)), want, rtol=0.05)


def test_angular_gusts_leave_the_translational_gusts_untouched(seeds):
    """The same translational rows with and without the angular gusts, and the angular numbers come from their own
    stream (nothing is drawn from the wind's Generators)."""
    on = CHANNELS
    off = WindConfig(**{**CHANNELS.__dict__, "angular": False})
    a, _ = simulate(on, seeds[:4], 300, 0.01, 5.0, 2.0)
    b, _ = simulate(off, seeds[:4], 300, 0.01, 5.0, 2.0)
    assert np.array_equal(a[:, :, 0:3], b[:, :, 0:3])
    assert np.all(b[:, :, 3:6] == 0.0) and np.all(np.std(a[:, :, 3:6], axis=0) > 0)
    assert gusts.AngularGusts(off, seeds).active is False


# -- the coupling into the plant ------------------------------------------------------------------------------------

def _batch(wind_cfg, seeds, model="paper"):
    sim = SimConfig(model=model, wind=wind_cfg)
    return SimBatch(sim, load_vehicle(), seeds)


@pytest.mark.parametrize("model", ["paper", "rigid-body"])
def test_channels_enter_as_d_p_and_d_eta(model, seeds):
    """After a few periods at a tilted, yawed attitude: U_WIND holds the mean wind only, U_FEXT = m k v_gust and
    U_TEXT = I k R^T omega_gust, so the right-hand side's accelerations move by exactly k v_gust (translation) and,
    in the paper model, by k R^T omega_gust (eta''), against the same inputs without the channel wrench."""
    k = 0.7
    cfg = WindConfig(enabled=True, coupling="channels", gain_per_s=k, w20_mps=12.0, mean_speed_mps=6.0,
                     mean_from_deg=30.0)
    b = _batch(cfg, seeds[:3], model)
    v = b.vehicle
    for _ in range(5):
        b.advance()
    s, u = b.S[1], b.U[1]
    if model == "paper":
        s[3:6] = (0.2, -0.1, 0.7)
    else:
        q = np.array([0.9, 0.2, -0.1, 0.35])
        s[6:10] = q / np.linalg.norm(q)
    b._prepare()
    g = b.wind.W[1, dryden.WS_GUST_WORLD:dryden.WS_GUST_WORLD + 3]
    om = b.gusts.rates_world()[1]
    assert np.all(np.abs(om) > 0) and np.all(np.abs(g) > 0)
    _, mx, my = dryden.mean_wind(b.wind.P, s[2])
    assert_allclose(u[dyn.U_WIND:dyn.U_WIND + 3], (mx, my, 0.0), rtol=0, atol=0)
    assert_allclose(b.wind_mps[1], (mx + g[0], my + g[1], g[2]), rtol=1e-15)
    R = np.zeros(9)
    dyn._rotation(b.model, s, R)
    R = R.reshape(3, 3)
    inertia = np.array([v.ixx_kgm2, v.iyy_kgm2, v.izz_kgm2])
    assert_allclose(u[dyn.U_FEXT:dyn.U_FEXT + 3], v.mass_kg * k * g, rtol=1e-14)
    assert_allclose(u[dyn.U_TEXT:dyn.U_TEXT + 3], inertia * k * (R.T @ om), rtol=1e-12, atol=1e-15)
    bare = u.copy()
    bare[dyn.U_FEXT:dyn.U_TEXT + 3] = 0.0
    d_with, d_bare = np.zeros(len(s)), np.zeros(len(s))
    dyn.rhs(b.model, s, u, b.P, d_with)
    dyn.rhs(b.model, s, bare, b.P, d_bare)
    iv = 6 if model == "paper" else 3
    assert_allclose(d_with[iv:iv + 3] - d_bare[iv:iv + 3], k * g, rtol=1e-9, atol=1e-12)
    if model == "paper":
        assert_allclose(d_with[9:12] - d_bare[9:12], k * (R.T @ om), rtol=1e-9, atol=1e-12)


def test_drag_coupling_keeps_the_total_wind_in_the_drag_and_no_wrench(seeds):
    cfg = WindConfig(enabled=True, w20_mps=12.0, mean_speed_mps=6.0)
    b = _batch(cfg, seeds[:2])
    for _ in range(3):
        b.advance()
    assert_allclose(b.U[:, dyn.U_WIND:dyn.U_WIND + 3], b.wind_mps, rtol=0, atol=0)
    assert np.all(b.U[:, dyn.U_FEXT:dyn.U_TEXT + 3] == 0.0)
    assert b.gusts.active is False
