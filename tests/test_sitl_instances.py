"""`l1quad sitl --instance N` (PX4 SITL's `-i N`): system id N + 1 and every port offset by N; two vehicles fly
at once, each its own MAVLink system and Zenoh key space; a second vehicle on ports in use gets a hint."""
from __future__ import annotations

import math
import socket
import subprocess
import sys
import threading
import time

import pytest

from ground import cli, sitl_cmd
from ground.mavclient import MavClient
from ground.run import free_port
from ground.sitl_cmd import Instance, SitlProcess, free_udp_port
from l1quad import telemetry
from l1quad.mav import MAV

SPEED = 4.0


def test_instance_n_is_system_n_plus_1_with_every_port_offset_by_n():
    inst = Instance(3)
    assert (inst.system_id, inst.sim_port, inst.zenoh_port, inst.vehicle_id) == (4, 4563, 7450, "v4")
    assert inst.gcs == ["udp:127.0.0.1:14553", "udp:127.0.0.1:14543"]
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
        args = cli.build_parser().parse_args(["sitl", "--zenoh-port", str(port), "--sim-port", str(free_port())])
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
            assert min(k.counts[key] for key in mine) > 50
    finally:
        for k in keys:
            k.close()
        for c in clients:
            c.close()
        codes = [v.stop() for v in vehicles]
    assert codes == [0, 0]  # SIGTERM: stopped as asked
    for v in vehicles:
        assert "Traceback" not in open(v.log).read()
