"""`l1quad sitl --instance N` (PX4 SITL's `-i N`): system id N + 1 and every port offset by N; two vehicles fly
at once, each its own MAVLink system and Zenoh key space; a second vehicle on ports in use gets a hint."""
from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from ground import cli, sitl_cmd
from ground.station.mavclient import MavClient
from ground.run import free_port
from ground.sitl_cmd import Instance
from testing.sitlproc import SitlProcess, free_udp_port
from autopilot.gcs.link import parse_gcs
from l1quad import telemetry
from l1quad.mavlink.mav import MAV

SPEED = 4.0


def test_instance_n_is_system_n_plus_1_with_every_port_offset_by_n():
    inst = Instance(3)
    assert (inst.system_id, inst.sim_port, inst.zenoh_port, inst.vehicle_id) == (4, 4563, 7450, "v4")
    # PX4's px4-rc.mavlink: the GCS link to 14550 from 18570 + N, the onboard (API) link to 14540 + N from 14580 + N
    assert inst.gcs == ["udp:18573@127.0.0.1:14550", "udp:14583@127.0.0.1:14543"]
    assert [parse_gcs(g) for g in inst.gcs] == [(("127.0.0.1", 14550), 18573), (("127.0.0.1", 14543), 14583)]
    assert (Instance(0).system_id, Instance(0).sim_port, Instance(0).zenoh_port) == (1, 4560, 7447)  # PX4's
    args = cli.build_parser().parse_args(["sitl", "--instance", "3"])
    sitl_cmd.resolve_instance(args)
    assert (args.sim_port, args.zenoh_port, args.gcs) == (4563, 7450, inst.gcs)
    sim, ap = sitl_cmd.build_commands(args, "cfg.json", args.sim_port, args.zenoh_port)
    assert sim[sim.index("--port") + 1] == "4563" and sim[sim.index("--zenoh-listen") + 1] == "tcp/127.0.0.1:7450"
    assert ap[ap.index("--system-id") + 1] == "4" and ap[ap.index("--vehicle-id") + 1] == "v4"
    assert sim[sim.index("--vehicle-id") + 1] == "v4"
    assert [ap[i + 1] for i, a in enumerate(ap) if a == "--gcs"] == inst.gcs
    # explicit ports win over the instance's
    args = cli.build_parser().parse_args(["sitl", "--instance", "1", "--sim-port", "5000", "--gcs", "udp:h:1"])
    sitl_cmd.resolve_instance(args)
    assert (args.sim_port, args.zenoh_port, args.gcs) == (5000, 7448, ["udp:h:1"])


def test_ground_station_addresses_name_their_local_port_or_get_a_free_one():
    assert parse_gcs("udp:127.0.0.1:14550") == (("127.0.0.1", 14550), None)
    assert parse_gcs("udp::18570@127.0.0.1:14550") == (("127.0.0.1", 14550), 18570)  # MAVROS's empty bind host
    assert parse_gcs("14540") == (("127.0.0.1", 14540), None)
    for bad in ("udp:x@127.0.0.1:14550", "udp:0@127.0.0.1:14550", "udp:127.0.0.1:99999"):
        with pytest.raises(ValueError, match="bad ground-station address"):
            parse_gcs(bad)


def test_a_second_vehicle_whose_local_ground_station_port_is_taken_is_told_in_one_line(capsys, monkeypatch):
    """Its stream to 14550 leaves from 18570 + N, as PX4 SITL's: a port in use there is named before anything
    starts, with the --instance to take."""
    monkeypatch.setattr(sitl_cmd.l1procs, "spawn", None)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        port = busy.getsockname()[1]
        args = cli.build_parser().parse_args(["sitl", "--zenoh-port", str(free_port()), "--sim-port",
                                              str(free_port()), "--gcs", f"udp:{port}@127.0.0.1:{free_udp_port()}"])
        assert sitl_cmd.main_sitl(args) == 2
    err = capsys.readouterr().err
    assert f"udp 127.0.0.1:{port} (ground-station link) in use" in err and "--instance 1" in err, err
    assert err.count("\n") == 1


@pytest.mark.parametrize("argv, text", [
    (["--instance", "10"], "--instance 10: 0-9"),
    (["--instance", "-1"], "--instance -1: 0-9"),
    (["--speed", "0"], "--speed 0: must be > 0"),
    (["--speed", "-1"], "--speed -1: must be > 0"),
    (["--home", "47,8"], "--home '47,8': expected LAT,LON,ALT"),
])
def test_bad_sitl_arguments_fail_before_starting(argv, text, capsys, monkeypatch):
    monkeypatch.setattr(sitl_cmd.l1procs, "spawn", None)  # must fail before starting anything
    args = cli.build_parser().parse_args(["sitl", *argv])
    assert sitl_cmd.main_sitl(args) == 2
    err = capsys.readouterr().err
    assert text in err and "Traceback" not in err, err


def test_a_second_vehicle_on_ports_in_use_is_told_to_take_another_instance(capsys, monkeypatch):
    """What a second `l1quad sitl` meets: one line naming the port and the --instance to take."""
    monkeypatch.setattr(sitl_cmd.l1procs, "spawn", None)
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        args = cli.build_parser().parse_args(["sitl", "--zenoh-port", str(port), "--sim-port", str(free_port()),
                                              "--gcs", f"udp:127.0.0.1:{free_udp_port()}"])  # no fixed local port
        assert sitl_cmd.main_sitl(args) == 2
    err = capsys.readouterr().err
    assert f"tcp 127.0.0.1:{port} (Zenoh) in use" in err and "--instance 1" in err, err
    assert err.count("\n") == 1


def test_a_simulator_whose_zenoh_port_is_taken_says_so_in_one_line():
    """The same mistake one level down (l1quad-sim started by hand): no zenoh.ZError traceback."""
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        ep = telemetry.endpoint(busy.getsockname()[1])
        p = subprocess.run([sys.executable, "-m", "sitl", "--zenoh-listen", ep, "--port", str(free_port()),
                            "--duration", "1"], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    assert f"cannot listen for Zenoh on {ep}: the port is in use" in p.stderr


class _Keys:
    """Counts the samples of each key under `prefix` on a Zenoh router (a client session connected there)."""

    def __init__(self, port: int, prefix: str):
        self.counts = {}
        self.session = telemetry.open_session(connect=[telemetry.endpoint(port)], connect_timeout_s=60)
        self.sub = self.session.declare_subscriber(f"{prefix}/**", self._on)

    def _on(self, sample):
        k = str(sample.key_expr)
        self.counts[k] = self.counts.get(k, 0) + 1

    def close(self):
        self.sub.undeclare()
        self.session.close()


@pytest.mark.integration
def test_two_instances_fly_at_once_each_its_own_system_and_ports(tmp_path):
    ports = [free_udp_port(), free_udp_port()]
    vehicles = [SitlProcess([ports[n]], speed=SPEED, log=tmp_path / f"sitl{n}.log", instance=n) for n in (0, 1)]
    clients, keys = [], []
    try:
        for v in vehicles:
            v.start()
        clients = [MavClient(local=("127.0.0.1", p)) for p in ports]
        hbs = [c.wait_heartbeat(90.0) for c in clients]
        assert [hb.get_srcSystem() for hb in hbs] == [1, 2]  # system id = instance + 1
        assert [c.target_system for c in clients] == [1, 2]
        keys = [_Keys(v.zenoh_port, f"l1quad/v{n + 1}") for n, v in enumerate(vehicles)]
        for c in clients:  # arm (refused until the simulator's first state) and take off to 3 m over home
            end = time.monotonic() + 30
            while c.command_long(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1) != MAV.MAV_RESULT_ACCEPTED:
                assert time.monotonic() < end, "arming refused"
                time.sleep(0.2)
            home = c.request_message(MAV.MAVLINK_MSG_ID_HOME_POSITION)
            assert c.command_long(MAV.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan,
                                  home.altitude / 1000.0 + 3.0) == MAV.MAV_RESULT_ACCEPTED
        climbed = [False, False]

        def watch(i):
            end = time.monotonic() + 60
            while time.monotonic() < end and not climbed[i]:
                m = clients[i].recv_match("LOCAL_POSITION_NED", 1.0)
                climbed[i] = m is not None and m.get_srcSystem() == i + 1 and -m.z > 2.0
        threads = [threading.Thread(target=watch, args=(i,)) for i in (0, 1)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert climbed == [True, True], [open(v.log).read()[-1500:] for v in vehicles]
        for n, k in enumerate(keys):  # each vehicle's telemetry on its own router, in its own key space
            mine = {key for key in k.counts if key.endswith(("/truth", "/control"))}
            assert mine == {f"l1quad/v{n + 1}/sim/truth", f"l1quad/v{n + 1}/autopilot/control"}, k.counts
            end = time.monotonic() + 30  # and it keeps coming (hovering): how many by now depends on the machine's load
            while min(k.counts[key] for key in mine) <= 50 and time.monotonic() < end:
                time.sleep(0.1)
            assert min(k.counts[key] for key in mine) > 50, k.counts
            assert {key for key in k.counts if key.endswith(("/truth", "/control"))} == mine  # still only its own
    finally:
        for k in keys:
            k.close()
        for c in clients:
            c.close()
        codes = [v.stop() for v in vehicles]
    assert codes == [0, 0]  # SIGTERM: stopped as asked
    for v in vehicles:
        assert "Traceback" not in open(v.log).read()


# ---- every instance on one ground-station port, as PX4 SITL's all send to 14550 ---------------------------------

def _ground(port, *args):
    """`l1quad-ground --listen PORT ARGS` as a user types it."""
    script = Path(sys.executable).with_name("l1quad-ground")
    cmd = [str(script)] if script.exists() else [sys.executable, "-m", "ground"]
    return subprocess.run(cmd + ["--listen", str(port), "--timeout", "30", *args], capture_output=True, text=True,
                          timeout=120)


def _heartbeats(port, seconds=4.0):
    """{system id: last autopilot HEARTBEAT} heard on udp PORT (pymavlink, as a ground station decodes them)."""
    from pymavlink import mavutil
    m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=254, dialect="common")
    seen = {}
    try:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if hb is not None and hb.get_srcComponent() == MAV.MAV_COMP_ID_AUTOPILOT1:
                seen[hb.get_srcSystem()] = hb
    finally:
        m.close()
    return seen


@pytest.fixture(scope="module")
def two_on_one_port(tmp_path_factory):
    """Instances 0 and 1 both streaming to one port (a free one standing for 14550), in real time."""
    tmp = tmp_path_factory.mktemp("shared")
    port = free_udp_port()
    vehicles = [SitlProcess([port], log=tmp / f"sitl{n}.log", instance=n) for n in (0, 1)]
    try:
        for v in vehicles:
            v.start()
        with MavClient(local=("127.0.0.1", port)) as c:  # both up: each one's first HEARTBEAT
            for n in (1, 2):
                c.target_system = c.wanted_system = n
                c.wait_heartbeat(120.0)
        yield port, vehicles
    finally:
        codes = [v.stop() for v in vehicles]
    assert codes == [0, 0], [open(v.log).read()[-1500:] for v in vehicles]


@pytest.mark.integration
def test_both_instances_heartbeat_on_the_one_port(two_on_one_port):
    port, _ = two_on_one_port
    seen = _heartbeats(port)
    assert sorted(seen) == [1, 2]
    assert all(hb.autopilot == MAV.MAV_AUTOPILOT_PX4 and hb.type == MAV.MAV_TYPE_QUADROTOR for hb in seen.values())


@pytest.mark.integration
def test_the_ground_station_without_system_names_the_vehicles_in_one_line(two_on_one_port):
    port, _ = two_on_one_port
    r = _ground(port, "arm")
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert r.returncode == 2 and len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert "2 vehicles heartbeat" in lines[0] and "system ids 1, 2" in lines[0] and "--system N" in lines[0]
    assert not any(hb.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED for hb in _heartbeats(port).values())


@pytest.mark.integration
def test_system_2_arms_the_second_vehicle_and_not_the_first_and_watch_shows_the_one_chosen(two_on_one_port):
    port, _ = two_on_one_port
    end = time.monotonic() + 30
    while (r := _ground(port, "--system", "2", "arm")).returncode != 0:  # refused until its first state
        assert time.monotonic() < end and "Traceback" not in r.stderr, r.stdout + r.stderr
        time.sleep(0.3)
    assert "MAV_RESULT_ACCEPTED" in r.stdout
    armed = {n: bool(hb.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED) for n, hb in _heartbeats(port).items()}
    assert armed == {1: False, 2: True}
    for n, state in ((1, "disarmed"), (2, "ARMED")):
        w = _ground(port, "--system", str(n), "watch", "--seconds", "2")
        assert w.returncode == 0 and f"watching system {n}" in w.stderr, w.stderr
        lines = [x for x in w.stdout.splitlines() if x.strip() and not x.startswith("[")]
        assert lines and all(x.startswith(state) for x in lines), w.stdout
    r = _ground(port, "--system", "3", "arm")
    assert r.returncode == 1 and "no vehicle of system id 3" in r.stderr and "heard system ids 1, 2" in r.stderr
    assert _ground(port, "--system", "2", "disarm").returncode == 0


@pytest.mark.integration
def test_mavsdk_sees_both_vehicles_on_the_one_port(two_on_one_port):
    pytest.importorskip("mavsdk", reason="MAVSDK-Python is not installed (pip install 'mavsdk>=4')")
    import asyncio
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    port, _ = two_on_one_port

    async def systems():
        async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
            await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            end = time.monotonic() + 30
            while await sdk.system_count() < 2 and time.monotonic() < end:
                await asyncio.sleep(0.2)
            return sorted([[await s.get_system_id(), await s.has_autopilot()] for s in await sdk.get_systems()])
    assert asyncio.run(systems()) == [[1, True], [2, True]]


@pytest.mark.integration
def test_mavproxy_sees_both_vehicles_on_the_one_port(two_on_one_port, tmp_path):
    import shutil
    mavproxy = shutil.which("mavproxy.py", path=str(Path(sys.executable).parent) + os.pathsep + os.environ["PATH"])
    if mavproxy is None:
        pytest.skip("MAVProxy is not installed (pip install MAVProxy --no-deps pyserial)")
    port, _ = two_on_one_port
    log = tmp_path / "mavproxy.out"
    with open(log, "w") as fh:
        p = subprocess.Popen([mavproxy, f"--master=udpin:127.0.0.1:{port}", "--non-interactive", "--no-state",
                              f"--state-basedir={tmp_path}", "--default-modules=link"], cwd=tmp_path, stdout=fh,
                             stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True)
        try:
            end = time.monotonic() + 60
            while time.monotonic() < end and not all(f"Detected vehicle {n}:1" in log.read_text() for n in (1, 2)):
                time.sleep(0.5)
        finally:
            os.killpg(p.pid, signal.SIGTERM)
            p.wait(30)
    out = log.read_text()
    assert "Detected vehicle 1:1" in out and "Detected vehicle 2:1" in out, out[-2000:]
