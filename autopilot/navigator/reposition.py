"""MAV_CMD_DO_REPOSITION, QGroundControl's "go to location", as PX4 handles it (commander and navigator).

* param2 must be MAV_DO_REPOSITION_FLAGS_CHANGE_MODE (1) and no other flag: the vehicle switches to Hold and flies
  there (PX4's commander answers anything else MAV_RESULT_UNSUPPORTED and does nothing).
* Armed only (PX4's navigator takes the setpoint only while armed; here a disarmed vehicle is refused with the
  reason, rather than told ACCEPTED and left where it is). On the ground it takes off first, so the point must be
  above the ground.
* param1 ground speed in m/s (<= 0 or NaN: the cruise speed, MPC_XY_CRUISE or a DO_CHANGE_SPEED), param4 yaw in
  degrees (NaN: the heading mode, MPC_YAW_MODE), param5/6 latitude and longitude, param7 altitude; NaN (and, in
  COMMAND_INT, x = y = INT32_MAX) keeps the current horizontal position or altitude; all three NaN: stop and hold
  here.
* Frames: COMMAND_LONG carries degrees and an AMSL altitude (as PX4 reads it); COMMAND_INT x, y in degE7 and z per
  its frame (MAV_FRAME_GLOBAL(_INT): AMSL, MAV_FRAME_GLOBAL_RELATIVE_ALT(_INT): above home); terrain frames are
  refused (no terrain heights offline).
* A point inside an exclusion fence or outside an inclusion fence is refused, as PX4 ("Reposition is outside
  geofence").

`handle(server, cmd)` is the entry of `autopilot.gcs.commands`' table; `target` is pure over the commander.
"""
from __future__ import annotations

import math

from l1quad.mavlink.mav import MAV
from l1quad.mavlink.mission import FENCE, INT32_MAX, TERRAIN_FRAMES
from autopilot.failsafe import Geofence

C = MAV
CHANGE_MODE = C.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
RELATIVE_FRAMES = frozenset({C.MAV_FRAME_GLOBAL_RELATIVE_ALT, C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
AMSL_FRAMES = frozenset({C.MAV_FRAME_GLOBAL, C.MAV_FRAME_GLOBAL_INT})
MAX_SPEED_MPS = 20.0  # as DO_CHANGE_SPEED (the NavConfig cruise range)
TAKEOFF_MARGIN_M = 1.0  # on the ground, the point must be at least this above the vehicle


def _geodetic(c):
    """(lat deg or None, lon deg or None, alt m or None, altitude is above home) of the command; a str says why
    the frame cannot be flown."""
    p = c.p
    if c.is_int:
        if c.frame in TERRAIN_FRAMES:
            return "altitudes above terrain are not supported (no terrain heights offline)"
        if c.frame not in AMSL_FRAMES | RELATIVE_FRAMES:
            return f"frame {c.frame} is not supported (use MAV_FRAME_GLOBAL or MAV_FRAME_GLOBAL_RELATIVE_ALT)"
        keep = p[4] == INT32_MAX and p[5] == INT32_MAX
        lat, lon = (None, None) if keep else (p[4] / 1e7, p[5] / 1e7)
        relative = c.frame in RELATIVE_FRAMES
    else:
        keep = not (math.isfinite(p[4]) and math.isfinite(p[5]))
        lat, lon = (None, None) if keep else (p[4], p[5])
        relative = False
    if lat is not None and not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        return f"latitude {lat:g}, longitude {lon:g} out of range"
    alt = float(p[6]) if math.isfinite(p[6]) else None
    return lat, lon, alt, relative


def target(cm, c):
    """The Z-up point `c` asks the commander `cm` to fly to (what it keeps taken from where the vehicle is), or a
    str saying why it cannot be flown."""
    g = _geodetic(c)
    if isinstance(g, str):
        return g
    lat, lon, alt, relative = g
    here = cm.pos if cm.pos is not None else (0.0, 0.0, 0.0)
    if lat is None:
        x, y = here[0], here[1]
    else:
        x, y, _ = cm.point_of(lat, lon, cm.origin[2])
    if alt is None:
        z = here[2]
    else:
        _, _, z = cm.point_of(cm.origin[0], cm.origin[1], alt + cm.home[2] if relative else alt)
    return (x, y, z)


def handle(s, c):
    """(MAV_RESULT, reason) of one DO_REPOSITION for the commander of GCS server `s` (module docstring)."""
    cm = s.commander
    flags = c.p[1]
    bits = int(flags) if math.isfinite(flags) and flags == int(flags) and 0 <= flags < 2 ** 31 else -1
    if bits < 0 or not bits & CHANGE_MODE or bits & ~CHANGE_MODE:
        return C.MAV_RESULT_UNSUPPORTED, (f"reposition flags {flags:g} unsupported: param2 must be 1 "
                                          "(MAV_DO_REPOSITION_FLAGS_CHANGE_MODE), as PX4")
    if not cm.armed:
        return C.MAV_RESULT_DENIED, "arm first: a reposition is flown armed"
    point = target(cm, c)
    if isinstance(point, str):
        return C.MAV_RESULT_DENIED, point
    speed = float(c.p[0]) if math.isfinite(c.p[0]) and c.p[0] > 0 else None
    if speed is not None and speed > MAX_SPEED_MPS:
        return C.MAV_RESULT_DENIED, f"ground speed {speed:g} m/s beyond {MAX_SPEED_MPS:g} m/s"
    if cm.landed and cm.pos is not None and point[2] < cm.pos[2] + TAKEOFF_MARGIN_M:
        return C.MAV_RESULT_DENIED, (f"on the ground: give an altitude at least {TAKEOFF_MARGIN_M:g} m above "
                                     "the ground to take off to")
    fence = Geofence(cm.plans.get(FENCE, ()), cm.origin)
    why = fence.breach(point) if fence.shapes else None
    if why:
        return C.MAV_RESULT_DENIED, f"Reposition is outside geofence ({why})"
    yaw = float(c.p[3]) if math.isfinite(c.p[3]) else math.nan
    return cm.goto(point, yaw, speed)
