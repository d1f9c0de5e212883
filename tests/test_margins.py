"""autopilot.analysis.margins / autopilot.analysis.linmodel: the linearized closed loop against oracles: describing
functions against numerical first harmonics, the delay margin of a delayed integrator (Jury) and of a PD-controlled
double integrator (phase margin / crossover), the channel plants against `sitl.plant.dynamics.step`, the sliding
surrogate against `control.sliding_axis`, and the whole linear loop against the real kernels flown in closed loop."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import quad

from autopilot.laws import control as ctl
from autopilot.analysis import margins as mg
from autopilot.analysis.linmodel import ChannelModel, LoopModel, SlidingLinear
from autopilot.laws.params import ControllerParams, gain_vector, with_controller
from sitl.plant import dynamics as dyn

from conftest import controller_buffers, measurement_from_truth
from numerics import roundings

TS = 0.01


def gains(law, profile="paper", **robust):
    p = with_controller(ControllerParams(), law)
    return gain_vector(dataclasses.replace(p, profile=profile, robust=dataclasses.replace(p.robust, **robust)))


@pytest.mark.parametrize("p", [0.0, 0.5, 1.0, 1.5, 2.2])
def test_describing_gain_is_the_first_harmonic(p):
    """N(A) A = (1/pi) int_0^2pi |A sin t|^p sgn(sin t) sin t dt, for amplitudes 0.1 and 3."""
    for a in (0.1, 3.0):
        h = quad(lambda t, a=a: abs(a * math.sin(t)) ** p * math.copysign(1.0, math.sin(t)) * math.sin(t),
                 0.0, 2.0 * math.pi, limit=200)[0] / math.pi
        assert_allclose(mg.describing_gain(p, a) * a, h, rtol=1e-7)
    assert_allclose(mg.df_coefficient(0.0), 4.0 / math.pi)
    assert_allclose(mg.df_coefficient(1.0), 1.0)


def integrator_loop(k, tc=1e-6):
    """The vertical channel as v+ = v + T_s u with u = -k/T_s v (rate feedback only, rotor lag negligible)."""
    sl = SlidingLinear(0.0, 1.0, 0.0, k / TS, 0.0, 0.0)
    return ChannelModel("vertical", LoopModel(sl, 5.0, 10.0, False), None, tc_s=tc)


@pytest.mark.parametrize("k", [0.1, 0.3, 0.7])
def test_delayed_integrator_margin_is_jurys(k):
    """x+ = x - K x(k - D) is stable iff K < 2 sin(pi / (2 (2 D + 1))) (Jury): the largest such D."""
    expected = max(d for d in range(60) if k < 2.0 * math.sin(math.pi / (2.0 * (2 * d + 1))))
    assert mg.delay_margin(integrator_loop(k), 60) == expected


def test_pd_double_integrator_margin_is_pm_over_crossover():
    """u = -kp e - kd de on 1/s^2 (the STC surrogate with k_sigma, no rotor lag): continuous delay margin
    PM / w_c, with w_c^2 = (kd^2 + sqrt(kd^4 + 4 kp^2)) / 2 and PM = atan(kd w_c / kp); the zero-order hold
    takes half a period. Both the eigenvalue and the phase-margin margins agree within one period."""
    s, k = 2.0, 3.0
    kp, kd = k * s, k + s
    wc = math.sqrt((kd ** 2 + math.sqrt(kd ** 4 + 4.0 * kp ** 2)) / 2.0)
    tau = math.atan(kd * wc / kp) / wc
    sl = SlidingLinear(s, 1.0, 0.0, s, k, 0.0)
    m = ChannelModel("vertical", LoopModel(sl, 5.0, 10.0, False), None, tc_s=1e-6)
    expected = tau / TS - 0.5
    assert abs(mg.delay_margin(m, 60) - expected) <= 1.0
    w, pm, dm = mg.phase_delay_margin(m)
    assert_allclose(w, wc, rtol=0.02)
    assert abs(dm - expected) <= 0.5


# per channel: the paper-state indices of (position or angle, its rate), the rotor-speed pattern of its
# acceleration, and that acceleration per rad/s of the pattern (hover speed W: a force b W^2 moves by 2 b W dW)
def _channel_map(ch, v, om):
    b, L = v.lift_coeff, v.arm_m
    if ch == "lateral":  # x, vx, theta, q; rotors 3 up / 1 down pitch up: q' = L (f3 - f1) / Iyy
        return (0, 6, 4, 10), np.array([-1.0, 0.0, 1.0, 0.0]), 2.0 * 2.0 * b * om * L / v.iyy_kgm2
    if ch == "vertical":  # all four: z'' = sum f / m
        return (2, 8), np.ones(4), 4.0 * 2.0 * b * om / v.mass_kg
    return (5, 11), np.array([-1.0, 1.0, -1.0, 1.0]), 4.0 * 2.0 * v.drag_coeff * om / v.izz_kgm2


@pytest.mark.parametrize("ch", mg.CHANNELS)
def test_channel_plants_match_the_plant_kernel(vehicle, P_free, hover_radps, ch):
    """Small perturbations of the paper plant over one period (sitl.plant.dynamics.step, 10 RK4 substeps, about hover)
    equal the channel's zero-order-hold model, states and rotor command alike; its open-loop eigenvalues are the
    integrators and the rotor lag."""
    om, eps = hover_radps, 1e-4
    idx, pattern, k_acc = _channel_map(ch, vehicle, om)
    names, Ad, Bd, _ = mg.channel_model(gains("stc"), ch, sliding=(SlidingLinear(1, 1, 0, 1, 0, 0),) * 2,
                                        tc_s=vehicle.rotor_tc_s).plant()
    s0 = dyn.initial_state(dyn.MODEL_PAPER, (0.0, 0.0, 5.0), 0.0, om)

    def flown(ds, dcmd):
        S = (s0 + ds)[None, :].copy()
        U = dyn.healthy_inputs(1)
        U[0, 0:4] = om + dcmd
        dyn.step(dyn.MODEL_PAPER, S, P_free, U, TS, 10)
        d = S[0] - s0
        return np.array([d[i] for i in idx] + [k_acc * (d[12:16] @ pattern) / (pattern @ pattern)])

    def state(ds):
        return np.array([ds[i] for i in idx] + [k_acc * (ds[12:16] @ pattern) / (pattern @ pattern)])

    for j in range(len(names) + 1):
        ds, dcmd = np.zeros(dyn.NS_PAPER), np.zeros(4)
        if j < len(idx):
            ds[idx[j]] = eps
        elif j == len(idx):
            ds[12:16] = eps * pattern
        else:
            dcmd = eps * pattern
        lin = Ad @ state(ds) + Bd * k_acc * (dcmd @ pattern) / (pattern @ pattern)
        assert_allclose(flown(ds, dcmd), lin, atol=1e-4 * np.abs(lin).max(), err_msg=f"{ch} perturbation {j}")
    # the eigenvalues through the characteristic polynomial det(zI - Ad) = (z - 1)^(n-1) (z - exp(-Ts/tc)) at n + 1
    # points: the integrators form a Jordan block, whose computed eigenvalues move by (EPS ||Ad||)^(1/n), 1e-4, as
    # soon as expm leaves a rounding below the diagonal; the determinant moves by cond x EPS only
    n = len(names)
    lag = math.exp(-TS / vehicle.rotor_tc_s)
    dAd = roundings(n + 2, np.linalg.norm(Ad))     # expm(M Ts)'s error (expm_atol): expm_cond(M Ts) < 1 here
    wrong = Ad.copy()
    wrong[-1, -1] *= 1.0 + 1e-6                      # a rotor lag 1 ppm off: the check below must reject it
    for z in 1.0 + 0.5 * np.exp(2j * np.pi * np.arange(n + 1) / (n + 1)):
        Z = z * np.eye(n) - Ad
        want = (z - 1.0) ** (n - 1) * (z - lag)
        # LU's n roundings times cond(Z), plus Ad's error through ||Z^-1|| (first order), plus exp's and the product's
        rtol = roundings(n, np.linalg.cond(Z)) + np.linalg.norm(np.linalg.inv(Z), 2) * dAd + roundings(n + 2)
        assert abs(np.linalg.det(Z) - want) <= rtol * abs(want), (ch, z)
        assert abs(np.linalg.det(z * np.eye(n) - wrong) - want) > rtol * abs(want), (ch, z)


@pytest.mark.parametrize("law", ["stc", "nftstc"])
@pytest.mark.parametrize("loop", [0, ctl.G_ROT])
def test_tangent_surrogate_matches_sliding_axis(law, loop):
    """Where sliding_axis is smooth (e, de != 0), its finite-difference Jacobian equals `tangent_sliding`:
    sigma = g_e e + g_ed de, u_eq = -h_e e - h_ed de, d u_st / d sigma = -k_sigma."""
    G = gains(law)
    surface = int(G[ctl.G_SURFACE])
    e0, ed0, h = 0.3, -0.2, 1e-7
    sl = mg.tangent_sliding(G, loop, e0, ed0)

    def f(e, ed):
        sig, ueq, ust, _ = ctl.sliding_axis(surface, G, loop, e, ed, 0.0, 0.0, TS)
        return np.array([sig, ueq, ust])

    de = (f(e0 + h, ed0) - f(e0 - h, ed0)) / (2 * h)
    ded = (f(e0, ed0 + h) - f(e0, ed0 - h)) / (2 * h)
    assert_allclose([de[0], ded[0]], [sl.g_e, sl.g_ed], rtol=1e-6)
    assert_allclose([de[1], ded[1]], [-sl.h_e, -sl.h_ed], rtol=1e-6)
    assert_allclose([de[2], ded[2]], [-sl.k_sigma * sl.g_e, -sl.k_sigma * sl.g_ed], rtol=1e-6)


def fly_delayed(G, P, hover, n, dx0, delay, comp=None):
    """The real kernels in closed loop at hover (reference (0, 0, 5)), the commands delayed by `delay` periods
    (the compensated delay `comp` written into C_DELAY), after a perturbation dx0 of the paper state at k = 0
    (the controller first settled on the unperturbed hover): x, theta per step."""
    S = dyn.initial_state(dyn.MODEL_PAPER, (0.0, 0.0, 5.0), 0.0, hover)[None, :].copy()
    U = dyn.healthy_inputs(1)
    U[0, 0:4] = hover
    T = np.zeros((1, dyn.NT))
    C, Y, R, W, D = controller_buffers()
    R[0, 2] = 5.0
    C[0, ctl.C_DELAY] = delay if comp is None else comp
    dyn.observe(dyn.MODEL_PAPER, S, P, U, T)
    measurement_from_truth(T, Y)
    for _ in range(50):  # settle every controller state on the hover equilibrium
        ctl.step(G, C, Y, R, W, D)
    queue = [W[0].copy()] * delay
    S[0] += dx0
    out = np.empty((n, 2))
    for k in range(n):
        dyn.observe(dyn.MODEL_PAPER, S, P, U, T)
        measurement_from_truth(T, Y)
        out[k] = T[0, dyn.T_POS], T[0, dyn.T_ETA + 1]
        ctl.step(G, C, Y, R, W, D)
        queue.append(W[0].copy())
        U[0, 0:4] = queue.pop(0)
        dyn.step(dyn.MODEL_PAPER, S, P, U, TS, 10)
    return out


def linear_flight(model, delay, n, v0):
    names, A, *_ = model.closed_loop(0, delay)
    z = np.zeros(len(names))
    z[names.index("v")] = v0
    out = np.empty((n, 2))
    for k in range(n):
        out[k] = z[names.index("x")], z[names.index("th")]
        z = A @ z
    return out


@pytest.mark.parametrize("profile,delay", [("paper", 0), ("paper", 4), ("robust", 6)])
def test_linear_loop_predicts_the_kernels(P_free, hover_radps, vehicle, profile, delay):
    """L1-STC with k1 = k2 = 0 is linear but for the feedback linearization: a 1 mm/s step of X velocity flown by
    the real kernels (control.step on the paper plant, commands delayed, the robust profile compensating the delay
    it is told) follows the lateral channel's linear model within 0.5 % over 3 s, also where the delay makes it
    grow (one period of delay more or less is off by 15 % or more)."""
    G = gains("l1-stc", profile, delay_periods=float(delay))
    G[ctl.G_K1] = G[ctl.G_K2] = G[ctl.G_ROT + ctl.G_K1] = G[ctl.G_ROT + ctl.G_K2] = 0.0
    sl = (SlidingLinear(G[ctl.G_SL], 1.0, 0.0, G[ctl.G_SL], 0.0, 0.0),
          SlidingLinear(G[ctl.G_ROT + ctl.G_SL], 1.0, 0.0, G[ctl.G_ROT + ctl.G_SL], 0.0, 0.0))
    model = mg.channel_model(G, "lateral", sliding=sl, comp_delay=delay if profile == "robust" else 0,
                             tc_s=vehicle.rotor_tc_s)
    n = 300
    dx0 = np.zeros(dyn.NS_PAPER)
    dx0[6] = 1e-3
    got = fly_delayed(G, P_free, hover_radps, n, dx0, delay)
    want = linear_flight(model, delay, n, 1e-3)
    scale = np.abs(want).max(axis=0)
    assert np.all(scale > 1e-5)
    assert_allclose(got / scale, want / scale, atol=0.005)


def test_paper_l1_laws_lose_stability_at_a_few_periods_and_robust_do_not():
    """At the wind scenario's operating amplitudes the paper L1 laws are unstable from 3-4 periods of loop delay
    (a one-way 20 ms link is 4), the sliding laws alone from 7-10; the robust profile with its delay compensated
    stays stable to the end of its buffer."""
    amp = {"l1-stc": (mg.Amplitudes(0.020, 0.055, 0.056), mg.Amplitudes(0.054, 0.75, 0.95)),
           "l1-nftstc": (mg.Amplitudes(0.024, 0.079, 0.064), mg.Amplitudes(0.078, 0.84, 1.03))}
    for law, (at, ar) in amp.items():
        paper = mg.delay_margin(mg.channel_model(gains(law), "lateral", at, ar))
        assert 1 <= paper <= 3
        robust = mg.channel_model(gains(law, "robust"), "lateral", at, ar)
        assert mg.delay_margin(robust, ctl.NBUF - 1, matched=True) == ctl.NBUF - 1


def test_bounded_margin_is_converged_in_its_amplitude_grid():
    """NFTSTC's yaw loop (one loop: cheap) at the wind flight's amplitudes: the bound over amplitudes is at least
    the operating point's margin (scale 1 is tried) and exceeds it (the sliding gains fall with the amplitude);
    the grid twice as fine gives the same bound, a subset of the grid (the old factors of ~3) no more; a limit
    that admits only the operating amplitude gives the operating point's margin."""
    G = gains("nftstc")
    at, ar = mg.Amplitudes(0.41, 0.24, 0.80), mg.Amplitudes(0.0135, 0.140, 0.154)
    at_point = mg.delay_margin(mg.channel_model(G, "yaw", at, ar))
    bound = mg.bounded_margin(G, "yaw", at, ar)
    assert bound > at_point
    finer = tuple(10.0 ** (k / 20.0) for k in range(61))
    assert mg.bounded_margin(G, "yaw", at, ar, scales=finer) == bound
    assert mg.bounded_margin(G, "yaw", at, ar, scales=mg.AMPLITUDE_SCALES[::5]) <= bound
    assert mg.bounded_margin(G, "yaw", at, ar, limits=(math.inf, 1.1 * ar.e)) == at_point


def test_lead_keeps_the_command_noise_within_the_unled_filters_at_sigma1():
    """The robust profile's lead fades with the velocity noise so that, at every noise level up to sigma1, the
    model's command noise is no more than the unled filter's at sigma1 (the budget the profile flies 4 sigma1
    with): the default fade-out lead_noise_mps keeps it for both L1 laws; one 1.5 times as late does not. With
    the delay compensated the lead leaves the loop stable to the end of the buffer."""
    sigma1 = np.array([0.02, 0.05, 0.005, 0.01])
    amp = {"l1-stc": (mg.Amplitudes(0.017, 0.058, 0.060), mg.Amplitudes(0.037, 0.33, 0.53)),
           "l1-nftstc": (mg.Amplitudes(0.023, 0.095, 0.077), mg.Amplitudes(0.051, 0.35, 0.50))}
    limit = ControllerParams().robust.lead_noise_mps

    def worst(G, at, ar):
        return max(mg.noise_response(mg.channel_model(G, "lateral", at, ar, velocity_noise_mps=k * sigma1[1]), 0,
                                     k * sigma1)["u"] for k in np.linspace(0.0, 1.0, 21))
    late = []
    for law, (at, ar) in amp.items():
        budget = mg.noise_response(mg.channel_model(gains(law, "robust", l1_lead_s=0.0), "lateral", at, ar), 0,
                                   sigma1)["u"]
        # no slack: the largest is at k = 1, past the fade-out (0.03 < 0.05 m/s), where the model is the budget's
        # own (lead 0) and so the same computation to the bit; the lead's own levels stay below 0.96 budget
        assert worst(gains(law, "robust"), at, ar) <= budget
        late.append(worst(gains(law, "robust", lead_noise_mps=1.5 * limit), at, ar) / budget)
        m = mg.channel_model(gains(law, "robust"), "lateral", at, ar)
        assert mg.delay_margin(m, ctl.NBUF - 1, matched=True) == ctl.NBUF - 1
    assert max(late) > 1.05
