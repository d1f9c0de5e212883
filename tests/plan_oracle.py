"""What a plan implies, from its geometry alone (an oracle for the flights): the ideal path through the plan's
positions, jumps followed, and the pictures its camera items ask for along it (MAVLink semantics: a picture each
time the horizontal distance from the last one reaches the trigger distance; param3 = 1 one at once; single
captures and DO_DIGICAM_CONTROL one each)."""
from __future__ import annotations

import math

from l1quad import geo
from l1quad.mavlink.mav import MAV
from l1quad.mavlink.mission import GLOBAL_FRAMES

C = MAV


def position(it, home, current):
    """(north, east, up) m of a positioned item about `home` (relative altitudes above home)."""
    if it.frame in GLOBAL_FRAMES and not it.is_here:
        n, e, _ = geo.geodetic_to_ned(it.lat_deg, it.lon_deg, home[2], home)
    else:
        n, e = current[0], current[1]
    if math.isnan(it.z):
        up = current[2]
    elif it.frame in (C.MAV_FRAME_GLOBAL, C.MAV_FRAME_GLOBAL_INT):
        up = it.z - home[2]
    else:
        up = it.z
    return (n, e, up)


def walk(items, home, step_m: float = 0.01):
    """(path [(n, e, up)] sampled every `step_m`, picture positions [(n, e, up)])."""
    pos = (0.0, 0.0, 0.0)
    path = [pos]
    shots = []
    state = {"d": 0.0, "last": None}
    jumps = {}

    def shoot(p):
        shots.append(p)
        state["last"] = p

    def move(to):
        nonlocal pos
        length = math.dist(pos, to)
        k = max(1, int(length / step_m))
        for j in range(1, k + 1):
            p = tuple(a + (b - a) * j / k for a, b in zip(pos, to))
            path.append(p)
            last = state["last"]
            if state["d"] > 0 and last is not None and math.hypot(p[0] - last[0], p[1] - last[1]) >= state["d"]:
                shoot(p)
        pos = to

    i, guard = 0, 0
    while i < len(items) and guard < 10000:
        guard += 1
        it = items[i]
        cmd = it.command
        if cmd == C.MAV_CMD_DO_JUMP:
            done = jumps.get(i, 0)
            if done < it.param2:
                jumps[i] = done + 1
                i = int(it.param1)
                continue
        elif cmd == C.MAV_CMD_NAV_TAKEOFF:
            move((pos[0], pos[1], position(it, home, pos)[2]))
        elif cmd in (C.MAV_CMD_NAV_WAYPOINT, C.MAV_CMD_NAV_LOITER_TIME, C.MAV_CMD_CONDITION_GATE):
            move(position(it, home, pos))
        elif cmd == C.MAV_CMD_NAV_LAND:
            t = position(it, home, pos)
            move((t[0], t[1], pos[2]))
            move((t[0], t[1], 0.0))
        elif cmd == C.MAV_CMD_DO_SET_CAM_TRIGG_DIST:
            state["d"], state["last"] = it.param1, pos
            if it.param3 == 1:
                shoot(pos)
        elif cmd == C.MAV_CMD_IMAGE_START_CAPTURE and it.param3 == 1:
            shoot(pos)
        elif cmd == C.MAV_CMD_DO_DIGICAM_CONTROL and it.params7()[4] == 1:
            shoot(pos)
        i += 1
    return path, shots
