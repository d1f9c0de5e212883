"""The robust profile in autopilot.laws.control: it reduces exactly to the paper with its elements off, flies a
compensated loop delay that the paper profile does not survive, predicts the state the command will act on, leads
its translation filter only on a clean velocity measurement, and autopilot.laws.delay measures that delay from TIMESYNC
round trips."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from numpy.testing import assert_allclose

from autopilot.laws import control as ctl
from autopilot.laws.delay import LoopDelayBank, LoopDelayEstimator
from autopilot.laws.layout import NOISE_STATE
from autopilot.laws.noiseest import noise_gains, velocity_noise
from autopilot.laws.params import ControllerParams, RobustParams, gain_vector, with_controller
from sitl.plant import dynamics as dyn

from conftest import controller_buffers, measurement_from_truth
from numerics import roundings

TS = 0.01


def params(law, profile="paper", **robust):
    p = with_controller(ControllerParams(), law)
    return dataclasses.replace(p, profile=profile, robust=dataclasses.replace(p.robust, **robust))


def fly(G, P, hover, n, delay=0, p0=(0.0, 0.0, 5.0), ref=(0.0, 0.0, 5.0), F=None, comp=None):
    """The kernels in closed loop on the paper plant, commands delayed `delay` periods (C_DELAY = comp, default
    the delay); returns the truth positions and the diagnostics per step."""
    S = dyn.initial_state(dyn.MODEL_PAPER, pos=p0, rotor_radps=hover)[None, :].copy()
    U = dyn.healthy_inputs(1)
    U[0, 0:4] = hover
    if F is not None:
        U[0, dyn.U_FEXT:dyn.U_FEXT + 3] = F
    T = np.zeros((1, dyn.NT))
    C, Y, R, W, D = controller_buffers()
    R[0, 0:3] = ref
    queue = [np.full(4, hover)] * delay
    pos, diag = np.empty((n, 3)), np.empty((n, ctl.ND))
    for k in range(n):
        C[0, ctl.C_DELAY] = delay if comp is None else comp
        dyn.observe(dyn.MODEL_PAPER, S, P, U, T)
        measurement_from_truth(T, Y)
        pos[k] = T[0, 0:3]
        ctl.step(G, C, Y, R, W, D)
        diag[k] = D[0]
        queue.append(W[0].copy())
        U[0, 0:4] = queue.pop(0)
        dyn.step(dyn.MODEL_PAPER, S, P, U, TS, 10)
    return pos, diag


@pytest.mark.parametrize("law", ["stc", "nftstc", "l1-stc", "l1-nftstc"])
def test_robust_with_every_element_off_is_the_paper_bit_for_bit(P, hover_radps, law):
    """profile robust with the filter, predictor inputs, second filter stage, blend and compensation off and
    Table 2's omega_c: the same rotor commands and diagnostics as the paper profile, exactly, over 5 s from 2 m
    away with a disturbance (the paper's arithmetic is untouched by the robust code)."""
    off = dict(rate_tau_s=0.0, l1_input_translation=0, l1_input_rotation=0, l1_filter_order=1,
               l1_blend_radps=0.0, delay_compensation=0, translation_omega_c=10.0, l1_lead_s=0.0)
    paper = fly(gain_vector(params(law)), P, hover_radps, 500, p0=(2.0, -1.0, 4.0), F=np.array([2.0, 1.0, 0.0]))
    robust = fly(gain_vector(params(law, "robust", **off)), P, hover_radps, 500, p0=(2.0, -1.0, 4.0),
                 F=np.array([2.0, 1.0, 0.0]))
    assert np.array_equal(paper[0], robust[0]) and np.array_equal(paper[1], robust[1])


def test_paper_profile_packs_no_robust_element():
    G = gain_vector(params("l1-nftstc", "paper", rate_tau_s=0.5, delay_periods=3.0))
    for i in (ctl.G_RATE_TAU, ctl.G_L1IN_P, ctl.G_L1IN_E, ctl.G_SMITH, ctl.G_BLEND_WB, ctl.G_LEAD_P):
        assert G[i] == 0.0
    assert G[ctl.G_L1ORD_P] == 1.0 and G[ctl.G_DELAY] == -1.0 and G[ctl.G_WC] == 10.0


@pytest.mark.parametrize("law", ["l1-stc", "l1-nftstc"])
def test_robust_l1_holds_a_disturbance_through_a_loop_delay(P, hover_radps, vehicle, law):
    """12 periods of loop delay (a 60 ms one-way link) and a constant 4 N push: the robust profile, told the
    delay, holds the position within 2 cm and estimates the push (d_hat -> F/m, e^(-a_s T_s) of it as the
    discrete law settles); the paper profile loses the vehicle."""
    F = np.array([4.0, -2.0, 0.0])
    pos, diag = fly(gain_vector(params(law, "robust")), P, hover_radps, 2000, delay=12, F=F)
    assert np.abs(pos[-500:] - [0.0, 0.0, 5.0]).max() < 0.02
    k = np.exp(-5.0 * TS)
    assert_allclose(diag[-500:, ctl.D_DHP:ctl.D_DHP + 2].mean(axis=0), k * F[:2] / vehicle.mass_kg, rtol=0.05)
    paper, _ = fly(gain_vector(params(law)), P, hover_radps, 2000, delay=12, F=F)
    assert not np.all(np.abs(paper - [0.0, 0.0, 5.0]) < 1.0)


def test_prediction_is_the_state_the_command_acts_on(P, hover_radps):
    """With the compensation on, the error the sliding terms see at step k is that of the state at k + D (the
    command's time): over a 1 m move with D = 10, within 3 % of how far the vehicle moves in those D periods."""
    d = 10
    pos, diag = fly(gain_vector(params("l1-nftstc", "robust")), P, hover_radps, 600, delay=d, p0=(1.0, 0.0, 5.0))
    predicted = diag[:-d, ctl.D_EP]  # the reference is X = 0: the predicted X
    actual = pos[d:, 0]
    moved = np.abs(pos[d:, 0] - pos[:-d, 0])
    k = slice(50, 400)  # after the first buffered periods, while it moves
    assert moved[k].max() > 0.05
    assert np.abs(predicted[k] - actual[k]).max() < 0.03 * moved[k].max()
    # without the compensation the sliding terms see the measurement itself
    pos0, diag0 = fly(gain_vector(params("l1-nftstc", "robust", delay_compensation=0)), P, hover_radps, 600,
                      delay=d, p0=(1.0, 0.0, 5.0))
    assert np.array_equal(diag0[:, ctl.D_EP], pos0[:, 0])


# ---------------------------------------------------------------- the loop delay, measured

def test_delay_estimator_reads_the_round_trip_in_periods():
    """Round trips of exactly D periods on the autopilot's clock give D; jitter of a period on a minority of them
    does not move the median; requests from the other side and answers from the future are ignored."""
    est = LoopDelayEstimator(TS, window=9)
    assert est.periods is None
    for k in range(20):
        tc1, ts1 = est.request(k * 10_000)
        assert tc1 == 0 and ts1 == k * 10_000_000
        assert est.on_timesync(7, ts1, k * 10_000 + 120_000)
    assert est.periods == 12
    for k in range(4):  # a third of the window one period longer
        est.on_timesync(7, k * 10_000_000, k * 10_000 + 130_000)
    assert est.periods == 12
    assert not est.on_timesync(0, 5, 10_000)  # a request, not an answer
    assert not est.on_timesync(7, 10**12, 10_000)  # an answer from the future
    assert est.ignored == 1


def test_delay_estimator_is_the_median_of_its_window_after_every_answer(rng):
    """The estimate kept between answers is the definition's: the rounded median of the last `window` round trips
    (oracle: numpy over the same window), through runs of repeated samples (the lockstep case) and changes."""
    import statistics
    est = LoopDelayEstimator(TS, window=7)
    rtts = []
    for _ in range(300):
        rtt = 10_000 * int(rng.choice([3, 3, 3, 4, 12, 13])) + int(rng.choice([0, 0, 2_500]))
        assert est.on_timesync(1, 0, rtt)
        rtts.append(rtt)
        want = int(statistics.median(rtts[-7:]) / 10_000 + 0.5)
        assert est.periods == min(want, ctl.NBUF - 1) == int(np.median(rtts[-7:]) / 10_000 + 0.5)


def test_a_bank_of_estimators_keeps_each_vehicles_window(rng):
    """LoopDelayBank over interleaved messages of 5 vehicles (requests and answers from the future among them)
    against the definition per vehicle (oracle: statistics.median of that vehicle's last 7 round trips, less the
    reply's lag, within [0, NBUF - 1]), after every batch of messages."""
    import statistics
    n, window, lag = 5, 7, 1
    bank = LoopDelayBank(TS, n, window=window, reply_lag_periods=lag)
    rtts, ignored = [[] for _ in range(n)], [0] * n
    for _ in range(60):
        m = int(rng.integers(1, 12))
        who = rng.integers(0, n, m)
        tc1 = rng.choice([0, 5, 5, 5], m)
        ts1 = rng.integers(0, 2_000_000, m) * 1000
        now = rng.integers(0, 2_200_000, m)  # some before their request: from the future
        added = bank.on_timesync(who, tc1, ts1, now)
        for j, (i, a, b, c) in enumerate(zip(who.tolist(), tc1.tolist(), ts1.tolist(), now.tolist())):
            rtt = c - b / 1000.0
            assert added[j] == (a != 0 and rtt >= 0.0)
            if a != 0 and rtt >= 0.0:
                rtts[i].append(rtt)
            elif a != 0:
                ignored[i] += 1
        want = [min(max(int(statistics.median(r[-window:]) / 10_000 + 0.5) - lag, 0), ctl.NBUF - 1) if r else -1
                for r in rtts]
        assert bank.periods.tolist() == want
    assert bank.answers.tolist() == [len(r) for r in rtts] and bank.ignored.tolist() == ignored
    assert sum(ignored) > 0 and min(len(r) for r in rtts) > window


def test_delay_estimator_caps_at_the_buffer_and_checks_its_inputs():
    est = LoopDelayEstimator(TS)
    est.on_timesync(1, 0, 10_000_000)
    assert est.periods == ctl.NBUF - 1
    with pytest.raises(ValueError):
        LoopDelayEstimator(0.0)
    with pytest.raises(ValueError):
        LoopDelayEstimator(TS, window=0)


def test_robust_params_validate_through_the_config_loader():
    from l1quad.config import ConfigError, build
    with pytest.raises(ConfigError):
        build(ControllerParams, {"profile": "fast"}, "test")
    p = build(ControllerParams, {"profile": "robust", "robust": {"delay_periods": 12.0}}, "test")
    assert p.profile == "robust" and p.robust == dataclasses.replace(RobustParams(), delay_periods=12.0)
    assert gain_vector(p)[ctl.G_DELAY] == 12.0


def test_switching_to_the_robust_profile_in_flight_is_bumpless(P, hover_radps):
    """A GCS may switch CTRL_PROFILE in flight without a reset: the robust memory (wrench history, lag model,
    second filter stage) starts from hover and the vehicle, holding under a push, moves by less than 5 mm."""
    S = dyn.initial_state(dyn.MODEL_PAPER, pos=(0.0, 0.0, 5.0), rotor_radps=hover_radps)[None, :].copy()
    U = dyn.healthy_inputs(1)
    U[0, dyn.U_FEXT:dyn.U_FEXT + 3] = (3.0, 0.0, 0.0)
    T = np.zeros((1, dyn.NT))
    C, Y, R, W, D = controller_buffers()
    R[0, 2] = 5.0
    paper, robust = gain_vector(params("l1-nftstc")), gain_vector(params("l1-nftstc", "robust"))
    pos = []
    for k in range(1500):
        dyn.observe(dyn.MODEL_PAPER, S, P, U, T)
        measurement_from_truth(T, Y)
        pos.append(T[0, 0:3].copy())
        ctl.step(paper if k < 1000 else robust, C, Y, R, W, D)
        U[0, 0:4] = W[0]
        dyn.step(dyn.MODEL_PAPER, S, P, U, TS, 10)
    pos = np.array(pos)
    assert np.abs(pos[1000:] - pos[999]).max() < 5e-3


def test_velocity_noise_is_read_from_second_differences(rng):
    """`autopilot.laws.noiseest.velocity_noise`: one step from a zero estimate is (1 - e^(-T_s / 50 ms)) r^2 / 18, r
    the second difference pooled over the axes; a velocity at constant acceleration reads 0 (its second
    difference vanishes); white noise of sigma reads no less than sigma and less than twice it (the estimate rises
    within 50 ms and falls over 1 s, so it rides on the noise's peaks: conservative)."""
    st = np.zeros(NOISE_STATE)
    st[0:6] = [1.0, 2.0, 3.0, 0.5, 1.0, 1.0]
    r2 = (2.0 - 2.0 + 0.5) ** 2 + (1.0 - 4.0 + 1.0) ** 2 + (4.0 - 6.0 + 1.0) ** 2
    est = velocity_noise(st, np.array([2.0, 1.0, 4.0]), noise_gains(TS))
    # ~8 roundings each side, and 1 - e^-0.2 (0.18) amplifies exp's rounding 4.5x: 16
    assert_allclose(est ** 2, (1.0 - np.exp(-TS / 0.05)) * r2 / 18.0, rtol=roundings(16))
    assert_allclose(st[0:6], [2.0, 1.0, 4.0, 1.0, 2.0, 3.0])
    accel = np.array([0.3, -0.2, 0.1])
    st = np.zeros(NOISE_STATE)
    st[0:3], st[3:6] = 1.0 - accel * TS, 1.0 - 2.0 * accel * TS
    # the second difference of values <= 1.9 is ~8 roundings of them (the estimate: their RMS / sqrt(18), less)
    assert max(velocity_noise(st, accel * k * TS + 1.0, noise_gains(TS)) for k in range(300)) < roundings(8, 2.0)
    sigma = 0.05
    st = np.zeros(NOISE_STATE)
    reads = np.array([velocity_noise(st, rng.normal(0.0, sigma, 3), noise_gains(TS)) for k in range(1000)])
    assert sigma <= np.median(reads[500:]) < 2.0 * sigma


def test_lead_acts_on_a_clean_measurement_and_fades_with_the_noise():
    """u_L1 of the translation loop is -(s2 + lead omega_c (s1 - s2)) of the filter stages s1, s2 after the
    step, the lead l1_lead_s times 1 - noise / lead_noise_mps: whole on a clean measurement (the estimate 0),
    half at half the limit, none beyond it."""
    rb = RobustParams()
    G = gain_vector(params("l1-nftstc", "robust"))
    for noise, share in ((0.0, 1.0), (0.5 * rb.lead_noise_mps, 0.5), (2.0 * rb.lead_noise_mps, 0.0)):
        C, Y, R, W, D = controller_buffers()
        C[0, ctl.C_INIT] = C[0, ctl.C_RINIT] = 1.0
        C[0, ctl.C_LPF_P:ctl.C_LPF_P + 3] = [0.3, -0.2, 0.1]  # filter stages apart: the lead shows
        C[0, ctl.C_LPF2_P:ctl.C_LPF2_P + 3] = [0.1, 0.1, -0.1]
        Y[0, 2], R[0, 2] = 5.0, 5.0
        C[0, ctl.C_VNOISE:ctl.C_VNOISE + 6] = 0.0  # a still vehicle: this step's second difference is 0
        C[0, ctl.C_VNOISE + 6] = noise ** 2 / np.exp(-TS / 1.0)  # falls to noise^2 in this step
        ctl.step(G, C, Y, R, W, D)
        s1, s2 = C[0, ctl.C_LPF_P:ctl.C_LPF_P + 3], C[0, ctl.C_LPF2_P:ctl.C_LPF2_P + 3]
        lead = rb.l1_lead_s * rb.translation_omega_c * share
        # 3 operations each side, and the share's sqrt of the noise estimate: ~8 roundings on the terms' size
        atol = roundings(8, np.max(np.abs(s2) + abs(lead) * (np.abs(s1) + np.abs(s2))))
        assert_allclose(D[0, ctl.D_UL1P:ctl.D_UL1P + 3], -(s2 + lead * (s1 - s2)), rtol=0, atol=atol)
