"""`l1quad sitl`: the simulator and the autopilot for ground stations, as PX4's `make px4_sitl` is.

The vehicle starts disarmed on the ground at home, in real time (`--speed X` for faster), and waits for ground
stations until Ctrl-C: it streams to QGroundControl on udp 127.0.0.1:14550 and to an API client (MAVSDK) on
udp 127.0.0.1:14540, and answers whoever talks to it there. Telemetry is on Zenoh at tcp/127.0.0.1:7447
(the simulator listens; connect a subscriber there). `--signing-key FILE` turns MAVLink 2 signing on for the
ground-station links (the autopilot gets the file's path, never the key; see `l1quad.signing`).
"""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from l1quad import geo, procs as l1procs, sched, signing, telemetry
from l1quad.config import ConfigError, build
from l1quad.faults import FaultsConfig
from l1quad.transport import free_port
from sitl.sim import SimConfig
from .run import describe_exit
from .scenario import apply_sets

SET_TABLES = ("sim", "faults")


def with_sets(cfg: dict, sets) -> dict:
    """The process configuration with `--set KEY=VALUE` overrides (sim.* and its short forms, faults.*),
    validated here so that a bad key fails before anything starts."""
    out = apply_sets(cfg, sets)
    unknown = sorted(set(out) - set(SET_TABLES))
    if unknown:
        raise ConfigError(f"--set {unknown[0]}...: l1quad sitl takes sim.* and faults.* keys (e.g. --set "
                          "faults.gcs_link.latency_ms=50)")
    build(SimConfig, out["sim"], "--set", prefix="sim.")
    build(FaultsConfig, out.get("faults", {}), "--set", prefix="faults.")
    return out


def build_commands(args, cfg_path: str, sim_port: int, zenoh_port: int):
    py = sys.executable
    ep = telemetry.endpoint(zenoh_port)
    sim = [py, "-m", "sitl", "--config", cfg_path, "--port", str(sim_port), "--speed", str(args.speed),
           "--connect-timeout", "60", "--zenoh-listen", ep, "--watchdog", "10", "--reconnect",
           "--watchdog-action", "fall"]
    if not getattr(args, "free_running", False):
        sim.append("--lockstep")  # PX4 SITL's default: lockstep paced to the wall clock
    if args.vehicle:
        sim += ["--vehicle", args.vehicle]
    ap = [py, "-m", "autopilot", "--sim", f"tcp:127.0.0.1:{sim_port}", "--config", cfg_path,
          "--controller", args.controller, "--zenoh-connect", ep]
    for g in args.gcs:
        ap += ["--gcs", g]
    if getattr(args, "signing_key", None):
        ap += ["--signing-key", args.signing_key]  # the path: the key stays in the file
    pair = sched.cpu_pair()  # real time: two CPUs and real-time priority where permitted (l1quad.sched)
    return sim + sched.child_args(0, True, pair), ap + sched.child_args(1, True, pair)


def sitl_config(model: str, home) -> dict:
    """The resolved configuration of `l1quad sitl`: no end time, disarmed on the ground at `home` (lat, lon, alt)."""
    return {"sim": {"model": model, "duration_s": 0.0, "home": list(home),
                    "initial": {"pos_m": [0.0, 0.0, 0.0], "rotors": "stopped"}}}


def main_sitl(args) -> int:
    l1procs.install_signal_handlers()  # SIGTERM unwinds like Ctrl-C, so the children are stopped, not orphaned
    home = geo.DEFAULT_HOME
    if args.home:
        try:
            lat, lon, alt = (float(x) for x in args.home.split(","))
        except ValueError:
            print("l1quad sitl: error: --home expects LAT,LON,ALT", file=sys.stderr)
            return 2
        home = (lat, lon, alt)
    if args.speed <= 0:
        print("l1quad sitl: error: --speed must be > 0 (1 = real time)", file=sys.stderr)
        return 2
    if getattr(args, "signing_key", None):
        try:  # fail here, before anything starts, with the autopilot's own message
            signing.load_key(args.signing_key)
        except signing.SigningKeyError as exc:
            print(f"l1quad sitl: error: {exc}", file=sys.stderr)
            return 2
    cfg = sitl_config(args.model, home)
    try:
        cfg = with_sets(cfg, args.set)
    except ConfigError as exc:
        print(f"l1quad sitl: error: {exc}", file=sys.stderr)
        return 2
    tmp = tempfile.NamedTemporaryFile("w", suffix=".json", delete=False, prefix="l1quad-sitl-")
    json.dump(cfg, tmp)
    tmp.close()
    sim_port = args.sim_port or free_port()
    sim_cmd, ap_cmd = build_commands(args, tmp.name, sim_port, args.zenoh_port)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    procs = []
    try:
        sim_p = subprocess.Popen(sim_cmd, env=env)
        procs.append(sim_p)
        time.sleep(0.2)
        ap_p = subprocess.Popen(ap_cmd, env=env)
        procs.append(ap_p)
        print(f"l1quad sitl: {args.controller} on the {args.model} plant at {args.speed:g}x real time; "
              f"ground stations: {', '.join(args.gcs)}"
              f"{' (MAVLink signing on)' if getattr(args, 'signing_key', None) else ''}; "
              f"Zenoh telemetry at tcp/127.0.0.1:{args.zenoh_port}. "
              "Ctrl-C stops.", file=sys.stderr, flush=True)
        while sim_p.poll() is None:
            time.sleep(0.2)
            if ap_p.poll() is not None:
                # as with PX4 SITL, the simulator outlives its autopilot: the vehicle falls (watchdog), and a
                # restarted autopilot reconnects to it
                print(f"l1quad sitl: the autopilot stopped ({describe_exit(ap_p.returncode)}); the simulator keeps "
                      f"running on tcp 127.0.0.1:{sim_port}. "
                      + ("Restarting it." if args.respawn else "restart it with:\n  " + " ".join(ap_cmd)),
                      file=sys.stderr, flush=True)
                procs.remove(ap_p)
                if not args.respawn:
                    while sim_p.poll() is None:
                        time.sleep(0.2)
                    break
                time.sleep(1.0)
                ap_p = subprocess.Popen(ap_cmd, env=env)
                procs.append(ap_p)
        if sim_p.returncode not in (None, 0):
            print(f"l1quad sitl: the simulator stopped ({describe_exit(sim_p.returncode)}); stopping",
                  file=sys.stderr)
            return 1
        return 0
    except KeyboardInterrupt:
        return 0
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs:
            try:
                p.wait(5)
            except subprocess.TimeoutExpired:
                p.kill()
        Path(tmp.name).unlink(missing_ok=True)


def add_parser(sub) -> None:
    s = sub.add_parser("sitl", help="run the vehicle for ground stations (QGroundControl, MAVSDK, MAVProxy)")
    s.add_argument("--speed", type=float, default=1.0, help="real-time factor (default 1)")
    s.add_argument("--controller", default="l1-nftstc", choices=("stc", "nftstc", "l1-stc", "l1-nftstc"))
    s.add_argument("--vehicle", help="vehicle TOML (default: the paper's Table 1)")
    s.add_argument("--model", default="rigid-body", choices=("paper", "rigid-body"),
                   help="plant (default rigid-body: the higher-fidelity model for free flight)")
    s.add_argument("--home", help="home LAT,LON,ALT (default 47.397742,8.545594,488)")
    s.add_argument("--gcs", action="append", default=None, metavar="udp:HOST:PORT",
                   help="ground-station links (default udp:127.0.0.1:14550 and udp:127.0.0.1:14540)")
    s.add_argument("--free-running", action="store_true",
                   help="real time without lockstep (the simulator does not wait for the autopilot)")
    s.add_argument("--respawn", action="store_true",
                   help="restart the autopilot when it stops (default: say how to restart it by hand)")
    s.add_argument("--sim-port", type=int, default=0, help="simulator TCP port (default: a free one)")
    s.add_argument("--zenoh-port", type=int, default=telemetry.DEFAULT_PORT, help="Zenoh listen port (7447)")
    s.add_argument("--signing-key", metavar="FILE",
                   help="MAVLink 2 signing on the ground-station links, key in FILE (64 hex characters or a "
                        "passphrase); unsigned, badly signed and replayed messages are refused")
    s.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a simulator or fault value, e.g. --set faults.sim_link.loss=0.05 (repeatable)")
    s.set_defaults(func=lambda a: main_sitl(_defaults(a)))


def _defaults(args):
    if not args.gcs:
        args.gcs = ["udp:127.0.0.1:14550", "udp:127.0.0.1:14540"]
    return args


def free_udp_port() -> int:
    """A free UDP port on 127.0.0.1 (bound and released), e.g. for a ground station to listen on."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class SitlProcess:
    """`l1quad sitl` as a background process, for scripts and tests: the vehicle streams to each of `gcs_ports`
    (udp 127.0.0.1) and answers there; the simulator and Zenoh get free ports.

    It runs in its own process group, so `stop()` ends the simulator and the autopilot with it even if the
    `l1quad sitl` parent has to be killed. Use as a context manager. `log` is a file (path) for its output."""

    def __init__(self, gcs_ports, speed: float = 1.0, controller: str = "l1-nftstc", log=None, extra=()):
        self.gcs_ports = list(gcs_ports)
        self.speed = speed
        self.controller = controller
        self.log = log
        self.extra = list(extra)
        self.proc = None
        self._log_fh = None

    def command(self) -> list:
        cmd = [sys.executable, "-m", "ground.cli", "sitl", "--speed", str(self.speed), "--controller",
               self.controller, "--sim-port", str(free_port()), "--zenoh-port", str(free_port())]
        for p in self.gcs_ports:
            cmd += ["--gcs", f"udp:127.0.0.1:{p}"]
        return cmd + self.extra

    def start(self) -> "SitlProcess":
        out = subprocess.DEVNULL
        if self.log is not None:
            self._log_fh = out = open(self.log, "w")
        self.proc = subprocess.Popen(self.command(), stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                                     env=dict(os.environ, PYTHONUNBUFFERED="1"), start_new_session=True)
        return self

    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, timeout_s: float = 10.0) -> int | None:
        """SIGTERM (the parent stops its children), then SIGKILL to the whole group if needed; the exit code."""
        p = self.proc
        if p is None:
            return None
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(timeout_s)
            except subprocess.TimeoutExpired:
                pass
        if p.returncode != 0:  # killed, failed or hanging: end whatever of its group is left (ours alone)
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
            p.wait(5)
        if self._log_fh is not None:
            self._log_fh.close()
            self._log_fh = None
        return p.returncode

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()
