"""`l1quad-ground mode NAME` and `l1quad-ground goto LAT LON ALT`: the flight modes and QGroundControl's "go to
location" from a terminal.

* `mode NAME`: MAV_CMD_DO_SET_MODE with PX4's custom mode (param1 MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2 the
  main mode, param3 the sub mode), by the names QGroundControl shows (`MODE_NAMES`: hold, mission, takeoff, land,
  return or rtl, position, ...). The vehicle answers whether it flies that mode: `l1quad sitl` flies hold,
  mission, takeoff, land, return and offboard (its demo circle), and, as PX4 without manual control, refuses the
  manual ones (position, altitude, ...) with the reason.
* `goto LAT LON ALT`: MAV_CMD_DO_REPOSITION as COMMAND_INT, as QGroundControl sends it: x, y the latitude and
  longitude in degE7, z the AMSL altitude in MAV_FRAME_GLOBAL (ALT is metres above home, converted with the
  vehicle's HOME_POSITION, or AMSL with `--amsl`), param1 the ground speed (-1: the vehicle's default), param2
  MAV_DO_REPOSITION_FLAGS_CHANGE_MODE (switch to Hold and fly there), param4 the yaw (NaN: the vehicle's heading
  mode). The vehicle flies there and holds, in Hold.

Names and numbers are checked before any vehicle is contacted (one line, exit 2).
"""
from __future__ import annotations

import functools
import math
import time

from l1quad.mavlink.mav import MAV
from l1quad.mavlink.mission import command_name
from ground.station.maverrors import MavTimeout
from ground.station.mavclient import REASON_WAIT_S
from ground.station.watch import PX4_MODES

# QGroundControl's names (lower case, "-" for spaces) -> (main, sub) PX4 custom mode, and the usual other names
MODE_NAMES = {name.lower().replace(" ", "-"): mode for mode, name in PX4_MODES.items()}
MODE_NAMES.update({"rtl": MODE_NAMES["return"], "loiter": MODE_NAMES["hold"], "demo": MODE_NAMES["offboard"]})


def mode_message(target_system: int, target_component: int, name: str):
    """The COMMAND_LONG (DO_SET_MODE, PX4 custom mode) of mode `name` (a key of MODE_NAMES)."""
    main, sub = MODE_NAMES[name]
    return MAV.MAVLink_command_long_message(target_system, target_component, MAV.MAV_CMD_DO_SET_MODE, 0,
                                            MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub, 0, 0, 0, 0)


def goto_message(target_system: int, target_component: int, lat: float, lon: float, alt_amsl: float,
                 speed_mps: float = -1.0, yaw_deg: float = math.nan):
    """The COMMAND_INT (DO_REPOSITION in MAV_FRAME_GLOBAL) QGroundControl's "go to location" sends."""
    return MAV.MAVLink_command_int_message(target_system, target_component, MAV.MAV_FRAME_GLOBAL,
                                           MAV.MAV_CMD_DO_REPOSITION, 0, 0, float(speed_mps),
                                           float(MAV.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE), 0.0, float(yaw_deg),
                                           int(round(lat * 1e7)), int(round(lon * 1e7)), float(alt_amsl))


def send_command(c, msg, timeout: float = 3.0, retries: int = 3) -> int:
    """Send a COMMAND_LONG or COMMAND_INT `msg` with `MavClient` `c` and return the MAV_RESULT of its COMMAND_ACK
    (resent up to `retries` times; MavTimeout without one). The vehicle's STATUSTEXTs since (a refusal's reason)
    are in `c.last_texts` afterwards."""
    t0 = time.monotonic()
    per = timeout / max(retries, 1)
    try:
        for _ in range(max(retries, 1)):
            c.send(msg)
            ack = c.recv_match("COMMAND_ACK", per, lambda m: m.command == msg.command
                               and getattr(m, "target_system", 0) in (0, c.system_id))
            if ack is not None:
                if ack.result not in (MAV.MAV_RESULT_ACCEPTED, MAV.MAV_RESULT_IN_PROGRESS):
                    c.texts_since(t0, REASON_WAIT_S)  # the reason of a refusal follows its ACK (whole: in chunks)
                return ack.result
        raise MavTimeout(f"no COMMAND_ACK for {command_name(msg.command)} within {timeout:g} s")
    finally:
        c.last_texts = c.texts_since(t0)


def _number(text: str, what: str, usage_error) -> float:
    try:
        v = float(text)
    except ValueError:
        raise usage_error(f"goto: {what} {text!r} must be a number") from None
    if not math.isfinite(v):
        raise usage_error(f"goto: {what} {text!r} must be a finite number")
    return v


def cmd_mode(args, client, result, usage_error) -> int:
    name = args.name.lower()
    if name not in MODE_NAMES:
        raise usage_error(f"mode {args.name}: no such PX4 mode; give one of {', '.join(sorted(MODE_NAMES))}")
    with client(args) as c:
        res = send_command(c, mode_message(c.target_system, c.target_component, name))
        return result(f"mode {name}", res, c.last_texts)


def cmd_goto(args, client, result, usage_error) -> int:
    lat = _number(args.lat, "LAT", usage_error)
    lon = _number(args.lon, "LON", usage_error)
    alt = _number(args.alt, "ALT", usage_error)
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise usage_error(f"goto: latitude {lat:g}, longitude {lon:g}: out of range (-90..90, -180..180 degrees)")
    if args.speed is not None and not 0 < args.speed <= 20:
        raise usage_error(f"goto --speed {args.speed:g}: must be in (0, 20] m/s (leave it out for the default)")
    with client(args) as c:
        if not args.amsl:  # above home, as QGroundControl shows altitudes
            home = c.request_message(MAV.MAVLINK_MSG_ID_HOME_POSITION)
            alt += home.altitude / 1000.0
        msg = goto_message(c.target_system, c.target_component, lat, lon, alt,
                           args.speed if args.speed is not None else -1.0,
                           args.yaw if args.yaw is not None else math.nan)
        return result("goto", send_command(c, msg), c.last_texts)


def add_parsers(sub, client, result, usage_error) -> None:
    """The `mode` and `goto` subcommands on `sub`; `client(args)` opens the vehicle's link, `result(name, res,
    texts)` prints an answer and gives the exit status, `usage_error` is the exception of a command-line mistake."""
    bound = functools.partial
    m = sub.add_parser("mode", help="switch the flight mode (PX4's: hold, mission, takeoff, land, return, ...)")
    m.add_argument("name", metavar="NAME", help=f"one of {', '.join(sorted(MODE_NAMES))}")
    m.set_defaults(func=bound(cmd_mode, client=client, result=result, usage_error=usage_error))
    g = sub.add_parser("goto", help="fly to a point and hold there (DO_REPOSITION, QGroundControl's go to location)")
    g.add_argument("lat", metavar="LAT", help="latitude, degrees")
    g.add_argument("lon", metavar="LON", help="longitude, degrees")
    g.add_argument("alt", metavar="ALT", help="altitude, metres above home (AMSL with --amsl)")
    g.add_argument("--amsl", action="store_true", help="ALT is above mean sea level, not above home")
    g.add_argument("--speed", type=float, metavar="M/S", help="ground speed (default: the vehicle's cruise speed)")
    g.add_argument("--yaw", type=float, metavar="DEG",
                   help="heading to turn to, degrees from north (default: the vehicle's heading mode)")
    g.set_defaults(func=bound(cmd_goto, client=client, result=result, usage_error=usage_error))
