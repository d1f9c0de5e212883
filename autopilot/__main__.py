"""`l1quad-autopilot`: the autopilot process (STC, NFTSTC, L1-STC, L1-NFTSTC at 100 Hz)."""
from __future__ import annotations

import argparse
import dataclasses
import sys

from l1quad import procs, telemetry
from l1quad.config import ConfigError, build
from .core import FlightCore
from .link import ControlLoop, SimClient, SimLinkError
from .params import CONTROLLERS, ControllerParams


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="l1quad-autopilot", description=__doc__)
    p.add_argument("--sim", default="tcp:127.0.0.1:4560", help="simulator address (default tcp:127.0.0.1:4560)")
    p.add_argument("--controller", choices=CONTROLLERS, help="control law (default l1-nftstc)")
    p.add_argument("--config", help="resolved scenario (.json) or TOML with an [autopilot] table")
    p.add_argument("--arm", action="store_true", help="armed from the first step, flying the built-in circle")
    p.add_argument("--connect-timeout", type=float, default=30.0)
    procs.add_zenoh_args(p)
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    procs.install_signal_handlers()
    try:
        data = procs.load_config_file(args.config) if args.config else {}
        params = build(ControllerParams, dict(data.get("autopilot", {})), args.config or "<defaults>",
                       prefix="autopilot.")
        if args.controller:
            params = dataclasses.replace(params, controller=args.controller)
    except ConfigError as exc:
        return procs.fail("l1quad-autopilot", str(exc))
    core = FlightCore(params)
    core.armed = args.arm
    session = sim = None
    pub = None
    try:
        if not args.no_zenoh:
            import zenoh
            session = zenoh.open(telemetry.session_config(args.zenoh_listen, args.zenoh_connect))
            pub = telemetry.Publisher(session, args.vehicle_id, "autopilot", "control")
            if args.zenoh_wait > 0 and not pub.wait_for_subscriber(args.zenoh_wait):
                return procs.fail("l1quad-autopilot", f"no telemetry subscriber within {args.zenoh_wait:g} s")
        sim = SimClient(args.sim, args.connect_timeout)
        if pub is not None:
            pub.event("started", controller=params.controller)
        loop = ControlLoop(core, sim, pub)
        reason = loop.run()
        if pub is not None:
            pub.event("done", reason=reason, steps=loop.control_steps, samples=pub.sent,
                      saturated_steps=core.saturated_steps, bad_state=loop.bad_state,
                      bad_packets=sim.endpoint.bad_packets)
        print(f"l1quad-autopilot: {reason} after {loop.control_steps} control steps", file=sys.stderr, flush=True)
        return 0
    except SimLinkError as exc:
        return procs.fail("l1quad-autopilot", str(exc), 4)
    except KeyboardInterrupt:
        return 130
    finally:
        if sim is not None:
            sim.close()
        if session is not None:
            session.close()


if __name__ == "__main__":
    sys.exit(main())
