"""MAV_CMD_DO_REPOSITION (QGroundControl's "go to location") and `l1quad-ground mode` / `goto`.

Oracles: the MAVLink spec (common.xml: param1 ground speed, -1 default; param2 MAV_DO_REPOSITION_FLAGS; param4 yaw,
NaN for the heading mode; lat/lon as COMMAND_INT x/y in degE7, z per frame), PX4's handling (commander: the
CHANGE_MODE flag or UNSUPPORTED, Hold; navigator: armed only, NaN keeps the current value), pymavlink decoding the
frames `l1quad-ground` sends, and the geometry of the point reached."""
from __future__ import annotations

import math
import os
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from pymavlink.dialects.v20 import common as PM  # noqa: E402

from autopilot.commander import px4_custom_mode  # noqa: E402
from autopilot.flight import Autopilot  # noqa: E402
from autopilot.gcs.server import GcsServer  # noqa: E402
from autopilot.laws.params import ControllerParams  # noqa: E402
from ground.station import flycmds  # noqa: E402
from l1quad import geo  # noqa: E402
from l1quad.mavlink.mav import MAV, Endpoint  # noqa: E402
from l1quad.mavlink.mission import FENCE, INT32_MAX, MissionItem  # noqa: E402

HOME = geo.DEFAULT_HOME
G, REL = MAV.MAV_FRAME_GLOBAL, MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT
NAN = math.nan
# the goto leg is a local NED waypoint item, whose x, y travel as m x 1e4 (MISSION_ITEM_INT's local scaling): the
# point is reached to half that step; z is a float and exact
HALF_STEP_M = 0.5e-4 + 1e-9


@pytest.fixture
def server():
    s = GcsServer([("127.0.0.1", 9)], Autopilot(ControllerParams()), log=lambda s: None)
    yield s
    s.close()


def flying(s, pos=(0.0, 0.0, 5.0)):
    """The server's vehicle armed in the air, holding at `pos` (Z-up)."""
    c = s.commander
    s.meas = (pos, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    c.update(10.0, pos, (0.0, 0.0, 0.0))
    c.armed, c.landed = True, False
    c.hold()
    return c


def reposition(s, lat, lon, alt, frame=G, speed=-1.0, flags=1.0, yaw=NAN):
    x = INT32_MAX if math.isnan(lat) else round(lat * 1e7)
    y = INT32_MAX if math.isnan(lon) else round(lon * 1e7)
    msg = MAV.MAVLink_command_int_message(1, 1, frame, MAV.MAV_CMD_DO_REPOSITION, 0, 0, speed, flags, 0.0, yaw,
                                          x, y, alt)
    return s.command(msg, True)


def settle(c, t_end=80.0):
    """Sample the reference with a vehicle exactly on it until t_end (vehicle time): where it ends."""
    t, p = c.t, None
    while t < t_end:
        p, v, _, _ = c.sample(t, c.pos)
        c.update(t, p, v)
        t += 0.01
    return np.array(p)


def north_east(lat, lon):
    n, e, _ = geo.geodetic_to_ned(lat, lon, HOME[2], HOME)
    return n, e


def test_goto_flies_to_the_point_and_holds_there_in_hold(server):
    c = flying(server)
    lat, lon = HOME[0] + 2e-4, HOME[1] - 1e-4  # about 22 m north, 7.5 m west
    assert reposition(server, lat, lon, HOME[2] + 8.0)[0] == MAV.MAV_RESULT_ACCEPTED
    assert server.build("HEARTBEAT").custom_mode == px4_custom_mode("hold")
    n, e = north_east(round(lat * 1e7) / 1e7, round(lon * 1e7) / 1e7)  # what degE7 carries
    end = settle(c)
    np.testing.assert_allclose(end, (n, -e, 8.0), rtol=0, atol=HALF_STEP_M)  # Z-up: y is west
    np.testing.assert_allclose(settle(c, 90.0), end, atol=1e-12)  # and it holds there
    assert c.mode == "hold"


def test_nan_keeps_the_position_or_the_altitude_and_the_relative_frame_is_above_home(server):
    c = flying(server, (3.0, -4.0, 5.0))
    assert reposition(server, NAN, NAN, HOME[2] + 12.0)[0] == MAV.MAV_RESULT_ACCEPTED  # altitude only
    np.testing.assert_allclose(settle(c), (3.0, -4.0, 12.0), rtol=0, atol=HALF_STEP_M)
    lat = HOME[0] + 1e-4
    assert reposition(server, lat, HOME[1], NAN)[0] == MAV.MAV_RESULT_ACCEPTED  # position only, altitude kept
    n, _ = north_east(round(lat * 1e7) / 1e7, HOME[1])
    np.testing.assert_allclose(settle(c, 160.0), (n, 0.0, 12.0), rtol=0, atol=HALF_STEP_M)
    c.set_home(HOME[0], HOME[1], HOME[2] + 2.0)  # above home: relative to the (moved) home's altitude
    assert reposition(server, HOME[0], HOME[1], 4.0, frame=REL)[0] == MAV.MAV_RESULT_ACCEPTED
    np.testing.assert_allclose(settle(c, 240.0), (0.0, 0.0, 6.0), rtol=0, atol=HALF_STEP_M)


def test_goto_over_command_long_is_degrees_and_amsl_and_its_speed_is_param1(server):
    c = flying(server)
    lat = HOME[0] + 3e-4  # 33 m north
    msg = MAV.MAVLink_command_long_message(1, 1, MAV.MAV_CMD_DO_REPOSITION, 0, 2.0, 1, 0, NAN, lat, HOME[1],
                                           HOME[2] + 5.0)
    assert server.command(msg, False)[0] == MAV.MAV_RESULT_ACCEPTED
    assert c.trajectory.speed == 2.0
    n, _ = north_east(lat, HOME[1])
    np.testing.assert_allclose(settle(c, 120.0), (n, 0.0, 5.0), rtol=0, atol=HALF_STEP_M)


@pytest.mark.parametrize("flags, why", [(0.0, "param2 must be 1"), (3.0, "param2 must be 1"),
                                        (NAN, "param2 must be 1")])
def test_without_the_change_mode_flag_it_is_unsupported_as_px4(server, flags, why):
    flying(server)
    result, reason = reposition(server, HOME[0], HOME[1], HOME[2] + 5, flags=flags)
    assert result == MAV.MAV_RESULT_UNSUPPORTED and why in reason


def test_refusals_disarmed_terrain_fence_speed_and_the_ground(server):
    c = server.commander
    s = server
    s.meas = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    c.update(1.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    result, reason = reposition(s, HOME[0], HOME[1], HOME[2] + 5)
    assert result == MAV.MAV_RESULT_DENIED and "arm first" in reason and c.mode == "hold" and c.trajectory is None
    c.armed = True  # armed on the ground (c.landed): it takes off to a point above the ground, not along it
    assert "above the ground" in reposition(s, HOME[0] + 1e-4, HOME[1], HOME[2] + 0.5)[1]
    assert reposition(s, HOME[0] + 1e-4, HOME[1], HOME[2] + 5)[0] == MAV.MAV_RESULT_ACCEPTED
    flying(s)
    assert "terrain" in reposition(s, HOME[0], HOME[1], 5.0, frame=MAV.MAV_FRAME_GLOBAL_TERRAIN_ALT)[1]
    assert "beyond 20 m/s" in reposition(s, HOME[0], HOME[1], HOME[2] + 5, speed=25.0)[1]
    fence = [MissionItem.from_params(0, MAV.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, MAV.MAV_FRAME_GLOBAL,
                                     [3.0, 0, 0, 0, HOME[0] + 2e-4, HOME[1], 0])]
    c.set_plan(FENCE, fence)
    result, reason = reposition(s, HOME[0] + 2e-4, HOME[1], HOME[2] + 5)
    assert result == MAV.MAV_RESULT_DENIED and "outside geofence" in reason


def test_the_frames_l1quad_ground_sends_decode_as_the_spec_says():
    """The COMMAND_LONG of `mode` and the COMMAND_INT of `goto`, framed by our endpoint, decoded by pymavlink."""
    ep = Endpoint(255, 190)
    parser = PM.MAVLink(None)
    mode = flycmds.mode_message(1, 1, "mission")
    (m,) = [parser.decode(bytearray(ep.pack(mode)))]
    assert m.get_type() == "COMMAND_LONG" and m.command == PM.MAV_CMD_DO_SET_MODE
    assert (m.param1, m.param2, m.param3) == (PM.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 4)  # AUTO, MISSION
    goto = flycmds.goto_message(1, 1, 47.3979, 8.5461, 500.25)
    m = parser.decode(bytearray(ep.pack(goto)))
    assert m.get_type() == "COMMAND_INT" and m.command == PM.MAV_CMD_DO_REPOSITION
    assert m.frame == PM.MAV_FRAME_GLOBAL and (m.x, m.y, m.z) == (473979000, 85461000, 500.25)
    assert m.param1 == -1 and m.param2 == PM.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE and math.isnan(m.param4)
    assert (m.target_system, m.target_component) == (1, 1)


ROOT = Path(__file__).resolve().parents[1]


def ground(port, *args, timeout=60):
    script = Path(sys.executable).with_name("l1quad-ground")
    cmd = [str(script)] if script.exists() else [sys.executable, "-m", "ground"]
    return subprocess.run(cmd + ["--listen", str(port), "--timeout", "20", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


def test_mode_and_goto_mistakes_are_one_line_before_any_vehicle():
    for args, text in ((["mode", "nope"], "mode nope: no such PX4 mode"),
                       (["goto", "95", "8.5", "10"], "latitude 95"), (["goto", "47.4", "x", "10"], "number")):
        t0 = time.monotonic()
        r = ground(9, *args)
        assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
        lines = [x for x in r.stderr.splitlines() if x.strip()]
        assert len(lines) == 1 and text in lines[0], r.stderr
        assert time.monotonic() - t0 < 15  # no 20 s wait for a vehicle


@pytest.mark.integration
def test_mode_and_goto_against_the_vehicle(tmp_path):
    from testing.sitlproc import SitlProcess, free_udp_port
    from test_gcs import Gcs
    port, api = free_udp_port(), free_udp_port()
    log = tmp_path / "sitl.log"
    with SitlProcess([port, api], speed=8.0, log=log):
        g = Gcs(api)  # a pymavlink ground station watching the vehicle's own stream
        try:
            assert g.recv("HEARTBEAT", 60.0, lambda m: m.get_srcComponent() == 1) is not None, log.read_text()
            for _ in range(50):
                r = ground(port, "arm")
                if r.returncode == 0:
                    break
                time.sleep(0.3)
            assert r.returncode == 0, r.stderr
            r = ground(port, "mode", "position")  # PX4 without manual control refuses Position
            assert r.returncode == 1 and "MAV_RESULT_UNSUPPORTED" in r.stderr, r.stdout + r.stderr
            lat, lon = HOME[0] + 1.5e-4, HOME[1] + 1e-4
            r = ground(port, "goto", f"{lat}", f"{lon}", "6")  # 6 m above home: the vehicle takes off first
            assert r.returncode == 0 and "MAV_RESULT_ACCEPTED" in r.stdout, r.stdout + r.stderr
            n, e = north_east(lat, lon)
            end = time.monotonic() + 90.0
            close = None
            while time.monotonic() < end and close is None:
                m = g.recv("LOCAL_POSITION_NED", 5.0)
                if m is not None and math.dist((m.x, m.y, -m.z), (n, e, 6.0)) < 0.3:  # the law tracks to cm
                    close = m
            assert close is not None, log.read_text()[-2000:]
            assert g.heartbeat().custom_mode == px4_custom_mode("hold")
            r = ground(port, "mode", "land")
            assert r.returncode == 0, r.stderr
            assert g.heartbeat(lambda m: m.custom_mode == px4_custom_mode("land")) is not None
        finally:
            g.close()
