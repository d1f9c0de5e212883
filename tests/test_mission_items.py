"""The mission items of a PX4 multicopter mission, flown by the commander with a perfectly tracking vehicle (no
processes): jumps, delays, headings, regions of interest, speed changes, the return, home, the camera triggers.
Oracles: the MAVLink spec and PX4's mission semantics (autopilot.navigator.trajectory's docstring), geometry."""
from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.commander import Commander
from autopilot.navigator.profiles import HeadingTracker, Line
from autopilot.navigator.navigation import NavConfig
from l1quad import geo
from l1quad.mavlink.mav import MAV
from l1quad.mavlink.mission import MISSION, MissionItem, validate_all

HOME = (47.397742, 8.545594, 488.0)
L = MAV.MAV_FRAME_LOCAL_NED
M = MAV.MAV_FRAME_MISSION
REL = MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
NAN = math.nan


def item(seq, cmd, frame=L, p=(0, 0, 0, NAN, 0, 0, 0), autocontinue=True):
    return MissionItem.from_params(seq, cmd, frame, list(p), autocontinue=autocontinue)


def wp(seq, n, e, up, yaw=NAN, hold=0.0):
    return item(seq, MAV.MAV_CMD_NAV_WAYPOINT, L, (hold, 0, 0, yaw, n, e, -up))


def numbered(items):
    return [it.replace(seq=k) for k, it in enumerate(items)]


def fly(items, t_end=300.0, dt=0.01, nav=None, until_landed=True, commander=None):
    """Fly `items` with a vehicle that is exactly where its reference is: a record of the flight (`done_t`: when
    the landing's last point was reached; the disarm is the ground phase's, tests/test_groundphase.py)."""
    items = numbered(items)
    v, seq = validate_all(items)
    assert v.ok, v.reason
    c = commander or Commander(home=HOME)
    if nav is not None:
        c.nav = nav
        c.speed_mps = nav.speed_mps
    c.set_plan(MISSION, items)
    pos = (0.0, 0.0, 0.0)
    c.update(0.0, pos, (0.0, 0.0, 0.0))
    assert c.arm(None)[0] == MAV.MAV_RESULT_ACCEPTED and c.start_mission()[0] == MAV.MAV_RESULT_ACCEPTED
    rec = {"t": [], "p": [], "v": [], "psi": [], "reached": [], "current": []}
    t = 0.0
    while t < t_end:
        p, vel, _, psi = c.sample(t, pos)
        pos = p
        c.update(t, pos, vel)
        rec["t"].append(t)
        rec["p"].append(p)
        rec["v"].append(vel)
        rec["psi"].append(psi)
        rec["reached"] += c.reached_events
        rec["current"].append(c.mission_state()[0])
        c.reached_events.clear()
        landed = c.trajectory is not None and c.trajectory.landed
        if until_landed and landed:
            break
        t += dt
    rec["done_t"] = t if landed else None
    for k in ("t", "p", "v", "psi"):
        rec[k] = np.array(rec[k])
    rec["commander"] = c
    return rec


TAKEOFF = item(0, MAV.MAV_CMD_NAV_TAKEOFF, L, (0, 0, 0, NAN, 0, 0, -5))
LAND = item(0, MAV.MAV_CMD_NAV_LAND, L, (0, 0, 0, NAN, 0, 0, 0))


def test_do_jump_repeats_its_loop_as_px4_then_goes_on():
    # 0 takeoff, 1 wp A, 2 wp B, 3 DO_JUMP to 1 twice, 4 land: the loop 1-2 flies 3 times
    items = [TAKEOFF, wp(1, 10, 0, 5), wp(2, 10, 10, 5), item(3, MAV.MAV_CMD_DO_JUMP, M, (1, 2, 0, 0, 0, 0, 0)),
             LAND]
    r = fly(items)
    assert r["done_t"] is not None, "the mission did not end"
    assert r["reached"] == [0, 1, 2, 1, 2, 1, 2, 4]
    cur = r["current"]
    assert 3 not in cur  # a jump is never the current item (PX4)


def test_do_jump_to_itself_and_beyond_the_mission_are_refused():
    bad = numbered([TAKEOFF, item(1, MAV.MAV_CMD_DO_JUMP, M, (1, 1, 0, 0, 0, 0, 0))])
    v, _ = validate_all(bad)
    assert not v.ok and v.result == MAV.MAV_MISSION_INVALID_PARAM1 and "itself" in v.reason
    v, _ = validate_all(numbered([TAKEOFF, item(1, MAV.MAV_CMD_DO_JUMP, M, (7, 1, 0, 0, 0, 0, 0))]))
    assert not v.ok and "not in the 2-item mission" in v.reason


def test_nav_delay_holds_the_position_for_its_seconds():
    r = fly([TAKEOFF, item(1, MAV.MAV_CMD_NAV_DELAY, M, (7.5, -1, -1, -1, 0, 0, 0)), LAND])
    p, t = r["p"], r["t"]
    top = np.nonzero(p[:, 2] > 5 - 1e-6)[0]
    assert (t[top[-1]] - t[top[0]]) == pytest.approx(7.5, abs=0.05)
    v, _ = validate_all(numbered([TAKEOFF, item(1, MAV.MAV_CMD_NAV_DELAY, M, (-1, 12, 0, 0, 0, 0, 0))]))
    assert not v.ok and "UTC" in v.reason  # the time-of-day form needs a clock the vehicle has not got


def compass(psi):
    return math.degrees(-psi) % 360.0


def test_waypoint_yaw_is_reached_before_the_item_counts_and_nan_faces_the_waypoint():
    nav = NavConfig()
    items = [TAKEOFF, wp(1, 0, 20, 5, yaw=270.0), wp(2, 20, 20, 5), LAND]
    r = fly(items, nav=nav)
    t, psi, p = r["t"], r["psi"], r["p"]
    k1 = next(k for k in range(len(t)) if r["current"][k] == 2)  # item 1 reached
    assert compass(psi[k1]) == pytest.approx(270.0, abs=1.0)
    # leg to item 2 (north) with NaN yaw: MPC_YAW_MODE 0 turns the nose towards it
    mid = next(k for k in range(k1, len(t)) if p[k, 0] > 10)
    assert compass(psi[mid]) == pytest.approx(0.0, abs=1.0) or compass(psi[mid]) == pytest.approx(360.0, abs=1.0)
    rate = np.abs(np.diff(psi)) / 0.01
    assert rate.max() <= math.radians(nav.yaw_rate_dps) * 1.001  # MPC_YAWRAUTO_MAX


def test_condition_yaw_turns_in_the_asked_direction_and_waits():
    # relative 90 deg clockwise from north, then absolute 0 clockwise: the long way round (270 deg)
    nav = NavConfig(yaw_mode=4)
    items = [TAKEOFF, item(1, MAV.MAV_CMD_CONDITION_YAW, M, (90, 30, 1, 1, 0, 0, 0)),
             item(2, MAV.MAV_CMD_CONDITION_YAW, M, (0, 0, 1, 0, 0, 0, 0)), LAND]
    r = fly(items, nav=nav)
    psi = r["psi"]
    k2 = r["current"].index(2)
    assert compass(psi[k2]) == pytest.approx(90.0, abs=1.0)
    assert np.abs(np.diff(psi[:k2])).max() / 0.01 <= math.radians(30.0) * 1.001  # param2: 30 deg/s
    k3 = r["current"].index(3)
    turned = psi[k3] - psi[k2]
    assert math.degrees(turned) == pytest.approx(-270.0, abs=1.5)  # clockwise: psi falls (Z-up)


def test_region_of_interest_is_faced_on_the_way_and_released_by_roi_none():
    roi_n, roi_e = 30.0, 30.0
    lat, lon, _ = geo.ned_to_geodetic(roi_n, roi_e, 0.0, HOME)
    items = [TAKEOFF, item(1, MAV.MAV_CMD_DO_SET_ROI_LOCATION, REL, (0, 0, 0, 0, lat, lon, 0)),
             wp(2, 0, 40, 5), wp(3, 40, 40, 5), item(4, MAV.MAV_CMD_DO_SET_ROI_NONE, M, (0,) * 7), wp(5, 40, 0, 5),
             LAND]
    r = fly(items, nav=NavConfig(yaw_rate_dps=90))
    c = r["commander"]
    p, psi, cur = r["p"], r["psi"], r["current"]
    errs = []
    for leg in (2, 3):
        ks = [k for k in range(len(p)) if cur[k] == leg]
        for k in ks[len(ks) // 3:]:  # after the turn onto the region of interest
            want = math.atan2(-roi_e - p[k, 1], roi_n - p[k, 0])
            errs.append(math.degrees((psi[k] - want + math.pi) % (2 * math.pi) - math.pi))
    errs = np.abs(errs)
    # the heading lags only where the bearing turns fastest (passing 10 m from the point at 5 m/s)
    assert len(errs) > 500 and np.median(errs) < 1.0 and errs.max() < 15.0
    assert c.roi is None  # DO_SET_ROI_NONE
    assert c.payload.gimbal.mode == "neutral"


def test_do_change_speed_reaches_10_mps_on_a_long_leg_and_minus_2_restores_the_cruise_speed():
    items = [TAKEOFF, item(1, MAV.MAV_CMD_DO_CHANGE_SPEED, M, (1, 10, -1, 0, 0, 0, 0)), wp(2, 300, 0, 5),
             item(3, MAV.MAV_CMD_DO_CHANGE_SPEED, M, (1, -2, -1, 0, 0, 0, 0)), wp(4, 0, 0, 5), LAND]
    r = fly(items)
    speed = np.hypot(r["v"][:, 0], r["v"][:, 1])
    cur = np.array(r["current"])
    assert speed[cur == 2].max() == pytest.approx(10.0, abs=1e-6)
    assert speed[cur == 4].max() == pytest.approx(NavConfig().speed_mps, abs=1e-6)  # MPC_XY_CRUISE, 5 m/s
    # at cruise most of the long leg (PX4 cruises; a minimum-jerk leg would peak once)
    assert np.mean(speed[cur == 2] > 9.9) > 0.6


def test_line_accelerates_within_mpc_acc_hor_and_is_smooth():
    line = Line((0, 0, 5), (100, 0, 5), 8.0, 3.0)
    ts = np.arange(0, line.duration, 0.001)
    a = np.array([line.sample(t)[2][0] for t in ts])
    v = np.array([line.sample(t)[1][0] for t in ts])
    assert np.abs(a).max() == pytest.approx(3.0, rel=1e-3)
    assert v.max() == pytest.approx(8.0)
    assert np.abs(np.diff(a)).max() < 0.01  # continuous acceleration
    assert line.sample(line.duration)[0] == (100, 0, 5)


def test_rtl_climbs_to_rtl_return_alt_flies_home_descends_and_lands():
    nav = NavConfig(rtl_return_alt_m=15.0, rtl_descend_alt_m=8.0)
    items = [TAKEOFF, wp(1, 30, 0, 5), item(2, MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH, M, (0,) * 7)]
    r = fly(items, nav=nav)
    p = r["p"]
    assert r["done_t"] is not None
    assert p[:, 2].max() == pytest.approx(15.0, abs=1e-6)
    k_top = int(np.argmax(p[:, 2]))
    assert p[k_top, 0] == pytest.approx(30.0, abs=1e-6)  # climbed over the last waypoint first
    assert np.hypot(p[-1, 0], p[-1, 1]) < 1e-6 and p[-1, 2] == pytest.approx(0.0, abs=1e-6)


def test_do_set_home_moves_the_return_point_and_home_position():
    lat, lon, _ = geo.ned_to_geodetic(20.0, -10.0, 0.0, HOME)
    items = [TAKEOFF, item(1, MAV.MAV_CMD_DO_SET_HOME, REL, (0, 0, 0, 0, lat, lon, 0)),
             item(2, MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH, M, (0,) * 7)]
    r = fly(items, nav=NavConfig(rtl_return_alt_m=6.0, rtl_descend_alt_m=6.0))
    c = r["commander"]
    assert c.home[:2] == pytest.approx((lat, lon), abs=1e-7) and c.home[2] == pytest.approx(HOME[2])
    assert c.origin == HOME  # the local frame does not move
    end = r["p"][-1]
    assert (end[0], -end[1]) == pytest.approx((20.0, -10.0), abs=0.01)


def test_camera_distance_trigger_along_a_straight_leg():
    d, length = 7.0, 100.0
    items = [TAKEOFF, wp(1, 0, 0, 5), item(2, MAV.MAV_CMD_DO_SET_CAM_TRIGG_DIST, M, (d, 0, 1, 0, 0, 0, 0)),
             wp(3, length, 0, 5), item(4, MAV.MAV_CMD_DO_SET_CAM_TRIGG_DIST, M, (0, 0, 1, 0, 0, 0, 0)), LAND]
    r = fly(items)
    caps = r["commander"].payload.camera.captures
    # one at the start (param3), one every d metres, one at the stop (param3)
    assert len(caps) == 1 + math.floor(length / d) + 1
    xs = [cap.pos[0] for cap in caps]
    np.testing.assert_allclose(np.diff(xs[:-1]), d, atol=0.06)  # 5 m/s at 100 Hz: within a step's travel
    assert [cap.index for cap in caps] == list(range(len(caps)))


def test_camera_by_item_interval_and_digicam():
    items = [TAKEOFF, item(1, MAV.MAV_CMD_IMAGE_START_CAPTURE, M, (0, 0, 1, NAN, NAN, NAN, NAN)),
             item(2, MAV.MAV_CMD_IMAGE_START_CAPTURE, M, (0, 2.0, 3, 0, 0, 0, 0)),
             item(3, MAV.MAV_CMD_NAV_DELAY, M, (10, -1, -1, -1, 0, 0, 0)),
             item(4, MAV.MAV_CMD_DO_DIGICAM_CONTROL, M, (0, 0, 0, 0, 1, 0, 0)),
             item(5, MAV.MAV_CMD_DO_DIGICAM_CONTROL, M, (0, 0, 0, 0, 1, 0, 1)),  # a test shot: not counted
             LAND]
    r = fly(items)
    caps = r["commander"].payload.camera.captures
    assert [c.by for c in caps] == ["capture", "capture", "interval", "interval", "digicam"]
    t = [c.time_usec * 1e-6 for c in caps]
    assert t[3] - t[2] == pytest.approx(2.0, abs=0.011) and t[2] - t[1] == pytest.approx(2.0, abs=0.011)


def test_gimbal_follows_mount_control_and_points_at_the_roi():
    lat, lon, _ = geo.ned_to_geodetic(0.0, 0.0, 0.0, HOME)
    items = [TAKEOFF, item(1, MAV.MAV_CMD_DO_MOUNT_CONTROL, M, (-30, 0, 20, 0, 0, 0, 2)),
             item(2, MAV.MAV_CMD_NAV_DELAY, M, (2, -1, -1, -1, 0, 0, 0)),
             item(3, MAV.MAV_CMD_DO_SET_ROI_LOCATION, REL, (0, 0, 0, 0, lat, lon, 0)), wp(4, 20, 0, 5),
             item(5, MAV.MAV_CMD_NAV_DELAY, M, (3, -1, -1, -1, 0, 0, 0)), LAND]
    c = Commander(home=HOME)
    seen = {}

    orig = c.update

    def spy(t, pos, vel, tilt_deg=0.0):
        orig(t, pos, vel, tilt_deg)
        seen.setdefault(c.mission_state()[0], []).append((c.payload.gimbal.pitch, c.payload.gimbal.yaw))

    c.update = spy
    fly(items, commander=c)
    assert seen[2][-1] == pytest.approx((-30.0, 20.0), abs=1e-6)  # DO_MOUNT_CONTROL, MAVLink targeting
    pitch, yaw = seen[5][-1]  # over (20, 0) at 5 m, looking back at the origin on the ground
    assert pitch == pytest.approx(-math.degrees(math.atan2(5, 20)), abs=0.5)
    assert abs(yaw) < 2.0  # the vehicle itself faces the ROI


def test_heading_tracker_is_continuous_and_settles():
    h = HeadingTracker(0.0)
    out = [h.step(k * 0.01, math.radians(170)) for k in range(2000)]
    rate = np.diff(out) / 0.01
    assert out[-1] == pytest.approx(math.radians(170))
    # acceleration-limited (the last step, onto the target, may take twice the step's share)
    assert np.abs(np.diff(rate)).max() <= 2 * math.radians(30) * 0.01 * 1.0001
    assert h.settled()
