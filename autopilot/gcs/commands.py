"""COMMAND_LONG / COMMAND_INT of the autopilot component: a dispatch table, one handler per MAV_CMD.

`HANDLERS[command](server, cmd)` returns `(MAV_RESULT, reason)`; `cmd` is a `Command` (the seven params in human
order, param5..7 of COMMAND_INT as x, y, z; the frame; `i0`, param1 as an int or None). The reason goes to the
sender as a STATUSTEXT when the command is not accepted (`GcsServer.handle`). A command missing from the table
is MAV_RESULT_UNSUPPORTED. Commands addressed to the camera component are `autopilot.gcs.camera`'s.
"""
from __future__ import annotations

import math
from typing import NamedTuple

from l1quad import frames, geo
from l1quad.mavlink.mav import FORCE_DISARM, MAV
from l1quad.mavlink.mission import GLOBAL_FRAMES
from autopilot.navigator import reposition
from autopilot.gcs.streams import DEFAULT_RATES_HZ, MSG_IDS, NAMES_BY_ID, build

C = MAV


class Command(NamedTuple):
    """One received command: `p` the seven params (COMMAND_INT: x, y as raw int32, z), `frame` (COMMAND_INT only,
    else None), `i0` param1 as an int (None when it is not a finite int32)."""
    command: int
    p: list
    is_int: bool
    frame: int | None
    i0: int | None
    msg: object


def as_int(v):
    """A float command parameter as an int, or None when it is NaN, infinite or beyond int32."""
    return int(v) if math.isfinite(v) and abs(v) < 2**31 else None


def parse(msg, is_int: bool) -> Command:
    """The `Command` of a COMMAND_LONG (`is_int` False) or COMMAND_INT message."""
    p = [msg.param1, msg.param2, msg.param3, msg.param4]
    p += [msg.x, msg.y, msg.z] if is_int else [msg.param5, msg.param6, msg.param7]
    return Command(msg.command, p, is_int, msg.frame if is_int else None, as_int(msg.param1), msg)


def _arm_disarm(s, c: Command):
    if c.p[0] == 1:
        return s.commander.arm(s.ready_reason())
    if c.p[0] == 0:
        return s.commander.disarm(force=as_int(c.p[1]) == FORCE_DISARM)
    return C.MAV_RESULT_DENIED, "param1 must be 0 (disarm) or 1 (arm)"


def _takeoff(s, c: Command):
    cm = s.commander
    alt = c.p[6]
    if not math.isfinite(alt):
        return cm.takeoff(None)
    if not c.is_int or c.frame in (C.MAV_FRAME_GLOBAL, C.MAV_FRAME_GLOBAL_INT):
        return cm.takeoff(alt - cm.origin[2])  # COMMAND_LONG: param7 is AMSL (as PX4)
    if c.frame in (C.MAV_FRAME_GLOBAL_RELATIVE_ALT, C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
        return cm.takeoff(alt)
    if c.frame == C.MAV_FRAME_LOCAL_NED:
        return cm.takeoff(-alt)
    return C.MAV_RESULT_DENIED, f"takeoff: frame {c.frame} not supported (use a global or LOCAL_NED)"


def _set_mode(s, c: Command):
    if not c.i0 & C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return C.MAV_RESULT_UNSUPPORTED, "only PX4 custom modes are supported"
    return s.commander.set_mode(c.p[1], c.p[2])


def _change_speed(s, c: Command):
    return s.commander.change_speed(c.p[0], c.p[1])


def _set_mission_current(s, c: Command):
    ok = s.missions.set_current(c.i0)
    return (C.MAV_RESULT_ACCEPTED, "") if ok else (C.MAV_RESULT_DENIED, "no such mission item")


def _request_message(s, c: Command):
    mid = c.i0 if c.command == C.MAV_CMD_REQUEST_MESSAGE else MSG_IDS["AUTOPILOT_VERSION"]
    name = NAMES_BY_ID.get(mid)
    msg = build(s, name) if name else None
    if msg is None:
        return (C.MAV_RESULT_UNSUPPORTED if name is None else C.MAV_RESULT_TEMPORARILY_REJECTED,
                f"message {mid} is not available")
    s.after_ack(msg)
    return C.MAV_RESULT_ACCEPTED, ""


def _set_message_interval(s, c: Command):
    name = NAMES_BY_ID.get(c.i0)
    if name is None or name not in s.rates:
        return C.MAV_RESULT_UNSUPPORTED, f"message {c.i0} cannot be streamed"
    us = c.p[1]
    if not math.isfinite(us):
        return C.MAV_RESULT_DENIED, "interval must be finite"
    s.rates[name] = DEFAULT_RATES_HZ[name] if us == 0 else 0.0 if us < 0 else min(1e6 / us, 200.0)
    s.next_due[name] = 0.0
    return C.MAV_RESULT_ACCEPTED, ""


def _position(s, c: Command):
    """Z-up point of param5..7 (COMMAND_INT: x, y degE7 in `frame`; COMMAND_LONG: degrees, altitude AMSL as PX4),
    or None when the command carries no usable position."""
    cm = s.commander
    if c.is_int:
        if c.frame not in GLOBAL_FRAMES:
            return None
        lat, lon = c.p[4] / 1e7, c.p[5] / 1e7
        alt = c.p[6] + cm.home[2] if c.frame in (C.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                                 C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT) else c.p[6]
    else:
        lat, lon, alt = c.p[4], c.p[5], c.p[6]
    if not (math.isfinite(lat) and math.isfinite(lon) and -90 <= lat <= 90 and -180 <= lon <= 180):
        return None
    if not math.isfinite(alt):
        alt = cm.home[2]
    return cm.point_of(lat, lon, alt)


def _roi_location(s, c: Command):
    point = _position(s, c)
    if point is None:
        return C.MAV_RESULT_DENIED, "the region of interest needs a latitude and longitude (param5, param6)"
    return s.commander.set_roi(point)


def _roi(s, c: Command):
    if c.i0 == C.MAV_ROI_NONE:
        return s.commander.set_roi(None)
    if c.i0 == C.MAV_ROI_LOCATION:
        return _roi_location(s, c)
    return C.MAV_RESULT_UNSUPPORTED, f"ROI mode {c.p[0]:g} is not supported (0 none, 3 location)"


def _set_home(s, c: Command):
    cm = s.commander
    if c.p[0] == 1:
        return cm.set_home(*cm.here())
    point = _position(s, c)
    if point is None or not math.isfinite(c.p[6]):
        return C.MAV_RESULT_DENIED, "DO_SET_HOME needs param1 = 1 (here) or a latitude, longitude and altitude"
    n, e, d = frames.zup_to_ned(point)
    return cm.set_home(*geo.ned_to_geodetic(n, e, d, cm.origin))


def _payload(s, c: Command):
    return s.commander.payload_command(c.command, c.p)


HANDLERS = {
    C.MAV_CMD_COMPONENT_ARM_DISARM: _arm_disarm,
    C.MAV_CMD_NAV_TAKEOFF: _takeoff,
    C.MAV_CMD_NAV_LAND: lambda s, c: s.commander.land(),
    C.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda s, c: s.commander.rtl(),
    C.MAV_CMD_MISSION_START: lambda s, c: s.commander.start_mission(),
    C.MAV_CMD_DO_SET_MODE: _set_mode,
    C.MAV_CMD_DO_CHANGE_SPEED: _change_speed,
    C.MAV_CMD_DO_SET_MISSION_CURRENT: _set_mission_current,
    C.MAV_CMD_REQUEST_MESSAGE: _request_message,
    C.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _request_message,
    C.MAV_CMD_SET_MESSAGE_INTERVAL: _set_message_interval,
    C.MAV_CMD_DO_SET_ROI_LOCATION: _roi_location,
    C.MAV_CMD_DO_SET_ROI_NONE: lambda s, c: s.commander.set_roi(None),
    C.MAV_CMD_DO_SET_ROI: _roi,
    C.MAV_CMD_DO_SET_HOME: _set_home,
    C.MAV_CMD_DO_REPOSITION: reposition.handle,  # QGroundControl's "go to location"
    **{cmd: _payload for cmd in (C.MAV_CMD_DO_MOUNT_CONTROL, C.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
                                 C.MAV_CMD_DO_SET_CAM_TRIGG_DIST, C.MAV_CMD_IMAGE_START_CAPTURE,
                                 C.MAV_CMD_IMAGE_STOP_CAPTURE, C.MAV_CMD_DO_DIGICAM_CONTROL)},
}
# param1 of these is an integer (message ids, mode flags, sequence numbers): NaN or inf is refused up front
INT_PARAM1_COMMANDS = frozenset({C.MAV_CMD_DO_SET_MODE, C.MAV_CMD_DO_SET_MISSION_CURRENT, C.MAV_CMD_REQUEST_MESSAGE,
                                 C.MAV_CMD_SET_MESSAGE_INTERVAL, C.MAV_CMD_DO_SET_ROI})


def dispatch(s, c: Command):
    """(MAV_RESULT, reason) of one command for the autopilot component."""
    if c.command in INT_PARAM1_COMMANDS and c.i0 is None:
        return C.MAV_RESULT_DENIED, f"param1 must be a finite number, got {c.p[0]}"
    handler = HANDLERS.get(c.command)
    if handler is None:
        return C.MAV_RESULT_UNSUPPORTED, f"command {c.command} is not supported"
    return handler(s, c)
