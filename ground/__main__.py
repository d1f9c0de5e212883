"""`l1quad-ground`: a terminal ground station over MAVLink (against `l1quad sitl` or anything that speaks MAVLink).

    l1quad-ground mission upload FILE      # QGroundControl .plan, our TOML waypoint file or a scenario file: its
                                           # mission and its fence (a plan without a fence clears the vehicle's)
    l1quad-ground mission download [--out FILE]   # --out: a QGroundControl .plan with the fence and rally points
    l1quad-ground mission clear
    l1quad-ground fence upload FILE        # only the fence of FILE
    l1quad-ground arm | disarm [--force] | start | land | rtl | takeoff [--alt M]
    l1quad-ground params get [NAME ...] | params set NAME VALUE
    l1quad-ground mode NAME                # hold, mission, takeoff, land, return, position, ... (PX4's modes)
    l1quad-ground goto LAT LON ALT         # fly there and hold (DO_REPOSITION); ALT above home (--amsl: AMSL)
    l1quad-ground watch [--seconds S]      # a live status line; it is also the ground station the vehicle's
                                           # data-link failsafe watches (NAV_DLL_ACT)
    l1quad-ground logs list | logs download [ID|latest] [--out FILE]   # the flight logs (ULog), as QGC's
                                           # Log Download

By default it listens on udp 127.0.0.1:14550 as QGroundControl does (the vehicle streams there); `--listen PORT`
picks another port (14540 is the API port of `l1quad sitl`: use it while `watch` or QGroundControl holds 14550),
`--connect HOST:PORT` sends to a vehicle that listens. Where several vehicles heartbeat on the port (every
`l1quad sitl --instance N` streams to 14550, as PX4 SITL's instances do), `--system N` picks one by system id.
`--signing-key FILE` signs what it sends with the key in FILE (as `l1quad sitl --signing-key FILE`).

A one-shot command (all but `watch`) is not a ground-station link: it sends no GCS HEARTBEAT, so the vehicle's
data-link-loss failsafe does not fire between commands typed one after another. Keep `watch` running in a
terminal for a link the failsafe watches, as PX4 watches QGroundControl's.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time

from l1quad import procs as _deps
_deps.require("l1quad-ground", ("pymavlink",))  # before the imports below need them: a clear error, not a traceback
from l1quad.mavlink import signing
from l1quad.mavlink.mav import FORCE_DISARM, MAV
from l1quad.mavlink.mission import FENCE, MISSION, RALLY, command_name
from ground.station import flycmds, mavlogs
from ground.plans import planfile
from ground.station.mavclient import MavClient, MavError, ParamRefused, ParamUnknown
from ground.station.watch import watch


class UsageError(ValueError):
    """A command line that cannot run; the message says what to fix."""


def parse_connect(spec: str) -> tuple[str, int]:
    """'HOST:PORT' (or 'udp:HOST:PORT', 'PORT') -> (host, port)."""
    parts = [p for p in spec.split(":") if p and p != "udp"]
    host, port = ("127.0.0.1", parts[0]) if len(parts) == 1 else (parts[0], parts[-1]) if parts else ("", "")
    if not port.isdigit() or not 0 < int(port) < 65536:
        raise UsageError(f"--connect {spec!r}: expected HOST:PORT with a port in 1..65535, e.g. 127.0.0.1:14540")
    return host, int(port)


_OPENED: list[MavClient] = []  # this command's clients, for the report of their internal errors at the end


def client(args, keepalive: bool = False) -> MavClient:
    key = signing.load_key(args.signing_key) if args.signing_key else None
    kw = dict(signing_key=key, keepalive=keepalive, target_system=args.system)
    if args.connect:
        c = MavClient(local=None, remote=parse_connect(args.connect), **kw)
    else:
        c = MavClient(local=("127.0.0.1", args.listen), **kw)
    _OPENED.append(c)
    try:
        c.wait_heartbeat(args.timeout)
        if args.system is None and not args.connect:
            _one_vehicle(c)
    except BaseException:
        c.close()
        raise
    return c


def _one_vehicle(c: MavClient) -> None:
    """Several vehicles heartbeat on our port (PX4 SITL's and `l1quad sitl`'s instances all send to 14550): which
    one is for --system to say (UsageError listing them), as a QGroundControl user picks one."""
    ids = c.vehicles()
    if len(ids) > 1:
        host, port = c.local_address
        raise UsageError(f"{len(ids)} vehicles heartbeat on udp {host}:{port}, system ids "
                         f"{', '.join(map(str, ids))}: pick one with --system N")


def _result(name, res, texts=()):
    ok = res in (MAV.MAV_RESULT_ACCEPTED, MAV.MAV_RESULT_IN_PROGRESS)
    label = MAV.enums["MAV_RESULT"][res].name if res in MAV.enums["MAV_RESULT"] else str(res)
    why = f": {'; '.join(texts)}" if texts and not ok else ""
    print(f"{name}: {label}{why}", file=sys.stdout if ok else sys.stderr)
    return 0 if ok else 1


def _command(c: MavClient, name: str, cmd: int, *params) -> int:
    res = c.command_long(cmd, *params)
    return _result(name, res, c.last_texts)  # a refusal with the vehicle's reason


def _write_plan(path: str, doc: dict) -> None:
    try:
        with open(path, "w") as fh:
            json.dump(doc, fh, indent=2)
    except OSError as exc:
        raise UsageError(f"cannot write {path}: {exc.strerror or exc}") from None


def cmd_mission(args) -> int:
    if args.action == "upload":
        mission, fence = planfile.load(args.file)  # the file is checked before any vehicle is contacted
        if args.what == "fence" and not fence:
            print(f"l1quad-ground: error: {args.file}: no geofence in the file", file=sys.stderr)
            return 1
        if not (mission or fence):
            print(f"l1quad-ground: error: {args.file}: nothing to upload", file=sys.stderr)
            return 1
    with client(args) as c:
        if args.action == "upload":
            t0 = time.monotonic()
            if args.what in ("mission", "both") and mission:
                c.upload(mission, MISSION)
                print(f"mission: {len(mission)} items uploaded")
            t0 = time.monotonic() if args.what == "both" else t0  # the fence's transfer ends the plan: its check counts
            if fence and args.what in ("fence", "both"):
                c.upload(fence, FENCE)
                print(f"fence: {len(fence)} items uploaded")
            elif args.what == "both":  # the file is the whole plan: a fence left from an earlier plan must go
                c.clear(FENCE)
                print("fence: none in the file, cleared")
            for text in c.warnings_since(t0):  # stored, but the vehicle says it cannot fly it (PX4's feasibility)
                print(f"vehicle: {text}", file=sys.stderr)
            return 0
        if args.action == "download":
            mtype = FENCE if args.what == "fence" else MISSION
            items = c.download(mtype)
            for it in items:
                print(f"{it.seq:3d} {command_name(it.command):32s} {it.params7()}")
            if args.out:  # a plan file is the whole plan: mission, fence and rally points, and the home
                mission = items if mtype == MISSION else c.download(MISSION)
                fence = items if mtype == FENCE else c.download(FENCE)
                rally = c.download(RALLY)
                try:  # QGroundControl places the plan's home from plannedHomePosition
                    h = c.request_message(MAV.MAVLINK_MSG_ID_HOME_POSITION)
                    home = (h.latitude / 1e7, h.longitude / 1e7, h.altitude / 1000.0)
                except MavError:
                    home = None
                _write_plan(args.out, planfile.to_qgc_plan(mission, fence, rally, home=home))
                print(f"written {args.out} ({len(mission)} mission items, {len(fence)} fence items, "
                      f"{len(rally)} rally points)")
            return 0
        c.clear(FENCE if args.what == "fence" else MISSION)
        print("cleared")
        return 0


def cmd_simple(args) -> int:
    C = MAV
    table = {"arm": (C.MAV_CMD_COMPONENT_ARM_DISARM, [1]), "disarm": (C.MAV_CMD_COMPONENT_ARM_DISARM, [0]),
             "start": (C.MAV_CMD_MISSION_START, [0, 0]), "land": (C.MAV_CMD_NAV_LAND, []),
             "rtl": (C.MAV_CMD_NAV_RETURN_TO_LAUNCH, [])}
    with client(args) as c:
        if args.command == "takeoff":
            home = c.request_message(C.MAVLINK_MSG_ID_HOME_POSITION)
            amsl = home.altitude / 1000.0 + args.alt
            return _command(c, "takeoff", C.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, amsl)
        cmd, params = table[args.command]
        if args.command == "disarm" and args.force:  # the spec's magic number: disarm even in the air
            params = [0, FORCE_DISARM]
        return _command(c, args.command, cmd, *params)


def _labels():
    """{name: ParamMeta} of this vehicle's parameters (units and enum labels), or {} when unavailable."""
    try:
        from autopilot.gcs.paramtable import parameter_table
    except ImportError:  # pragma: no cover - a ground-only install talking to another vehicle
        return {}
    t = parameter_table()
    return {n: t.meta(n) for n in t.names()}


def format_value(name: str, value, metas=None) -> str:
    """A parameter value as a person reads it: the shortest decimal that is the same float32 (no 0.00999999977),
    integers as integers, an enum's label and a unit where this vehicle's table has them."""
    import numpy as np

    text = str(value) if isinstance(value, int) else str(np.float32(value))
    meta = (metas or {}).get(name)
    if meta is not None:
        label = _enum_label(meta, value)
        if label:
            text += f" ({label})"
        elif meta.unit:
            text += f" {meta.unit}"
    return text


def _enum_label(meta, value) -> str:
    if not isinstance(value, int):
        return ""
    if meta.choices:
        return meta.choices[value] if 0 <= value < len(meta.choices) else ""
    doc = meta.doc.split(":", 1)[-1]  # "what: 0 none, 1 warning, 2 hold"
    for part in doc.split(","):
        words = part.strip().split(" ", 1)
        if len(words) == 2 and words[0].lstrip("-").isdigit() and int(words[0]) == value:
            return words[1].strip()
    return ""


def parse_value(name: str, text: str):
    """VALUE of `params set NAME VALUE`: an int, or a float (UsageError otherwise)."""
    try:
        return int(text)
    except ValueError:
        pass
    try:
        v = float(text)
    except ValueError:
        raise UsageError(f"params set {name} {text!r}: the value must be a number") from None
    if not math.isfinite(v):
        raise UsageError(f"params set {name} {text!r}: the value must be a finite number")
    return v


def _no_such(name: str, metas) -> str:
    """The vehicle has no parameter `name`: the sentence, with the close names of this vehicle's table."""
    import difflib
    close = difflib.get_close_matches(name.upper(), list(metas), n=3)
    hint = f"; did you mean {', '.join(close)}?" if close else " (`params get` lists them all)"
    return f"the vehicle has no parameter {name}{hint}"


def cmd_params(args) -> int:
    value = parse_value(args.name, args.value) if args.action == "set" else None
    metas = _labels()
    with client(args) as c:
        try:
            if args.action == "get":
                if args.names:  # each name answered: the values found, one line for each name the vehicle lacks
                    missing = 0
                    for n in args.names:
                        try:
                            print(f"{n} = {format_value(n, c.param_get(n), metas)}", flush=True)
                        except ParamUnknown as exc:
                            print(f"l1quad-ground: error: {_no_such(exc.name, metas)}", file=sys.stderr, flush=True)
                            missing += 1
                    return 1 if missing else 0
                else:
                    for n, v in sorted(c.params_list().items()):
                        print(f"{n:16s} = {format_value(n, v, metas)}")
                return 0
            print(f"{args.name} = {format_value(args.name, c.param_set(args.name, value), metas)}")
        except ParamUnknown as exc:
            print(f"l1quad-ground: error: {_no_such(exc.name, metas)}", file=sys.stderr)
            return 1
        except ParamRefused as exc:
            stays = f"; {exc.name} stays {format_value(exc.name, exc.value, metas)}" if exc.value is not None else ""
            print(f"l1quad-ground: refused: {exc.reason or exc}{stays}", file=sys.stderr)
            return 1
        return 0


def cmd_logs(args) -> int:
    problem = mavlogs.bad_args(args)  # before any vehicle is contacted
    if problem:
        raise UsageError(problem)
    with client(args) as c:
        return mavlogs.run(c, args)


def cmd_watch(args) -> int:
    with client(args, keepalive=True) as c:
        host, port = c.vehicle_address
        print(f"l1quad-ground: watching system {c.target_system} (udp {host}:{port})", file=sys.stderr)
        return watch(c, args.seconds, sys.stdout)


def build_parser():
    p = argparse.ArgumentParser(prog="l1quad-ground", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--listen", type=int, default=14550,
                   help="UDP port to listen on for the vehicle's stream (default 14550, as QGC; 14540 is the API "
                        "port of `l1quad sitl`, 14550+N that of its --instance N)")
    p.add_argument("--connect", metavar="HOST:PORT",
                   help="send to a vehicle that listens at HOST:PORT instead of listening for one")
    p.add_argument("--system", type=int, metavar="N",
                   help="the vehicle with MAVLink system id N, where several heartbeat on the port (`l1quad sitl "
                        "--instance N-1`; default: the only one)")
    p.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for the vehicle's heartbeat (default 5)")
    p.add_argument("--signing-key", metavar="FILE",
                   help="sign with the MAVLink 2 key in FILE (64 hex characters or a passphrase)")
    sub = p.add_subparsers(dest="command", required=True)
    m = sub.add_parser("mission", help="upload, download or clear the mission")
    m.add_argument("action", choices=("upload", "download", "clear"),
                   help="upload FILE (its mission and fence), download (print the items), clear")
    m.add_argument("file", nargs="?", help="upload: a QGroundControl .plan (or .mission, QGC WPL .waypoints), a "
                   "TOML plan or a scenario file")
    m.add_argument("--out", metavar="FILE", help="download: also write the plan (mission, fence, rally points, home) "
                        "to FILE as a QGroundControl .plan")
    m.set_defaults(func=cmd_mission, what="both")
    f = sub.add_parser("fence", help="upload, download or clear the geofence")
    f.add_argument("action", choices=("upload", "download", "clear"),
                   help="upload the fence of FILE, download (print the items), clear")
    f.add_argument("file", nargs="?", help="upload: a QGroundControl .plan or a TOML plan")
    f.add_argument("--out", metavar="FILE", help="download: also write the fence to FILE as a QGroundControl .plan")
    f.set_defaults(func=cmd_mission, what="fence")
    simple = {"arm": "arm the motors (refused until the vehicle has its first state)",
              "disarm": "disarm the motors (refused in flight; --force disarms in the air too)",
              "start": "fly the uploaded mission from its first item (MAV_CMD_MISSION_START, PX4's Mission mode)",
              "land": "land where the vehicle is", "rtl": "return to home and land (climbing to RTL_RETURN_ALT first)"}
    for name, text in simple.items():
        sub.add_parser(name, help=text).set_defaults(func=cmd_simple, force=False)
    sub.choices["disarm"].add_argument(
        "--force", action="store_true",
        help=f"disarm in flight too (param2 = {FORCE_DISARM}, as PX4): the rotors stop and the vehicle falls")
    t = sub.add_parser("takeoff", help="take off over home and hold")
    t.add_argument("--alt", type=float, default=2.5, metavar="M", help="metres above home (default 2.5)")
    t.set_defaults(func=cmd_simple)
    flycmds.add_parsers(sub, client=client, result=_result, usage_error=UsageError)
    pr = sub.add_parser("params", help="get or set parameters")
    pr.add_argument("action", choices=("get", "set"), help="get [NAME ...] (all without a name) or set NAME VALUE")
    pr.add_argument("names", nargs="*", metavar="NAME|VALUE", help="parameter names; for set: NAME VALUE")
    pr.set_defaults(func=cmd_params)
    w = sub.add_parser("watch", help="a live status line (armed, mode, item, position, speed, heading, pictures); "
                       "the ground station the data-link failsafe watches")
    w.add_argument("--seconds", type=float, default=0.0, help="stop after S seconds (default: until Ctrl-C)")
    w.set_defaults(func=cmd_watch)
    mavlogs.add_parser(sub).set_defaults(func=cmd_logs)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if not 0 <= args.listen < 65536:
        print(f"l1quad-ground: error: --listen {args.listen}: a UDP port is in 1..65535", file=sys.stderr)
        return 2
    if args.system is not None and not 1 <= args.system <= 254:
        print(f"l1quad-ground: error: --system {args.system}: a vehicle's system id is 1..254", file=sys.stderr)
        return 2
    if getattr(args, "func", None) is cmd_mission and args.action == "upload" and not args.file:
        print("l1quad-ground: error: upload needs a FILE (.plan or .toml)", file=sys.stderr)
        return 2
    if args.command == "params" and args.action == "set":
        if len(args.names) != 2:
            print("l1quad-ground: error: params set NAME VALUE", file=sys.stderr)
            return 2
        args.name, args.value = args.names
    try:
        return args.func(args)
    except UsageError as exc:
        print(f"l1quad-ground: error: {exc}", file=sys.stderr)
        return 2
    except (MavError, planfile.PlanError, signing.SigningKeyError) as exc:
        print(f"l1quad-ground: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(file=sys.stderr)
        return 130
    finally:
        _report_internal_errors()


def _report_internal_errors() -> None:
    """A line on stderr for each client whose own handling of a decoded frame raised (a bug of ours, counted by
    `MavClient.internal_errors`, never bad input): the command's result stands, the bug is not hidden."""
    while _OPENED:
        c = _OPENED.pop()
        if c.internal_errors:
            print(f"l1quad-ground: {c.internal_errors} internal error(s) handling the vehicle's messages, a bug "
                  f"(please report it); the last: {c.ep.last_internal_error}", file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
