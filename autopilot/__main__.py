"""`l1quad-autopilot`: the autopilot process (STC, NFTSTC, L1-STC, L1-NFTSTC at 100 Hz), a MAVLink vehicle."""
from __future__ import annotations

import gc

gc.disable()  # for the start-up (imports, numba cache loads): l1quad.procs.startup_done

import argparse
import dataclasses
import os
import sys

from l1quad import procs as _deps
# before the imports below need them: a clear error, not a traceback
_deps.require("l1quad-autopilot", ("numpy", "numba", "pymavlink", "zenoh", "pyulog"))
_deps.numba_without_blas_probe()  # before any kernel loads
from l1quad import geo, procs, sched, telemetry
from l1quad.mavlink import signing
from l1quad.config import ConfigError, build
from l1quad.mavlink.mav import SIGNING_UNSIGNED_OK, SYSTEM_ID
from l1quad.faults import FaultsConfig, seed_of
from autopilot.flight import Autopilot
from autopilot.flightlog import FlightLogger, TruthTap, check_log_dir
from autopilot.gcs.server import GcsServer
from autopilot.gcs.link import parse_gcs
from autopilot.groundphase import AIRBORNE_START, with_params
from autopilot.gcs.paramserver import apply_startup_params, startup_params
from l1quad.transport import parse_address

from autopilot.link import ControlLoop, SimClient, SimLinkError
from autopilot.gcs.logserver import LogServer
from autopilot.laws.params import CONTROLLERS, ControllerParams


def parse_home(text: str):
    try:
        lat, lon, alt = (float(x) for x in text.split(","))
    except ValueError:
        raise ConfigError(f"--home {text!r}: expected LAT,LON,ALT in degrees and metres AMSL") from None
    if not (-90 <= lat <= 90 and -180 <= lon <= 180):
        raise ConfigError(f"--home {text!r}: latitude or longitude out of range")
    return lat, lon, alt


def _flight_log(args, log_dir, autopilot, gcs, session):
    """The flight logger into `log_dir` (--log-dir, or a reset's run folder; with the simulator's truth when there
    is a Zenoh session) and its MAVLink log server on the GCS links."""
    truth = sub = None
    if session is not None:
        truth = TruthTap()
        sub = session.declare_subscriber(telemetry.key(args.vehicle_id, "sim/truth"),
                                         lambda sample: truth.put(sample.payload.to_bytes()))
    logger = FlightLogger(log_dir, autopilot, gcs, truth, system_id=args.system_id)
    logger.subscriber = sub  # alive as long as the logger
    if gcs is not None:
        gcs.serve_logs(LogServer(log_dir, system_id=args.system_id))
    return logger


def _camera_publisher(session, vehicle: str):
    """put(event) of the camera's pictures on `l1quad/<vehicle>/camera/captured` (JSON, reliable, blocking)."""
    import json

    import zenoh
    pub = session.declare_publisher(telemetry.key(vehicle, "camera/captured"), encoding=zenoh.Encoding.APPLICATION_JSON,
                                    congestion_control=zenoh.CongestionControl.BLOCK,
                                    reliability=zenoh.Reliability.RELIABLE)
    def put(event) -> None:
        with procs.signals_held():  # (a signal raised inside Zenoh's put would be lost)
            pub.put(json.dumps(event))
    return put


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="l1quad-autopilot", description=__doc__)
    p.add_argument("--sim", default="tcp:127.0.0.1:4560",
                   help="simulator address: tcp:HOST:PORT (default tcp:127.0.0.1:4560), udp:HOST:PORT or unix:PATH")
    p.add_argument("--controller", choices=CONTROLLERS, help="control law (default l1-nftstc)")
    p.add_argument("--config", help="resolved scenario (.json) or TOML with an [autopilot] table")
    p.add_argument("--arm", action="store_true", help="armed from the first step, flying the built-in circle")
    p.add_argument("--gcs", action="append", default=[], metavar="udp:[LOCAL@]HOST:PORT",
                   help="stream to a ground station there and answer it (repeatable), e.g. udp:127.0.0.1:14550; "
                        "from local port LOCAL with udp:18570@127.0.0.1:14550 (default: a free port)")
    p.add_argument("--start-gate", action="store_true",
                   help="answer the simulator's first sensor message only once a ground station started a mode")
    p.add_argument("--home", help="home LAT,LON,ALT (default: PX4 SITL's home in Zurich)")
    p.add_argument("--signing-key", metavar="FILE",
                   help="MAVLink 2 signing on the ground-station links with the key in FILE (64 hex characters, "
                        "or a passphrase: its SHA-256, as MAVProxy's `signing setup`); unsigned, badly signed and "
                        "replayed messages are refused")
    p.add_argument("--system-id", type=int, default=SYSTEM_ID, metavar="N",
                   help="MAVLink system id towards the ground stations, 1-254 (PX4's MAV_SYS_ID; default 1)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="set a vehicle parameter at start-up (repeatable), as PX4 SITL's PX4_PARAM_NAME=VALUE "
                        "environment variables, which are read too")
    p.add_argument("--log-dir", metavar="DIR",
                   help="write a ULog flight log per arming (to the disarming, PX4's SDLOG_MODE 0) into DIR and "
                        "serve DIR's logs over MAVLink's log protocol (LOG_REQUEST_LIST, LOG_REQUEST_DATA)")
    p.add_argument("--serve", action="store_true",
                   help="fly run after run: the ground ends a run and starts the next over Zenoh "
                        "(l1quad/<vehicle>/autopilot/reset, docs/sitl-protocol.md); needs --gcs and Zenoh")
    p.add_argument("--connect-timeout", type=float, default=30.0, metavar="S",
                   help="seconds to wait for the simulator and the Zenoh router (default 30)")
    procs.add_zenoh_args(p)
    sched.add_args(p)
    return p.parse_args(argv)


def main(argv=None) -> int:
    """The process's entry point: its exit status (0 done, 2 bad input, 4 link failure, 130 interrupted); a
    SIGINT or SIGTERM ends it cleanly, without a traceback."""
    return procs.entry(_main, parse_args(argv))


@dataclasses.dataclass
class _Setup:
    """What the command line and --config ask for, checked before anything starts."""
    params: ControllerParams
    home: tuple
    remotes: list
    local_ports: list
    sign: object  # an l1quad.mavlink.signing.Signing, or None
    faults: FaultsConfig
    start_params: dict
    seed: object
    log_dir: str | None


def _setup(args, data: dict | None = None, log_dir: str | None = None) -> _Setup:
    """The checked settings of the command line and --config, or of a reset request's config and run folder
    (`data`, `log_dir`: its controller is the config's); ConfigError (or ValueError) names what is wrong."""
    reset = data is not None
    source = "reset request" if reset else args.config or "<defaults>"
    if not reset:
        data = procs.load_config_file(args.config) if args.config else {}
        log_dir = args.log_dir
    params = build(ControllerParams, dict(data.get("autopilot", {})), source, prefix="autopilot.")
    if args.controller and not reset:
        params = dataclasses.replace(params, controller=args.controller)
    home = parse_home(args.home) if args.home else tuple(data.get("sim", {}).get("home", geo.DEFAULT_HOME))
    if not 1 <= args.system_id <= 254:
        raise ConfigError(f"--system-id {args.system_id}: a vehicle's MAVLink system id is 1-254")
    links = [parse_gcs(g, 14550) for g in args.gcs]
    remotes, local_ports = [r for r, _ in links], [p for _, p in links]
    parse_address(args.sim)  # a bad --sim is a usage error now, not a traceback later
    sign = None
    if args.signing_key:
        if not remotes:
            raise ConfigError("--signing-key needs a ground-station link (--gcs)")
        sign = signing.Signing(signing.load_key(args.signing_key), allow_unsigned=SIGNING_UNSIGNED_OK)
    faults = build(FaultsConfig, data.get("faults", {}), source, prefix="faults.")
    start_params = startup_params(args.param, os.environ)  # PX4_PARAM_* too
    if start_params and not remotes:
        raise ConfigError("--param needs a ground-station link (--gcs): the parameters are the GCS table's")
    if log_dir:
        check_log_dir(log_dir)
    if args.serve and (not remotes or args.no_zenoh):
        raise ConfigError("--serve takes its runs from a ground station over Zenoh: give --gcs, leave out --no-zenoh")
    return _Setup(params, home, remotes, local_ports, sign, faults, start_params, seed_of(data), log_dir)


def _autopilot(args, setup: _Setup) -> Autopilot:
    """The compiled autopilot, on the steady fast path as a vehicle the ground stations watch
    (`autopilot.fastpath.steady`); with --arm the paper's start: the rotors at hover, the circle above, no spool-up and
    no ramp."""
    autopilot = Autopilot(setup.params, home=setup.home, steady=True, watched=True)
    autopilot.warm_up()
    if args.arm:
        commander = autopilot.commander
        commander.ground.cfg = with_params(commander.ground.cfg, AIRBORNE_START)
        commander.armed = True
        commander.demo()
    return autopilot


def _gcs_server(args, setup: _Setup, autopilot, camera_events: list, ports=None):
    """The ground-station links of --gcs (None without), from local `ports` when given (a new run keeps the
    last run's, so that the ground stations' peer stays the same)."""
    if not setup.remotes:
        return None
    return GcsServer(setup.remotes, autopilot, signing=setup.sign, faults=setup.faults.gcs_link, seed=setup.seed,
                     on_capture=lambda ev: [p(ev) for p in camera_events], system_id=args.system_id,
                     local_ports=setup.local_ports if ports is None else ports)


def _start_gcs(args, vp, setup: _Setup, gcs) -> None:
    """Set the start-up parameters in the GCS table (StartupError if one is bad) and say what the links do."""
    try:
        apply_startup_params(gcs.params, setup.start_params)
    except ConfigError as exc:
        raise procs.StartupError(str(exc)) from None
    if setup.sign is not None:  # the file's name only, never its content
        vp.say(f"MAVLink signing on the ground-station links (key from {args.signing_key})")
    if setup.faults.gcs_link.active:
        vp.say(f"faults: {setup.faults.describe(('gcs_link',))}")


def _done_event(vp, autopilot, gcs, sim, loop, reason: str, signed: bool) -> None:
    """The AutopilotDone event: the loop's counters, the links' and the camera's (counts only)."""
    if vp.pub is None:
        return
    extra = {"gcs_refused": gcs.refused()} if signed else {}
    if gcs is not None:
        extra["gcs_links"] = gcs.link_counters()
        extra["camera"] = gcs.camera_summary()
    vp.event(telemetry.event_from_dict(telemetry.AutopilotDone, dict(
        reason=reason, steps=loop.control_steps, samples=vp.pub.sent,
        saturated_steps=autopilot.vehicles[0].saturated_steps, bad_state=loop.bad_state,
        bad_packets=sim.endpoint.bad_packets, dead_reckoned_steps=loop.dead_reckoned_steps,
        failsafes=[list(f) for f in autopilot.failsafes.triggered], **extra)))


def _report_close(vp, autopilot, gcs, signed: bool) -> None:
    """Close the ground-station links; also on Ctrl-C: what the signing check refused and the flight's pictures
    (their geotags: the done event, Zenoh)."""
    if gcs is not None:
        if signed:
            r = gcs.refused()
            vp.say(f"signing refused {r['unsigned_refused']} unsigned, {r['bad_signature']} badly signed, "
                   f"{r['replayed']} replayed messages")
        gcs.close()
    if autopilot.commander.payload.camera.images:
        vp.say(f"camera: {autopilot.commander.payload.camera.images} pictures")


@dataclasses.dataclass
class _Flight:
    """The run state of the autopilot process: what a new run rebuilds as at start (`_new_flight`)."""
    autopilot: Autopilot
    gcs: object = None         # GcsServer
    flight_log: object = None  # FlightLogger
    loop: ControlLoop | None = None
    ended: bool = False        # its done event published, its flight log closed
    writing: object = None     # the last run's FlightLogger while its ULog is written (`_written`)


def _end_flight(vp, fl: _Flight, sim, reason: str, signed: bool) -> None:
    """The end of a run: its done event and its flight log (once)."""
    if fl.ended or fl.loop is None:
        return
    fl.ended = True
    _done_event(vp, fl.autopilot, fl.gcs, sim, fl.loop, reason, signed)
    vp.say(f"{reason} after {fl.loop.control_steps} control steps")
    if fl.flight_log is not None:  # written while the ground scores the run; the next run's start waits for it
        _written(fl)
        fl.flight_log.close(wait=False)
        fl.writing, fl.flight_log = fl.flight_log, None


def _written(fl: _Flight) -> None:
    """The last run's ULog on disk (its truth taken: then its subscriber goes)."""
    if fl.writing is not None:
        fl.writing.wait()
        _unsubscribe(fl.writing)
        fl.writing = None


def _unsubscribe(logger) -> None:
    """The flight logger's truth subscriber undeclared (its callback's thread ends with it), once its log is
    written."""
    if logger.subscriber is not None:
        logger.subscriber.undeclare()
        logger.subscriber = None


def _new_flight(args, vp, setup: _Setup, fl: _Flight, sim, camera_events: list) -> None:
    """A new run over the same links, built as at start: a fresh Autopilot (its commander, failsafes, loop delay
    estimator, TIMESYNC) from `setup`, a fresh GCS server on the same local ports, the simulator link's framing
    and the sample count as a fresh process's, a new flight log in the run's folder."""
    ports = [link.sock.getsockname()[1] for link in fl.gcs.links] if fl.gcs is not None else None
    _report_close(vp, fl.autopilot, fl.gcs, setup.sign is not None)
    fl.autopilot, fl.gcs, fl.flight_log = _autopilot(args, setup), None, None
    fl.gcs = _gcs_server(args, setup, fl.autopilot, camera_events, ports)
    if fl.gcs is not None:
        _start_gcs(args, vp, setup, fl.gcs)
    if vp.pub is not None:
        vp.pub.sent = 0
    sim.new_run()
    sim.spin = vp.new_run_wait()
    if not args.start_gate:  # else the start gate waits for it (`_start_gate`): it is written during the delivery
        _written(fl)
    if setup.log_dir:
        fl.flight_log = _flight_log(args, setup.log_dir, fl.autopilot, fl.gcs, vp.session)
    fl.loop, fl.ended = None, False


def _on_request(args, vp, fl: _Flight, sim, req, signed: bool):
    """The ground's request (l1quad.procs.RunRequest): `end` ends the run (answered); a reset whose content is
    good ends it too and returns its settings (answered once the new run is built); a bad one is answered with
    its error and changes nothing. None: go on with the flight as it is."""
    if req.end:
        _end_flight(vp, fl, sim, "run-ended", signed)
        req.ok()
        return None
    try:
        setup = _setup(args, req.config, req.run_dir)
    except (ConfigError, TypeError, ValueError, AttributeError) as exc:  # network input: refused, never raised
        req.error(str(exc) if isinstance(exc, ConfigError) else f"reset request: {exc}")
        return None
    _end_flight(vp, fl, sim, "run-ended", signed)
    return setup


def _start_gate(commander, fl: _Flight):
    """The start gate's condition: the ground has armed and started a mode (l1quad run). It opens once the last
    run's flight log is on disk (`_written`): a reset answers without waiting for the log's writer, which works
    while the ground scores that run, resets the simulator and delivers this run, and is done before the first step."""
    def opens() -> bool:
        if not (commander.armed and commander.mode != "hold"):
            return False
        _written(fl)
        return True
    return opens


def _fly_runs(args, vp, setup: _Setup, fl: _Flight, sim, camera_events: list) -> int:
    """The run, and with --serve the runs after it, each ended and reset by the ground over Zenoh
    (docs/sitl-protocol.md, "Run after run"); until the simulator closes the link: the exit status."""
    requests = procs.RunRequests(vp.session, args.vehicle_id, "autopilot") if args.serve else None
    signed = setup.sign is not None
    while True:
        vp.event(telemetry.AutopilotStarted(controller=setup.params.controller))
        gate = _start_gate(fl.autopilot.commander, fl) if args.start_gate else None
        fl.loop = ControlLoop(fl.autopilot, sim, vp.pub, gcs=fl.gcs, gate=gate, flight_log=fl.flight_log,
                              requests=requests)
        new = None
        while new is None:
            reason = fl.loop.run()
            if reason == "sim-closed":
                _end_flight(vp, fl, sim, reason, signed)
                return 0
            req = fl.loop.request
            new = _on_request(args, vp, fl, sim, req, signed)
        setup = new
        _new_flight(args, vp, setup, fl, sim, camera_events)
        vp.say(f"new run: {setup.params.controller}, logs in {setup.log_dir}")
        req.ok(controller=setup.params.controller)


def _main(args) -> int:
    vp = procs.VehicleProcess("l1quad-autopilot", args)
    try:
        setup = _setup(args)
    except (ConfigError, ValueError) as exc:
        return vp.fail(str(exc))
    fl = _Flight(_autopilot(args, setup))
    sim = None
    signed = setup.sign is not None
    camera_events = []  # the camera's pictures, published once the Zenoh session is open (l1quad.telemetry keys)
    try:
        fl.gcs = _gcs_server(args, setup, fl.autopilot, camera_events)
        if fl.gcs is not None:
            _start_gcs(args, vp, setup, fl.gcs)
        if vp.open_telemetry("autopilot", "control") is not None:
            camera_events.append(_camera_publisher(vp.session, args.vehicle_id))
        vp.started()
        if setup.log_dir:  # before the simulator starts publishing: the flight log subscribes to its truth
            fl.flight_log = _flight_log(args, setup.log_dir, fl.autopilot, fl.gcs, vp.session)
        sim = SimClient(args.sim, args.connect_timeout)
        sim.spin = vp.spin_wait()  # on a CPU of its own: spin for the next sensor message (l1quad.sched)
        return _fly_runs(args, vp, setup, fl, sim, camera_events)
    except procs.StartupError as exc:
        return vp.fail(str(exc), exc.code)
    except SimLinkError as exc:
        return vp.fail(str(exc), procs.LINK_FAILED)
    except OSError as exc:
        return vp.fail(f"cannot open a ground-station link: {exc}", procs.LINK_FAILED)
    except KeyboardInterrupt:
        return 130
    finally:
        procs.stopping()
        if sim is not None:
            sim.close()
        if fl.flight_log is not None:  # also on Ctrl-C: the flight so far is a log (PX4 closes it at shutdown)
            fl.flight_log.close()
            _unsubscribe(fl.flight_log)
        _written(fl)
        _report_close(vp, fl.autopilot, fl.gcs, signed)
        vp.close()


if __name__ == "__main__":
    sys.exit(main())
