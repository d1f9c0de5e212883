"""MIL-F-8785C angular gusts and the disturbance-channel coupling (sitl.environment.gusts): the exact discretization
against scipy, the simulated variances, spectra and correlation lengths against the spec's PSDs, and the wrench the
plant receives against p'' = u_p + d_p, eta'' = u_eta + d_eta."""
from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy import integrate, linalg, signal

from sitl.plant import dynamics as dyn
from sitl.environment import gusts
from sitl.environment import wind as dryden
from sitl.config import SimConfig
from sitl.sim import SimBatch
from sitl.plant.vehicle import load_vehicle
from sitl.config import WindConfig
from sitl.environment.wind import DrydenWindBatch

from numerics import dot_atol, expm_atol, lyapunov_atol, roundings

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
    A = A3(rho)
    P = linalg.solve_continuous_lyapunov(A, -B3 @ B3.T)
    tol = lyapunov_atol(A, P)           # Bartels-Stewart's bound 2 n EPS ||A|| ||P|| / sep: 1e-14 .. 3e-12 here
    assert_allclose(P[:2, :2], np.eye(2), rtol=0, atol=tol)
    p1, p2, d = gusts.lag_stationary(rho)
    # + the closed form's: p1, p2, s = E[l^2] ~ 8 roundings each on values <= 1 (d^2 = s - |p|^2 returns s's)
    assert_allclose([p1, p2, p1 * p1 + p2 * p2 + d * d], [P[0, 2], P[1, 2], P[2, 2]], rtol=0,
                    atol=tol + roundings(8))


LAG_CASES = [(1e-4, 3.9), (2e-3, 0.3), (0.02, 3.9), (0.02, 38.0), (0.3, 1.0), (0.3, 1.2), (1.5, 8.0), (0.4, 0.01),
             (2.0, 0.2), (0.05, 400.0)]


def _lag_map(rho):
    """T: the normalized lag state (z1, z2, z3) -> (z1, z2, l)."""
    p1, p2, d = gusts.lag_stationary(rho)
    return np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [p1, p2, d]])


@functools.lru_cache(maxsize=None)
def lag_reference(eps, rho):
    """The lag's exact discretization over eps from scipy, each part with the error its computation can guarantee,
    as {part: (value, atol)}: "F3" the third row of exp(eps A3) (expm), "row" the normalized transition's third row
    (T^-1 exp(eps A3) T), "Q" the normalized noise covariance T^-1 Q T^-T, Q = int_0^eps e^(A3 s) B B^T e^(A3^T s) ds
    by quad_vec with its own error estimate. (Van Loan's exp([[-A3, B B^T], [0, A3^T]] eps) is no reference here:
    its entries of e^(rho eps), up to e^20, cancel to O(1), leaving an error ~ EPS e^(rho eps) expm_cond that
    depends on the BLAS kernel: 1e-7 at eps = 1.5, rho = 8 with OPENBLAS_CORETYPE=SkylakeX.)"""
    A = A3(rho) * eps
    T = _lag_map(rho)
    Ti = np.linalg.inv(T)
    F, dF, nF = linalg.expm(A), expm_atol(A), np.linalg.norm(linalg.expm(A))
    # the similarity amplifies F's error by cond(T); + n EPS ||F|| cond(T) twice: this solve and the code's division
    # by d (= multiplying by T^-1)
    row_tol = np.linalg.cond(T) * (dF + roundings(6, nF))

    def integrand(s):
        y = Ti @ linalg.expm(A3(rho) * s) @ B3
        return y @ y.T
    # quad's absolute target (not a test tolerance): below the entries' rounding; quad_err is what it achieved
    Q, quad_err = integrate.quad_vec(integrand, 0.0, eps, epsabs=1e-15, epsrel=0.0,  # quad's target, see above
                                     norm="max", limit=2000)
    # the integrand's rounding: |dy| <= ||T^-1|| ||B|| (expm's error + n EPS ||F||), largest at s = eps, twice in
    # y y^T, over a length eps; + n EPS cond(T)^2 for the code's Cholesky of the normalized covariance
    nTi, nB = np.linalg.norm(Ti), np.linalg.norm(B3)
    dy = nTi * nB * (dF + roundings(3, nF))
    q_tol = quad_err + 2 * eps * (nTi * nB * nF) * dy + roundings(3, np.linalg.cond(T) ** 2)
    # F3: expm's error, and the closed form's rounding: jk's cancellation at x = 0.5 (1 - e^-x (1 + x) = 0.09:
    # 11x) over ~6 operations, relative to each entry
    return {"F3": (F[2], dF, roundings(64)), "row": (np.linalg.solve(T, F @ T)[2], row_tol, 0.0),
            "Q": (Q, q_tol, 0.0)}


def lag_parts(eps, rho, row):
    """The parts `lag_reference` checks, of the lag row `row` (m31, m32, m33, l31, l32, l33, ...) over eps, and
    the joint state's covariance after one step (M M^T + L L^T, = I) with its rounding bound."""
    m = dryden.second_order_discrete(eps)
    M = np.array([[m[0], m[1], 0.0], [m[2], m[3], 0.0], row[0:3]])
    L = np.array([[m[4], 0.0, 0.0], [m[5], m[6], 0.0], row[3:6]])
    return {"row": np.asarray(row[0:3]), "Q": L @ L.T}, (M @ M.T + L @ L.T, dot_atol((M, M.T), (L, L.T)))


def lag_excess(eps, rho, row):
    """max(|part - reference| - (atol + rtol |reference|)) of each part (> 0: the oracle rejects that part)."""
    parts, _ = lag_parts(eps, rho, row)
    ref = lag_reference(eps, rho)
    return {k: float(np.max(np.abs(v - ref[k][0]) - ref[k][1] - ref[k][2] * np.abs(ref[k][0])))
            for k, v in parts.items()}


@pytest.mark.parametrize("eps, rho", LAG_CASES)
def test_lag_row_is_the_exact_discretization(eps, rho):
    """Transition and noise of the normalized lag state against expm and the noise integral (scipy), each within
    the error its computation can guarantee (`lag_reference`), and the joint state stays at unit covariance
    (M M^T + L L^T = I to the rounding of its dot products)."""
    ref = lag_reference(eps, rho)
    value, atol, rtol = ref["F3"]
    assert_allclose(gusts.lag_transition(eps, rho), value, rtol=rtol, atol=atol)     # tolerances: lag_reference
    row = gusts.lag_row(eps, rho, *dryden.second_order_discrete(eps))
    parts, (cov, cov_tol) = lag_parts(eps, rho, row)
    for name in ("row", "Q"):
        assert_allclose(parts[name], ref[name][0], rtol=0, atol=ref[name][1], err_msg=name)    # lag_reference
    assert np.all(np.abs(cov - np.eye(3)) <= cov_tol), cov - np.eye(3)     # 2 n EPS (|M| |M^T| + |L| |L^T|)


def _euler_transition(eps, rho, row):
    """The lag's row with a forward-Euler transition T^-1 (I + eps A3) T (the noise row kept)."""
    T = _lag_map(rho)
    return (*np.linalg.solve(T, (np.eye(3) + eps * A3(rho)) @ T)[2], *row[3:])


def _no_cross_noise(eps, rho, row):
    """The lag's row with its noise uncorrelated with the w filter's (l31 = l32 = 0, l33 keeping the variance)."""
    return (*row[0:3], 0.0, 0.0, math.hypot(*row[3:6]), *row[6:])


WRONG = {
    "step 1 ppm long": lambda eps, rho, row: gusts.lag_row(eps * (1 + 1e-6), rho,
                                                           *dryden.second_order_discrete(eps)),
    "rho 1 ppm high": lambda eps, rho, row: gusts.lag_row(eps, rho * (1 + 1e-6), *dryden.second_order_discrete(eps)),
    "forward-Euler transition": _euler_transition,
    "noise without the cross-correlation": _no_cross_noise,
}


@pytest.mark.parametrize("wrong", WRONG)
@pytest.mark.parametrize("eps, rho", LAG_CASES)
def test_the_lag_oracle_rejects_a_wrong_discretization(eps, rho, wrong):
    """The tolerances of `lag_reference` still catch a wrong discretization, in every case: a lag row for a step
    or a rate 1 ppm off, a forward-Euler transition, a noise that drops its correlation with the w filter's."""
    right = gusts.lag_row(eps, rho, *dryden.second_order_discrete(eps))
    assert max(lag_excess(eps, rho, right).values()) <= 0.0
    excess = lag_excess(eps, rho, WRONG[wrong](eps, rho, right))
    assert max(excess.values()) > 0.0, excess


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


def variance_spec_err(name, V, b, scales):
    """(variance, quad's absolute error estimate): the integral of the spec's PSD over [0, inf)."""
    return integrate.quad(lambda w: psd_spec(name, w, V, b, scales), 0, np.inf, limit=400)[:2]


def variance_spec(name, V, b, scales):
    return variance_spec_err(name, V, b, scales)[0]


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
    want, err = variance_spec_err("p", V, b, scales)
    # quad's own error estimate, + ~12 roundings of the closed form (powers, sqrt, products) on sigma_p^2
    assert gusts.sigma_p(sw, lw, b) ** 2 == pytest.approx(want, rel=roundings(12), abs=err)
    for name, rho, sig, c in (("q", math.pi * lw / (4 * b), sw, math.pi / (4 * b)),
                              ("r", math.pi * lv / (3 * b), sv, math.pi / (3 * b))):
        closed = sig ** 2 * c ** 2 * (2 + 3 * rho) / (2 * (1 + rho) ** 2)
        want, err = variance_spec_err(name, V, b, scales)
        assert closed == pytest.approx(want, rel=roundings(12), abs=err), name    # quad's error + the closed form's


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
    assert_allclose(b.wind_mps[1], (mx + g[0], my + g[1], g[2]), rtol=roundings(2))   # one addition each side
    R = np.zeros(9)
    dyn._rotation(b.model, s, R)
    R = R.reshape(3, 3)
    inertia = np.array([v.ixx_kgm2, v.iyy_kgm2, v.izz_kgm2])
    assert_allclose(u[dyn.U_FEXT:dyn.U_FEXT + 3], v.mass_kg * k * g, rtol=roundings(4))   # two products each side
    # a 3-term dot product and two products each side, on |I| k |R^T| |om|
    assert_allclose(u[dyn.U_TEXT:dyn.U_TEXT + 3], inertia * k * (R.T @ om), rtol=0,
                    atol=roundings(10, inertia.max() * k * np.abs(om).sum()))
    bare = u.copy()
    bare[dyn.U_FEXT:dyn.U_TEXT + 3] = 0.0
    d_with, d_bare = np.zeros(len(s)), np.zeros(len(s))
    dyn.rhs(b.model, s, u, b.P, d_with)
    dyn.rhs(b.model, s, bare, b.P, d_bare)
    iv = 6 if model == "paper" else 3
    # the difference cancels the rest of the right-hand side (gravity, thrust, drag): ~16 roundings on its size
    scale = np.abs(d_bare[iv:iv + 3]).max() + np.abs(k * g).max()
    assert_allclose(d_with[iv:iv + 3] - d_bare[iv:iv + 3], k * g, rtol=0, atol=roundings(16, scale))
    if model == "paper":
        scale = np.abs(d_bare[9:12]).max() + np.abs(k * (R.T @ om)).max()     # as above, on eta''
        assert_allclose(d_with[9:12] - d_bare[9:12], k * (R.T @ om), rtol=0, atol=roundings(16, scale))


def test_drag_coupling_keeps_the_total_wind_in_the_drag_and_no_wrench(seeds):
    cfg = WindConfig(enabled=True, w20_mps=12.0, mean_speed_mps=6.0)
    b = _batch(cfg, seeds[:2])
    for _ in range(3):
        b.advance()
    assert_allclose(b.U[:, dyn.U_WIND:dyn.U_WIND + 3], b.wind_mps, rtol=0, atol=0)
    assert np.all(b.U[:, dyn.U_FEXT:dyn.U_TEXT + 3] == 0.0)
    assert b.gusts.active is False
