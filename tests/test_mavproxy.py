"""MAVProxy against `l1quad sitl`, as its user types it: `wp load` of a QGroundControl WPL file, `wp list`,
`param fetch`, `param show`, arming and mode changes (`long DO_SET_MODE 1 MAIN SUB`: MAVProxy's `mode NAME` hands
PX4's mode tuple to pymavlink, which cannot send it, against any PX4 vehicle). Runs where `mavproxy.py` is
installed (`pip install MAVProxy --no-deps pyserial`), skipped elsewhere. A pymavlink monitor on a second link
checks what the vehicle did."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import pytest  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from testing.sitlproc import SitlProcess, free_udp_port  # noqa: E402

M = mavutil.mavlink
ROOT = Path(__file__).resolve().parents[1]
WPL = ROOT / "examples" / "mission.waypoints"
MAVPROXY = shutil.which("mavproxy.py", path=str(Path(sys.executable).parent) + os.pathsep + os.environ["PATH"])

pytestmark = [pytest.mark.integration,
              pytest.mark.skipif(MAVPROXY is None, reason="MAVProxy is not installed (pip install MAVProxy "
                                                          "--no-deps pyserial)")]


def px4_mode(main, sub):
    return (main << 16) | (sub << 24)


def wpl_rows():
    rows = [line.split("\t") for line in WPL.read_text().splitlines()[1:] if line.strip()]
    return [(int(r[3]), int(r[2]), float(r[8]), float(r[9]), float(r[10])) for r in rows]


class Session:
    """mavproxy.py with its stdin as the keyboard, its output collected."""

    def __init__(self, port, cwd, modules="wp,param,mode,cmdlong,arm,misc"):  # no terrain: offline
        self.p = subprocess.Popen([MAVPROXY, f"--master=udpin:127.0.0.1:{port}", "--no-state",
                                   f"--default-modules={modules}"],
                                  stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                  cwd=cwd, bufsize=1)
        self.out: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.p.stdout:
            self.out.append(line)

    def text(self) -> str:
        return "".join(self.out)

    def type(self, line):
        self.p.stdin.write(line + "\n")
        self.p.stdin.flush()

    def wait_for(self, text, timeout=20.0):
        end = time.monotonic() + timeout
        while text not in self.text():
            assert time.monotonic() < end, f"MAVProxy never printed {text!r}:\n{self.text()[-3000:]}"
            time.sleep(0.1)

    def close(self):
        try:
            self.type("exit")
            self.p.wait(10)
        except (OSError, subprocess.TimeoutExpired):
            self.p.kill()
            self.p.wait(5)


def vehicle_param_count() -> int:
    """The size of the parameter table `l1quad sitl`'s autopilot serves (its GcsServer's)."""
    from autopilot.flight import Autopilot
    from autopilot.gcs.server import GcsServer
    from autopilot.laws.params import ControllerParams
    gcs = GcsServer([], Autopilot(ControllerParams()), log=lambda s: None)
    try:
        return gcs.params.count
    finally:
        gcs.close()


def test_mavproxy_loads_lists_fetches_and_changes_modes(tmp_path):
    p_proxy, p_monitor = free_udp_port(), free_udp_port()
    log = tmp_path / "sitl.log"
    with SitlProcess([p_proxy, p_monitor], speed=6.0, log=log):
        mon = mavutil.mavlink_connection(f"udpin:127.0.0.1:{p_monitor}", source_system=254, dialect="common")
        mp = Session(p_proxy, tmp_path)
        modes, armed = [], []
        stop = threading.Event()

        def watch():
            while not stop.is_set():
                m = mon.recv_match(type="HEARTBEAT", blocking=True, timeout=0.3)
                if m is not None and m.get_srcSystem() == 1 and m.get_srcComponent() == 1:
                    modes.append(m.custom_mode)
                    armed.append(bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED))
        t = threading.Thread(target=watch, daemon=True)
        t.start()
        try:
            mp.wait_for("online system 1", 60.0)
            time.sleep(1.0)
            mp.type(f"wp load {WPL}")
            mp.wait_for("Got MISSION_ACK: TYPE_MISSION: ACCEPTED")
            mp.type("wp list")
            mp.wait_for("Requesting 5 waypoints")
            time.sleep(2.0)
            listed = [line for line in mp.text().splitlines() if " p1=" in line]
            got = [(int(x.split()[0]), int(x.split()[1]), float(x.split()[2]), float(x.split()[3]),
                    float(x.split()[4])) for x in listed[-5:]]
            want = wpl_rows()
            assert len(got) == len(want)
            for a, b in zip(got, want):  # the vehicle holds the file, item for item (degE7, float32 altitude)
                assert a[:2] == b[:2] and a[2:] == pytest.approx(b[2:], abs=1e-6)
            mp.type("param fetch")
            mp.wait_for(f"Received {vehicle_param_count()} parameters")
            mp.type("param show MPC_XY_CRUISE")
            mp.wait_for("MPC_XY_CRUISE    5.0")
            for _ in range(20):  # arming waits for the simulator's first state
                mp.type("arm throttle")
                time.sleep(1.0)
                if armed and armed[-1]:
                    break
            assert armed and armed[-1], mp.text()[-2000:]
            mp.type("long DO_SET_MODE 1 4 2")  # AUTO.TAKEOFF: up to MIS_TAKEOFF_ALT, then Hold (as PX4)
            mp.wait_for("AP: takeoff complete, holding")
            mp.type("long DO_SET_MODE 1 4 6")  # AUTO.LAND
            deadline = time.monotonic() + 40
            while not (modes and modes[-1] == px4_mode(4, 3) and not armed[-1]) and time.monotonic() < deadline:
                time.sleep(0.3)  # lands, disarms, back in Hold
            # AUTO.LAND took (ACCEPTED), the vehicle landed and disarmed; at --speed 6 the landing lasts under a wall
            # second, so the 1 Hz HEARTBEAT may not show AUTO.LAND itself: the vehicle's own words do
            assert "DO_SET_MODE: ACCEPTED" in mp.text().split("AP: takeoff complete")[-1], mp.text()[-2000:]
            mp.wait_for("AP: landed, disarming")
            assert not armed[-1] and modes[-1] == px4_mode(4, 3), mp.text()[-2000:]
        finally:
            stop.set()
            t.join(2.0)
            mp.close()
            mon.close()
    assert "Traceback" not in mp.text()
