"""`l1quad-ground`: a terminal ground station over MAVLink (against `l1quad sitl` or anything that speaks MAVLink).

    l1quad-ground mission upload FILE      # QGroundControl .plan or our TOML file: its mission and its fence
                                           # (a plan without a fence clears the vehicle's)
    l1quad-ground mission download [--out FILE]
    l1quad-ground mission clear
    l1quad-ground fence upload FILE        # only the fence of FILE
    l1quad-ground arm | disarm | start | land | rtl | takeoff [--alt M]
    l1quad-ground params get [NAME ...] | params set NAME VALUE
    l1quad-ground watch [--seconds S]      # a live telemetry line

By default it listens on udp 127.0.0.1:14550 as QGroundControl does (the vehicle streams there); `--listen PORT`
picks another port (14540 is the API port of `l1quad sitl`), `--connect HOST:PORT` sends to a vehicle that listens.
`--signing-key FILE` signs what it sends with the key in FILE (as `l1quad sitl --signing-key FILE`).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time

from l1quad import procs as _deps
_deps.require("l1quad-ground", ("pymavlink",))  # before the imports below need them: a clear error, not a traceback
from l1quad import signing
from l1quad.mav import MAV
from l1quad.mission import FENCE, MISSION, command_name
from . import planfile
from .mavclient import MavClient, MavError, ParamRefused


def client(args) -> MavClient:
    key = signing.load_key(args.signing_key) if args.signing_key else None
    if args.connect:
        host, port = args.connect.rsplit(":", 1)
        c = MavClient(local=None, remote=(host, int(port)), signing_key=key)
    else:
        c = MavClient(local=("127.0.0.1", args.listen), signing_key=key)
    c.wait_heartbeat(args.timeout)
    return c


def _result(name, res):
    ok = res == MAV.MAV_RESULT_ACCEPTED
    label = MAV.enums["MAV_RESULT"][res].name if res in MAV.enums["MAV_RESULT"] else str(res)
    print(f"{name}: {label}")
    return 0 if ok else 1


def cmd_mission(args) -> int:
    with client(args) as c:
        if args.action == "upload":
            mission, fence = planfile.load(args.file)
            if args.what in ("mission", "both") and mission:
                c.upload(mission, MISSION)
                print(f"mission: {len(mission)} items uploaded")
            if not (mission or fence):
                print(f"{args.file}: nothing to upload", file=sys.stderr)
                return 1
            if args.what == "fence" and not fence:
                print(f"{args.file}: no geofence in the file", file=sys.stderr)
                return 1
            if fence and args.what in ("fence", "both"):
                c.upload(fence, FENCE)
                print(f"fence: {len(fence)} items uploaded")
            elif args.what == "both":  # the file is the whole plan: a fence left from an earlier plan must go
                c.clear(FENCE)
                print("fence: none in the file, cleared")
            return 0
        if args.action == "download":
            mtype = FENCE if args.what == "fence" else MISSION
            items = c.download(mtype)
            for it in items:
                print(f"{it.seq:3d} {command_name(it.command):32s} {it.params7()}")
            if args.out:
                try:  # QGroundControl places the plan's home from plannedHomePosition
                    h = c.request_message(MAV.MAVLINK_MSG_ID_HOME_POSITION)
                    home = (h.latitude / 1e7, h.longitude / 1e7, h.altitude / 1000.0)
                except MavError:
                    home = None
                doc = planfile.to_qgc_plan(items if mtype == MISSION else [], items if mtype == FENCE else [],
                                           home=home)
                with open(args.out, "w") as fh:
                    json.dump(doc, fh, indent=2)
                print(f"written {args.out}")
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
            amsl = home.altitude / 1000.0 + args.alt if home is not None else math.nan
            return _result("takeoff", c.command_long(C.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan,
                                                     math.nan, amsl))
        cmd, params = table[args.command]
        return _result(args.command, c.command_long(cmd, *params))


def cmd_params(args) -> int:
    with client(args) as c:
        if args.action == "get":
            if args.names:
                for n in args.names:
                    print(f"{n} = {c.param_get(n)}")
            else:
                for n, v in sorted(c.params_list().items()):
                    print(f"{n:16s} = {v}")
            return 0
        value = float(args.value) if any(ch in args.value for ch in ".eE") else int(args.value)
        try:
            print(f"{args.name} = {c.param_set(args.name, value)}")
        except ParamRefused as exc:
            print(f"refused: {exc.reason or exc}; {args.name} stays {exc.value}", file=sys.stderr)
            return 1
        return 0


def cmd_watch(args) -> int:
    with client(args) as c:
        end = time.monotonic() + args.seconds if args.seconds else math.inf
        state = {}
        while time.monotonic() < end:
            m = c.recv_match(("HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE", "MISSION_CURRENT", "STATUSTEXT"), 0.5)
            if m is None:
                continue
            t = m.get_type()
            if t == "STATUSTEXT":
                print(f"\n[{m.text}]")
                continue
            state[t] = m
            hb, lp, at, mc = (state.get(k) for k in ("HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE",
                                                    "MISSION_CURRENT"))
            line = []
            if hb is not None:
                line.append("ARMED" if hb.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED else "disarmed")
                line.append(f"mode {(hb.custom_mode >> 16) & 0xFF}.{hb.custom_mode >> 24}")
            if lp is not None:
                line.append(f"NED {lp.x:7.2f} {lp.y:7.2f} {lp.z:7.2f} m  v {math.hypot(lp.vx, lp.vy):4.1f} m/s")
            if at is not None:
                line.append(f"rpy {math.degrees(at.roll):5.1f} {math.degrees(at.pitch):5.1f} "
                            f"{math.degrees(at.yaw):6.1f} deg")
            if mc is not None:
                line.append(f"item {mc.seq}/{mc.total}")
            print("\r" + " | ".join(line), end="", flush=True)
        print()
    return 0


def build_parser():
    p = argparse.ArgumentParser(prog="l1quad-ground", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--listen", type=int, default=14550,
                   help="UDP port to listen on for the vehicle's stream (default 14550, as QGC; 14540 is the API "
                        "port of `l1quad sitl`, 14550+N that of its --instance N)")
    p.add_argument("--connect", metavar="HOST:PORT",
                   help="send to a vehicle that listens at HOST:PORT instead of listening for one")
    p.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for the vehicle's heartbeat (default 5)")
    p.add_argument("--signing-key", metavar="FILE",
                   help="sign with the MAVLink 2 key in FILE (64 hex characters or a passphrase)")
    sub = p.add_subparsers(dest="command", required=True)
    m = sub.add_parser("mission", help="upload, download or clear the mission")
    m.add_argument("action", choices=("upload", "download", "clear"),
                   help="upload FILE (its mission and fence), download (print the items), clear")
    m.add_argument("file", nargs="?", help="upload: a QGroundControl .plan or a TOML plan")
    m.add_argument("--out", metavar="FILE", help="download: also write the plan to FILE as a QGroundControl .plan")
    m.set_defaults(func=cmd_mission, what="both")
    f = sub.add_parser("fence", help="upload, download or clear the geofence")
    f.add_argument("action", choices=("upload", "download", "clear"),
                   help="upload the fence of FILE, download (print the items), clear")
    f.add_argument("file", nargs="?", help="upload: a QGroundControl .plan or a TOML plan")
    f.add_argument("--out", metavar="FILE", help="download: also write the fence to FILE as a QGroundControl .plan")
    f.set_defaults(func=cmd_mission, what="fence")
    simple = {"arm": "arm the motors (refused until the vehicle has its first state)",
              "disarm": "disarm the motors (refused in flight)",
              "start": "fly the uploaded mission from its first item (MAV_CMD_MISSION_START, PX4's Mission mode)",
              "land": "land where the vehicle is", "rtl": "return to home and land"}
    for name, text in simple.items():
        sub.add_parser(name, help=text).set_defaults(func=cmd_simple)
    t = sub.add_parser("takeoff", help="take off over home and hold")
    t.add_argument("--alt", type=float, default=2.5, metavar="M", help="metres above home (default 2.5)")
    t.set_defaults(func=cmd_simple)
    pr = sub.add_parser("params", help="get or set parameters")
    pr.add_argument("action", choices=("get", "set"), help="get [NAME ...] (all without a name) or set NAME VALUE")
    pr.add_argument("names", nargs="*", metavar="NAME|VALUE", help="parameter names; for set: NAME VALUE")
    pr.set_defaults(func=cmd_params)
    w = sub.add_parser("watch", help="a live telemetry line: armed, mode, position, attitude, mission item")
    w.add_argument("--seconds", type=float, default=0.0, help="stop after S seconds (default: until Ctrl-C)")
    w.set_defaults(func=cmd_watch)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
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
    except (MavError, planfile.PlanError, signing.SigningKeyError) as exc:
        print(f"l1quad-ground: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
