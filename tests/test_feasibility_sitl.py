"""Feasibility and the forced disarm as a user meets them, with `l1quad-ground` against `l1quad sitl`: a plan whose
waypoints are thousands of km away (QGroundControl's SectionTest.plan flown from Zurich) is stored with a warning
and refused at start with one line naming the item, the distance and the limit, and the vehicle stays where it is;
`disarm` in the air is refused and `disarm --force` (param2 21196) stops the rotors."""
from __future__ import annotations

import math
import os
import re
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import pytest  # noqa: E402

from ground.station.mavclient import MavClient  # noqa: E402
from testing.sitlproc import SitlProcess, free_udp_port  # noqa: E402
from l1quad.mavlink.mav import MAV  # noqa: E402

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[1]
FAR_PLAN = ROOT / "tests" / "data" / "far_away.plan"
SPEED = 6.0
AUTO_MISSION = (4 << 16) | (4 << 24)


def ground(port, *args, timeout=60):
    script = Path(sys.executable).with_name("l1quad-ground")
    cmd = [str(script)] if script.exists() else [sys.executable, "-m", "ground"]
    return subprocess.run(cmd + ["--listen", str(port), "--timeout", "20", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


def one_line_error(r):
    assert "Traceback" not in r.stderr, r.stderr
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert r.returncode == 1 and len(lines) == 1, (r.returncode, r.stderr)
    return lines[0]


def vehicle_state(port):
    """(LOCAL_POSITION_NED, HEARTBEAT) as the vehicle streams them now: both heard after the socket opened.

    The autopilot's HEARTBEAT (component 1) is the one `wait_heartbeat` returns. The streams run on the wall clock
    (1 Hz and 10 Hz), so 20 s is 20 periods even on a machine whose other tests load both cores (asking for a
    second HEARTBEAT within 5 s failed once in CI)."""
    with MavClient(local=("127.0.0.1", port), keepalive=False) as c:
        hb = c.wait_heartbeat(20.0)
        pos = c.recv_match("LOCAL_POSITION_NED", 20.0)
    assert c.internal_errors == 0, c.ep.last_internal_error
    assert pos is not None and hb.get_srcComponent() == 1
    return pos, hb


def arm(port):
    for _ in range(60):  # refused until the vehicle has its first state from the simulator
        r = ground(port, "arm")
        if r.returncode == 0:
            return
        time.sleep(0.3)
    raise AssertionError(r.stderr)


@pytest.mark.slow
def test_a_plan_thousands_of_km_away_is_refused_in_one_line_and_the_vehicle_stays(tmp_path):
    port = free_udp_port()
    log = tmp_path / "sitl.log"
    with SitlProcess([port], speed=SPEED, log=log):
        vehicle_state(port)  # the vehicle knows where it is (without a position PX4 skips MIS_DIST_1WP, as we do)
        up = ground(port, "mission", "upload", str(FAR_PLAN))
        assert up.returncode == 0 and "mission: 6 items uploaded" in up.stdout, up.stdout + up.stderr + \
            log.read_text()[-2000:]
        assert re.fullmatch(r"vehicle: mission infeasible: mission item 1: \d+ km from the vehicle, beyond "
                            r"MIS_DIST_1WP 900 m\n", up.stderr), up.stderr  # stored, and said why it cannot fly
        arm(port)
        p0, _ = vehicle_state(port)
        line = one_line_error(ground(port, "start"))
        m = re.fullmatch(r"start: MAV_RESULT_DENIED: mission infeasible: mission item 1: (\d+) km from the "
                         r"vehicle, beyond MIS_DIST_1WP 900 m", line)
        assert m, line
        assert abs(int(m.group(1)) - 8428) <= 1  # Zurich - Seattle on the sphere (tests/test_feasibility.py)
        time.sleep(2.0)  # 12 s of vehicle time: the mission at MPC_XY_CRUISE would be 60 m west by now
        p1, hb = vehicle_state(port)
        assert hb.custom_mode != AUTO_MISSION
        # armed on the ground at home the vehicle holds still: centimetres, against the metres a start would fly;
        # on the ground is below 0.3 m (the CG at 0 on the paper's ground, at the 0.15 m legs on a landing gear)
        assert math.hypot(p1.x - p0.x, p1.y - p0.y) < 0.5 and -p1.z < 0.3, (p0, p1)
        r = ground(port, "disarm")  # still on the ground: a plain disarm is accepted
        assert r.returncode == 0 and "disarm: MAV_RESULT_ACCEPTED" in r.stdout, r.stderr
    assert "mission infeasible: mission item 1:" in log.read_text()


@pytest.mark.slow
def test_disarm_force_disarms_in_the_air_and_plain_disarm_is_refused(tmp_path):
    port = free_udp_port()
    log = tmp_path / "sitl.log"
    with SitlProcess([port], speed=SPEED, log=log):
        arm(port)
        r = ground(port, "takeoff", "--alt", "3")
        assert r.returncode == 0, r.stderr
        for _ in range(100):
            pos, hb = vehicle_state(port)
            if -pos.z > 2.0:
                break
        assert -pos.z > 2.0, log.read_text()[-2000:]
        line = one_line_error(ground(port, "disarm"))
        assert "MAV_RESULT_DENIED" in line and "disarm refused in flight" in line and "21196" in line
        r = ground(port, "disarm", "--force")
        assert r.returncode == 0 and "disarm: MAV_RESULT_ACCEPTED" in r.stdout, r.stderr
        _, hb = vehicle_state(port)
        assert not hb.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED
        for _ in range(100):  # rotors off: it falls to the ground (below 0.3 m, as above)
            pos, _ = vehicle_state(port)
            if -pos.z < 0.3:
                break
        assert -pos.z < 0.3, pos
