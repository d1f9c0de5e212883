"""Failsafes: each is triggered and its reaction checked, from the pure logic to the real processes.

Pure: `autopilot.failsafe` (geofence geometry, the reactions on a real `Commander`), `autopilot.deadreckon`
(oracles: hover stays put, constant acceleration integrates exactly). In-process: the autopilot's `ControlLoop`
fed MAVLink messages without ODOMETRY or without its position. Across the processes (`l1quad sitl`): the data-link
loss action and a geofence breach, seen by a pymavlink ground station as STATUSTEXT and the PX4 mode.
"""
from __future__ import annotations

import math
import time

import pytest
from pymavlink.dialects.v20 import common as M

from autopilot.commander import Commander
from autopilot.flight import Autopilot
from autopilot.deadreckon import DeadReckoning
from autopilot.failsafe import FailsafeConfig, Failsafes, Geofence
from autopilot.link import ControlLoop
from autopilot.laws.params import ControllerParams
from l1quad.mavlink.mav import AUTOPILOT_COMPONENT, SYSTEM_ID, Endpoint
from l1quad.mavlink.mission import FENCE, MissionItem

from numerics import roundings

G = 9.81
HOME = (47.397742, 8.545594, 488.0)


def flying_commander():
    c = Commander(home=HOME)
    c.update(0.0, (0.0, 0.0, 5.0), (0.0, 0.0, 0.0))
    c.armed, c.landed = True, False
    c.hold()
    c.messages.clear()
    return c


def texts(c):
    return " | ".join(t for _, t in c.messages)


def local_item(seq, command, north_m, east_m, p1=0.0, p2=0.0):
    return MissionItem.from_params(seq, command, M.MAV_FRAME_LOCAL_NED, [p1, p2, 0, 0, north_m, east_m, 0],
                                   mission_type=FENCE)


# ---- geofence geometry -----------------------------------------------------------------------------------------

def test_geofence_exclusion_circle_and_inclusion_polygon():
    square = [(-10, -10), (-10, 10), (10, 10), (10, -10)]
    items = [local_item(0, M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, 5.0, 0.0, p1=1.0)]
    items += [local_item(1 + k, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, n, e, p1=4) for k, (n, e) in
              enumerate(square)]
    fence = Geofence(items, HOME)
    assert fence.breach((0.0, 0.0, 5.0)) is None
    assert "exclusion circle" in fence.breach((5.5, 0.0, 5.0))  # Z-up x is north
    assert fence.breach((5.0, 1.2, 5.0)) is None
    assert "outside inclusion" in fence.breach((0.0, 11.0, 5.0))  # Z-up y is west: 11 m west of the square


# ---- reactions on the commander ------------------------------------------------------------------------------

def test_estimate_loss_holds_then_lands_after_the_delay_and_announces_regain():
    c = flying_commander()
    c.demo()  # flying the circle: the failsafe must take over
    fs = Failsafes(c, FailsafeConfig(state_timeout_s=0.1, land_delay_s=2.0))
    kw = dict(position_valid=True, gcs_silence_s=None, pos=(0.0, 0.0, 5.0), tilt_deg=0.0)
    fs.update(1.0, state_age_s=0.0, **kw)
    assert c.mode == "demo" and not fs.triggered
    fs.update(1.05, state_age_s=0.05, **kw)  # within the timeout
    assert c.mode == "demo"
    fs.update(1.2, state_age_s=0.2, **kw)
    assert c.mode == "hold" and "vehicle state stream lost" in texts(c)
    fs.update(3.1, state_age_s=2.1, **kw)
    assert c.mode == "hold"  # 1.9 s after the loss
    fs.update(3.3, state_age_s=2.3, **kw)
    assert c.mode == "land" and [w for _, w, _ in fs.triggered] == ["estimate", "estimate"]
    fs.update(3.4, state_age_s=0.0, **kw)
    assert "estimate regained; staying in land" in texts(c) and c.mode == "land"


def test_gps_loss_is_an_estimate_loss_with_its_own_message():
    c = flying_commander()
    fs = Failsafes(c, FailsafeConfig(land_delay_s=0.5))
    fs.update(1.0, state_age_s=0.0, position_valid=False, gcs_silence_s=None, pos=(0, 0, 5), tilt_deg=0.0)
    assert "position lost (GPS)" in texts(c) and fs.triggered == [(1.0, "estimate", "hold")]
    fs.update(1.6, state_age_s=0.0, position_valid=False, gcs_silence_s=None, pos=(0, 0, 5), tilt_deg=0.0)
    assert c.mode == "land"


@pytest.mark.parametrize("action, mode", [(0, "hold"), (1, "hold"), (2, "rtl"), (3, "land")])
def test_data_link_loss_action(action, mode):
    c = flying_commander()
    c.demo()
    fs = Failsafes(c, FailsafeConfig(dl_action=action, dl_timeout_s=5.0))
    kw = dict(state_age_s=0.0, position_valid=True, pos=(0, 0, 5), tilt_deg=0.0)
    fs.update(1.0, gcs_silence_s=None, **kw)  # no ground station ever: nothing to lose
    fs.update(2.0, gcs_silence_s=4.9, **kw)
    assert c.mode == "demo"
    fs.update(3.0, gcs_silence_s=5.1, **kw)
    assert c.mode == ("demo" if action == 0 else mode)
    fs.update(4.0, gcs_silence_s=0.2, **kw)
    if action == 0:  # PX4's "disabled": not watched, so no warning between a terminal's one-shot commands
        assert "ground station" not in texts(c) and fs.triggered == []
    else:
        assert "no ground station for 5 s" in texts(c) and "data link regained" in texts(c)


@pytest.mark.parametrize("action, mode, armed", [(1, "demo", True), (2, "hold", True), (3, "rtl", True),
                                                 (4, "hold", False), (5, "land", True)])
def test_geofence_breach_action(action, mode, armed):
    c = flying_commander()
    c.set_plan(FENCE, [local_item(0, M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, 5.0, 0.0, p1=1.0)])
    c.demo()
    fs = Failsafes(c, FailsafeConfig(gf_action=action))
    kw = dict(state_age_s=0.0, position_valid=True, gcs_silence_s=None, tilt_deg=0.0)
    fs.update(1.0, pos=(3.0, 0.0, 5.0), **kw)
    assert c.mode == "demo"
    fs.update(1.01, pos=(4.5, 0.0, 5.0), **kw)
    assert (c.mode, c.armed) == (mode, armed) and "geofence breached" in texts(c)
    n = len(fs.triggered)
    fs.update(1.02, pos=(4.6, 0.0, 5.0), **kw)  # still inside: not triggered again
    assert len(fs.triggered) == n


def test_tilt_beyond_the_limit_for_the_trigger_time_terminates():
    c = flying_commander()
    fs = Failsafes(c, FailsafeConfig(tilt_max_deg=60.0, tilt_trigger_s=0.3, tilt_action=2))
    kw = dict(state_age_s=0.0, position_valid=True, gcs_silence_s=None, pos=(0, 0, 5))
    fs.update(1.0, tilt_deg=70.0, **kw)
    fs.update(1.2, tilt_deg=70.0, **kw)
    fs.update(1.25, tilt_deg=50.0, **kw)  # back below: the timer restarts
    fs.update(1.3, tilt_deg=70.0, **kw)
    fs.update(1.5, tilt_deg=70.0, **kw)
    assert c.armed
    fs.update(1.61, tilt_deg=70.0, **kw)
    assert not c.armed and "tilt 70 deg beyond 60 deg: terminate" in texts(c) and "rotors off" in texts(c)


def test_tilt_warning_only_keeps_flying():
    c = flying_commander()
    fs = Failsafes(c, FailsafeConfig(tilt_trigger_s=0.0, tilt_action=1))
    fs.update(1.0, state_age_s=0.0, position_valid=True, gcs_silence_s=None, pos=(0, 0, 5), tilt_deg=90.0)
    assert c.armed and c.mode == "hold" and "warning only" in texts(c)


# ---- dead reckoning oracles ------------------------------------------------------------------------------------

def test_dead_reckoning_hover_imu_keeps_the_state():
    dr = DeadReckoning(G)
    dr.fix(((1.0, 2.0, 5.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.3), (0.0, 0.0, 0.0)), 0)
    for k in range(1, 101):
        meas = dr.from_imu((0.0, 0.0, -G), (0.0, 0.0, 0.0), k * 10_000)  # FRD: specific force up is -z
    # 100 integration steps, ~4 roundings each on positions <= 5 (angles <= 0.3, 2 each)
    assert meas[0] == pytest.approx((1.0, 2.0, 5.0), abs=roundings(400, 5.0))
    assert meas[2] == pytest.approx((0.0, 0.0, 0.3), abs=roundings(200, 0.3))


def test_dead_reckoning_constant_climb_and_yaw_rate_integrate_exactly():
    dr = DeadReckoning(G)
    dr.fix(((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), 0)
    a = 2.0
    for k in range(1, 101):  # 1 s at +2 m/s^2 up; yaw rate 0.1 rad/s (FRD z is down: -0.1)
        meas = dr.from_imu((0.0, 0.0, -(G + a)), (0.0, 0.0, -0.1), k * 10_000)
    # 100 steps of ~2 (velocity, yaw) and ~4 (position) roundings on values of the result's size
    assert meas[1][2] == pytest.approx(a * 1.0, rel=roundings(200))
    assert meas[0][2] == pytest.approx(0.5 * a * 1.0 ** 2, rel=roundings(400))  # trapezoid: exact on a constant
    assert meas[2][2] == pytest.approx(0.1, rel=roundings(200))


# ---- the control loop without ODOMETRY -------------------------------------------------------------------------

class FakeSim:
    def __init__(self):
        self.endpoint = Endpoint(SYSTEM_ID, AUTOPILOT_COMPONENT)
        self.sent = 0
        self.sock = None

    def send(self, data):
        self.sent += 1


def odometry(t_us, north=0.0, up=5.0, vn=0.0, position=True):
    nan = math.nan
    x, y, z = (north, 0.0, -up) if position else (nan, nan, nan)
    return M.MAVLink_odometry_message(t_us, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD, x, y, z, [1, 0, 0, 0],
                                      vn, 0.0, 0.0, 0.0, 0.0, 0.0, [nan] + [0.0] * 20, [nan] + [0.0] * 20, 0, 0,
                                      100)


def hil_sensor(t_us):
    return M.MAVLink_hil_sensor_message(t_us, 0.0, 0.0, -G, 0.0, 0.0, 0.0, 0.2, 0.0, 0.4, 1000.0, 0.0, 0.0, 5.0,
                                        0x1FFF, 0)


def make_loop(cfg):
    ap = Autopilot(ControllerParams(), failsafe_cfg=cfg)
    c = ap.commander
    c.update(0.0, (0.0, 0.0, 5.0), (0.0, 0.0, 0.0))
    c.armed, c.landed = True, False
    c.hold()
    c.messages.clear()
    return ControlLoop(ap, FakeSim(), log=lambda s: None), c, ap.failsafes


def test_control_loop_flies_on_the_imu_when_odometry_stops_then_lands():
    loop, c, fs = make_loop(FailsafeConfig(state_timeout_s=0.1, land_delay_s=0.5))
    t = 0
    for _ in range(50):
        t += 10_000
        loop.handle(odometry(t))
        loop.handle(hil_sensor(t))
    assert loop.control_steps == 50 and not fs.triggered
    for _ in range(100):  # 1 s of IMU only
        t += 10_000
        loop.handle(hil_sensor(t))
    assert loop.control_steps == 150 and loop.dead_reckoned_steps == 100  # every step still answered
    # last ODOMETRY at 0.50 s: lost once older than 0.1 s (0.61 s), land 0.5 s after that (one step of rounding)
    assert [a for _, _, a in fs.triggered] == ["hold", "land"]
    assert [ts for ts, _, _ in fs.triggered] == pytest.approx([0.61, 1.11], abs=0.0101)
    assert loop.autopilot.vehicles[0].dead.meas[0] == pytest.approx((0.0, 0.0, 5.0), abs=1e-6)  # hover: no drift
    loop.handle(odometry(t + 10_000))
    loop.handle(hil_sensor(t + 10_000))
    assert "estimate regained" in texts(c) and loop.dead_reckoned_steps == 100


def test_control_loop_dead_reckons_the_position_while_gps_is_lost():
    loop, c, fs = make_loop(FailsafeConfig(land_delay_s=30.0))
    t = 0
    for _ in range(10):
        t += 10_000
        loop.handle(odometry(t, north=2.0, vn=1.0))
        loop.handle(hil_sensor(t))
    for _ in range(100):  # 1 s without position, still 1 m/s north
        t += 10_000
        loop.handle(odometry(t, vn=1.0, position=False))
        loop.handle(hil_sensor(t))
    # Z-up x is north; 100 dead-reckoning steps, ~4 roundings each on positions <= 5
    assert loop.autopilot.measurement[0] == pytest.approx((3.0, 0.0, 5.0), abs=roundings(400, 5.0))
    assert c.mode == "hold" and "position lost (GPS)" in texts(c) and loop.bad_state == 0
    loop.handle(odometry(t + 10_000, north=3.0))
    loop.handle(hil_sensor(t + 10_000))
    assert loop.position_valid and "estimate regained" in texts(c)


# ---- across the processes ------------------------------------------------------------------------------------

from test_gcs import gcs as vehicle_gcs  # noqa: E402,F401 - the same live vehicle fixture, a module of its own


vehicle = vehicle_gcs  # the fixture under the name this module's tests use


def set_param(gcs, name, value, int32=False):
    from l1quad.mavlink.mav import decode_int32, encode_int32
    v = encode_int32(value) if int32 else float(value)
    t = M.MAV_PARAM_TYPE_INT32 if int32 else M.MAV_PARAM_TYPE_REAL32
    gcs.send(M.MAVLink_param_set_message(1, 1, name.encode(), v, t))
    pv = gcs.recv("PARAM_VALUE", 3.0, lambda m: m.param_id == name)
    assert pv is not None
    got = decode_int32(pv.param_value) if int32 else pv.param_value
    assert got == pytest.approx(value), f"{name} refused: {gcs.texts[-2:]}"


def gcs_heartbeat(gcs):
    gcs.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE, 3))


def take_off(gcs, keepalive):
    from test_gcs import AUTO_LOITER
    gcs.arm()
    assert gcs.command_long(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan) == \
        M.MAV_RESULT_ACCEPTED
    end = time.monotonic() + 20.0
    while time.monotonic() < end:
        if keepalive:
            gcs_heartbeat(gcs)
        if gcs.recv("HEARTBEAT", 0.3, lambda m: m.custom_mode == AUTO_LOITER) is not None:
            return
    raise AssertionError(f"takeoff did not complete: {gcs.texts[-3:]}")


@pytest.mark.integration
def test_gcs_link_loss_returns_to_launch_and_the_regain_is_announced(vehicle):
    from test_gcs import px4_mode
    g = vehicle
    gcs_heartbeat(g)
    set_param(g, "NAV_DLL_ACT", 2, int32=True)
    set_param(g, "COM_DL_LOSS_T", 1.0)
    try:
        take_off(g, keepalive=True)
        n = len(g.texts)
        g.wait_text("no ground station for 1 s: return", n, timeout=5.0)  # we stopped heartbeating
        assert g.heartbeat(lambda m: m.custom_mode == px4_mode(4, 5), 3.0)  # AUTO.RTL
        gcs_heartbeat(g)
        g.wait_text("data link regained", n, timeout=3.0)
        g.wait_disarmed(30.0)  # the return lands at home and disarms
    finally:
        set_param(g, "NAV_DLL_ACT", 0, int32=True)
        g.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)


@pytest.mark.integration
def test_geofence_breach_lands_with_a_statustext(vehicle):
    from test_gcs import HOME as H, item
    g = vehicle
    # an exclusion circle of 3 m around home: a takeoff breaches it as soon as the vehicle is in the air
    fence = [item(0, M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, M.MAV_FRAME_GLOBAL_INT, 3.0, lat=H[0], lon=H[1],
                  mission_type=M.MAV_MISSION_TYPE_FENCE)]
    fence[0].current = 0
    assert g.upload(fence, M.MAV_MISSION_TYPE_FENCE).type == M.MAV_MISSION_ACCEPTED
    set_param(g, "GF_ACTION", 5, int32=True)
    n = len(g.texts)
    try:
        g.arm()
        assert g.command_long(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan) == \
            M.MAV_RESULT_ACCEPTED
        g.wait_text("geofence breached (inside exclusion circle 0): land", n, timeout=10.0)
        g.wait_text("landed, disarming", n, timeout=20.0)  # breached just above the ground: it lands at once
        g.wait_disarmed(5.0)
    finally:
        set_param(g, "GF_ACTION", 1, int32=True)
        g.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)
        g.send(M.MAVLink_mission_clear_all_message(1, 1, M.MAV_MISSION_TYPE_FENCE))


@pytest.mark.integration
def test_gps_loss_across_the_processes_holds_on_dead_reckoning_then_regains(tmp_path):
    """The simulator's GPS-loss window (ODOMETRY without position) -> the autopilot's estimate failsafe."""
    import numpy as np
    from ground import run as grun, scenario as scen
    from l1quad import telemetry
    sc = scen.load("circle", sets=["faults.gps_loss_s=[6.0, 8.0]"], duration_s=12.0)
    row, truth, _ = grun.run_processes(sc, "l1-nftstc", tmp_path / "run")
    log = (tmp_path / "run" / "autopilot.log").read_text()
    assert "failsafe: position lost (GPS), flying on dead reckoning: hold" in log
    assert "estimate regained; staying in hold" in log
    assert "estimate still lost" not in log  # 2 s of loss < FS_LAND_DELAY (5 s): no landing
    f = telemetry.TRUTH_FIELDS
    t = truth[:, f.index("time_usec")] * 1e-6
    z = truth[:, f.index("pos_m_z")]
    during = (t > 6.0) & (t < 8.0)
    assert during.sum() >= 190 and np.all(z[t > 6.0] > 4.0)  # held at the circle's 5 m, dead reckoning, no crash
    assert row["samples"] == 1200
