"""The ground phase across the processes, as a user meets it: `l1quad sitl --speed 5` with PX4's defaults, a mission
with horizontal legs, RTL, the auto-disarm after landing (COM_DISARM_LAND), then `l1quad-ground arm` and nothing
else: the vehicle idles where it landed, does not move or tip, and disarms itself after COM_DISARM_PRFLT."""
from __future__ import annotations

import json
import math
import os
import threading
import time

os.environ.setdefault("MAVLINK20", "1")

import pytest  # noqa: E402
from pymavlink import mavutil  # noqa: E402
from pyulog import ULog  # noqa: E402

from ground.plans import planfile  # noqa: E402
from testing.sitlproc import SitlProcess, free_udp_port  # noqa: E402
from l1quad import geo  # noqa: E402
from l1quad.mavlink.mission import MissionItem  # noqa: E402
from test_sitl_mission import ground  # noqa: E402

pytestmark = [pytest.mark.integration, pytest.mark.slow]

M = mavutil.mavlink
HOME = geo.DEFAULT_HOME
SPEED = 5.0  # the speed: 10 s of vehicle time are 2 s of wall time


def square_plan(path, side_m=20.0, alt_m=10.0):
    """A QGroundControl plan: takeoff, four corners of a square, each with a heading (no landing); the last seq."""
    rel = M.MAV_FRAME_GLOBAL_RELATIVE_ALT
    items = [MissionItem.from_params(0, M.MAV_CMD_NAV_TAKEOFF, rel, [0, 0, 0, None, HOME[0], HOME[1], alt_m])]
    corners = [(side_m, 0.0, 30.0), (side_m, side_m, 120.0), (0.0, side_m, 215.0), (5.0, 3.0, 325.0)]
    for k, (n, e, yaw) in enumerate(corners, start=1):
        lat, lon, _ = geo.ned_to_geodetic(n, e, 0.0, HOME)
        items.append(MissionItem.from_params(k, M.MAV_CMD_NAV_WAYPOINT, rel, [0, 0, 0, yaw, lat, lon, alt_m]))
    path.write_text(json.dumps(planfile.to_qgc_plan(items, home=HOME)))
    return len(items) - 1


class Monitor:
    """A second ground-station link that reads everything: positions (NED), attitudes, arming, texts."""

    def __init__(self, port):
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=254, source_component=190,
                                               dialect="common")
        self.pos, self.att, self.texts, self.armed, self.reached = [], [], [], [], []
        self.landed_state = None
        self._stop = False
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self):
        hb = self.conn.recv_match(type="HEARTBEAT", blocking=True, timeout=60)
        assert hb is not None, "no vehicle"
        for mid in (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_ATTITUDE):
            self.conn.mav.command_long_send(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mid, 20000, 0, 0, 0, 0, 0)
        self._thread.start()
        return self

    def _run(self):
        while not self._stop:
            m = self.conn.recv_match(blocking=True, timeout=0.2)
            if m is None or m.get_srcSystem() != 1:
                continue
            t = m.get_type()
            if t == "LOCAL_POSITION_NED":
                self.pos.append((time.monotonic(), m.x, m.y, m.z))
            elif t == "ATTITUDE":
                self.att.append((time.monotonic(), m.roll, m.pitch, m.yaw))
            elif t == "STATUSTEXT":
                self.texts.append((time.monotonic(), m.text))
            elif t == "MISSION_ITEM_REACHED":
                self.reached.append(m.seq)
            elif t == "EXTENDED_SYS_STATE":
                self.landed_state = m.landed_state
            elif t == "HEARTBEAT" and m.get_srcComponent() == 1:
                self.armed.append((time.monotonic(), bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)))

    def arm_and_start(self):
        """Arm and start the mission back to back (two l1quad-ground calls may take longer than the preflight
        auto-disarm's 2 s of wall time at x5 on a loaded machine)."""
        for cmd, p1 in ((M.MAV_CMD_COMPONENT_ARM_DISARM, 1), (M.MAV_CMD_MISSION_START, 0)):
            self.conn.mav.command_long_send(1, 1, cmd, 0, p1, 0, 0, 0, 0, 0, 0)

    def wait_text(self, text, timeout, after=0.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            hits = [t for t, s in list(self.texts) if text in s and t >= after]
            if hits:
                return hits[0]
            time.sleep(0.05)
        raise AssertionError(f"no {text!r} within {timeout} s: {[s for _, s in self.texts][-8:]}")

    def stop(self):
        self._stop = True
        if self._thread.is_alive():
            self._thread.join(2.0)
        self.conn.close()


def test_after_rtl_and_auto_disarm_an_armed_vehicle_left_alone_stays_put_and_disarms(tmp_path):
    plan = tmp_path / "square.plan"
    last = square_plan(plan)
    p_ground, p_monitor = free_udp_port(), free_udp_port()
    log = tmp_path / "sitl.log"
    logs = tmp_path / "logs"
    sitl = SitlProcess([p_ground, p_monitor], speed=SPEED, log=log, params={}, log_dir=logs).start()  # PX4's defaults
    mon = Monitor(p_monitor)
    try:
        mon.start()
        up = ground(p_ground, "mission", "upload", str(plan))
        assert up.returncode == 0, up.stdout + up.stderr
        for _ in range(40):  # the vehicle takes arming once it has its first state
            mon.arm_and_start()
            time.sleep(0.3)
            if any("mission started" in s for _, s in mon.texts):
                break
        end = time.monotonic() + 90
        while last not in mon.reached and time.monotonic() < end:
            time.sleep(0.1)
        assert last in mon.reached, f"mission not flown: {mon.reached} {[s for _, s in mon.texts][-5:]}"
        r = ground(p_ground, "rtl")
        assert r.returncode == 0, r.stdout + r.stderr
        t_disarm = mon.wait_text("COM_DISARM_LAND", 120)
        landed_at = mon.wait_text("landing detected", 1, after=0.0)
        assert landed_at <= t_disarm
        time.sleep(0.5)
        t_arm = time.monotonic()
        r = ground(p_ground, "arm")
        assert r.returncode == 0 and "MAV_RESULT_ACCEPTED" in r.stdout, r.stdout + r.stderr
        t_off = mon.wait_text("COM_DISARM_PRFLT", 60, after=t_arm)
        time.sleep(1.0)  # and a second more on the ground, disarmed
        t_end = time.monotonic()
    finally:
        mon.stop()
        code = sitl.stop()
    assert code == 0, log.read_text()[-2000:]
    # on the ground from the landing's disarm to the end: the position and the attitude of the landing, held
    ground_pos = [p for p in mon.pos if t_disarm <= p[0] <= t_end]
    ground_att = [a for a in mon.att if t_disarm <= a[0] <= t_end]
    assert len(ground_pos) > 50 and len(ground_att) > 50
    x0, y0 = ground_pos[0][1], ground_pos[0][2]
    drift = max(math.hypot(p[1] - x0, p[2] - y0) for p in ground_pos)
    tilt = max(math.degrees(math.acos(math.cos(a[1]) * math.cos(a[2]))) for a in ground_att)
    yaw_change = max(abs(math.remainder(a[3] - ground_att[0][3], 2 * math.pi)) for a in ground_att)
    assert drift < 0.1, f"slid {drift:.3f} m on the ground"
    assert tilt < 5.0, f"tilted {tilt:.1f} deg on the ground"
    assert math.degrees(yaw_change) < 2.0
    assert math.hypot(x0, y0) < 1.0  # it landed at home
    assert any(armed for t, armed in mon.armed if t_arm <= t <= t_off)
    assert not mon.armed[-1][1] and mon.landed_state == M.MAV_LANDED_STATE_ON_GROUND
    # the time it stood armed, on the vehicle clock (its flight log; the wall clock is the machine's, 2 s at x5 or
    # 17 s on a starved CI machine): PX4's COM_DISARM_PRFLT default of 10 s, from the arming's step to the step
    # that disarms, whose text is stamped with the step before it (tests/test_ulog.py)
    flights = sorted(logs.glob("*.ulg"))
    assert len(flights) == 2  # the mission, and the arming left alone
    said = {m.message.split(" (")[0]: m.timestamp for m in ULog(str(flights[1])).logged_messages}
    armed_s = (said["no takeoff, disarming"] - said["armed"]) * 1e-6
    assert armed_s == pytest.approx(10.0, abs=0.015)  # within a control step (10 ms) and a half of the limit
