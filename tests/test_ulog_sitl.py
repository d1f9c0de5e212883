"""The flight log across the processes, as a PX4 user gets it: `l1quad sitl` takes off and lands (the autopilot
disarms itself after landing, COM_DISARM_LAND), and the ULog it wrote comes home byte for byte through
`l1quad-ground logs list|download` and MAVProxy's `log list` / `log download`; pyulog reads it as Flight Review
does. `l1quad run` leaves a .ulg beside sim.tlog whose topics are the telemetry the run published."""
from __future__ import annotations

import glob
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from pyulog import ULog  # noqa: E402

from ground.station.mavclient import MavClient  # noqa: E402
from testing.sitlproc import SitlProcess, free_udp_port  # noqa: E402
from ground.telemetry_sink import load_telemetry  # noqa: E402
from l1quad import frames  # noqa: E402
from l1quad.telemetry import CONTROL_FIELDS, TRUTH_FIELDS  # noqa: E402
from l1quad.ulog import L1QUAD_TOPICS  # noqa: E402

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[1]
SPEED = 4.0
TAKEOFF_M = 3.0
MAVPROXY = shutil.which("mavproxy.py", path=str(Path(sys.executable).parent) + os.pathsep + os.environ["PATH"])
F32 = np.finfo(np.float32).eps


def ground(port, *args, timeout=120):
    return subprocess.run([sys.executable, "-m", "ground", "--listen", str(port), "--timeout", "30", *args],
                          capture_output=True, text=True, timeout=timeout, cwd=ROOT)


def wait_text(c: MavClient, text: str, timeout: float) -> None:
    end = time.monotonic() + timeout
    while not any(text in t for _, _, t in c.statustexts):
        assert time.monotonic() < end, f"the vehicle never said {text!r}: {[t for _, _, t in c.statustexts]}"
        c.recv_match("STATUSTEXT", 0.5)


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    """One takeoff to 3 m and landing of `l1quad sitl`, a parameter changed in the air; yields the ports of two
    ground stations and the vehicle's log folder, the vehicle still running."""
    tmp = tmp_path_factory.mktemp("ulog")
    ports = [free_udp_port() for _ in range(3)]  # l1quad-ground, MAVProxy, our monitor
    logs = tmp / "logs"
    with SitlProcess(ports, speed=SPEED, log=tmp / "sitl.log", log_dir=logs):
        mon = MavClient(local=("127.0.0.1", ports[2]), keepalive=False)
        try:
            mon.wait_heartbeat(120)
            for _ in range(60):  # arming waits for the simulator's first state
                r = ground(ports[0], "arm")
                if r.returncode == 0:
                    break
                time.sleep(0.5)
            assert r.returncode == 0, r.stderr
            assert ground(ports[0], "takeoff", "--alt", str(TAKEOFF_M)).returncode == 0
            wait_text(mon, "takeoff complete", 60)
            assert ground(ports[0], "params", "set", "MPC_XY_CRUISE", "7").returncode == 0
            assert ground(ports[0], "land").returncode == 0
            wait_text(mon, "landed, disarming", 60)
            end = time.monotonic() + 30
            while not glob.glob(str(logs / "*.ulg")):  # written by the autopilot's writer after the disarming
                assert time.monotonic() < end, (tmp / "sitl.log").read_text()[-3000:]
                time.sleep(0.2)
        finally:
            mon.close()
        yield ports, logs, tmp


def the_log(logs) -> Path:
    files = sorted(Path(logs).glob("*.ulg"))
    assert len(files) == 1, files  # one arming, one log
    return files[0]


def test_l1quad_ground_lists_and_downloads_the_log_byte_for_byte(flight):
    ports, logs, tmp = flight
    disk = the_log(logs)
    r = ground(ports[0], "logs", "list")
    assert r.returncode == 0, r.stderr
    rows = [line.split() for line in r.stdout.splitlines()[1:]]
    assert len(rows) == 1 and rows[0][0] == "0" and int(rows[0][-1]) == disk.stat().st_size, r.stdout
    for spec in ("latest", "0"):
        out = tmp / f"ground-{spec}.ulg"
        r = ground(ports[0], "logs", "download", spec, "--out", str(out))
        assert r.returncode == 0, r.stderr
        assert out.read_bytes() == disk.read_bytes()
    r = ground(ports[0], "logs", "download", "5")
    assert r.returncode == 1 and "no log 5" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.skipif(MAVPROXY is None, reason="MAVProxy is not installed (pip install MAVProxy --no-deps pyserial)")
def test_mavproxy_log_list_and_download_bring_the_same_file(flight):
    from test_mavproxy import Session
    ports, logs, tmp = flight
    disk = the_log(logs)
    mp = Session(ports[1], tmp, modules="log")
    try:
        mp.wait_for("online system 1", 60.0)
        mp.type("log list")
        mp.wait_for(f"Log 0  numLogs 1 lastLog 0 size {disk.stat().st_size}")
        mp.type("log download 0 mavproxy.ulg")
        mp.wait_for("Finished downloading mavproxy.ulg", 120.0)
    finally:
        mp.close()
    assert (tmp / "mavproxy.ulg").read_bytes() == disk.read_bytes()
    assert "Traceback" not in mp.text()


def test_pyulog_reads_the_flight_as_flight_review_does(flight):
    _, logs, _ = flight
    u = ULog(str(the_log(logs)))
    names = {d.name for d in u.data_list}
    assert {"vehicle_local_position", "vehicle_attitude", "actuator_motors", "vehicle_status",
            "vehicle_local_position_setpoint", "vehicle_attitude_setpoint", "vehicle_angular_velocity",
            "vehicle_global_position", "vehicle_land_detected", "l1quad_truth"} <= names
    lp = u.get_dataset("vehicle_local_position").data
    for f in ("x", "y", "z", "vx", "vy", "vz", "heading", "ref_lat", "ref_lon"):
        assert f in lp
    att = u.get_dataset("vehicle_attitude").data
    q = np.column_stack([att[f"q[{i}]"] for i in range(4)])
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=10 * F32)  # unit quaternions (float32)
    motors = u.get_dataset("actuator_motors").data
    assert all(f"control[{i}]" in motors for i in range(12))
    # the logged rate: every control step (10 ms of vehicle time) for the state and the motors
    for topic in ("vehicle_local_position", "vehicle_attitude", "actuator_motors"):
        t = u.get_dataset(topic).data["timestamp"].astype(np.int64)
        assert np.all(np.diff(t) == 10_000), topic
    # arm to disarm: armed first, disarmed at the end; up to the takeoff height and back on the ground
    st = u.get_dataset("vehicle_status").data
    assert st["arming_state"][0] == 2 and st["arming_state"][-1] == 1
    assert st["nav_state"][-1] == 4  # back in Hold (AUTO_LOITER) after the landing, as PX4
    assert 18 in set(st["nav_state"].tolist())  # AUTO_LAND was flown
    sp = u.get_dataset("vehicle_local_position_setpoint").data
    # the takeoff reference tops out there (NED); the altitude travelled as COMMAND_LONG's float32 AMSL value
    # (491 m: a float32 spacing of 3.05e-5 m). Until the landing: the landing's reference starts where the
    # vehicle is when the command comes (wall-clock timed), within its tracking error of that top
    t_land = st["timestamp"][np.flatnonzero(st["nav_state"] == 18)[0]]
    climb = sp["timestamp"] < t_land
    assert sp["z"][climb].min() == pytest.approx(-TAKEOFF_M, abs=3.1e-5)
    assert sp["z"][~climb][0] == pytest.approx(-TAKEOFF_M, abs=0.3)
    assert lp["z"].min() == pytest.approx(-TAKEOFF_M, abs=0.3) and abs(lp["z"][-1]) < 0.3
    on = motors["control[0]"]
    assert np.nanmax(on) <= 1.0 and np.isnan(motors["control[4]"]).all()
    # parameters: PX4's with their values, the change made in the air, and what the vehicle said
    assert u.initial_parameters["COM_DISARM_LAND"] == pytest.approx(2.0)
    assert u.initial_parameters["COM_DISARM_PRFLT"] == pytest.approx(-1.0)  # SitlProcess's --param
    assert [(n, v) for _, n, v in u.changed_parameters] == [("MPC_XY_CRUISE", 7.0)]
    t_change = u.changed_parameters[0][0]
    assert lp["timestamp"][0] < t_change < lp["timestamp"][-1]
    texts = [m.message for m in u.logged_messages]
    assert "armed" in texts and any(t.startswith("landed, disarming") for t in texts)
    assert any("takeoff complete" in t for t in texts)


def test_l1quad_run_leaves_a_ulog_beside_sim_tlog_holding_the_runs_telemetry(tmp_path):
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "ground.cli", "run", "circle", "--controller", "l1-nftstc",
                        "--duration", "10", "--out", str(out), "--no-plots", "--quiet"], capture_output=True,
                       text=True, timeout=300, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    run_dir = out / "circle-l1-nftstc-s1"
    ulgs = list(run_dir.glob("*.ulg"))
    assert (run_dir / "sim.tlog").exists() and len(ulgs) == 1
    u = ULog(str(ulgs[0]))
    tel = load_telemetry(run_dir / "telemetry.npz")
    C, T = tel["control"], tel["truth"]
    # the laws' own quantities: CONTROL_FIELDS as published, as float32; the truth as the simulator published it
    for topic, fields in L1QUAD_TOPICS.items():
        d = u.get_dataset(topic).data
        src = T if topic == "l1quad_truth" else C
        np.testing.assert_array_equal(d["timestamp"], src["time_usec"].astype(np.uint64))
        for f in fields:
            np.testing.assert_array_equal(d[f], src[f].astype(np.float32), err_msg=f"{topic}.{f}")
    assert set(f for fs in L1QUAD_TOPICS.values() for f in fs) == set(CONTROL_FIELDS[1:]) | set(TRUTH_FIELDS[1:])
    # PX4's topics: the NED conversion of what the autopilot flew on (ODOMETRY: the truth in float32, no faults)
    lp = u.get_dataset("vehicle_local_position").data
    n, e, d = frames.zup_to_ned((T["pos_m_x"], T["pos_m_y"], T["pos_m_z"]))
    for got, want in ((lp["x"], n), (lp["y"], e), (lp["z"], d)):
        np.testing.assert_allclose(got, want, rtol=0, atol=2 * F32 * (np.abs(want).max() + 1))  # two roundings
    sp = u.get_dataset("vehicle_local_position_setpoint").data
    n, e, d = frames.zup_to_ned((C["ref_pos_m_x"], C["ref_pos_m_y"], C["ref_pos_m_z"]))
    for got, want in ((sp["x"], n), (sp["y"], e), (sp["z"], d)):
        np.testing.assert_array_equal(got, want.astype(np.float32))
    att = u.get_dataset("vehicle_attitude").data
    q = np.column_stack([att[f"q[{i}]"] for i in range(4)]).astype(float)
    qt = np.column_stack(frames.quat_zup_to_ned((T["quat_w"], T["quat_x"], T["quat_y"], T["quat_z"])))
    np.testing.assert_allclose(np.abs((q * qt).sum(axis=1)), 1.0, atol=20 * F32)  # the same rotation (+-q)
    m = u.get_dataset("actuator_motors").data
    np.testing.assert_array_equal(m["control[0]"], (C["rotor_cmd_radps_1"] / 800.0).astype(np.float32))
    # the run ends armed: the log is closed at the process's end, with the run's last step
    assert lp["timestamp"][-1] == C["time_usec"][-1]
