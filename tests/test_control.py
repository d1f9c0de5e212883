"""autopilot.laws.control: sliding surfaces (finite-time vs exponential), L1 estimate of a constant disturbance,
singularity-free evaluation, saturation reporting, hover trim, and the rotor mixing.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose
from scipy.integrate import quad

from autopilot.laws import control as ctl
from autopilot.laws import params as prm
from sitl.plant import dynamics as dyn

from conftest import controller_buffers, measurement_from_truth
from numerics import roundings

TS = 0.01  # Table 2 / Table 1 control period


# ---------------------------------------------------------------- sliding surfaces on a double integrator

def simulate_double_integrator(surface, G, o, e0=1.0, ts=1e-3, t_end=25.0):
    """x'' = u with u = u_eq + u_st of `sliding_axis`, held over ts (exact ZOH); reference x_d = 0. |e(t)|."""
    x, v, nu = e0, 0.0, 0.0
    n = int(round(t_end / ts))
    err = np.empty(n)
    for k in range(n):
        _, ueq, ust, nu = ctl.sliding_axis(surface, G, o, x, v, 0.0, nu, ts)
        u = ueq + ust
        x += v * ts + 0.5 * u * ts * ts
        v += u * ts
        err[k] = abs(x)
    return np.arange(1, n + 1) * ts, err


def settle_time(t, err, tol):
    """First time after which |e| stays below tol (inf if it never does)."""
    above = np.nonzero(err >= tol)[0]
    if above.size == 0:
        return t[0]
    return t[above[-1] + 1] if above[-1] + 1 < t.size else math.inf


def test_nftstc_reaches_zero_in_finite_time(gains):
    """NFTSTC (Table 2 translation gains), e0 = 1: |e| < 1e-3 for good after a finite time, and the last three
    decades (1e-3 -> 1e-6) take no longer than the finite reaching time of the sliding dynamics
    e + alpha |e|^lam sgn e + beta |de|^mu sgn de = 0 from |e| = 1e-3 (about half a second), whereas an
    exponential law with the same surface slope at e = 1 would need ~ 3 ln 10 / slope."""
    G = gains["nftstc"]
    al, be, la, mu = (G[ctl.G_ALPHA], G[ctl.G_BETA], G[ctl.G_LAM], G[ctl.G_MU])
    t, err = simulate_double_integrator(ctl.SURFACE_NFT, G, 0)
    t3, t6 = settle_time(t, err, 1e-3), settle_time(t, err, 1e-6)
    assert t3 < 6.0
    assert t6 < math.inf
    # reaching time along sigma = 0: de/dt = -((e + alpha e^lam) / beta)^(1/mu), integrable at e = 0 (1/mu < 1)
    t_reach, _ = quad(lambda e: ((e + al * e ** la) / be) ** (-1.0 / mu), 0.0, 1e-3)
    assert t6 - t3 <= 1.2 * t_reach
    # finite-time signature: the logarithmic decay rate -d ln|e|/dt grows as e -> 0 (an exponential keeps it
    # constant): compare the rate over 1e-1 -> 1e-2 with the rate over 1e-4 -> 1e-6
    slow = math.log(10.0) / (settle_time(t, err, 1e-2) - settle_time(t, err, 1e-1))
    fast = math.log(100.0) / (t6 - settle_time(t, err, 1e-4))
    assert fast > 3.0 * slow


def test_stc_decays_exponentially(gains):
    """STC: once on sigma = s_l e + de = 0 the error decays as exp(-s_l t): log|e| is a straight line of slope
    -s_l and there is no finite-time zero (three decades take 3 ln 10 / s_l ~ 9.9 s)."""
    G = gains["stc"]
    sl = G[ctl.G_SL]
    t, err = simulate_double_integrator(ctl.SURFACE_LINEAR, G, 0)
    mask = (err < 1e-1) & (err > 1e-5) & (t > settle_time(t, err, 1e-1))
    slope, icpt = np.polyfit(t[mask], np.log(err[mask]), 1)
    assert_allclose(slope, -sl, rtol=0.03)
    resid = np.log(err[mask]) - (slope * t[mask] + icpt)
    assert np.abs(resid).max() < 0.05  # straight in log scale
    t3, t6 = settle_time(t, err, 1e-3), settle_time(t, err, 1e-6)
    assert_allclose(t6 - t3, 3.0 * math.log(10.0) / sl, rtol=0.05)


@pytest.mark.parametrize("surface", [ctl.SURFACE_LINEAR, ctl.SURFACE_NFT])
@pytest.mark.parametrize("loop", [0, ctl.G_ROT])
def test_equivalent_control_keeps_sigma_constant(gains, rng, surface, loop):
    """u_eq is the equivalent control: with x'' = u_eq (x_d'' = 0) d(sigma)/dt = 0 (central-difference oracle)."""
    G = gains["nftstc"]
    h = 1e-7
    for _ in range(50):
        e, ed = rng.uniform(-3, 3), rng.uniform(-3, 3)
        s0, ueq, _, _ = ctl.sliding_axis(surface, G, loop, e, ed, 0.0, 0.0, TS)
        sp = ctl.sliding_axis(surface, G, loop, e + h * ed, ed + h * ueq, 0.0, 0.0, TS)[0]
        sm = ctl.sliding_axis(surface, G, loop, e - h * ed, ed - h * ueq, 0.0, 0.0, TS)[0]
        assert_allclose((sp - sm) / (2 * h), 0.0, atol=1e-5 * (1 + abs(s0)))


@pytest.mark.parametrize("surface", [ctl.SURFACE_LINEAR, ctl.SURFACE_NFT])
@pytest.mark.parametrize("loop", [0, ctl.G_ROT])
def test_sliding_axis_is_regular_at_zero(gains, surface, loop):
    """e = de = 0: sigma = 0, u_eq = reference acceleration, u_st = nu, nu unchanged; no NaN near zero either."""
    G = gains["nftstc"]
    assert ctl.sliding_axis(surface, G, loop, 0.0, 0.0, 0.7, 0.3, TS) == (0.0, 0.7, 0.3, 0.3)
    for e, ed in ((1e-300, 0.0), (0.0, -1e-300), (5e-324, 5e-324), (-1e-12, 1e-12)):
        out = ctl.sliding_axis(surface, G, loop, e, ed, 0.0, 0.0, TS)
        assert np.all(np.isfinite(out))
        assert abs(out[1]) < 1e-3 and abs(out[2]) < 1e-3


# ---------------------------------------------------------------- closed loop with the plant

def fly(model, G, P, hover, n_steps, p0=(0.0, 0.0, 5.0), ref=(0.0, 0.0, 5.0), F=None, tau=None):
    """Controller in closed loop with the plant at T_s; returns the diagnostics history (n_steps, ND)."""
    S = dyn.initial_state(model, pos=p0, rotor_radps=hover)[None, :].copy()
    U = dyn.healthy_inputs(1)
    if F is not None:
        U[0, dyn.U_FEXT:dyn.U_FEXT + 3] = F
    if tau is not None:
        U[0, dyn.U_TEXT:dyn.U_TEXT + 3] = tau
    T = np.zeros((1, dyn.NT))
    C, Y, R, W, D = controller_buffers()
    R[0, 0:3] = ref
    hist = np.empty((n_steps, ctl.ND))
    for k in range(n_steps):
        dyn.observe(model, S, P, U, T)
        measurement_from_truth(T, Y)
        ctl.step(G, C, Y, R, W, D)
        hist[k] = D[0]
        U[0, dyn.U_CMD:dyn.U_CMD + 4] = W[0]
        dyn.step(model, S, P, U, G[ctl.G_TS], 10)
    return hist


@pytest.mark.parametrize("name", ["l1-stc", "l1-nftstc"])
def test_l1_estimates_a_constant_disturbance(model, P, hover_radps, gains, vehicle, name):
    """Constant F_ext (world) and tau_ext (body) at hover: d_hat -> F/m and tau/I, u_L1 -> -d_hat (C(0) = 1),
    position held. The piecewise-constant law settles at d_hat = exp(-a_s T_s) d exactly (x~ -> -Phi B d, so
    d_hat = -Phi^-1 e^{A_s T_s} x~ = e^{A_s T_s} d): 0.951 d (a_s = 5) and 0.905 d (a_s = 10); the remaining
    5-10 % is taken by the super-twisting integral."""
    G = gains[name]
    F = np.array([3.0, -2.0, 4.0])
    tau = np.array([0.2, -0.3, 0.1])
    hist = fly(model, G, P, hover_radps, 3000, F=F, tau=tau)[-1000:]  # last 10 s of 30 s
    d_p = F / vehicle.mass_kg
    d_e = tau / np.array([vehicle.ixx_kgm2, vehicle.iyy_kgm2, vehicle.izz_kgm2])
    dh_p = hist[:, ctl.D_DHP:ctl.D_DHP + 3].mean(axis=0)
    dh_e = hist[:, ctl.D_DHE:ctl.D_DHE + 3].mean(axis=0)
    ul1_p = hist[:, ctl.D_UL1P:ctl.D_UL1P + 3].mean(axis=0)
    ul1_e = hist[:, ctl.D_UL1E:ctl.D_UL1E + 3].mean(axis=0)
    k_p = math.exp(-G[ctl.G_AS] * G[ctl.G_TS])
    k_e = math.exp(-G[ctl.G_ROT + ctl.G_AS] * G[ctl.G_TS])
    assert_allclose(dh_p, d_p, rtol=0.08)            # right sign and size
    assert_allclose(dh_p, k_p * d_p, rtol=0.03)      # the discrete law's exact steady state
    assert_allclose(ul1_p, -d_p, rtol=0.08)          # u_L1 cancels it
    assert_allclose(ul1_p, -dh_p, rtol=0.03)
    assert_allclose(dh_e, d_e, rtol=0.15)
    assert_allclose(dh_e, k_e * d_e, rtol=0.03)
    assert_allclose(ul1_e, -dh_e, rtol=0.03)
    assert np.abs(hist[:, ctl.D_EP:ctl.D_EP + 3]).max() < 5e-3  # steady position error (m)
    assert hist[:, ctl.D_SAT].max() == 0.0


def test_without_l1_the_estimate_is_only_reported(P, hover_radps, gains):
    """STC/NFTSTC compute d_hat for the plots but apply no u_L1."""
    hist = fly(dyn.MODEL_PAPER, gains["nftstc"], P, hover_radps, 300, F=np.array([3.0, 0.0, 0.0]))
    assert np.all(hist[:, ctl.D_UL1P:ctl.D_UL1P + 3] == 0.0)
    assert np.all(hist[:, ctl.D_UL1E:ctl.D_UL1E + 3] == 0.0)
    assert hist[-1, ctl.D_DHP] > 0.3


# ---------------------------------------------------------------- hover trim, singularities, saturation

@pytest.mark.parametrize("name", prm.CONTROLLERS)
@pytest.mark.parametrize("yaw", [0.0, 2.0])
def test_hover_at_the_reference_commands_hover_speed(gains, hover_radps, name, yaw):
    """Measurement == reference, at rest: all rotors at sqrt(m g / (4 b)) and every sliding variable zero,
    at the first step and for the next 100 (nothing drifts when nothing is wrong)."""
    G = gains[name]
    C, Y, R, W, D = controller_buffers()
    Y[0, 0:3] = R[0, 0:3] = (1.0, -2.0, 5.0)
    Y[0, 8] = R[0, 9] = yaw
    for _ in range(100):
        ctl.step(G, C, Y, R, W, D)
        assert_allclose(W[0], hover_radps, rtol=roundings(16))  # U1 = m g through ~16 operations, then sqrt halves
        assert_allclose(D[0, ctl.D_SIGP:ctl.D_SIGP + 3], 0.0, atol=0)
        # the attitude references from an exact zero lateral demand: a few roundings on angles <= 1
        assert_allclose(D[0, ctl.D_SIGE:ctl.D_SIGE + 3], 0.0, atol=roundings(4))
        assert D[0, ctl.D_SAT] == 0.0


@pytest.mark.parametrize("name", prm.CONTROLLERS)
def test_no_nan_at_zero_error(gains, name):
    """e = 0 and de = 0 exactly in both loops (the powers |x|^p with p < 1 must be guarded)."""
    G = gains[name]
    C, Y, R, W, D = controller_buffers()
    ctl.step(G, C, Y, R, W, D)  # everything zero: at the origin, level, at rest
    assert np.all(np.isfinite(W)) and np.all(np.isfinite(D)) and np.all(np.isfinite(C))


wide = st.one_of(st.just(0.0), st.floats(-1e-9, 1e-9), st.floats(-1e3, 1e3), st.floats(-1e9, 1e9))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(y=st.lists(wide, min_size=12, max_size=12), r=st.lists(wide, min_size=10, max_size=10),
       name=st.sampled_from(prm.CONTROLLERS))
def test_outputs_finite_and_bounded_for_any_input(gains, y, r, name):
    """Any finite measurement/reference up to 1e9: W finite within [0, omega_max], D and C finite, 3 steps."""
    G = gains[name]
    C, Y, R, W, D = controller_buffers()
    Y[0], R[0] = y, r
    for _ in range(3):
        ctl.step(G, C, Y, R, W, D)
        assert np.all(np.isfinite(W))
        assert np.all(W >= 0.0) and np.all(W <= G[ctl.G_OMAX])
        assert np.all(np.isfinite(D)) and np.all(np.isfinite(C))


@pytest.mark.parametrize("name", prm.CONTROLLERS)
def test_saturation_is_reported(gains, name):
    """A huge position error demands more than omega_max: D_SAT > 0 and the commands sit on their limits."""
    G = gains[name]
    C, Y, R, W, D = controller_buffers()
    Y[0, 0:3] = (0.0, 0.0, 5.0)
    R[0, 0:3] = (0.0, 0.0, 5000.0)  # 5 km straight up
    ctl.step(G, C, Y, R, W, D)
    assert D[0, ctl.D_SAT] > 0.0
    assert_allclose(W[0], G[ctl.G_OMAX], rtol=roundings(2))    # clipped to omega_max: at most the sqrt's rounding
    # and a demand within the rotors' range reports none
    C, Y, R, W, D = controller_buffers()
    Y[0, 0:3] = (0.0, 0.0, 5.0)
    R[0, 0:3] = (0.1, 0.0, 5.0)
    ctl.step(G, C, Y, R, W, D)
    assert D[0, ctl.D_SAT] == 0.0


# ---------------------------------------------------------------- rotor mixing

def realized_wrench(G, W):
    f = G[ctl.G_B] * W ** 2
    L, k = G[ctl.G_L], G[ctl.G_D] / G[ctl.G_B]
    return np.array([f.sum(), L * (f[3] - f[1]), L * (f[2] - f[0]), k * (f[1] + f[3] - f[0] - f[2])])


def wrench_scale(G, W):
    """The wrench of |f| with every difference made a sum: the size the wrench's roundings are relative to."""
    f = G[ctl.G_B] * W ** 2
    L, k = G[ctl.G_L], G[ctl.G_D] / G[ctl.G_B]
    return np.array([f.sum(), L * (f[3] + f[1]), L * (f[2] + f[0]), k * f.sum()])


def test_mixing_inverts_the_U_map(gains, rng):
    """Unsaturated: the rotor speeds produce exactly the wrench (U1..U4) the controller asked for."""
    G = gains["l1-nftstc"]
    n_checked = 0
    for _ in range(50):
        C, Y, R, W, D = controller_buffers()
        Y[0, 0:3] = (0.0, 0.0, 5.0) + rng.uniform(-0.3, 0.3, 3)
        Y[0, 3:6] = rng.uniform(-0.3, 0.3, 3)
        Y[0, 6:9] = rng.uniform(-0.05, 0.05, 3)
        Y[0, 9:12] = rng.uniform(-0.05, 0.05, 3)
        R[0, 0:3] = (0.0, 0.0, 5.0)
        ctl.step(G, C, Y, R, W, D)
        if D[0, ctl.D_SAT] > 0:
            continue
        n_checked += 1
        # f = b (sqrt(f / b))^2 rounds ~4 times, the solve and the sums ~12: on the wrench of |f|, elementwise
        err = np.abs(realized_wrench(G, W[0]) - D[0, ctl.D_UWRENCH:ctl.D_UWRENCH + 4])
        assert np.all(err <= roundings(16) * wrench_scale(G, W[0])), err
        assert_allclose(D[0, ctl.D_F:ctl.D_F + 4], G[ctl.G_B] * W[0] ** 2, rtol=roundings(4))   # sqrt, square, *
    assert n_checked > 40


def test_yaw_saturation_keeps_roll_and_pitch_authority(gains):
    """A yaw demand far beyond the rotors' yaw torque (2 d omega_max^2) is cut, not the roll/pitch torque:
    U1, U2, U3 are realized exactly and the yaw torque keeps its sign at the largest feasible magnitude."""
    G = gains["l1-nftstc"]
    C, Y, R, W, D = controller_buffers()
    Y[0, 0:3] = (0.0, 0.0, 5.0)
    R[0, 0:3] = (0.0, 0.3, 5.0)  # lateral error: a roll command and a roll torque
    Y[0, 8], R[0, 9] = 0.0, 1.0  # 1 rad yaw error: u_psi ~ -k1 sqrt(sigma), U4 of several N m
    ctl.step(G, C, Y, R, W, D)
    want = D[0, ctl.D_UWRENCH:ctl.D_UWRENCH + 4]
    got = realized_wrench(G, W[0])
    ymax = 2 * G[ctl.G_D] * G[ctl.G_OMAX] ** 2
    assert abs(want[3]) > ymax and D[0, ctl.D_SAT] > 0  # the demand is infeasible
    assert abs(want[1]) > 0.1  # and there is a roll torque to protect
    err = np.abs(got[:3] - want[:3])
    assert np.all(err <= roundings(16) * wrench_scale(G, W[0])[:3]), err     # as in test_mixing_inverts_the_U_map
    assert np.sign(got[3]) == np.sign(want[3])
    assert 0.0 < abs(got[3]) < abs(want[3])
    assert np.isclose(W[0], 0.0).any() or np.isclose(W[0], G[ctl.G_OMAX]).any()  # on the yaw headroom limit
