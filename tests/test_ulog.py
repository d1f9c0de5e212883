"""The flight log without processes: the rows -> topics mapping against analytic frames, the file against pyulog
(its reader, its own writer, its command-line tools), the logger's arm-to-disarm segmentation on the autopilot's
step, its parameters, logged messages and truth."""
from __future__ import annotations

import io
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose
from pyulog import ULog

from autopilot.flight import Autopilot
from autopilot.flightlog import FlightLogger, TruthTap, log_time_utc
from autopilot.gcs.server import GcsServer
from autopilot.laws.params import ControllerParams
from l1quad import telemetry, ulog, ulogfile
from l1quad.mavlink.mav import MAV
from l1quad.telemetry import CONTROL_FIELDS, CONTROL_INDEX, TRUTH_FIELDS, TRUTH_INDEX

F32 = np.finfo(np.float32).eps
BIN = Path(sys.executable).parent
TS_US = 10_000
YAW = math.radians(30)


def flight(k=50, yaw=YAW, rate=(0.1, -0.2, 0.3), truth=True):
    """A Flight of k steps at a constant Z-up state: position (1, 2, 3), velocity (4, 5, 6), roll and pitch 0,
    `yaw`, Euler rates `rate`; the reference (7, 8, 9); the attitude command the same yaw; a status change at
    step 10 (takeoff) and 40 (AUTO.LAND)."""
    t = np.arange(k, dtype=np.int64) * TS_US + 5 * TS_US
    rows = np.zeros((k, len(ulog.ROW_FIELDS)))
    e = ulog.EST0
    rows[:, e:e + 12] = [1, 2, 3, 4, 5, 6, 0, 0, yaw, *rate]
    rows[:, ulog.ROW_INDEX["position_valid"]] = 1
    ci = CONTROL_INDEX
    rows[:, [ci["ref_pos_m_x"], ci["ref_pos_m_y"], ci["ref_pos_m_z"]]] = [7, 8, 9]
    rows[:, ci["eta_cmd_rad_z"]] = yaw
    rows[:, ci["wrench_1"]] = 12.0
    rows[:, ci["rotor_cmd_radps_1"]] = 400.0
    for n, name in enumerate(CONTROL_FIELDS[1:]):  # distinct values for the l1quad_* fields
        if name not in ("ref_pos_m_x", "ref_pos_m_y", "ref_pos_m_z", "eta_cmd_rad_z", "wrench_1",
                        "rotor_cmd_radps_1"):
            rows[:, ci[name]] = n + 0.5
    loiter, land = (4 << 16) | (3 << 24), (4 << 16) | (6 << 24)
    status = [ulog.StatusSample(int(t[0]), True, loiter, True, True, True),
              ulog.StatusSample(int(t[10]), True, loiter, False, False, False),
              ulog.StatusSample(int(t[40]), True, land, False, False, False),
              ulog.StatusSample(int(t[-1]), False, loiter, True, True, True)]
    T = None
    if truth:
        T = np.zeros((k, len(TRUTH_FIELDS)))
        T[:, 0] = t
        for n, name in enumerate(TRUTH_FIELDS[1:]):
            T[:, TRUTH_INDEX[name]] = n + 0.25
        T[:, [TRUTH_INDEX[f"quat_{c}"] for c in "wxyz"]] = [math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)]
    return ulog.Flight(t, t - 2000, rows, status, T, origin=(47.0, 8.0, 500.0), thrust_max_n=24.0,
                       omega_max_radps=800.0)


def by_name(topics):
    return {tp.name: tp for tp in topics}


def test_every_control_and_truth_field_is_in_one_l1quad_topic_under_its_telemetry_name():
    fields = [f for name in ("l1quad_sliding", "l1quad_l1", "l1quad_control") for f in ulog.L1QUAD_TOPICS[name]]
    assert sorted(fields) == sorted(CONTROL_FIELDS[1:]) and len(fields) == len(set(fields))
    assert ulog.L1QUAD_TOPICS["l1quad_truth"] == TRUTH_FIELDS[1:]
    assert set(ulog.L1QUAD_TOPICS["l1quad_sliding"]) >= {f"sigma_{a}_{c}" for a in ("p", "eta") for c in "xyz"}
    assert set(ulog.L1QUAD_TOPICS["l1quad_l1"]) >= {f"dhat_{a}_{c}" for a in ("p", "eta") for c in "xyz"}


def test_px4_topics_are_the_ned_conversion_of_the_state():
    f = flight()
    tp = by_name(ulog.topics(f))
    lp = tp["vehicle_local_position"].columns
    assert_allclose([lp["x"][0], lp["y"][0], lp["z"][0]], [1, -2, -3])  # NWU -> NED: (x, -y, -z)
    assert_allclose([lp["vx"][0], lp["vy"][0], lp["vz"][0]], [4, -5, -6])
    assert_allclose(lp["heading"], -math.radians(30))  # a Z-up yaw of +30 deg (towards the west) is -30 deg in NED
    assert (lp["timestamp_sample"] == f.sample_us).all() and lp["dead_reckoning"].all()  # ODOMETRY 2 ms old
    q = np.column_stack([tp["vehicle_attitude"].columns[f"q[{i}]"] for i in range(4)])
    half = -math.radians(30) / 2  # a pure yaw psi is (cos psi/2, 0, 0, sin psi/2), psi_ned = -psi_zup
    want = np.tile([math.cos(half), 0, 0, math.sin(half)], (len(q), 1))
    assert_allclose(q, want, atol=1e-15)  # the same cos/sin through frames' sign flips: exact but a rounding
    w = np.column_stack([tp["vehicle_angular_velocity"].columns[f"xyz[{i}]"] for i in range(3)])
    assert_allclose(w, np.tile([0.1, 0.2, -0.3], (len(w), 1)), atol=1e-15)  # level: omega = eta_dot, FLU -> FRD
    sp = tp["vehicle_local_position_setpoint"].columns
    assert_allclose([sp["x"][0], sp["y"][0], sp["z"][0]], [7, -8, -9])
    att = tp["vehicle_attitude_setpoint"].columns
    assert_allclose(att["yaw_body"], -math.radians(30))
    assert_allclose(att["thrust_body[2]"], -0.5)  # 12 N of 24 N, along -z of the body (FRD)
    m = tp["actuator_motors"].columns
    assert_allclose(m["control[0]"], 0.5)  # 400 of 800 rad/s
    assert np.isnan(m["control[4]"]).all()
    g = tp["vehicle_global_position"].columns
    assert len(g["timestamp"]) == math.ceil(len(f.time_us) / ulog.GLOBAL_POSITION_EVERY)
    assert_allclose(g["alt"], 503.0)  # 3 m above the origin's 500 m
    assert g["lat"][0] > 47.0 and g["lon"][0] < 8.0  # north and west (y = 2 m to the west in NWU)
    gt = tp["vehicle_attitude_groundtruth"].columns  # the truth's Z-up quaternion of the same yaw
    assert_allclose(gt["q[3]"], math.sin(half), atol=1e-15)  # as the estimate's: a rounding


def test_vehicle_status_follows_the_status_samples_as_px4s_commander():
    tp = by_name(ulog.topics(flight()))
    st = tp["vehicle_status"].columns
    assert st["arming_state"].tolist() == [2, 2, 2, 1]
    assert st["nav_state"].tolist() == [4, 4, 18, 4]  # AUTO_LOITER, AUTO_LAND (VehicleStatus.msg)
    assert st["takeoff_time"].tolist() == [0, 15 * TS_US, 15 * TS_US, 15 * TS_US]  # the first step off the ground
    assert st["armed_time"][0] == 5 * TS_US and st["nav_state_timestamp"][2] == 45 * TS_US
    land = tp["vehicle_land_detected"].columns
    assert land["landed"].tolist() == [True, False, False, True]
    assert ulog.nav_state((4 << 16) | (4 << 24)) == 3 and ulog.nav_state((6 << 16)) == 14  # mission, offboard


def test_without_truth_the_truth_topics_are_absent():
    names = set(by_name(ulog.topics(flight(truth=False))))
    assert "l1quad_truth" not in names and "vehicle_local_position_groundtruth" not in names
    assert "vehicle_local_position" in names


def build(f, cls=ulogfile.FastULog):
    return ulogfile.build(ulog.topics(f), int(f.time_us[0]), {"sys_name": "l1quad", "time_ref_utc": 0},
                          {"COM_DISARM_LAND": 2.0, "CTRL_LAW": 3}, {"COM_DISARM_LAND": 2.0, "CTRL_LAW": 3},
                          [(int(f.time_us[20]), "COM_DISARM_LAND", 4.0)],
                          [(int(f.time_us[0]), MAV.MAV_SEVERITY_INFO, "armed"),
                           (int(f.time_us[-1]), MAV.MAV_SEVERITY_WARNING, "landed, disarming")], cls=cls)


@pytest.mark.parametrize("chunk", [ulogfile.CHUNK_STAMPS, 7])
def test_the_fast_data_section_is_the_byte_stream_of_pyulogs_own_writer(chunk, monkeypatch):
    """Topics at the step's rate, at 10 Hz and on changes, parameter changes and texts between them: the same
    bytes as pyulog's writer, whole or in chunks of timestamps."""
    monkeypatch.setattr(ulogfile, "CHUNK_STAMPS", chunk)
    f = flight(k=137)
    fast, stock = io.BytesIO(), io.BytesIO()
    build(f).write_ulog(fast)
    build(f, cls=ULog).write_ulog(stock)  # pyulog's field-by-field packing
    assert fast.getvalue() == stock.getvalue()


def test_two_samples_of_a_topic_at_one_time_keep_pyulogs_order():
    """A topic with two samples at one timestamp (the general path): the bytes of pyulog's writer still."""
    f = flight(k=60)
    out = []
    for cls in (ulogfile.FastULog, ULog):
        u = build(f, cls=cls)
        for d in u._data_list[:2]:  # a repeated time in the first two topics
            ts = d.data["timestamp"].copy()
            ts[5] = ts[4]
            d.data["timestamp"] = ts
        buf = io.BytesIO()
        u.write_ulog(buf)
        out.append(buf.getvalue())
    assert out[0] == out[1]


def test_pyulog_reads_topics_parameters_and_messages(tmp_path):
    f = flight()
    path = ulogfile.write(build(f), tmp_path / "a.ulg")
    assert not list(tmp_path.glob("*.part"))
    u = ULog(str(path))
    assert u.start_timestamp == f.time_us[0] and u.msg_info_dict["sys_name"] == "l1quad"
    lp = u.get_dataset("vehicle_local_position").data
    np.testing.assert_array_equal(lp["timestamp"], f.time_us.astype(np.uint64))
    assert lp["x"].dtype == np.float32 and lp["ref_lat"].dtype == np.float64
    sl = u.get_dataset("l1quad_sliding").data
    for name in ulog.L1QUAD_TOPICS["l1quad_sliding"]:
        np.testing.assert_array_equal(sl[name], f.rows[:, CONTROL_INDEX[name]].astype(np.float32))
    assert u.initial_parameters == {"COM_DISARM_LAND": 2.0, "CTRL_LAW": 3}
    assert u.get_default_parameters(0) == {"COM_DISARM_LAND": 2.0, "CTRL_LAW": 3}
    assert u.changed_parameters == [(f.time_us[20], "COM_DISARM_LAND", 4.0)]
    assert [(m.log_level_str(), m.message) for m in u.logged_messages] == [("INFO", "armed"),
                                                                         ("WARNING", "landed, disarming")]


def test_pyulogs_command_line_tools_read_it(tmp_path):
    path = ulogfile.write(build(flight()), tmp_path / "a.ulg")
    info = subprocess.run([str(BIN / "ulog_info"), str(path)], capture_output=True, text=True)
    assert info.returncode == 0 and "vehicle_local_position" in info.stdout and "sys_name: l1quad" in info.stdout
    params = subprocess.run([str(BIN / "ulog_params"), str(path)], capture_output=True, text=True)
    # each parameter with its initial value, then its changes
    assert params.returncode == 0 and params.stdout.splitlines() == ["COM_DISARM_LAND,2.0,4.0", "CTRL_LAW,3"]
    defaults = subprocess.run([str(BIN / "ulog_params"), "-d", "system", str(path)], capture_output=True, text=True)
    assert defaults.returncode == 0 and defaults.stdout.splitlines() == ["COM_DISARM_LAND,2.0", "CTRL_LAW,3"]
    msgs = subprocess.run([str(BIN / "ulog_messages"), str(path)], capture_output=True, text=True)
    assert msgs.returncode == 0 and "WARNING: landed, disarming" in msgs.stdout
    out = tmp_path / "csv"
    out.mkdir()
    r = subprocess.run([str(BIN / "ulog2csv"), "-o", str(out), str(path)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    csv = (out / "a_vehicle_local_position_0.csv").read_text().splitlines()
    head = csv[0].split(",")
    assert head[0] == "timestamp" and {"x", "y", "z", "vx", "vy", "vz"} <= set(head) and len(csv) == 51
    assert float(csv[1].split(",")[head.index("y")]) == -2.0


# ---- the logger on the autopilot's step --------------------------------------------------------------------

class Vehicle:
    """The autopilot's step at rest on the ground with its GCS server (no links) and a logger into `folder`."""

    def __init__(self, folder, clock=lambda: 1_700_000_000.0, truth=None):
        self.ap = Autopilot(ControllerParams())
        self.gcs = GcsServer([], self.ap, log=lambda s: None)
        self.said = []
        self.logger = FlightLogger(folder, self.ap, self.gcs, truth, log=self.said.append, clock=clock)
        self.odo = np.zeros((1, 13))
        self.odo[0, 3] = 1.0
        self.t = 0

    def steps(self, n):
        for _ in range(n):
            self.ap.odometry(self.t, self.odo)
            self.gcs.before_step(self.t)
            self.ap.step(self.t)
            self.gcs.after_step(self.t)
            self.logger.step(self.t)
            self.gcs._flush_messages()  # what the server's periodic tick does between steps
            self.t += TS_US

    def command(self, fn):
        """A command between two steps, as the GCS server handles it (its texts flushed at once)."""
        result = fn()
        self.gcs._flush_messages()
        return result


def test_a_log_per_arming_from_the_arming_step_to_the_disarming_step(tmp_path):
    v = Vehicle(tmp_path)
    v.steps(20)  # disarmed: no log
    assert v.logger._log is None
    v.command(lambda: v.ap.commander.arm(None))
    t_arm = v.t
    v.steps(30)
    v.gcs.params.set("MPC_XY_CRUISE", 7.0)
    t_change = v.t
    v.steps(20)
    v.command(lambda: v.ap.commander.disarm())
    t_disarm = v.t
    v.steps(10)
    v.command(lambda: v.ap.commander.arm(None))  # a second flight in the same wall second
    v.steps(5)
    v.logger.close()  # the process ends armed: the second log is closed too
    files = sorted(tmp_path.glob("*.ulg"))
    assert [p.name for p in files] == ["2023-11-14_22_13_20.ulg", "2023-11-14_22_13_20_1.ulg"]
    assert log_time_utc(files[0]) == 1_700_000_000 and sorted(v.logger.written) == files and v.logger.failed == 0
    u = ULog(str(files[0]))
    t = u.get_dataset("vehicle_local_position").data["timestamp"]
    assert t[0] == t_arm and t[-1] == t_disarm and np.all(np.diff(t.astype(np.int64)) == TS_US)
    st = u.get_dataset("vehicle_status").data
    assert st["arming_state"][0] == 2 and st["arming_state"][-1] == 1
    assert u.changed_parameters == [(t_change, "MPC_XY_CRUISE", 7.0)]
    assert u.initial_parameters["MPC_XY_CRUISE"] == 5.0 and u.initial_parameters["CTRL_LAW"] == 3
    assert [m.message for m in u.logged_messages] == ["armed", "disarmed"]
    # a text is stamped with the vehicle time of the last step (the clock moves by steps; the disarm command came
    # between two), one said before the log opened with its first step
    assert [m.timestamp for m in u.logged_messages] == [t_arm, t_disarm - TS_US]
    second = ULog(str(files[1])).get_dataset("vehicle_status").data
    assert second["arming_state"].tolist() == [2]  # still armed when the process ended
    ctl = u.get_dataset("l1quad_control").data
    assert ctl["armed"][0] == 1.0 and ctl["armed"][-1] == 0.0
    bat = u.get_dataset("battery_status").data  # the simulated battery (autopilot.battery): full at arming
    assert bat["remaining"][0] == pytest.approx(1.0, abs=1e-6)  # float32 in the log: 6e-8 of rounding
    assert np.all(np.diff(bat["remaining"][:-1]) < 0.0)  # draining while armed; full again at the disarming step
    assert bat["remaining"][-1] == pytest.approx(1.0, abs=1e-6)


def test_the_truth_of_the_logs_span_reaches_it_also_when_it_came_first():
    tap = TruthTap()

    def payload(t0, n):
        rows = np.zeros((n, len(TRUTH_FIELDS)))
        rows[:, 0] = t0 + np.arange(n) * TS_US
        rows[:, 1] = rows[:, 0] * 1e-6
        return rows.astype("<f8").tobytes()

    tap.put(payload(0, 5))  # 0..40 ms, before the log opened at 30 ms
    sink = tap.open(30_000)
    tap.put(payload(50_000, 10))  # 50..140 ms
    tap.put(b"\x00" * 7)  # not whole samples: counted, dropped
    tap.close(sink, 100_000)
    rows = tap.take(sink, 0.0)
    assert rows[:, 0].tolist() == [30_000, 40_000] + [50_000 + k * TS_US for k in range(6)]
    assert tap.bad_payloads == 1 and tap._sinks == []


def test_a_log_that_cannot_be_written_is_said_and_the_vehicle_flies_on(tmp_path):
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("")
    v = Vehicle(blocker / "logs")
    sent = []
    v.gcs.on_statustext.append(lambda severity, text: sent.append((severity, text)))
    v.command(lambda: v.ap.commander.arm(None))
    v.steps(5)
    v.command(lambda: v.ap.commander.disarm())
    v.steps(1)
    v.logger.close()
    v.gcs._flush_messages()  # what the writer thread said reaches the ground stations at the next tick
    assert v.logger.failed == 1 and any("cannot write the log" in s for s in v.said)
    assert any(sev == MAV.MAV_SEVERITY_ERROR and text.startswith("log not written") for sev, text in sent)
    v.steps(3)  # still stepping


def test_a_vehicle_with_a_battery_logs_battery_status_at_10_hz(tmp_path):
    from types import SimpleNamespace
    v = Vehicle(tmp_path)
    # a battery whose state the test sets (the failsafes step it: nothing to say, no action)
    bat = v.ap.vehicles[0].failsafes.battery = SimpleNamespace(voltage_v=16.2, charge=1.0, warning=0,
                                                                  update=lambda t_s, armed: ((), None))
    v.logger = FlightLogger(tmp_path, v.ap, v.gcs, log=v.said.append)  # it looks for the battery when it starts
    v.command(lambda: v.ap.commander.arm(None))
    for k in range(10):  # 0.5 s per loop, the charge falling, the low warning from the 8th on
        bat.voltage_v, bat.charge, bat.warning = 16.2 - 0.1 * k, 1.0 - 0.1 * k, 1 if k >= 7 else 0
        v.steps(50)
    v.logger.close()
    b = ULog(str(next(tmp_path.glob("*.ulg")))).get_dataset("battery_status").data
    assert np.all(np.diff(b["timestamp"].astype(np.int64)) == 100_000)  # every 10th step
    assert b["remaining"][0] == np.float32(1.0) and b["remaining"][-1] == np.float32(0.1)
    assert b["voltage_v"][-1] == np.float32(16.2 - 0.9) and b["warning"][-1] == 1 and b["warning"][0] == 0
    assert (b["current_a"] == -1).all() and b["connected"].all()  # no current sensor: -1 (BatteryStatus.msg)


def test_the_logged_row_is_the_published_control_sample(tmp_path):
    v = Vehicle(tmp_path)
    v.command(lambda: v.ap.commander.arm(None))
    v.ap.odometry(v.t, v.odo)
    v.ap.step(v.t)
    row = v.logger.step(v.t).copy()
    sample = np.zeros(len(CONTROL_FIELDS))
    v.ap.fill_control(sample, v.t)
    np.testing.assert_array_equal(row, sample)
    assert telemetry.CONTROL_FIELDS[0] == "time_usec" and row[0] == v.t
    v.logger.close()


def test_a_log_dir_that_cannot_be_made_fails_before_anything_starts(tmp_path, monkeypatch, capsys):
    from autopilot import __main__ as ap_main
    from ground import cli
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setattr(ap_main.procs, "install_signal_handlers", lambda: {})  # pytest keeps its own handlers
    assert ap_main.main(["--log-dir", str(blocker / "logs"), "--no-zenoh"]) == 2
    assert capsys.readouterr().err.strip() == \
        f"l1quad-autopilot: error: --log-dir {blocker / 'logs'}: cannot create it: Not a directory"
    assert cli.main(["sitl", "--log-dir", str(blocker / "logs")]) == 2
    assert capsys.readouterr().err.strip() == \
        f"l1quad sitl: error: --log-dir {blocker / 'logs'}: cannot create it: Not a directory"


def test_a_signal_while_the_writer_starts_leaves_a_clean_shutdown(tmp_path, monkeypatch):
    """Ctrl-C or SIGTERM can land inside the writer thread's start() as a log closes (the process then unwinds and
    closes the logger again in its `finally`): that second close must not try to join a thread that never
    started ("cannot join thread before it is started"), and the next log is written as usual."""
    import threading
    import autopilot.flightlog as fl_mod
    v = Vehicle(tmp_path)
    v.command(lambda: v.ap.commander.arm(None))
    v.steps(5)
    real_start = threading.Thread.start

    def interrupted(self):
        raise KeyboardInterrupt  # the signal, before the thread ran
    monkeypatch.setattr(fl_mod.threading.Thread, "start", interrupted)
    with pytest.raises(KeyboardInterrupt):
        v.logger.close()
    monkeypatch.setattr(fl_mod.threading.Thread, "start", real_start)
    v.logger.close()  # the unwinding's close: nothing to join, no error
    v.command(lambda: v.ap.commander.arm(None))
    v.steps(5)
    v.logger.close()
    assert len(list(tmp_path.glob("*.ulg"))) == 1


def test_a_new_runs_start_gate_opens_once_the_last_runs_log_is_written():
    """--serve: a reset answers before the last run's log is written; its start gate opens (the first step) only
    after the writer is done, and not before the ground has armed and started a mode."""
    from types import SimpleNamespace

    from autopilot import __main__ as ap_main
    waits = []
    writer = SimpleNamespace(wait=lambda: waits.append("wait"), subscriber=None)
    fl = ap_main._Flight(autopilot=None, writing=writer)
    commander = SimpleNamespace(armed=False, mode="hold")
    gate = ap_main._start_gate(commander, fl)
    assert not gate() and waits == []  # on the ground: the writer works on
    commander.armed, commander.mode = True, "mission"
    assert gate() and waits == ["wait"] and fl.writing is None
    assert gate() and waits == ["wait"]  # written once
