"""Potential-field guidance: gradient signs, exact acceleration, clearance around an obstacle."""
import math

import numpy as np
import pytest

from autopilot.navigator.reference import CircleReference
from autopilot.navigator.guidance import GuidanceConfig, GuidedReference, acceleration, velocity
from l1quad.config import ConfigError

from numerics import roundings

CFG = GuidanceConfig()


def test_attraction_points_to_the_target_and_is_bounded_by_cs():
    v = velocity((10.0, 0.0, 0.0), (0.0, 0.0, 0.0), CFG, [])
    assert v[0] < 0 and v[1] == 0 and v[2] == 0
    assert math.hypot(*v) < CFG.c_s_mps
    assert math.hypot(*velocity((1e4, 0, 0), (0, 0, 0), CFG, [])) == pytest.approx(CFG.c_s_mps, rel=1e-6)


def test_repulsion_points_away_from_the_obstacle():
    v = velocity((1.0, 0.0, 5.0), (1.0, 0.0, 5.0), CFG, [((0.0, 0.0, 0.0), 1.0)])
    assert v[0] > 0 and v[1] == 0.0   # y = 0 for the vehicle, the goal and the obstacle: exactly 0


def test_acceleration_is_the_time_derivative_of_velocity_along_the_motion():
    obs = [((0.3, 0.2, 0.0), 1.0)]
    p = np.array([1.0, -0.5, 4.0])
    tgt = np.array([2.0, 1.0, 5.0])
    tv = np.array([0.3, -0.2, 0.1])
    v = np.array(velocity(p, tgt, CFG, obs))
    a = acceleration(p, tgt, tv, v, CFG, obs)
    h = 1e-6
    v2 = np.array(velocity(p + h * v, tgt + h * tv, CFG, obs))
    np.testing.assert_allclose(a, (v2 - v) / h, rtol=1e-4, atol=1e-6)


def test_guide_point_goes_around_an_obstacle_on_the_circle():
    obs = [((0.0, -5.0, 5.0), 1.0)]
    g = GuidedReference(CircleReference(), CFG, obs)
    dmin = min(math.dist(g.sample(k * 0.01)[0][:2], obs[0][0][:2]) for k in range(3000))
    assert dmin > 1.2  # keeps clear of the 1 m radius
    p_end = g.sample(30.0)[0]
    assert math.dist(p_end, CircleReference().sample(30.0)[0]) < 1.0  # and rejoins the reference


# -- where the gradients are evaluated (GuidanceConfig.gradient_at) ---------------------------------------------------

VEH = GuidanceConfig(gradient_at="vehicle")


class _Fixed:
    """A target that stands still."""

    def __init__(self, p):
        self.p = tuple(p)

    def sample(self, t, pos=None):
        return self.p, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0


def test_vehicle_reading_uses_the_measured_position():
    """v_d = -grad U at the vehicle; over a step p_d moves by h v_d at the last measured position (held)."""
    obs = [((0.0, -5.0, 5.0), 1.0)]
    target = _Fixed((3.0, -4.0, 5.0))
    g = GuidedReference(target, VEH, obs, start=(0.0, 0.0, 0.0))
    x0 = (0.5, -3.5, 4.0)
    p, v, a, _ = g.sample(0.0, x0)
    assert p == (0.0, 0.0, 0.0)
    np.testing.assert_allclose(v, velocity(x0, target.p, VEH, obs), rtol=0, atol=0)
    np.testing.assert_allclose(a, (0.0, 0.0, 0.0), atol=0)                   # the vehicle has not moved yet
    x1 = (0.6, -3.4, 4.1)
    p, v, a, _ = g.sample(0.01, x1)
    np.testing.assert_allclose(p, 0.01 * np.array(velocity(x0, target.p, VEH, obs)), rtol=roundings(2))  # start+h v
    np.testing.assert_allclose(v, velocity(x1, target.p, VEH, obs), rtol=0, atol=0)
    moving = (np.array(x1) - x0) / 0.01
    # moving = (x1 - x0) / h rounds on |x| <= 4.1 over h = 0.01, ~2 x 4.1 / 0.01 / |moving| = 50 EPS of it, here and
    # in the code; the acceleration is linear in it
    np.testing.assert_allclose(a, acceleration(x1, target.p, (0, 0, 0), moving, VEH, obs), rtol=roundings(128))


def test_vehicle_reading_on_a_perfect_tracker_is_the_guide_reading():
    """A vehicle on the guide point (one step behind it) makes both readings the same reference, to within a few
    steps of the top guide speed (5 h C_s = 0.1 m) over the whole avoidance."""
    obs = [((0.0, -5.0, 5.0), 1.0)]
    guide = GuidedReference(CircleReference(), CFG, obs)
    veh = GuidedReference(CircleReference(), VEH, obs)
    p_v = (0.0, 0.0, 0.0)
    worst = 0.0
    for k in range(3000):
        p_g = guide.sample(k * 0.01)[0]
        p_v = veh.sample(k * 0.01, p_v)[0]
        worst = max(worst, math.dist(p_g, p_v))
    assert worst < 5 * 0.01 * CFG.c_s_mps


def test_vehicle_reading_needs_the_position():
    g = GuidedReference(CircleReference(), VEH, [])
    with pytest.raises(ConfigError, match="gradient_at"):
        g.sample(0.0, None)


def test_the_sweep_flies_the_vehicle_reading_each_vehicle_on_its_own_reference():
    """The vehicle reading makes the reference depend on the vehicle: each vehicle of a batch gets its own (no
    shared reference), and a sweep row equals the in-process run of its seed."""
    from ground.campaign import batch, inprocess
    from ground import run as grun, scenario as scen
    sc = scen.load("avoidance", ['guidance.gradient_at="vehicle"', "periodic.enabled=true"], duration_s=3.0)
    rows = batch.run_batch(sc, "stc", [1, 2])
    for r in rows:
        sci = scen.with_seed(sc, r["seed"])
        truth, control, summ = inprocess.run(sci, "stc")
        assert r["ise"] == grun.score_run(sci, "stc", truth, control, summ["status"])["ise"]
    with pytest.raises(ConfigError, match="gradient_at"):
        scen.load("avoidance", ['guidance.gradient_at="everywhere"'])


def test_in_process_flies_both_readings_and_they_differ():
    from ground.campaign import inprocess
    from ground import scenario as scen
    ref = {}
    for at in ("guide", "vehicle"):
        sc = scen.load("avoidance", [f'guidance.gradient_at="{at}"'], duration_s=16.0)
        truth, control, summ = inprocess.run(sc, "stc")
        assert summ["status"] == "done"
        ref[at] = control[:, 1:4]
    assert not np.array_equal(ref["guide"], ref["vehicle"])
    assert np.abs(ref["guide"] - ref["vehicle"]).max() < 1.0       # the same guidance, read two ways


def test_gcs_parameter_carries_the_reading():
    """GUID_AT_VEH (0 guide point, 1 vehicle), set like any GUID_* parameter, reaches the commander's config."""
    from autopilot.flight import Autopilot
    from autopilot.gcs.server import GcsServer
    from autopilot.laws.params import ControllerParams
    from ground.missions import scenario_plans
    from ground import scenario as scen
    srv = GcsServer([], Autopilot(ControllerParams()))
    try:
        assert srv.params.get("GUID_AT_VEH") == 0 and srv.commander.guidance_cfg.gradient_at == "guide"
        ok, why = srv.params.set("GUID_AT_VEH", 1)
        assert ok, why
        assert srv.commander.guidance_cfg.gradient_at == "vehicle"
        assert srv.commander.guidance_cfg.c_r_m2ps == srv.params.get("GUID_CR")
    finally:
        srv.close()
    sc = scen.load("avoidance", ['guidance.gradient_at="vehicle"'])
    assert scenario_plans(sc)[2]["GUID_AT_VEH"] == 1
    assert scenario_plans(scen.load("avoidance"))[2]["GUID_AT_VEH"] == 0
