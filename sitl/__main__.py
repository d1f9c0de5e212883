"""`l1quad-sim`: the simulated vehicle process (PX4 simulator API on TCP/UDP, Zenoh ground truth)."""
from __future__ import annotations

import gc

gc.disable()  # for the start-up (imports, numba cache loads): l1quad.procs.startup_done

import argparse
import sys
import time
from pathlib import Path

from l1quad import procs as _deps
# before the imports below need them: a clear error, not a traceback
_deps.require("l1quad-sim", ("numpy", "numba", "pymavlink", "zenoh"))
_deps.numba_without_blas_probe()  # before any kernel loads
from l1quad import procs, sched, telemetry
from l1quad.config import ConfigError, build
from l1quad.faults import FaultsConfig
from l1quad.mavlink.tlog import TlogWriter, vehicle_clock
from sitl import messages
from sitl.link import LinkError, SimLink, run
from sitl.config import SimConfig
from sitl.sim import Simulation
from sitl.plant.vehicle import load_vehicle


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="l1quad-sim", description=__doc__)
    p.add_argument("--config", help="resolved scenario (.json) or TOML with [sim] and [vehicle] tables")
    p.add_argument("--vehicle", help="vehicle TOML (default: the paper's Table 1)")
    p.add_argument("--model", choices=("paper", "rigid-body"), help="plant model (default from config: paper)")
    p.add_argument("--duration", type=float, help="seconds of simulated time; 0 runs until stopped")
    p.add_argument("--seed", type=int, help="seed of the wind and every other random source")
    p.add_argument("--transport", choices=("tcp", "udp", "unix"), default="tcp",
                   help="the autopilot link: tcp (PX4's, the default), udp, or a unix stream socket at --socket")
    p.add_argument("--port", type=int, default=4560, help="port to listen on for the autopilot (default 4560)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument("--socket", metavar="PATH", help="with --transport unix: the socket's path")
    p.add_argument("--speed", type=float, default=0.0,
                   help="real time at this factor (1 = wall clock); default 0 = lockstep, as fast as possible")
    p.add_argument("--lockstep", action="store_true",
                   help="with --speed: lockstep paced to the wall clock times the speed (PX4 SITL's behaviour)")
    p.add_argument("--connect-timeout", type=float, default=30.0, help="seconds to wait for the autopilot")
    p.add_argument("--watchdog", type=float, default=2.0,
                   help="seconds without controls (lockstep: without the answer to a step) before the watchdog fires")
    p.add_argument("--watchdog-action", choices=("stop", "hold", "fall"), default="stop",
                   help="when the autopilot does not answer: stop with an error, hold the last command, cut rotors")
    p.add_argument("--reconnect", action="store_true",
                   help="tcp: when the autopilot disconnects, fire the watchdog and wait for a new one (l1quad sitl)")
    p.add_argument("--progress", action="store_true", help="print progress to stderr")
    p.add_argument("--tlog", help="write every MAVLink frame of the autopilot link to this .tlog file")
    p.add_argument("--serve", action="store_true",
                   help="after a run keep the autopilot link and wait for the ground's next run over Zenoh "
                        "(l1quad/<vehicle>/sim/reset, docs/sitl-protocol.md); exit when none comes in --serve-idle S")
    p.add_argument("--serve-idle", type=float, default=60.0, metavar="S",
                   help="with --serve: seconds to wait for the next run before exiting (default 60)")
    procs.add_zenoh_args(p)
    sched.add_args(p)
    args = p.parse_args(argv)
    if (args.transport == "unix") != bool(args.socket):
        p.error("--transport unix takes --socket PATH (and --socket only goes with it)")
    return args


def main(argv=None) -> int:
    """The process's entry point: its exit status (0 done, 2 bad input, 3 diverged, 4 link failure, 130
    interrupted); a SIGINT or SIGTERM ends it cleanly, without a traceback."""
    return procs.entry(_main, parse_args(argv))


def _configs(args, data: dict | None = None, source: str | None = None):
    """(SimConfig, vehicle, FaultsConfig) of --config (or of `data`, a reset request's, from `source`) and the
    options; ConfigError names what is wrong."""
    if data is None:
        data = procs.load_config_file(args.config) if args.config else {}
    source = source or args.config or "<defaults>"
    sim_map = dict(data.get("sim", {}))
    for key, val in (("model", args.model), ("duration_s", args.duration), ("seed", args.seed)):
        if val is not None:
            sim_map[key] = val
    cfg = build(SimConfig, sim_map, source, prefix="sim.")
    vehicle = load_vehicle(args.vehicle, data.get("vehicle"))
    faults = build(FaultsConfig, data.get("faults", {}), source, prefix="faults.")
    return cfg, vehicle, faults


def _listen(args, vp, sim, faults) -> SimLink:
    """The autopilot's link, listening (StartupError when the port is taken), with its tlog."""
    try:
        link = SimLink(args.transport, args.host, args.port, args.socket)
    except OSError as exc:
        where, other = (args.socket, "--socket") if args.socket else (f"{args.host}:{args.port}", "--port")
        raise procs.StartupError(f"cannot listen on {args.transport} {where}: {exc}; "
                                 f"is another simulator running? choose {other}") from None
    if args.tlog:  # stamped with the vehicle clock, as PX4 logs: a lockstep run replays at its own pace
        link.tlog = TlogWriter(args.tlog, clock=vehicle_clock(lambda: sim.time_usec))
    if faults.sim_active:
        vp.say(f"faults: {faults.describe(('sim_link', 'sensors'))}")
    pacing = "lockstep" if args.speed <= 0 else (f"lockstep paced at x{args.speed:g}" if args.lockstep
                                                  else f"real time x{args.speed:g}")
    vp.say(f"listening on {link.address} ({sim.cfg.model} plant, {pacing})")
    return link


def _fly(args, vp, sim, link, faults, accept: bool = True) -> int:
    """Wait for the autopilot (`accept`; a run after a reset has it), run the loop to its end and report it: the
    exit status."""
    cfg = sim.cfg
    if accept:
        link.accept(args.connect_timeout)
    vp.event(telemetry.SimStarted(model=cfg.model, steps=cfg.steps, ts_s=cfg.ts_s, seed=cfg.seed))
    progress = None
    if args.progress:
        progress = lambda k, n: print(f"sim: {k}/{n} steps", file=sys.stderr, flush=True)  # noqa: E731
    summary = run(sim, link, vp.pub, lockstep=args.speed <= 0 or args.lockstep, speed=args.speed or 1.0,
                  paced=args.speed > 0 and args.lockstep,
                  watchdog_s=args.watchdog, watchdog_action=args.watchdog_action, progress=progress,
                  reconnect=args.reconnect, faults=faults if faults.sim_active else None)
    if vp.pub is not None:
        vp.event(telemetry.event_from_dict(telemetry.SimDone, dict(summary, time_usec=sim.time_usec,
                                                                   samples=vp.pub.sent)))
    vp.say(f"{summary['status']}: {summary['steps']} steps, {summary['sim_time_s']:.2f} s simulated "
           f"in {summary['wall_time_s']:.2f} s")
    if "sim_link" in summary:
        vp.say(f"sim link: {summary['sim_link']}")
    return 0 if summary["status"] == "done" else 3


def _warm_up(sim) -> None:
    """The plant's and the bundle's kernels loaded from numba's cache (or compiled) before the link opens."""
    sim.warm_up()
    messages.warm_up(sim)


def _next_request(requests, idle_s: float):
    """The ground's next request (`l1quad.procs.RunRequests`), or None when none came within idle_s."""
    deadline = time.monotonic() + idle_s
    while time.monotonic() < deadline:
        req = requests.poll()
        if req is not None:
            return req
        time.sleep(0.002)  # between runs only: the ground waits on this answer
    return None


def _reset(args, vp, link, req, run: dict) -> bool:
    """A new run of `req` (an l1quad.procs.RunRequest) as at start: the Simulation from the request's config and
    seed, the link's framing and tlog renewed, the sample count back to 0; True when it is ready (answered ok),
    False when the request was refused (answered with its error, nothing changed)."""
    run_sim = []  # the new run's Simulation, for the tlog's clock
    try:
        cfg, vehicle, faults = _configs(args, req.config, "reset request")
        tlog = None
        if args.tlog:  # the run's own tlog, beside its other logs
            tlog = TlogWriter(str(Path(req.run_dir) / Path(args.tlog).name),
                              clock=vehicle_clock(lambda: run_sim[0].time_usec))
    except (ConfigError, TypeError, ValueError, AttributeError) as exc:  # network input: refused, never raised
        req.error(f"reset request: {exc}" if not isinstance(exc, ConfigError) else str(exc))
        return False
    except OSError as exc:
        req.error(f"reset request: run_dir {req.run_dir}: cannot write the tlog there ({exc.strerror or exc})")
        return False
    sim = Simulation(cfg, vehicle)
    _warm_up(sim)
    run_sim.append(sim)
    link.new_run(tlog)
    spin = vp.new_run_wait()
    if args.speed <= 0:  # lockstep: spin for the answers, as at start
        link.spin = spin
    if vp.pub is not None:
        vp.pub.sent = 0
    run.update(sim=sim, faults=faults)
    vp.say(f"new run: seed {cfg.seed}, {cfg.steps} steps, logs in {req.run_dir}")
    req.ok(seed=cfg.seed)
    return True


def _serve(args, vp, link, run: dict, status: int) -> int:
    """--serve: run after run over the same autopilot link, each reset by the ground (docs/sitl-protocol.md, "Run
    after run"); a bad request is answered with its error and the process keeps serving. The exit status: the
    last run's, once no request came within --serve-idle."""
    requests = procs.RunRequests(vp.session, args.vehicle_id, "sim")
    while True:
        req = _next_request(requests, args.serve_idle)
        if req is None:
            vp.say(f"no new run within {args.serve_idle:g} s: exiting")
            return status
        if req.end:  # nothing flies between two of our runs
            req.ok()
        elif _reset(args, vp, link, req, run):
            status = _fly(args, vp, run["sim"], link, run["faults"], accept=False)


def _main(args) -> int:
    vp = procs.VehicleProcess("l1quad-sim", args)
    try:
        cfg, vehicle, faults = _configs(args)
        if args.serve and args.no_zenoh:
            raise ConfigError("--serve takes its runs over Zenoh: leave out --no-zenoh")
    except ConfigError as exc:
        return vp.fail(str(exc))
    sim = Simulation(cfg, vehicle)
    _warm_up(sim)
    run = {"sim": sim, "faults": faults}
    link = None
    try:
        link = _listen(args, vp, sim, faults)
        vp.open_telemetry("sim", "truth", f" on {args.zenoh_connect or args.zenoh_listen}")
        vp.started()
        if args.speed <= 0:  # lockstep on a CPU of its own: spin for the answers (not at a real-time priority)
            link.spin = vp.spin_wait()
        status = _fly(args, vp, sim, link, faults)
        return _serve(args, vp, link, run, status) if args.serve else status
    except procs.StartupError as exc:
        return vp.fail(str(exc), exc.code)
    except LinkError as exc:
        if vp.pub is not None:
            vp.event(telemetry.SimError(message=str(exc), time_usec=run["sim"].time_usec, samples=vp.pub.sent))
        return vp.fail(str(exc), procs.LINK_FAILED)
    except KeyboardInterrupt:
        if vp.pub is not None:
            vp.event(telemetry.SimInterrupted(time_usec=run["sim"].time_usec, samples=vp.pub.sent))
        return 130
    finally:
        procs.stopping()
        if link is not None:
            link.close()
        vp.close()


if __name__ == "__main__":
    sys.exit(main())
