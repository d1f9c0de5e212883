"""Scoring: ISE/IAE against analytic integrals, divergence detection, obstacle clearance."""
import numpy as np
import pytest

from ground import scoring
from l1quad.telemetry import CONTROL_FIELDS, CONTROL_INDEX as CI, TRUTH_FIELDS, TRUTH_INDEX as TI


def _arrays(err_fn, n=1000, ts=0.01):
    truth = np.zeros((n, len(TRUTH_FIELDS)))
    control = np.zeros((n, len(CONTROL_FIELDS)))
    t = np.arange(n) * ts
    truth[:, 0] = control[:, 0] = np.round(t * 1e6)
    truth[:, TI["quat_w"]] = 1.0
    truth[:, TI["pos_m_x"]] = err_fn(t)
    return truth, control, t


def test_ise_iae_match_analytic_integrals_of_exponential_error():
    truth, control, t = _arrays(lambda t: 7.0 * np.exp(-t / 2.0), n=4000)
    m = scoring.score(truth, control, 0.01)
    # integral of 49 e^{-t} over [0, 40) and of 7 e^{-t/2}; rectangle rule at 0.01 s adds ~ f(0) dt / 2
    np.testing.assert_allclose(m["ise"], 49.0 * 1.0, rtol=0.01)
    np.testing.assert_allclose(m["iae"], 7.0 * 2.0, rtol=0.01)
    assert m["max_error_m"] == pytest.approx(7.0)
    assert not m["diverged"] and m["diverged_at_s"] is None
    assert m["samples"] == 4000


def test_divergence_on_error_and_on_tilt():
    truth, control, t = _arrays(lambda t: np.where(t > 5.0, 25.0, 0.0))
    m = scoring.score(truth, control, 0.01)
    assert m["diverged"] and m["diverged_at_s"] == pytest.approx(5.01)
    truth, control, t = _arrays(lambda t: 0.0 * t)
    flip = t >= 3.0
    truth[flip, TI["quat_w"]] = 0.0
    truth[flip, TI["quat_x"]] = 1.0  # upside down
    m = scoring.score(truth, control, 0.01)
    assert m["diverged"] and m["diverged_at_s"] == pytest.approx(3.0)
    assert m["max_tilt_deg"] == pytest.approx(180.0)


def test_join_drops_unmatched_samples():
    truth, control, t = _arrays(lambda t: 1.0 + 0 * t, n=100)
    m = scoring.score(truth[::2], control, 0.01)
    assert m["samples"] == 50


def test_clearance_and_collision():
    truth, control, t = _arrays(lambda t: t, n=500)  # x from 0 to 5 m
    m = scoring.score(truth, control, 0.01, obstacles=[((2.5, 0.5, 0.0), 1.0)])
    assert m["min_obstacle_distance_m"] == pytest.approx(0.5, abs=0.01)
    assert m["collided"]
    m = scoring.score(truth, control, 0.01, obstacles=[((2.5, 3.0, 0.0), 1.0)])
    assert not m["collided"]


def test_saturation_share():
    truth, control, t = _arrays(lambda t: 0 * t, n=100)
    control[:25, CI["saturated_rotors"]] = 1
    assert scoring.score(truth, control, 0.01)["rotor_saturation_pct"] == pytest.approx(25.0)


def test_error_norm_is_numpys_norm_bit_for_bit():
    """|e_p| column by column is np.linalg.norm(pos - ref, axis=1) to the bit (the definition it replaces), over
    magnitudes from 1e-160 to 1e150, signed zeros and non-finite entries."""
    rng = np.random.default_rng(23)
    scale = 10.0 ** rng.integers(-160, 150, size=(2, 5000, 3))
    scale[:, :2500] = 1.0  # terms of one size: the order of the sum shows (wide ones: the largest dominates)
    pos, ref = rng.standard_normal((2, 5000, 3)) * scale
    pos[:4] = [[0.0, -0.0, 0.0], [np.nan, 0.0, 1.0], [np.inf, 1.0, 0.0], [1.0, 1e-16, 1e-16]]
    ref[:4] = [[-0.0, 0.0, -0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
    got = scoring.error_norm(pos, ref)
    want = np.linalg.norm(pos - ref, axis=1)
    assert np.array_equal(got.view(np.int64), want.view(np.int64))


def test_score_steps_is_score_without_the_join():
    """The metrics from the joined steps' columns (strided views, as a sweep's recording holds them) are `score`'s,
    key for key and bit for bit, through a divergence and an obstacle."""
    truth, control, t = _arrays(lambda t: 0.01 * np.exp(1.5 * t), n=600)  # beyond 20 m at 5 s
    truth[:, TI["pos_m_y"]] = np.sin(t)
    control[:, CI["ref_pos_m_y"]] = np.cos(t)
    control[::7, CI["saturated_rotors"]] = 1.0
    kw = dict(obstacles=[((1.0, 0.5, 0.0), 0.3)], fault_time_s=2.0, goal_m=(1.0, 2.0, 3.0), sim_status="done")
    want = scoring.score(truth, control, 0.01, **kw)
    wide = np.zeros((600, 3, 9))  # the columns as views of a wider array, another vehicle between the rows
    wide[:, 1, :5] = truth[:, [TI["pos_m_x"], TI["pos_m_y"], TI["pos_m_z"], TI["quat_x"], TI["quat_y"]]]
    wide[:, 1, 5:] = control[:, [CI["ref_pos_m_x"], CI["ref_pos_m_y"], CI["ref_pos_m_z"], CI["saturated_rotors"]]]
    v = wide[:, 1]
    got = scoring.score_steps(truth[:, 0].copy(), v[:, 0:3], v[:, 5:8], v[:, 3], v[:, 4], v[:, 8], 0.01, **kw)
    assert want["diverged"] and want["min_obstacle_distance_m"] is not None
    assert list(got) == list(want)
    for k in want:
        assert got[k] == want[k] or (got[k] != got[k] and want[k] != want[k]), k
