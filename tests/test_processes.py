"""The real processes over loopback: MAVLink lockstep, Zenoh telemetry, scoring, watchdog, failures."""
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from proclist import live_processes

from ground.campaign import inprocess
from ground import run as grun, scenario as scen
from l1quad.mavlink.mav import MAV, Endpoint
from l1quad.transport import free_port

pytestmark = pytest.mark.integration


def test_circle_across_processes_matches_in_process(tmp_path):
    """90 s of the circle with L1-NFTSTC: the in-process flight is the flight across the processes, step for step
    (it rounds the messages' float32 fields as the wire does: tests/test_inprocess.py)."""
    sc = scen.load("circle")
    row, ptruth, pcontrol = grun.run_processes(sc, "l1-nftstc", tmp_path / "run")
    truth, control, _ = inprocess.run(sc, "l1-nftstc")
    ref = grun.score_run(sc, "l1-nftstc", truth, control)
    assert row["samples"] == sc.sim.steps == ref["samples"]
    assert not row["diverged"]
    assert (row["ise"], row["iae"]) == (ref["ise"], ref["iae"])
    # the ground's own client: every frame the autopilot sent it decoded, none of its handling raised
    assert row["ground_client"] == {"bad_packets": 0, "internal_errors": 0}
    np.testing.assert_array_equal(ptruth, truth)
    # how much faster than real time lockstep flies is a benchmark figure (benchmarks/lockstep.py), not asserted
    # the simulator link's MAVLink log holds every step in both directions
    from collections import Counter
    from pymavlink import mavutil
    log = mavutil.mavlink_connection(str(tmp_path / "run" / "sim.tlog"))
    counts = Counter()
    while (m := log.recv_match()) is not None:
        counts[m.get_type()] += 1
    assert counts["HIL_SENSOR"] == counts["HIL_ACTUATOR_CONTROLS"] == counts["ODOMETRY"] == sc.sim.steps


def test_lockstep_is_deterministic_for_a_seed(tmp_path):
    sc = scen.load("wind", seed=7, duration_s=8.0)
    a, _, _ = grun.run_processes(sc, "stc", tmp_path / "a")
    b, _, _ = grun.run_processes(sc, "stc", tmp_path / "b")
    assert a["samples"] == b["samples"] == 800
    assert a["ise"] == b["ise"] and a["iae"] == b["iae"] and a["max_error_m"] == b["max_error_m"]
    c, _, _ = grun.run_processes(scen.load("wind", seed=8, duration_s=8.0), "stc", tmp_path / "c")
    assert c["ise"] != a["ise"]  # another seed, another turbulence




def _silent_autopilot(port):
    """Connects to the simulator, says hello, never sends controls."""
    deadline = time.monotonic() + 90  # a fresh clone compiles the numba kernels first
    while True:
        try:
            return socket.create_connection(("127.0.0.1", port), timeout=1)
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)


def test_watchdog_stops_with_a_clear_error():
    port = free_port()
    p = subprocess.Popen([sys.executable, "-m", "sitl", "--no-zenoh", "--port", str(port), "--duration", "5",
                          "--watchdog", "0.3"], stderr=subprocess.PIPE, text=True)
    s = _silent_autopilot(port)
    s.sendall(Endpoint(1, 1).pack(MAV.MAVLink_heartbeat_message(2, 0, 0, 0, 3, 3)))
    try:
        _, err = p.communicate(timeout=20)
    finally:
        s.close()
    assert p.returncode == 4
    assert "watchdog" in err and "did not answer" in err


def test_watchdog_hold_reports_and_continues():
    port = free_port()
    p = subprocess.Popen([sys.executable, "-m", "sitl", "--no-zenoh", "--port", str(port), "--duration", "0.05",
                          "--watchdog", "0.1", "--watchdog-action", "hold"], stderr=subprocess.PIPE, text=True)
    s = _silent_autopilot(port)
    try:
        _, err = p.communicate(timeout=20)
    finally:
        s.close()
    assert p.returncode == 0, err
    assert err.count("watchdog: no HIL_ACTUATOR_CONTROLS") == 1  # then the clock goes on without waiting
    assert "done: 5 steps" in err


def test_bad_config_fails_before_starting(tmp_path):
    cfg = tmp_path / "bad.json"
    cfg.write_text(json.dumps({"sim": {"wind": {"w20": 3}}}))
    p = subprocess.run([sys.executable, "-m", "sitl", "--config", str(cfg), "--no-zenoh"], capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 2
    assert "unknown key sim.wind.w20" in p.stderr and "bad.json" in p.stderr


def test_failing_child_fails_the_run_with_its_message(tmp_path, monkeypatch):
    sc = scen.load("circle", duration_s=1.0)
    bad = dict(sc.process_config("l1-nftstc"))
    bad["autopilot"]["ts_s"] = 5.0  # out of range: the autopilot refuses to start
    monkeypatch.setattr(type(sc), "process_config", lambda self, c=None: bad)
    with pytest.raises(grun.RunError, match="autopilot.ts_s"):
        grun.run_processes(sc, "l1-nftstc", tmp_path / "run")


def test_interrupted_campaign_keeps_an_honest_results_file(tmp_path):
    """Ctrl-C in a terminal (SIGINT to the whole foreground process group): exit 130, one line saying so, no
    traceback anywhere, the finished runs in results.json, the interrupted run's logs and telemetry kept."""
    import signal
    out = tmp_path / "out"
    p = subprocess.Popen([sys.executable, "-m", "ground.cli", "run", "circle", "--controller", "all",
                          "--duration", "20", "--out", str(out), "--no-plots", "--quiet"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    results = out / "results.json"
    deadline = time.monotonic() + 120

    def second_run_flying():  # the first run is done and the second one's simulator is logging
        tlogs = [t for t in out.glob("*/sim.tlog") if "-stc-" not in str(t)]
        return results.exists() and tlogs and tlogs[0].stat().st_size > 20_000

    while time.monotonic() < deadline and not second_run_flying():
        time.sleep(0.02)
    assert second_run_flying(), "the second run never started"
    os.killpg(p.pid, signal.SIGINT)  # as the terminal does: the parent and its children
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130
    doc = json.loads(results.read_text())
    assert doc["complete"] is False and doc["status"] == "interrupted"
    assert 1 <= len(doc["runs"]) < doc["planned_runs"] == 4
    assert err.count("l1quad: interrupted") == 1 and "Traceback" not in err, err
    run_dir = Path(doc["interrupted_run"]["dir"])
    for log in ("sim.log", "autopilot.log"):
        assert "Traceback" not in (run_dir / log).read_text(), (run_dir / log).read_text()
    tel = np.load(run_dir / "telemetry.npz")
    assert not tel["complete"] and len(tel["truth"]) == doc["interrupted_run"]["samples"] > 0
    # every run's .tlog, the interrupted one's too, is complete: each frame parses, up to the end of the file
    tlogs = sorted(out.glob("*/sim.tlog"))
    assert len(tlogs) == len(doc["runs"]) + 1  # the runs kept and the one interrupted
    for path in tlogs:
        assert _tlog_frames(path) > 100


def _tlog_frames(path) -> int:
    """Frames in a .tlog read by pymavlink (as mavlogdump.py does); fails on any corrupt or cut frame."""
    from pymavlink import mavutil
    log = mavutil.mavlink_connection(str(path), dialect="common")
    n, last = 0, {}
    while (m := log.recv_match()) is not None:
        assert m.get_type() != "BAD_DATA", f"{path}: corrupt frame after {n}"
        # each sender's sequence numbers count up by one (a MAVLink client reads a jump as lost packets)
        src, seq = (m.get_srcSystem(), m.get_srcComponent()), m.get_seq()
        assert src not in last or seq == (last[src] + 1) % 256, f"{path}: {m.get_type()} seq {seq} after {last[src]}"
        last[src] = seq
        n += 1
    assert log.mav.total_receive_errors == 0
    return n


def test_autopilot_killed_mid_flight_fails_the_run_and_keeps_the_logs(tmp_path):
    import signal
    out = tmp_path / "out"
    p = subprocess.Popen([sys.executable, "-m", "ground.cli", "run", "circle", "--controller", "l1-nftstc",
                          "--duration", "60", "--speed", "4", "--out", str(out), "--no-plots", "--quiet"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    run_dir = out / "circle-l1-nftstc-s1"
    try:
        deadline = time.monotonic() + 120
        ap = []
        while time.monotonic() < deadline:  # flying: the autopilot process exists and the tlog grows
            ap = [pid for pid, cmd in live_processes(str(run_dir)) if " -m autopilot " in cmd]
            if ap and (run_dir / "sim.tlog").exists() and (run_dir / "sim.tlog").stat().st_size > 200_000:
                break
            time.sleep(0.1)
        assert ap, "the autopilot never started"
        os.kill(ap[0], signal.SIGKILL)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode != 0
    assert "the autopilot died mid-flight (killed by SIGKILL) at vehicle time" in err, err
    doc = json.loads((out / "results.json").read_text())
    assert doc["complete"] is False and doc["status"].startswith("failed: ") and doc["runs"] == []
    assert not live_processes(str(run_dir)), "a child of the run outlived it"
    tel = np.load(run_dir / "telemetry.npz")
    assert not tel["complete"] and len(tel["truth"]) > 100
    assert _tlog_frames(run_dir / "sim.tlog") > 1000  # the simulator's .tlog is complete up to the kill


def test_missing_dependency_is_named_with_the_install_command(capsys):
    from l1quad import procs
    assert procs.missing_dependencies(("numpy", "no_such_module_l1quad")) == ["no_such_module_l1quad"]
    with pytest.raises(SystemExit) as exc:
        procs.require("l1quad-sim", ("no_such_module_l1quad",))
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "missing Python packages: no_such_module_l1quad" in err and "make test" in err


@pytest.mark.parametrize("argv, text", [
    (["-m", "autopilot", "--sim", "tcp:127.0.0.1:x"], "bad simulator address"),
    (["-m", "autopilot", "--sim", "unix:"], "expected unix:PATH"),
    (["-m", "sitl", "--transport", "unix"], "--transport unix takes --socket PATH"),
    (["-m", "sitl", "--socket", "/tmp/x.sock"], "--transport unix takes --socket PATH"),
    (["-m", "autopilot", "--gcs", "udp:127.0.0.1:abc"], "bad ground-station address"),
    (["-m", "sitl", "--speed", "fast"], "invalid float value"),
    (["-m", "ground.cli", "run", "circle", "--duration", "-5"], "--duration -5: must be > 0 s"),
])
def test_bad_command_line_values_name_what_to_fix(argv, text):
    p = subprocess.run([sys.executable, *argv], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and text in p.stderr and "Traceback" not in p.stderr, p.stderr


def test_the_autopilot_waits_for_the_simulator_as_long_as_the_ground_waits_for_the_vehicle(tmp_path):
    """On a fresh clone the simulator compiles numba's kernels before it listens (tens of seconds on two busy
    cores): the autopilot the ground starts must wait for it as long as the ground waits to hear the vehicle, or
    `make run` fails on its first run with "cannot reach the simulator"."""
    from ground import processes
    sc = scen.load("circle")
    sim_cmd, ap_cmd = processes.command_lines(
        sc, "stc", tmp_path, tmp_path / "c.json", ["tcp/127.0.0.1:1"], 14550, speed=0.0, sim_transport="tcp",
        paced=False, extra_gcs=(), pin=False, watchdog_s=None, watchdog_action="stop")
    assert float(ap_cmd[ap_cmd.index("--connect-timeout") + 1]) == processes.CONNECT_TIMEOUT_S >= 120.0


def test_every_simulator_link_takes_an_autopilot_that_started_first_and_flies_the_same_lockstep(tmp_path):
    """On UDP the simulator learns its peer from the autopilot's first datagram; one sent before the simulator's
    socket is bound is lost, so the autopilot repeats its opening HEARTBEAT until the simulator answers. On the
    streams (TCP, a Unix socket) the autopilot retries its connection. Started first (its greetings lost for over
    a second), it still flies the run, and the lockstep is the same on all three: every ODOMETRY and
    HIL_ACTUATOR_CONTROLS of the link's .tlog, decoded by pymavlink, equal."""
    from pymavlink import mavutil
    sc = scen.load("circle", duration_s=2.0)
    cfg = tmp_path / "scenario.json"
    scen.write_json(cfg, sc.process_config("l1-nftstc"))
    flights = {}
    for transport in ("udp", "tcp", "unix"):
        if transport == "unix":
            path = tmp_path / "sim.sock"
            spec, listen = f"unix:{path}", ["--transport", "unix", "--socket", str(path)]
        else:
            port = free_port(socket.SOCK_DGRAM if transport == "udp" else socket.SOCK_STREAM)
            spec, listen = f"{transport}:127.0.0.1:{port}", ["--port", str(port), "--transport", transport]
        ap = subprocess.Popen([sys.executable, "-m", "autopilot", "--config", str(cfg), "--sim", spec, "--arm",
                               "--no-zenoh"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        time.sleep(1.5)  # the autopilot's first HEARTBEATs go to a port nobody has bound yet
        tlog = tmp_path / f"{transport}.tlog"
        sim = subprocess.run([sys.executable, "-m", "sitl", "--config", str(cfg), *listen, "--no-zenoh", "--tlog",
                              str(tlog)], capture_output=True, text=True, timeout=240)
        if transport == "udp":  # no end of stream on UDP: the autopilot waits for the simulator until stopped (130)
            ap.terminate()
        _, ap_err = ap.communicate(timeout=60)
        assert sim.returncode == 0 and ap.returncode == (130 if transport == "udp" else 0), sim.stderr + ap_err
        assert f"done: {sc.sim.steps} steps" in sim.stderr and f"listening on {spec} " in sim.stderr
        log = mavutil.mavlink_connection(str(tlog))
        msgs = []
        while (m := log.recv_match(type=["ODOMETRY", "HIL_ACTUATOR_CONTROLS"])) is not None:
            msgs.append((m.get_type(), m.get_payload()))
        flights[transport] = msgs
    assert len(flights["udp"]) == 2 * sc.sim.steps
    assert flights["udp"] == flights["tcp"] == flights["unix"]
    assert not (tmp_path / "sim.sock").exists()  # the simulator removes its socket


class _Exited:
    """A child process's `poll()`: None while it runs, else its exit status."""

    def __init__(self, code):
        self.code = code

    def poll(self):
        return self.code


@pytest.mark.parametrize("sim, ap, died", [
    (None, None, False), (None, -9, True), (4, -9, True), (4, 1, True), (None, 0, False), (0, 1, False),
    (3, -9, False), (0, None, False)])
def test_the_autopilot_died_when_the_simulator_flew_on_or_lost_its_link_of_it(sim, ap, died):
    """Who failed a run: an autopilot that ended badly while the simulator flew on, or that took the simulator's
    link with it (the simulator's exit 4, LINK_FAILED): both may have exited by the time the ground looks."""
    from ground.processes import autopilot_died
    assert autopilot_died(_Exited(sim), _Exited(ap)) is died
