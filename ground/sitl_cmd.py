"""`l1quad sitl`: the simulator and the autopilot for ground stations, as PX4's `make px4_sitl` is.

The vehicle starts disarmed on the ground at home, in real time (`--speed X` for faster), and waits for ground
stations until Ctrl-C: it streams to QGroundControl on udp 127.0.0.1:14550 (from local port 18570) and to an
API client (MAVSDK) on udp 127.0.0.1:14540 (from 14580), and answers whoever talks to it. Telemetry is on Zenoh at
tcp/127.0.0.1:7447 (the simulator listens there as a Zenoh router: any subscriber connected there, peer or client,
gets every key). `--instance N` runs a further vehicle beside the first, as PX4 SITL's `-i N`: MAVLink system id
N + 1, its stream to 14550 too (from 18570 + N: one ground station sees every vehicle, by system id), its API
port 14540 + N, the simulator link and the Zenoh router offset by N (`Instance`). `--signing-key FILE` turns
MAVLink 2 signing on for the ground-station links (the autopilot gets the file's path, never the key; see
`l1quad.mavlink.signing`).
"""
from __future__ import annotations

import json
import os
import socket
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

# light imports only: `l1quad --help` registers this parser (the simulator's configuration, the telemetry and the
# process helpers are imported by what uses them; tests/test_cli_startup.py)
from autopilot.laws.catalog import CONTROLLERS
from l1quad import geo, procs as l1procs, sched
from l1quad.mavlink import signing
from l1quad.config import ConfigError, build

SET_TABLES = ("sim", "faults")
MAX_INSTANCE = 9  # 14540 + 10 would be the ground-station port 14550 (PX4 falls back to 14549 there)


@dataclass(frozen=True)
class Instance:
    """The identity and ports of vehicle number `n` (PX4 SITL's instance: `px4 -i N`, its px4-rc.mavlink): system id
    N + 1; the simulator link 4560 + N and the Zenoh router 7447 + N; the ground-station stream to udp 14550 from
    local port 18570 + N for every N (QGroundControl, MAVProxy and `l1quad-ground` tell the vehicles apart by
    system id: `l1quad-ground --system N + 1`), the API link to 14540 + N from local port 14580 + N (MAVSDK,
    one port per vehicle); its Zenoh key space is `l1quad/v<N+1>/...`."""
    n: int = 0

    @property
    def system_id(self) -> int:
        return self.n + 1

    @property
    def sim_port(self) -> int:
        return 4560 + self.n

    @property
    def gcs(self) -> list:
        """The `--gcs` links, `udp:LOCAL@HOST:PORT` (autopilot.gcs.link.parse_gcs)."""
        return [f"udp:{18570 + self.n}@127.0.0.1:14550", f"udp:{14580 + self.n}@127.0.0.1:{14540 + self.n}"]

    @property
    def zenoh_port(self) -> int:
        from l1quad.telemetry import DEFAULT_PORT
        return DEFAULT_PORT + self.n

    @property
    def vehicle_id(self) -> str:
        return f"v{self.n + 1}"


def with_sets(cfg: dict, sets) -> dict:
    """The process configuration with `--set KEY=VALUE` overrides (sim.* and its short forms, faults.*),
    validated here so that a bad key fails before anything starts."""
    from l1quad.faults import FaultsConfig
    from sitl.config import SimConfig
    from ground.scenario import apply_sets
    out = apply_sets(cfg, sets)
    unknown = sorted(set(out) - set(SET_TABLES))
    if unknown:
        raise ConfigError(f"--set {unknown[0]}...: l1quad sitl takes sim.* and faults.* keys (e.g. --set "
                          "faults.gcs_link.latency_ms=50)")
    build(SimConfig, out["sim"], "--set", prefix="sim.")
    build(FaultsConfig, out.get("faults", {}), "--set", prefix="faults.")
    return out


def build_commands(args, cfg_path: str, sim_port: int, zenoh_port: int):
    """The simulator's and the autopilot's command lines of `l1quad sitl` (the simulator listens for Zenoh on
    `zenoh_port`; `args.instance` sets the system id and the key space)."""
    py = sys.executable
    inst = Instance(getattr(args, "instance", 0) or 0)
    from l1quad.telemetry import endpoint
    ep = endpoint(zenoh_port)
    vid = ["--vehicle-id", inst.vehicle_id]
    sim = [py, "-m", "sitl", "--config", cfg_path, "--port", str(sim_port), "--speed", str(args.speed),
           "--connect-timeout", "60", "--zenoh-listen", ep, "--watchdog", "10", "--reconnect",
           "--watchdog-action", "fall"] + vid
    if not getattr(args, "free_running", False):
        sim.append("--lockstep")  # PX4 SITL's default: lockstep paced to the wall clock
    if args.vehicle:
        sim += ["--vehicle", args.vehicle]
    ap = [py, "-m", "autopilot", "--sim", f"tcp:127.0.0.1:{sim_port}", "--config", cfg_path,
          "--controller", args.controller, "--zenoh-connect", ep, "--system-id", str(inst.system_id)] + vid
    for g in args.gcs:
        ap += ["--gcs", g]
    for item in getattr(args, "param", None) or ():
        ap += ["--param", item]
    if getattr(args, "log_dir", None):  # main_sitl sets it (`log_dir`)
        ap += ["--log-dir", args.log_dir]
    if getattr(args, "signing_key", None):
        ap += ["--signing-key", args.signing_key]  # the path: the key stays in the file
    pair = sched.cpu_pair()  # real time: two CPUs and real-time priority where permitted (l1quad.sched)
    return sim + sched.child_args(0, True, pair), ap + sched.child_args(1, True, pair)


def log_dir(args) -> str:
    """The autopilot's log directory: `--log-dir`, else ./log (instance 0) or ./log/instance_N, one per vehicle
    (each vehicle lists and serves the logs of its own folder)."""
    if getattr(args, "log_dir", None):
        return args.log_dir
    n = getattr(args, "instance", 0) or 0
    return "log" if n == 0 else os.path.join("log", f"instance_{n}")


def sitl_config(model: str, home) -> dict:
    """The resolved configuration of `l1quad sitl`: no end time, disarmed on the ground at `home` (lat, lon, alt)."""
    return {"sim": {"model": model, "duration_s": 0.0, "home": list(home),
                    "initial": {"pos_m": [0.0, 0.0, 0.0], "rotors": "stopped"}}}


def tcp_port_in_use(port: int, host: str = "127.0.0.1") -> bool:
    """True when something listens on tcp HOST:PORT (a bind with SO_REUSEADDR fails only then)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return True
    return False


def udp_port_in_use(port: int, host: str = "127.0.0.1") -> bool:
    """True when a UDP socket is bound to HOST:PORT."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind((host, port))
        except OSError:
            return True
    return False


def _local_gcs_ports(specs) -> list:
    """The local ports the `--gcs` links send from (those that name one)."""
    from autopilot.gcs.link import parse_gcs
    out = []
    for spec in specs:
        try:
            local = parse_gcs(spec)[1]
        except ValueError as exc:
            raise ConfigError(f"--gcs {spec!r}: {exc}") from None
        if local is not None:
            out.append(local)
    return out


def _check(args) -> tuple:
    """Validate the command line before anything starts: (home, process configuration); ConfigError otherwise."""
    home = geo.DEFAULT_HOME
    if args.home:
        try:
            home = tuple(float(x) for x in args.home.split(","))
            if len(home) != 3:
                raise ValueError
        except ValueError:
            raise ConfigError(f"--home {args.home!r}: expected LAT,LON,ALT (degrees, degrees, metres AMSL)") \
                from None
    if not args.speed > 0:
        raise ConfigError(f"--speed {args.speed:g}: must be > 0 (1 = real time, 5 = five times faster)")
    if not 0 <= args.instance <= MAX_INSTANCE:
        raise ConfigError(f"--instance {args.instance}: 0-{MAX_INSTANCE} (give --sim-port, --zenoh-port and --gcs "
                          "for more vehicles)")
    if getattr(args, "signing_key", None):
        try:  # fail here, before anything starts, with the autopilot's own message
            signing.load_key(args.signing_key)
        except signing.SigningKeyError as exc:
            raise ConfigError(str(exc)) from None
    from autopilot.gcs.paramtable import parameter_table
    from autopilot.gcs.paramserver import apply_startup_params, startup_params
    apply_startup_params(parameter_table(), startup_params(getattr(args, "param", None) or (), os.environ))
    if getattr(args, "log_dir", None):
        from autopilot.flightlog import check_log_dir
        check_log_dir(args.log_dir)  # the autopilot's own check, before anything starts
    busy = [f"tcp 127.0.0.1:{port} ({what})" for port, what in ((args.zenoh_port, "Zenoh"),
                                                               (args.sim_port, "simulator link")) if
            tcp_port_in_use(port)]
    busy += [f"udp 127.0.0.1:{port} (ground-station link)" for port in _local_gcs_ports(args.gcs)
             if udp_port_in_use(port)]
    if busy:
        nxt = args.instance + 1
        raise ConfigError(f"{' and '.join(busy)} in use: is another l1quad sitl running? Stop it, or fly a second "
                          f"vehicle beside it with --instance {nxt} (system id {nxt + 1}, its ports + {nxt}; it "
                          "streams to udp 14550 too)")
    return home, with_sets(sitl_config(args.model, home), args.set)


def resolve_instance(args) -> Instance:
    """Fill the ports that the command line left out with `--instance`'s (explicit ones win)."""
    inst = Instance(getattr(args, "instance", 0) or 0)
    args.instance = inst.n
    args.sim_port = args.sim_port or inst.sim_port
    args.zenoh_port = args.zenoh_port or inst.zenoh_port
    args.gcs = args.gcs or inst.gcs
    return inst


def main_sitl(args) -> int:
    """`l1quad sitl`: start the two processes, keep the simulator running until Ctrl-C (exit 130) or SIGTERM
    (exit 0: stopped as asked)."""
    from ground.run import stop_processes
    inst = resolve_instance(args)
    args.log_dir = log_dir(args)
    try:
        _, cfg = _check(args)
    except ConfigError as exc:
        print(f"l1quad sitl: error: {exc}", file=sys.stderr)
        return 2
    old_handlers = l1procs.install_signal_handlers()  # SIGTERM unwinds like Ctrl-C: the children are stopped
    tmp = tempfile.NamedTemporaryFile("w", suffix=".json", delete=False, prefix="l1quad-sitl-")
    json.dump(cfg, tmp)
    tmp.close()
    sim_cmd, ap_cmd = build_commands(args, tmp.name, args.sim_port, args.zenoh_port)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    procs = []
    try:
        sim_p = l1procs.spawn(sim_cmd, env=env)
        procs.append(sim_p)
        time.sleep(0.2)
        ap_p = l1procs.spawn(ap_cmd, env=env)
        procs.append(ap_p)
        print(f"l1quad sitl: instance {inst.n} (MAVLink system id {inst.system_id}): {args.controller} on the "
              f"{args.model} plant at {args.speed:g}x real time; ground stations: {', '.join(args.gcs)}"
              f"{' (MAVLink signing on)' if getattr(args, 'signing_key', None) else ''}; "
              f"Zenoh telemetry at tcp/127.0.0.1:{args.zenoh_port} (l1quad/{inst.vehicle_id}/**); "
              f"flight logs in {os.path.abspath(args.log_dir)}/. "
              "Ctrl-C stops.", file=sys.stderr, flush=True)
        return _supervise(args, sim_p, ap_p, ap_cmd, procs, env)
    except KeyboardInterrupt as exc:  # Ctrl-C: 130; SIGTERM (a service manager, SitlProcess.stop): a clean stop
        print("\nl1quad sitl: stopping", file=sys.stderr, flush=True)
        return 0 if isinstance(exc, l1procs.Terminated) else 130
    finally:
        stop_processes(procs)
        Path(tmp.name).unlink(missing_ok=True)
        l1procs.restore_signal_handlers(old_handlers)


def _supervise(args, sim_p, ap_p, ap_cmd, procs, env) -> int:
    """Wait on the simulator; as with PX4 SITL it outlives its autopilot (the vehicle falls: watchdog), and a
    restarted autopilot reconnects to it."""
    from ground.run import describe_exit
    while sim_p.poll() is None:
        time.sleep(0.2)
        if ap_p.poll() is None:
            continue
        print(f"l1quad sitl: the autopilot stopped ({describe_exit(ap_p.returncode)}); the simulator keeps "
              f"running on tcp 127.0.0.1:{args.sim_port}. "
              + ("Restarting it." if args.respawn else "restart it with:\n  " + " ".join(ap_cmd)),
              file=sys.stderr, flush=True)
        procs.remove(ap_p)
        if not args.respawn:
            sim_p.wait()
            break
        time.sleep(1.0)
        ap_p = l1procs.spawn(ap_cmd, env=env)
        procs.append(ap_p)
    if sim_p.returncode not in (None, 0, 130):
        print(f"l1quad sitl: the simulator stopped ({describe_exit(sim_p.returncode)}); stopping", file=sys.stderr)
        return 1
    return 0


def add_parser(sub) -> None:
    s = sub.add_parser("sitl", help="run the vehicle for ground stations (QGroundControl, MAVSDK, MAVProxy)",
                       description="Run the simulated vehicle and its autopilot for ground stations, as PX4's "
                       "`make px4_sitl`: disarmed on the ground at home, in real time, until Ctrl-C. It streams "
                       "MAVLink to udp 127.0.0.1:14550 (QGroundControl, MAVProxy, l1quad-ground; every --instance "
                       "there, by system id) and 14540+N (MAVSDK) and answers whoever talks to it; telemetry on "
                       "Zenoh at tcp/127.0.0.1:7447+N.")
    s.add_argument("--speed", type=float, default=1.0, help="real-time factor, > 0 (default 1)")
    s.add_argument("--controller", default="l1-nftstc", choices=CONTROLLERS,
                   help="control law (default l1-nftstc; the CTRL_LAW parameter)")
    s.add_argument("--instance", type=int, default=0, metavar="N",
                   help=f"vehicle number 0-{MAX_INSTANCE}, as PX4 SITL's -i N: system id N+1, simulator port "
                        "4560+N, ground stations udp 14550 (from 18570+N) and 14540+N (from 14580+N), Zenoh "
                        "7447+N, keys l1quad/vN+1 (default 0)")
    s.add_argument("--vehicle", help="vehicle TOML (default: the paper's Table 1)")
    s.add_argument("--model", default="rigid-body", choices=("paper", "rigid-body"),
                   help="plant (default rigid-body: the higher-fidelity model for free flight)")
    s.add_argument("--home", metavar="LAT,LON,ALT", help="home in degrees and metres AMSL "
                   "(default 47.397742,8.545594,488: PX4 SITL's)")
    s.add_argument("--gcs", action="append", default=None, metavar="udp:[LOCAL@]HOST:PORT",
                   help="ground-station links, repeatable, replacing the default udp:18570+N@127.0.0.1:14550 and "
                        "udp:14580+N@127.0.0.1:14540+N (LOCAL@: the local port to send from; default a free one)")
    s.add_argument("--free-running", action="store_true",
                   help="real time without lockstep (the simulator does not wait for the autopilot)")
    s.add_argument("--respawn", action="store_true",
                   help="restart the autopilot when it stops (default: say how to restart it by hand)")
    s.add_argument("--sim-port", type=int, default=0, help="simulator TCP port (default 4560+N)")
    s.add_argument("--zenoh-port", type=int, default=0, help="Zenoh router port (default 7447+N)")
    s.add_argument("--signing-key", metavar="FILE",
                   help="MAVLink 2 signing on the ground-station links, key in FILE (64 hex characters or a "
                        "passphrase); unsigned, badly signed and replayed messages are refused")
    s.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a simulator or fault value, e.g. --set faults.sim_link.loss=0.05 (repeatable)")
    s.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="a vehicle parameter at start-up, e.g. --param COM_DISARM_PRFLT=-1 (repeatable; "
                        "PX4_PARAM_NAME=VALUE in the environment as PX4 SITL)")
    s.add_argument("--log-dir", metavar="DIR",
                   help="the vehicle's flight logs (a ULog per arming, served over MAVLink's log protocol): "
                        "default ./log, ./log/instance_N for --instance N")
    s.set_defaults(func=main_sitl)
