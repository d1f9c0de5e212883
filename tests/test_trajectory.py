"""Mission trajectories: the timed plan reproduces the paper's circle; normal plans are smooth and reach items."""

import numpy as np
import pytest

from autopilot.navigator.reference import circle
from autopilot.navigator.trajectory import MissionTrajectory, item_position
from ground.missions import circle_plan
from l1quad.mavlink.mav import MAV
from l1quad.mavlink.mission import MissionItem

from numerics import roundings

HOME = (47.397742, 8.545594, 488.0)
L = MAV.MAV_FRAME_LOCAL_NED


def test_timed_circle_plan_is_the_papers_circle():
    tr = MissionTrajectory(circle_plan(5.0, 30.0, 5.0, 90.0), HOME, (0, 0, 0), 0.0, timed=True)
    for k in range(0, 9000, 7):
        t = k * 0.01
        p, v, a, _ = tr.sample(t)
        pp, vv, aa = circle(t)
        np.testing.assert_allclose(p + v + a, pp + vv + aa, atol=1e-4)  # speed travels as float32: 1e-7 relative


def _items():
    return [MissionItem.from_params(0, MAV.MAV_CMD_NAV_TAKEOFF, L, [0, 0, 0, 0, 0, 0, -5]),
            MissionItem.from_params(1, MAV.MAV_CMD_NAV_WAYPOINT, L, [1, 0, 0, 0, 10, 0, -5]),
            MissionItem.from_params(2, MAV.MAV_CMD_NAV_LOITER_TURNS, L, [1, 0, 3, 0, 10, 5, -5]),
            MissionItem.from_params(3, MAV.MAV_CMD_NAV_LAND, L, [0, 0, 0, 0, 0, 0, 0])]


def test_normal_mission_is_continuous_in_position_velocity_acceleration():
    tr = MissionTrajectory(_items(), HOME, (0, 0, 0), 0.0, speed_mps=2.0)
    h = 0.01
    rows = np.array([sum(tr.sample(k * h)[:3], ()) for k in range(8000)])
    jumps = np.abs(np.diff(rows, axis=0)).max(axis=0)
    # bounded change per step: no step in p, v or a (a jump would show as O(1) in one step)
    assert jumps[0:3].max() < 2.5 * h * 1.01
    assert jumps[3:6].max() < 0.1
    assert jumps[6:9].max() < 0.25
    assert tr.finished and tr.landed
    assert tr.reached == [0, 1, 2, 3]
    np.testing.assert_allclose(rows[-1, 0:3], (0, 0, 0), atol=roundings(4, 10.0))  # a + s (b - a), |a| <= 10 m


def test_velocity_is_the_derivative_of_position():
    tr = MissionTrajectory(_items(), HOME, (0, 0, 0), 0.0, speed_mps=2.0)
    h = 1e-3
    ps = [tr.sample(k * h) for k in range(20000)]
    p = np.array([s[0] for s in ps])
    v = np.array([s[1] for s in ps])
    a = np.array([s[2] for s in ps])
    np.testing.assert_allclose(np.gradient(p, h, axis=0)[1:-1], v[1:-1], atol=2e-3)
    np.testing.assert_allclose(np.gradient(v, h, axis=0)[1:-1], a[1:-1], atol=5e-2)


def test_segment_waits_for_the_vehicle_outside_the_acceptance_radius():
    tr = MissionTrajectory(_items()[:2], HOME, (0, 0, 0), 0.0, speed_mps=2.0)
    far = (0.0, 0.0, 0.0)  # the vehicle never leaves the ground
    for k in range(3000):
        p, v, a, _ = tr.sample(k * 0.01, far)
    assert tr.reached == [] and not tr.finished
    np.testing.assert_allclose(p, (0, 0, 5), atol=roundings(4, 5.0))  # it waits at the takeoff point (rounded)


def test_global_items_convert_about_home():
    it = MissionItem.from_params(0, MAV.MAV_CMD_NAV_WAYPOINT, MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                 [0, 0, 0, 0, HOME[0] + 1e-4, HOME[1], 10.0])
    x, y, z = item_position(it, HOME, (0, 0, 0))
    assert x == pytest.approx(11.13, abs=0.02) and y == pytest.approx(0.0, abs=1e-6) and z == pytest.approx(10.0)
    it = MissionItem.from_params(0, MAV.MAV_CMD_NAV_WAYPOINT, MAV.MAV_FRAME_GLOBAL_INT,
                                 [0, 0, 0, 0, HOME[0], HOME[1] + 1e-4, HOME[2] + 3.0])
    x, y, z = item_position(it, HOME, (0, 0, 0))
    assert y == pytest.approx(-7.5, abs=0.05) and z == pytest.approx(3.0, abs=1e-4)  # east is -Y in NWU


def _hover_at(tr, vehicle, t_end=30.0):
    for k in range(int(t_end / 0.01)):
        tr.sample(k * 0.01, vehicle)
    return tr


@pytest.mark.parametrize("nav_acc_rad, param2, reached", [(10.0, 0.0, True), (2.0, 0.0, False), (10.0, 1.0, False),
                                                          (2.0, 6.0, True)])
def test_a_waypoint_without_its_own_radius_is_reached_within_nav_acc_rad(nav_acc_rad, param2, reached):
    """PX4: the waypoint's param2 when set, else NAV_ACC_RAD (10 m). The vehicle stays 5 m short of it."""
    from autopilot.navigator.navigation import NavConfig
    items = [MissionItem.from_params(0, MAV.MAV_CMD_NAV_WAYPOINT, L, [0, param2, 0, 0, 10, 0, -5])]
    nav = NavConfig(accept_radius_m=nav_acc_rad)
    tr = _hover_at(MissionTrajectory(items, HOME, (0, 0, 5), 0.0, nav=nav), (5.0, 0.0, 5.0))
    assert (tr.reached == [0]) is reached and tr.finished is reached


def test_nav_acc_rad_has_px4s_default_and_range_and_timed_missions_ignore_it():
    """PX4 v1.14+: NAV_ACC_RAD 10 m in [0.05, 200] m. A timed mission (the paper's) never waits for the vehicle, so
    its reference is the same to the last bit whatever the radius and wherever the vehicle is."""
    from autopilot.gcs.server import parameter_table
    from autopilot.navigator.navigation import NavConfig
    meta = parameter_table().meta("NAV_ACC_RAD")
    assert (parameter_table().get("NAV_ACC_RAD"), meta.lo, meta.hi, meta.unit) == (10.0, 0.05, 200.0, "m")
    refs = []
    for radius, vehicle in ((0.05, (50.0, 50.0, 0.0)), (200.0, None)):
        tr = MissionTrajectory(circle_plan(5.0, 30.0, 5.0, 90.0), HOME, (0, 0, 0), 0.0, timed=True,
                               nav=NavConfig(accept_radius_m=radius))
        refs.append(np.array([sum(tr.sample(k * 0.01, vehicle)[:3], ()) for k in range(0, 9000, 3)]))
    assert np.array_equal(refs[0], refs[1])
