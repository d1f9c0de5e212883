"""`l1quad-ground` as a user types it, against `l1quad sitl`: every mistake gets one line (no traceback), values read
as a person reads them, plans are checked before a vehicle is contacted, a terminal's one-shot commands are no
data link the failsafe could lose, `watch` is."""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import pytest  # noqa: E402

from testing.sitlproc import SitlProcess, free_udp_port  # noqa: E402
from ground.station.watch import mode_name, num, status_line  # noqa: E402

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[1]
SPEED = 6.0


def ground_cmd():
    script = Path(sys.executable).with_name("l1quad-ground")
    return [str(script)] if script.exists() else [sys.executable, "-m", "ground"]


def ground(port, *args, timeout=60, listen=True):
    pre = ["--listen", str(port)] if listen else []
    return subprocess.run(ground_cmd() + pre + ["--timeout", "20", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


def one_line_error(r, code=None):
    """The process failed with one line on stderr and no traceback."""
    assert "Traceback" not in r.stderr, r.stderr
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert len(lines) == 1, r.stderr
    if code is not None:
        assert r.returncode == code, (r.returncode, r.stderr)
    else:
        assert r.returncode != 0
    return lines[0]


@pytest.fixture(scope="module")
def sitl(tmp_path_factory):
    port = free_udp_port()
    log = tmp_path_factory.mktemp("sitl") / "sitl.log"
    with SitlProcess([port], speed=SPEED, log=log):
        r = ground(port, "params", "get", "MIS_TIMED")  # waits for the vehicle
        assert r.returncode == 0, r.stderr + log.read_text()[-2000:]
        yield port, log


def test_status_line_is_readable_offline():
    from types import SimpleNamespace as N
    hb = N(base_mode=0, custom_mode=(4 << 16) | (3 << 24))
    lp = N(x=-0.04, y=12.31, z=-5.0, vx=0.0, vy=0.0)
    mc = N(seq=0, total=65535)
    line = status_line({"HEARTBEAT": hb, "LOCAL_POSITION_NED": lp, "MISSION_CURRENT": mc})
    assert "disarmed" in line and "Hold" in line and "no mission" in line
    assert "alt    5.0 m" in line and "-0.0" not in line and "speed" in line
    assert mode_name((4 << 16) | (4 << 24)) == "Mission" and mode_name((4 << 16) | (6 << 24)) == "Land"
    assert num(-0.04, 5) == "  0.0"
    short = status_line({"HEARTBEAT": hb})
    long = status_line({"HEARTBEAT": hb, "LOCAL_POSITION_NED": lp})
    assert len(short) < len(long)  # the terminal line is cleared to its end on redraw (\033[K): tested below


def test_watch_names_the_mode_from_its_first_line():
    """The heartbeat the connection waited for is the mode of the first line, before the next one (1 Hz) arrives."""
    import io
    from types import SimpleNamespace as N
    from ground.station.watch import watch
    lp = N(x=0.0, y=0.0, z=-3.0, vx=0.0, vy=0.0, get_type=lambda: "LOCAL_POSITION_NED", get_srcComponent=lambda: 1)
    queue = [lp]

    class Client:
        last_heartbeat = N(base_mode=0, custom_mode=(4 << 16) | (3 << 24))

        def recv_match(self, types, timeout):
            return queue.pop() if queue else None

    out = io.StringIO()
    assert watch(Client(), 0.2, out) == 0
    assert out.getvalue().splitlines()[0].split()[:2] == ["disarmed", "Hold"], out.getvalue()


class _ScriptedVehicle:
    """A client whose vehicle heartbeats while `up(t)` on a fake clock that each receive advances by its timeout
    (what a silent socket costs), and streams a position in between."""

    def __init__(self, up):
        from types import SimpleNamespace as N
        self.t = 0.0
        self.up = up
        self.target_component = 1
        self.statustexts = []
        self.last_heartbeat = self._hb()
        self._pos = N(x=1.0, y=2.0, z=-3.0, vx=0.0, vy=0.0, get_type=lambda: "LOCAL_POSITION_NED",
                      get_srcComponent=lambda: 1)
        self._next_hb = 0.0

    @staticmethod
    def _hb():
        from types import SimpleNamespace as N
        return N(base_mode=0, custom_mode=(4 << 16) | (3 << 24), get_type=lambda: "HEARTBEAT",
                 get_srcComponent=lambda: 1)

    def clock(self):
        return self.t

    def recv_match(self, types, timeout):
        if self.up(self.t) and self.t >= self._next_hb:  # 1 Hz, as the vehicle streams it
            self._next_hb = self.t + 1.0
            self.t += 0.01
            return self._hb()
        if self.up(self.t):
            self.t += 0.1
            return self._pos
        self.t += timeout  # nothing came: the whole timeout passed
        return None


class _Stamped:
    """An output that remembers the fake time of each line written."""

    def __init__(self, clock):
        self.clock, self.lines = clock, []

    def isatty(self):
        return False

    def write(self, text):
        self.lines += [(self.clock(), x) for x in text.splitlines() if x]

    def flush(self):
        pass


def test_watch_says_link_lost_after_qgcs_timeout_and_regained_when_the_heartbeat_returns():
    from ground.station.watch import LINK_LOST_S, watch
    gone, back = 2.0, 9.0  # the vehicle is silent from 2 s to 9 s
    vehicle = _ScriptedVehicle(lambda t: not gone <= t < back)
    out = _Stamped(vehicle.clock)
    assert watch(vehicle, 12.0, out, clock=vehicle.clock) == 0
    texts = [x for _, x in out.lines]
    lost = [t for t, x in out.lines if x.startswith("[link lost")]
    regained = [(t, x) for t, x in out.lines if x.startswith("[link regained")]
    assert texts.count(f"[link lost: no HEARTBEAT from the vehicle for {LINK_LOST_S:g} s]") == 1, texts
    last_hb = 1.0  # the last heartbeat before the silence (1 Hz from t = 0)
    assert last_hb + LINK_LOST_S < lost[0] <= last_hb + LINK_LOST_S + 0.5 + 1e-9  # within one receive timeout
    assert len(regained) == 1 and back <= regained[0][0] < back + 0.1, regained
    assert "regained after 8.0 s" in regained[0][1]  # since the last heartbeat at 1 s
    status = [t for t, x in out.lines if x.startswith("disarmed")]
    assert status and not any(lost[0] < t < regained[0][0] for t in status)  # no stale status line while lost
    assert any(t > regained[0][0] for t in status)  # and the line again once the link is back


def test_params_mistakes_get_one_line(sitl):
    port, _ = sitl
    line = one_line_error(ground(port, "params", "set", "TR_SL", "abc"), 2)
    assert "TR_SL" in line and "number" in line
    r = ground(port, "params", "set", "NOPE", "1")
    line = one_line_error(r, 1)
    assert line.count("NOPE") == 1 and "no parameter NOPE" in line and "None" not in line
    r = ground(port, "params", "set", "TR_MU", "1.7")  # must stay below TR_LAMBDA = 1.6: refused with the reason
    line = one_line_error(r, 1)
    assert "refused" in line and "TR_MU stays 1.5" in line


def test_values_print_as_people_read_them(sitl):
    port, _ = sitl
    r = ground(port, "params", "get", "CTRL_TS", "CTRL_LAW", "NAV_DLL_ACT", "MPC_XY_CRUISE", "VEH_LIFT_B")
    assert r.returncode == 0, r.stderr
    out = r.stdout
    assert "CTRL_TS = 0.01 s" in out and "0.0099999" not in out
    assert "CTRL_LAW = 3 (l1-nftstc)" in out
    assert "NAV_DLL_ACT = 0 (continue)" in out
    assert "MPC_XY_CRUISE = 5.0 m/s" in out  # PX4's default mission speed
    assert "VEH_LIFT_B = 5e-05" in out


def test_bad_plan_is_refused_before_any_vehicle_is_contacted(tmp_path):
    plan = {"fileType": "Plan", "version": 1, "mission": {"items": [
        {"type": "SimpleItem", "command": 22, "frame": 3, "params": [0, 0, 0, None, 47.3977, 8.5456, 10]},
        {"type": "SimpleItem", "command": 16, "frame": 0, "AltitudeMode": 3, "Altitude": 20,
         "params": [0, 0, 0, None, 47.3979, 8.5456, None]}]}}
    path = tmp_path / "terrain.plan"
    path.write_text(json.dumps(plan))
    nobody = free_udp_port()
    # refused before any vehicle is waited for: a wait would end in "no vehicle" (ground's 60 s subprocess timeout
    # is a hang guard only)
    line = one_line_error(ground(nobody, "mission", "upload", str(path)), 1)
    assert "mission item 2 (MAV_CMD_NAV_WAYPOINT)" in line and "terrain" in line and "no vehicle" not in line


def test_second_terminal_on_the_same_port_is_told_to_use_14540():
    port = free_udp_port()
    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    holder.bind(("127.0.0.1", port))
    try:
        line = one_line_error(ground(port, "arm"), 1)
    finally:
        holder.close()
    assert f"cannot listen on udp 127.0.0.1:{port}" in line and "--listen 14540" in line


def test_bad_connect_address_is_a_usage_error():
    r = ground(0, "--connect", "localhost", "arm", listen=False)
    assert "HOST:PORT" in one_line_error(r, 2)


def test_watch_shows_modes_by_name_and_ctrl_c_exits_130(sitl):
    port, _ = sitl
    r = ground(port, "watch", "--seconds", "2.5")
    assert r.returncode == 0, r.stderr
    lines = [x for x in r.stdout.splitlines() if x.strip() and not x.startswith("[")]
    assert lines, r.stdout
    last = lines[-1]
    assert "Hold" in last and "mode 4." not in last and "alt" in last and "speed" in last
    assert "-0.0" not in r.stdout and "\r" not in r.stdout  # a pipe gets whole lines
    p = subprocess.Popen(ground_cmd() + ["--listen", str(port), "--timeout", "20", "watch"], cwd=ROOT,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(2.0)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=10)
    assert p.returncode == 130 and "Traceback" not in err, err


def test_fence_survives_download_and_upload_of_a_plan(sitl, tmp_path):
    port, _ = sitl
    r = ground(port, "mission", "upload", str(ROOT / "examples" / "obstacles.plan"))
    assert r.returncode == 0 and "fence: 2 items uploaded" in r.stdout, r.stdout + r.stderr
    saved = tmp_path / "x.plan"
    r = ground(port, "mission", "download", "--out", str(saved))
    assert r.returncode == 0, r.stderr
    doc = json.loads(saved.read_text())
    assert len(doc["geoFence"]["circles"]) == 2 and not any(c["inclusion"] for c in doc["geoFence"]["circles"])
    r = ground(port, "mission", "upload", str(saved))
    assert "fence: 2 items uploaded" in r.stdout, r.stdout + r.stderr
    r = ground(port, "fence", "download")
    assert r.stdout.count("MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION") == 2
    bad = ground(port, "mission", "download", "--out", "/proc/x.plan")
    assert "cannot write /proc/x.plan" in one_line_error(bad, 2)


def test_scenario_file_uploads_its_plans(sitl):
    port, _ = sitl
    r = ground(port, "mission", "upload", str(ROOT / "scenarios" / "avoidance.toml"))
    assert r.returncode == 0, r.stderr
    assert "mission: 3 items uploaded" in r.stdout and "fence: 1 items uploaded" in r.stdout


def arm_and_take_off(port):
    for _ in range(30):
        r = ground(port, "arm")
        if r.returncode == 0:
            break
        time.sleep(0.3)
    assert r.returncode == 0, r.stderr
    r = ground(port, "takeoff", "--alt", "3")
    assert r.returncode == 0, r.stderr


@pytest.mark.slow
def test_in_air_disarm_is_denied_with_the_reason_and_one_shot_commands_are_no_link_to_lose(tmp_path):
    port = free_udp_port()
    log = tmp_path / "sitl.log"
    with SitlProcess([port], speed=10.0, log=log):
        for name, value in (("NAV_DLL_ACT", "2"), ("COM_DL_LOSS_T", "2.5"), ("RTL_RETURN_ALT", "4")):
            r = ground(port, "params", "set", name, value)  # return on link loss, after 2.5 s (a GCS beats at 1 Hz)
            assert r.returncode == 0, r.stderr + log.read_text()[-2000:]
        arm_and_take_off(port)
        time.sleep(3.5)  # in the air; no GCS heartbeat for 3.5 s (wall): only one-shot commands ran
        line = one_line_error(ground(port, "disarm"), 1)
        assert "MAV_RESULT_DENIED" in line and "disarm refused in flight" in line
        w = ground(port, "watch", "--seconds", "2")
        assert "Hold" in w.stdout and "Return" not in w.stdout and "ground station" not in w.stdout, w.stdout
        # `watch` is a ground station: when it goes away, the failsafe acts as PX4's does
        p = subprocess.Popen(ground_cmd() + ["--listen", str(port), "--timeout", "20", "watch"], cwd=ROOT,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        time.sleep(2.5)
        p.send_signal(signal.SIGINT)
        p.communicate(timeout=10)
        deadline = time.monotonic() + 8.0  # 2.5 s of wall time after `watch` went away, with room for a slow machine
        while "no ground station for 2.5 s: return" not in log.read_text() and time.monotonic() < deadline:
            time.sleep(0.1)
    assert "no ground station for 2.5 s: return" in log.read_text()


@pytest.mark.slow
def test_unsigned_ground_station_against_a_signing_vehicle_is_told_why(tmp_path):
    key = tmp_path / "gcs.key"
    key.write_text("l1quad test passphrase\n")
    port = free_udp_port()
    log = tmp_path / "sitl.log"
    with SitlProcess([port], speed=SPEED, log=log, extra=["--signing-key", str(key)]):
        r = ground(port, "arm", timeout=90)
        line = one_line_error(r, 1)
        assert "no COMMAND_ACK" in line and "unsigned message refused" in line and "--signing-key" in line
        signed = ground(port, "--signing-key", str(key), "params", "get", "MIS_TIMED", listen=True)
        assert signed.returncode == 0, signed.stderr
    assert "unsigned message refused" in log.read_text()  # the vehicle logged what it refused


def test_a_misspelt_parameter_gets_the_close_names(capsys, monkeypatch):
    from ground import __main__ as cli
    from ground.station.maverrors import ParamUnknown

    class Vehicle:
        def __enter__(self):
            return self

        def __exit__(self, *a):
            pass

        def param_set(self, name, value):
            raise ParamUnknown(f"the vehicle has no parameter {name}", name)

    monkeypatch.setattr(cli, "client", lambda args, keepalive=False: Vehicle())
    assert cli.main(["params", "set", "TR_SLL", "1"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no parameter TR_SLL; did you mean TR_SL" in err


def test_params_get_names_each_missing_parameter_and_prints_the_found_ones(capsys, monkeypatch):
    from ground import __main__ as cli
    from ground.station.maverrors import ParamUnknown
    table = {"CTRL_TS": 0.01, "MPC_XY_CRUISE": 5.0}

    class Vehicle:
        def __enter__(self):
            return self

        def __exit__(self, *a):
            pass

        def param_get(self, name):
            if name not in table:
                raise ParamUnknown(f"the vehicle has no parameter {name}", name)
            return table[name]

    monkeypatch.setattr(cli, "client", lambda args, keepalive=False: Vehicle())
    assert cli.main(["params", "get", "NOPE", "CTRL_TS", "TR_SLL", "MPC_XY_CRUISE"]) == 1
    out, err = capsys.readouterr()
    assert out.splitlines() == ["CTRL_TS = 0.01 s", "MPC_XY_CRUISE = 5.0 m/s"]
    lines = err.splitlines()
    assert len(lines) == 2 and "no parameter NOPE" in lines[0] and "no parameter TR_SLL; did you mean TR_SL" in lines[1]
    assert cli.main(["params", "get", "CTRL_TS"]) == 0 and capsys.readouterr().err == ""


def test_a_bug_in_handling_the_vehicles_messages_is_said_beside_the_commands_result(capsys, monkeypatch):
    from types import SimpleNamespace

    from ground import __main__ as cli

    class Vehicle:  # a client whose own handling of a decoded frame raised once (MavClient.internal_errors)
        internal_errors = 1
        ep = SimpleNamespace(last_internal_error="STATUSTEXT: RuntimeError: assembler bug")

        def __enter__(self):
            return self

        def __exit__(self, *a):
            pass

        def param_get(self, name):
            return 0.01

    def client(args, keepalive=False):
        cli._OPENED.append(Vehicle())
        return cli._OPENED[-1]

    monkeypatch.setattr(cli, "client", client)
    assert cli.main(["params", "get", "CTRL_TS"]) == 0  # the result stands
    out, err = capsys.readouterr()
    assert out == "CTRL_TS = 0.01 s\n"
    assert err == ("l1quad-ground: 1 internal error(s) handling the vehicle's messages, a bug (please report it); "
                   "the last: STATUSTEXT: RuntimeError: assembler bug\n")
    assert cli._OPENED == []  # reported once


def test_params_get_of_a_missing_name_against_the_vehicle(sitl):
    port, _ = sitl
    r = ground(port, "params", "get", "CTRL_TS", "NOPE_A", "MIS_TIMED", "NOPE_B")
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
    assert [x.split(" = ")[0] for x in r.stdout.splitlines()] == ["CTRL_TS", "MIS_TIMED"], r.stdout
    errors = r.stderr.splitlines()
    assert len(errors) == 2 and "no parameter NOPE_A" in errors[0] and "no parameter NOPE_B" in errors[1], r.stderr


def test_out_of_range_port_and_unwritable_run_folder_are_one_line_errors():
    r = subprocess.run(ground_cmd() + ["--listen", "99999", "arm"], capture_output=True, text=True, timeout=60)
    assert "--listen 99999" in one_line_error(r, 2)
    r = subprocess.run([sys.executable, "-m", "ground.cli", "run", "circle", "--in-process", "--out", "/proc/x"],
                       capture_output=True, text=True, timeout=120, cwd=ROOT)
    line = one_line_error(r, 2)
    assert "--out /proc/x" in line and "cannot write" in line
