"""The vehicle flies examples/obstacles.plan end to end: `l1quad-ground mission upload` (a QGroundControl plan with
two geofence exclusion circles on its path), arm and start from the ground script, and a pymavlink monitor on a
second link checks every streamed position against the circles, a MISSION_ITEM_REACHED per item, and the disarm
after the landing."""
from __future__ import annotations

import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import pytest  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from ground.plans import planfile  # noqa: E402
from testing.sitlproc import SitlProcess, free_udp_port  # noqa: E402
from l1quad import geo  # noqa: E402

pytestmark = [pytest.mark.integration, pytest.mark.slow]

M = mavutil.mavlink
ROOT = Path(__file__).resolve().parents[1]
PLAN = ROOT / "examples" / "obstacles.plan"
SPEED = 6.0  # about 125 s of flight in about 21 s (faster is less reliable on a loaded 2-core machine)
HOME = geo.DEFAULT_HOME


def ground_cmd():
    """The installed `l1quad-ground` console script next to this Python, else the module."""
    script = Path(sys.executable).with_name("l1quad-ground")
    return [str(script)] if script.exists() else [sys.executable, "-m", "ground"]


def ground(port, *args, timeout=60):
    return subprocess.run(ground_cmd() + ["--listen", str(port), "--timeout", "20", *args], capture_output=True,
                          text=True, timeout=timeout, cwd=ROOT)


def arm_and_start(port):
    """`l1quad-ground arm`, then `start` (the mission), each retried while the vehicle waits for the simulator's
    first state; the result of `start`."""
    for action in ("arm", "start"):
        for _ in range(20):
            r = ground(port, action)
            if r.returncode == 0:
                break
            time.sleep(0.3)
        assert r.returncode == 0 and "MAV_RESULT_ACCEPTED" in r.stdout, f"{action}: {r.stdout}{r.stderr}"
    return r


def segment_distance(c, a, b):
    """Horizontal distance from point c to the segment a-b (NE metres)."""
    ax, ay, bx, by = a[0], a[1], b[0], b[1]
    dx, dy = bx - ax, by - ay
    L2 = dx * dx + dy * dy
    t = 0.0 if L2 == 0 else max(0.0, min(1.0, ((c[0] - ax) * dx + (c[1] - ay) * dy) / L2))
    return math.hypot(ax + t * dx - c[0], ay + t * dy - c[1])


def min_clearance(track, centre, radius):
    """Smallest horizontal distance of the polyline through the samples to the circle's edge (< 0: inside)."""
    if len(track) == 1:
        return math.hypot(track[0][0] - centre[0], track[0][1] - centre[1]) - radius
    return min(segment_distance(centre, a, b) for a, b in zip(track, track[1:])) - radius


def test_plan_is_what_the_example_promises():
    mission, fence = planfile.load(str(PLAN))
    cmds = [it.command for it in mission]
    assert cmds == [M.MAV_CMD_NAV_TAKEOFF] + [M.MAV_CMD_NAV_WAYPOINT] * 4 + [M.MAV_CMD_NAV_LOITER_TURNS,
                                                                             M.MAV_CMD_NAV_LAND]
    assert all(it.frame == M.MAV_FRAME_GLOBAL_RELATIVE_ALT for it in mission)
    assert [it.command for it in fence] == [M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION] * 2
    wps = [geo.geodetic_to_ned(it.lat_deg, it.lon_deg, HOME[2], HOME)[:2] for it in mission[:5]]
    for it in fence:  # each circle sits on the straight line between two consecutive waypoints
        c = geo.geodetic_to_ned(it.lat_deg, it.lon_deg, HOME[2], HOME)[:2]
        assert min(segment_distance(c, a, b) for a, b in zip(wps, wps[1:])) < 0.5
        assert 1.0 <= it.param1 <= 10.0
    span = max(math.hypot(*w) for w in wps)
    assert 10 <= span <= 60  # a few tens of metres


def fly_reference(mission, fence, t_end=400.0, dt=0.01):
    """The commander's mission reference with a perfectly tracking vehicle (no processes): (track Z-up, reached
    seqs, the time the landing's last point was reached or None)."""
    from autopilot.commander import Commander
    from l1quad.mavlink.mission import FENCE, MISSION

    c = Commander(home=HOME)
    c.set_plan(MISSION, mission)
    c.set_plan(FENCE, fence)
    pos = (0.0, 0.0, 0.0)
    c.update(0.0, pos, (0.0, 0.0, 0.0))
    assert c.arm(None)[0] == M.MAV_RESULT_ACCEPTED and c.start_mission()[0] == M.MAV_RESULT_ACCEPTED
    track, reached, t = [], [], 0.0
    while t < t_end:
        pos, vel, _, _ = c.sample(t, pos)
        c.update(t, pos, vel)
        track.append(pos)
        reached += c.reached_events
        c.reached_events.clear()
        if c.trajectory is not None and c.trajectory.landed:  # the landing's last point: the reference's end
            return track, reached, t
        t += dt
    return track, reached, None


def test_reference_of_the_plan_clears_both_circles_and_finishes():
    mission, fence = planfile.load(str(PLAN))
    track, reached, t_done = fly_reference(mission, fence)
    assert t_done is not None and t_done < 140, "the mission reference did not finish (stalled?)"
    assert reached == list(range(len(mission)))
    for it in fence:
        n, e, _ = geo.geodetic_to_ned(it.lat_deg, it.lon_deg, HOME[2], HOME)
        centre = (n, -e)  # Z-up: x north, y west
        assert min_clearance(track, centre, it.param1) > 2.0


@pytest.mark.parametrize("radius", [0.8, 3.0, 8.0])
def test_a_circle_exactly_on_the_leg_is_passed_without_stalling(radius):
    """The worst case of a potential field: the obstacle centre exactly on the line to the next waypoint."""
    from l1quad.mavlink.mission import FENCE, MissionItem

    L = M.MAV_FRAME_LOCAL_NED
    far = 4 * radius + 10.0
    mission = [MissionItem.from_params(0, M.MAV_CMD_NAV_TAKEOFF, L, [0, 0, 0, 0, 0, 0, -4]),
               MissionItem.from_params(1, M.MAV_CMD_NAV_WAYPOINT, L, [0, 0, 0, 0, far, 0, -4])]
    fence = [MissionItem.from_params(0, M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, L, [radius, 0, 0, 0, far / 2, 0, 0],
                                     mission_type=FENCE)]
    track, reached, _ = fly_reference(mission, fence, t_end=1.875 * far + 60.0)
    assert reached == [0, 1], "the guide point stalled in front of the obstacle"
    assert math.dist(track[-1], (far, 0.0, 4.0)) < 0.6
    assert min_clearance(track, (far / 2, 0.0), radius) > 0.4 * radius


def test_vehicle_flies_the_plan_around_both_circles_and_lands(tmp_path):
    mission, fence = planfile.load(str(PLAN))
    circles = [(geo.geodetic_to_ned(it.lat_deg, it.lon_deg, HOME[2], HOME)[:2], float(it.param1)) for it in fence]
    targets = {it.seq: geo.geodetic_to_ned(it.lat_deg, it.lon_deg, HOME[2], HOME)[:2] + (it.z,)
               for it in mission if it.command == M.MAV_CMD_NAV_WAYPOINT}
    p_ground, p_monitor = free_udp_port(), free_udp_port()
    log = tmp_path / "sitl.log"
    sitl = SitlProcess([p_ground, p_monitor], speed=SPEED, log=log).start()
    mon = mavutil.mavlink_connection(f"udpin:127.0.0.1:{p_monitor}", source_system=254, source_component=190,
                                     dialect="common")
    local, glob, reached, texts = [], [], [], []
    state = {"armed_seen": False, "landed": None, "stop": False}
    finished = threading.Event()

    def monitor():  # reads all the time: UDP drops what a slow reader leaves in the socket buffer
        while not state["stop"]:
            m = mon.recv_match(blocking=True, timeout=0.2)
            if m is None or m.get_srcSystem() != 1:
                continue
            t = m.get_type()
            if t == "LOCAL_POSITION_NED":
                local.append((m.x, m.y, -m.z))
            elif t == "GLOBAL_POSITION_INT":
                n, e, _ = geo.geodetic_to_ned(m.lat / 1e7, m.lon / 1e7, HOME[2], HOME)
                glob.append((n, e, m.relative_alt / 1000.0))
            elif t == "MISSION_ITEM_REACHED":
                reached.append(m.seq)
            elif t == "STATUSTEXT":
                texts.append(m.text)
            elif t == "EXTENDED_SYS_STATE":
                state["landed"] = m.landed_state
            elif t == "HEARTBEAT" and m.get_srcComponent() == 1:  # the autopilot (the camera beats too)
                armed = bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
                state["armed_seen"] |= armed
                if state["armed_seen"] and not armed and reached and reached[-1] == len(mission) - 1:
                    finished.set()

    reader = None
    try:
        hb = mon.recv_match(type="HEARTBEAT", blocking=True, timeout=60)
        assert hb is not None, f"no vehicle: {log.read_text()[-2000:]}"
        # position streams at 50 Hz of wall time: a sample every 0.12 s of flight at x6
        for mid in (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT):
            mon.mav.command_long_send(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mid, 20000, 0, 0, 0, 0, 0)
            ack = mon.recv_match(type="COMMAND_ACK", blocking=True, timeout=3)
            assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        reader = threading.Thread(target=monitor, daemon=True)
        reader.start()

        up = ground(p_ground, "mission", "upload", str(PLAN))
        assert up.returncode == 0, up.stdout + up.stderr
        assert "mission: 7 items uploaded" in up.stdout and "fence: 2 items uploaded" in up.stdout
        arm_and_start(p_ground)
        assert finished.wait(90.0), f"mission did not finish: reached {reached}, last {local[-1:]}, {texts[-5:]}"
        time.sleep(0.5)  # the last samples on the ground
        # the ground script reads back what the vehicle flew: the same plan, home included for QGroundControl
        saved = tmp_path / "downloaded.plan"
        down = ground(p_ground, "mission", "download", "--out", str(saved))
        assert down.returncode == 0, down.stdout + down.stderr
        again = planfile.read_plan(str(saved))
        assert again.mission == mission
        assert again.home == pytest.approx(HOME, abs=1e-6)
        fdown = ground(p_ground, "fence", "download")
        assert fdown.returncode == 0 and fdown.stdout.count("MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION") == 2, fdown.stdout
    finally:
        state["stop"] = True
        if reader is not None:
            reader.join(2.0)
        mon.close()
        code = sitl.stop()
    assert code == 0, log.read_text()[-2000:]

    assert reached == list(range(len(mission))), reached  # one MISSION_ITEM_REACHED per item, in order
    assert any("avoiding 2 obstacles" in t for t in texts), texts
    assert state["landed"] == M.MAV_LANDED_STATE_ON_GROUND
    assert len(local) > 300 and len(glob) > 300
    for track, name in ((local, "LOCAL_POSITION_NED"), (glob, "GLOBAL_POSITION_INT")):
        for k, (c, r) in enumerate(circles):
            clearance = min_clearance(track, c, r)
            assert clearance > 0.5, f"{name}: entered circle {k + 1} (clearance {clearance:.2f} m)"
        top = max(p[2] for p in track)
        assert 5.5 <= top <= 7.0, f"{name}: top altitude {top:.2f} m (plan: 6 m)"
        for seq, (n, e, alt) in targets.items():  # the vehicle itself was at each waypoint
            d = min(math.hypot(p[0] - n, p[1] - e) + abs(p[2] - alt) for p in track)
            assert d < 1.5, f"{name}: never near waypoint {seq} ({d:.2f} m)"
        end = track[-1]
        assert math.hypot(end[0], end[1]) < 1.0 and abs(end[2]) < 0.3, f"{name}: ended at {end}"
