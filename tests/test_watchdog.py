"""The simulator's watchdog and reconnection, against scripted autopilots on TCP loopback, and a restarted real
autopilot taking over a running `l1quad sitl`.

Properties: with action fall, a vehicle whose autopilot never answers falls from its hover to the ground (no
sooner than free fall allows, and stays there); a disconnected autopilot fires the watchdog instead of ending the
run when `--reconnect` is set, and a new connection brings lockstep back; `l1quad sitl` keeps the simulator
running when its autopilot dies, and a new autopilot process reconnects and is a vehicle for the GCS again.
"""
from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest
from proclist import live_processes

from l1quad.mavlink.mav import MAV, MODE_ARMED, Endpoint
from l1quad.transport import free_port
from sitl.plant.vehicle import load_vehicle

pytestmark = pytest.mark.integration
G = 9.81




def _connect(port, timeout=90.0):
    deadline = time.monotonic() + timeout  # a fresh clone compiles the numba kernels first
    while True:
        try:
            s = socket.create_connection(("127.0.0.1", port), timeout=1)
            s.settimeout(10)
            return s
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)


def _sim(tmp_path, port, *args, initial=(0.0, 0.0, 0.0), duration=3.0):
    cfg = tmp_path / "sim.json"
    cfg.write_text(json.dumps({"sim": {"initial": {"pos_m": list(initial), "rotors": "hover"}}}))
    return subprocess.Popen([sys.executable, "-m", "sitl", "--no-zenoh", "--config", str(cfg), "--port", str(port),
                             "--duration", str(duration), *args], stderr=subprocess.PIPE, text=True)


def _read_odometry(sock, ep, out, answer=None, stop_after=None):
    """Collect (t_s, altitude m) of every ODOMETRY; answer each HIL_SENSOR with `answer(time_usec)` if given."""
    n = 0
    while True:
        try:
            data = sock.recv(65536)
        except OSError:
            return
        if not data:
            return
        for m in ep.parse(data):
            if m.get_msgId() == MAV.MAVLINK_MSG_ID_ODOMETRY:
                out.append((m.time_usec * 1e-6, -m.z))
            elif m.get_msgId() == MAV.MAVLINK_MSG_ID_HIL_SENSOR and answer is not None:
                sock.sendall(answer(m.time_usec))
                n += 1
                if stop_after is not None and n >= stop_after:
                    return


def test_watchdog_fall_drops_the_vehicle_to_the_ground(tmp_path):
    port = free_port()
    p = _sim(tmp_path, port, "--watchdog", "0.2", "--watchdog-action", "fall", initial=(0.0, 0.0, 10.0))
    s = _connect(port)
    samples = []
    t = threading.Thread(target=_read_odometry, args=(s, Endpoint(1, 1), samples), daemon=True)
    t.start()
    try:
        _, err = p.communicate(timeout=60)
    finally:
        s.close()
    t.join(5)
    assert p.returncode == 0, err
    assert err.count("watchdog: no HIL_ACTUATOR_CONTROLS") == 1 and "action: fall" in err
    alt = [z for _, z in samples]
    veh = load_vehicle()  # the vehicle file's contact ground (docs/ground.md): it comes to rest on its gear
    assert alt[0] == pytest.approx(10.0) and alt[-1] == pytest.approx(veh.rest_z_m(), abs=1e-6)  # float32 z
    landed = next(t_ for t_, z in samples if z < veh.gear_height_m)  # the feet touch
    # rotors spin down with their lag: never faster than free fall through 10 m less the gear height
    assert landed >= math.sqrt(2 * (10.0 - veh.gear_height_m) / G)
    assert landed < 3.0
    assert min(alt) > 0.0  # the gear takes the impact: the CG never reaches the ground


def _hover_answer(ep):
    from autopilot.link import actuator_payload
    from l1quad.mavlink import mav
    codec = mav.codec(MAV.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS)
    hover = math.sqrt(5.0 * 9.81 / (4 * 5e-5)) / 800.0  # Table 1: f = b w^2, omega_max 800 rad/s
    return lambda tu: ep.frame(codec, actuator_payload(tu, (hover,) * 4, MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED |
                                                        MODE_ARMED))


def test_reconnect_keeps_the_run_and_a_new_autopilot_takes_over(tmp_path):
    port = free_port()
    p = _sim(tmp_path, port, "--watchdog", "0.3", "--watchdog-action", "hold", "--reconnect", "--speed", "2",
             "--lockstep", initial=(0.0, 0.0, 5.0), duration=4.0)
    first = []
    s1 = _connect(port)
    ep1 = Endpoint(1, 1)
    _read_odometry(s1, ep1, first, answer=_hover_answer(ep1), stop_after=100)  # 1 s in lockstep, then it dies
    s1.close()
    time.sleep(0.5)
    second = []
    s2 = _connect(port)
    ep2 = Endpoint(1, 1)
    t = threading.Thread(target=_read_odometry, args=(s2, ep2, second, _hover_answer(ep2)), daemon=True)
    t.start()
    try:
        _, err = p.communicate(timeout=60)
    finally:
        s2.close()
    t.join(5)
    assert p.returncode == 0, err
    assert "the autopilot disconnected at t = " in err and "waiting for it to reconnect" in err
    assert "an autopilot reconnected" in err and "done: 400 steps" in err
    assert first[-1][0] == pytest.approx(0.99, abs=0.011)
    assert second and second[0][0] > first[-1][0] and second[-1][0] == pytest.approx(3.99, abs=0.011)
    assert all(abs(z - 5.0) < 0.05 for _, z in first + second)  # held its hover throughout (action hold)


def test_restarted_autopilot_reconnects_to_a_running_l1quad_sitl(tmp_path):
    from testing.sitlproc import SitlProcess, free_udp_port
    from test_gcs import Gcs
    gport = free_udp_port()
    log = tmp_path / "sitl.log"
    sitl = SitlProcess([gport], speed=4.0, log=log).start()
    g = Gcs(gport)
    new_ap = None
    try:
        assert g.recv("HEARTBEAT", 90.0) is not None, log.read_text()[-2000:]
        ap = [(pid, cmd) for pid, cmd in live_processes(" -m autopilot ") if f"udp:127.0.0.1:{gport}" in cmd]
        assert len(ap) == 1
        pid, cmd = ap[0]
        os.kill(pid, signal.SIGKILL)
        time.sleep(1.0)
        assert sitl.running(), log.read_text()[-2000:]
        text = log.read_text()
        assert "the autopilot stopped (killed by SIGKILL)" in text and "restart it with" in text
        g.drain(0.5)
        assert g.recv("HEARTBEAT", 1.5) is None  # nobody flies the vehicle now
        argv = cmd.split()
        new_ap = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        assert g.recv("HEARTBEAT", 90.0) is not None
        assert g.recv("LOCAL_POSITION_NED", 10.0) is not None  # the new autopilot has the simulator's state
        g.arm()
        assert "an autopilot reconnected" in log.read_text()
    finally:
        g.close()
        if new_ap is not None:
            new_ap.terminate()
            new_ap.wait(10)
        sitl.stop()
