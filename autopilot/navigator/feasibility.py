"""Mission feasibility as PX4 checks it before a mission may fly (its navigator's FeasibilityChecker and
MissionFeasibilityChecker::checkGeofence): the mission against the vehicle's position, home and the fence.

Pure: the plans and the vehicle's state come in as arguments (`check`), or are read off a `Commander`
(`of_commander`); nothing is sent or printed. The commander refuses MAV_CMD_MISSION_START and the switch to
AUTO.MISSION while `errors` is not empty, and says each one as a STATUSTEXT (critical, as PX4's
mavlink_log_critical); the ground-station server says the same lines when a mission or a fence is uploaded, and
acknowledges the upload all the same, as PX4 does (the transfer succeeded; whether the mission can fly depends on
where the vehicle is when it starts).

Items are named as QGroundControl and PX4's messages number them: "mission item N" is seq + 1 (the first item
of the plan is 1). Each check reports its first offending item, as PX4's:

* MIS_DIST_1WP: the first item with a position (`trajectory.POSITIONED`: waypoint, loiter time, takeoff, land, the
  items of PX4's item_contains_position that this vehicle flies) must be nearer the vehicle than MIS_DIST_1WP
  (horizontal great-circle distance, PX4 v1.14's checkHorizontalDistanceToFirstWaypoint; <= 0 disables it, and it is
  skipped while the vehicle has no position, as PX4 skips it without a global position).
* geofence: every item with a position outside every exclusion circle and polygon and inside the inclusion fence
  (`failsafe.Geofence`, the failsafe's own geometry). Waypoints, not the legs between them, as PX4 checks: a path
  that passes through an exclusion is the guidance's business (the paper's avoidance circle does).
* the mission starts (item 1) with a landing while the vehicle is landed.
* a takeoff at or below home's altitude, or a takeoff after an item with a position (PX4's checkTakeoff).
* warning only, as PX4: an item with a position below home's altitude.

Left out: MIS_TKO_LAND_REQ (PX4's default 0 requires nothing), MIS_DIST_WPS (gone from PX4), the fixed-wing and
VTOL landing checks, GF_MAX_HOR_DIST / GF_MAX_VER_DIST (not parameters of this vehicle), and the unsupported-command
and VTOL-item checks, which the upload already refuses item by item (`l1quad.mavlink.mission.validate_item`).
"""
from __future__ import annotations

import math
from typing import NamedTuple

from l1quad import frames, geo
from l1quad.mavlink.mav import MAV
from l1quad.mavlink.mission import FENCE, MISSION
from autopilot.failsafe import Geofence
from autopilot.navigator.navigation import NavConfig
from autopilot.navigator.trajectory import PAYLOAD, POSITIONED, item_position

C = MAV
INFEASIBLE = "mission infeasible: "  # the start of every line said (at upload and at a refused start alike)
DEFAULT_DIST_1WP_M = NavConfig().dist_1wp_m  # PX4 v1.14 MIS_DIST_1WP: 900 m, range -1..10000 m
# PX4's checkTakeoff: items that do not count as "an item with a position" before a takeoff
NOT_POSITION = PAYLOAD | {C.MAV_CMD_NAV_DELAY, C.MAV_CMD_DO_JUMP, C.MAV_CMD_DO_CHANGE_SPEED}


class Report(NamedTuple):
    """`errors` refuse the mission's start; `warnings` are said, and the mission may fly."""
    errors: tuple
    warnings: tuple


def _name(item) -> str:
    return f"mission item {item.seq + 1}"


def length(m: float) -> str:
    """A distance as the messages print it: metres below 10 km, else kilometres."""
    return f"{m:.0f} m" if m < 10000 else f"{m / 1000:.0f} km"


def ground_distance_m(p, q, origin) -> float:
    """Horizontal great-circle distance (m) between two Z-up points of the local frame about `origin`."""
    a = geo.ned_to_geodetic(*frames.zup_to_ned(p), origin)
    b = geo.ned_to_geodetic(*frames.zup_to_ned(q), origin)
    return geo.distance_m(a[0], a[1], b[0], b[1])


def _first_waypoint(items, where, vehicle, origin, limit_m):
    if limit_m <= 0 or vehicle is None:
        return None
    first = next((it for it in items if it.command in POSITIONED), None)
    if first is None:
        return None
    d = ground_distance_m(vehicle, where[first.seq], origin)
    if d < limit_m:  # PX4: fails at MIS_DIST_1WP or beyond
        return None
    return f"{_name(first)}: {length(d)} from the vehicle, beyond MIS_DIST_1WP {limit_m:g} m"


def _fence_text(violation, p, origin) -> str:
    """What a fence violation of the item at `p` is, with its distance and the limit (the plan file's names)."""
    kind, _, what = violation
    shapes = [what] if kind == "exclusion" else what
    # outside every shape of an inclusion group: the nearest of them is named
    d, s = min(((ground_distance_m(p, (*Geofence.nearest_edge_point(s, p[0], p[1]), 0.0), origin), s)
                for s in shapes), key=lambda e: e[0])
    if s[0] == "circle":
        centre = ground_distance_m(p, (*s[1], 0.0), origin)
        return (f"{length(centre)} from the centre of geofence circle {s[3]} ({kind}), "
                f"{'within' if kind == 'exclusion' else 'beyond'} its radius {s[2]:g} m")
    if kind == "exclusion":
        return f"inside geofence polygon {s[2]} (exclusion), {length(d)} from its edge"
    return f"{length(d)} outside geofence polygon {s[2]} (inclusion)"


def _geofence(items, where, fence, origin):
    for it in items:
        if it.command in POSITIONED:
            v = fence.violation(where[it.seq])
            if v is not None:
                return f"{_name(it)}: {_fence_text(v, where[it.seq], origin)}"
    return None


def _starts_with_landing(items, landed):
    if landed and items and items[0].command == C.MAV_CMD_NAV_LAND:
        return f"{_name(items[0])}: the mission starts with a landing while the vehicle is landed"
    return None


def _takeoff(items, where, home_up):
    seen_position = None
    for it in items:
        if it.command == C.MAV_CMD_NAV_TAKEOFF:
            up = where[it.seq][2]
            if math.isfinite(it.z) and up - home_up <= 0:
                return f"{_name(it)}: takeoff to {up - home_up:.1f} m, not above home"
            if seen_position is not None:
                return f"{_name(it)}: takeoff after {_name(seen_position)}, which has a position: " \
                       "the takeoff must come first"
        if seen_position is None and it.command not in NOT_POSITION:
            seen_position = it
    return None


def _below_home(items, where, home_up):
    for it in items:
        if it.command in POSITIONED and math.isfinite(it.z) and where[it.seq][2] < home_up:
            return f"{_name(it)}: {home_up - where[it.seq][2]:.1f} m below home"
    return None


def check(items, fence_items=(), *, vehicle_pos=None, origin=geo.DEFAULT_HOME, home=None, landed=True,
          dist_1wp_m: float = DEFAULT_DIST_1WP_M) -> Report:
    """The feasibility of mission `items` (seq 0..n-1) with the fence plan `fence_items`, for a vehicle at Z-up
    `vehicle_pos` (None: no position yet) of the local frame about `origin`, with `home` (lat, lon, AMSL; default
    the origin) and `landed` or not; `dist_1wp_m` is MIS_DIST_1WP."""
    items = tuple(items)
    home = tuple(home) if home is not None else tuple(origin)
    here = tuple(vehicle_pos) if vehicle_pos is not None else (0.0, 0.0, 0.0)  # "here" items are where it is
    where = {it.seq: item_position(it, origin, here, home[2]) for it in items if it.command in POSITIONED}
    home_up = home[2] - origin[2]
    fence = Geofence(fence_items, origin)
    found = (_first_waypoint(items, where, vehicle_pos, origin, dist_1wp_m),
             _geofence(items, where, fence, origin) if fence.shapes else None,
             _starts_with_landing(items, landed),
             _takeoff(items, where, home_up))
    warned = (_below_home(items, where, home_up),)
    return Report(tuple(t for t in found if t), tuple(t for t in warned if t))


def statustexts(report: Report) -> list:
    """(severity, text) of each line of `report`: errors critical (PX4's mavlink_log_critical), warnings warning."""
    return [(C.MAV_SEVERITY_CRITICAL, INFEASIBLE + t) for t in report.errors] + \
        [(C.MAV_SEVERITY_WARNING, f"mission warning: {t}") for t in report.warnings]


def of_commander(c) -> Report:
    """`check` of a `Commander`'s mission and fence against its state (MIS_DIST_1WP from its `nav`)."""
    return check(c.plans[MISSION], c.plans[FENCE], vehicle_pos=c.pos, origin=c.origin, home=c.home,
                 landed=c.landed, dist_1wp_m=c.nav.dist_1wp_m)
