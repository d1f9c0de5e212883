"""Our TOML waypoint file -> a `ground.plans.planfile.Plan` (the format is documented in docs/plans.md).

All keys optional unless said; unknown keys are errors::

    takeoff_alt_m = 10.0        # prepend NAV_TAKEOFF to this altitude (relative to home, or up_m for local)
    speed_mps = 3.0             # prepend DO_CHANGE_SPEED (ground speed)
    end = "land"                # after the last waypoint: "land", "rtl" or "none" (default "none")
    altitude = "relative"       # global altitudes: "relative" to home (default) or "amsl"

    [[waypoint]]                # global: lat, lon (deg), alt_m -- or local: north_m, east_m, up_m (LOCAL_NED)
    lat = 47.397742
    lon = 8.545594
    alt_m = 10.0
    hold_s = 0.0                # NAV_WAYPOINT param1
    accept_radius_m = 0.5       # param2
    yaw_deg = 90.0              # param4 (omitted: NaN, the vehicle's yaw mode)

    [[obstacle]]                # exclusion circle: lat/lon or north_m/east_m, and radius_m
    north_m = 20.0
    east_m = 0.0
    radius_m = 2.0

    [[keep_in]]                 # inclusion circle, same keys as obstacle

All waypoints and circles of one file use the same kind of coordinates (global or local).

A scenario file of `scenarios/` (it has [reference], [sim], duration_s...) is read as its plans: the mission
`l1quad run` uploads (the reference as mission items, `ground.missions`) and its obstacles as the fence.
"""
from __future__ import annotations

from l1quad.config import tomllib
from l1quad.mavlink.mav import MAV
from l1quad.mavlink.mission import FENCE, MissionItem
from ground.plans.plan_common import AMSL, LOCAL, NAN, REL, Plan, PlanError, _checked, _latlon, _number

SCENARIO_KEYS = {"reference", "sim", "duration_s", "autopilot", "obstacles", "guidance", "faults", "vehicle",
                 "description", "name", "seed"}


_TOP_KEYS = {"takeoff_alt_m", "speed_mps", "end", "altitude", "waypoint", "obstacle", "keep_in"}
_WP_KEYS = {"lat", "lon", "alt_m", "north_m", "east_m", "up_m", "hold_s", "accept_radius_m", "yaw_deg"}
_CIRCLE_KEYS = {"lat", "lon", "north_m", "east_m", "radius_m"}


def _table_list(doc: dict, key: str, path: str) -> list:
    v = doc.get(key, [])
    if not isinstance(v, list) or not all(isinstance(t, dict) for t in v):
        raise PlanError(f"{path}: {key} must be a list of tables ([[{key}]])")
    return v


def _known_keys(t: dict, allowed: set, where: str) -> None:
    bad = sorted(set(t) - allowed)
    if bad:
        raise PlanError(f"{where}: unknown key {bad[0]!r}; valid keys: {', '.join(sorted(allowed))}")


def _req(t: dict, key: str, where: str) -> float:
    if key not in t:
        raise PlanError(f"{where}: missing {key}")
    return _number(t[key], f"{where}: {key}")


def _pos(t: dict, where: str, with_alt: bool) -> tuple[str, float, float, float]:
    """('global' | 'local', a, b, alt) of a waypoint or circle table."""
    g = {"lat", "lon"} & t.keys()
    loc = {"north_m", "east_m"} & t.keys()
    if g and loc:
        raise PlanError(f"{where}: give either lat/lon or north_m/east_m, not both")
    if g:
        lat, lon = _latlon([_req(t, "lat", where), _req(t, "lon", where)], where)
        alt = _req(t, "alt_m", where) if with_alt else 0.0
        if with_alt and "up_m" in t:
            raise PlanError(f"{where}: up_m is for local waypoints; use alt_m with lat/lon")
        return "global", lat, lon, alt
    if loc:
        if not loc == {"north_m", "east_m"}:
            raise PlanError(f"{where}: local positions need both north_m and east_m")
        n, e = _req(t, "north_m", where), _req(t, "east_m", where)
        up = _req(t, "up_m", where) if with_alt else 0.0
        if with_alt and "alt_m" in t:
            raise PlanError(f"{where}: alt_m is for global waypoints; use up_m with north_m/east_m")
        return "local", n, e, up
    raise PlanError(f"{where}: missing position (give lat, lon" + (", alt_m" if with_alt else "")
                    + " or north_m, east_m" + (", up_m" if with_alt else "") + ")")


def _choice(doc: dict, key: str, default: str, allowed: tuple, path: str) -> str:
    v = doc.get(key, default)
    if v not in allowed:
        quoted = [f'"{a}"' for a in allowed]
        raise PlanError(f"{path}: {key} = {v!r} must be {', '.join(quoted[:-1])} or {quoted[-1]}")
    return v


def _waypoints(doc: dict, path: str, gframe: int, kinds: set) -> list:
    """(name, frame, params) of the [[waypoint]] tables; their kinds of position added to `kinds`."""
    wps = []
    for i, t in enumerate(_table_list(doc, "waypoint", path)):
        where = f"{path}: waypoint {i + 1}"
        _known_keys(t, _WP_KEYS, where)
        kind, a, b, alt = _pos(t, where, with_alt=True)
        kinds.add(kind)
        hold = _number(t.get("hold_s", 0.0), f"{where}: hold_s")
        acc = _number(t.get("accept_radius_m", 0.0), f"{where}: accept_radius_m")
        yaw = _number(t["yaw_deg"], f"{where}: yaw_deg") if "yaw_deg" in t else NAN
        frame, z = (LOCAL, -alt) if kind == "local" else (gframe, alt)
        wps.append((f"waypoint {i + 1}", frame, [hold, acc, 0, yaw, a, b, z]))
    return wps


_CIRCLE_TABLES = (("obstacle", MAV.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION),
                  ("keep_in", MAV.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION))


def _circles(doc: dict, path: str, kinds: set) -> list:
    """(name, frame, command, params) of the [[obstacle]] and [[keep_in]] tables; their kinds added to `kinds`."""
    circles = []
    for key, cmd in _CIRCLE_TABLES:
        for i, t in enumerate(_table_list(doc, key, path)):
            where = f"{path}: {key} {i + 1}"
            _known_keys(t, _CIRCLE_KEYS, where)
            kind, a, b, _ = _pos(t, where, with_alt=False)
            kinds.add(kind)
            if "radius_m" not in t:
                raise PlanError(f"{where}: missing radius_m")
            r = _number(t["radius_m"], f"{where}: radius_m")
            if not r > 0:
                raise PlanError(f"{where}: radius_m = {r:g} must be > 0")
            circles.append((f"{key} {i + 1}", LOCAL if kind == "local" else AMSL, cmd, [r, 0, 0, 0, a, b, 0]))
    return circles


def _mission(doc: dict, path: str, wps: list, end: str, frame0: int) -> tuple[list, list]:
    """The mission items and their names: takeoff, speed, the waypoints, the end; `frame0` the frame of the
    takeoff and of a land without waypoints (LOCAL for local plans)."""
    mission, names = [], []

    def add(name, cmd, frame, params):
        mission.append(MissionItem.from_params(len(mission), cmd, frame, params, current=not mission))
        names.append(name)

    if "takeoff_alt_m" in doc:
        alt = _number(doc["takeoff_alt_m"], f"{path}: takeoff_alt_m")
        add("takeoff", MAV.MAV_CMD_NAV_TAKEOFF, frame0, [0, 0, 0, NAN, NAN, NAN, -alt if frame0 == LOCAL else alt])
    if "speed_mps" in doc:
        add("speed_mps", MAV.MAV_CMD_DO_CHANGE_SPEED, MAV.MAV_FRAME_MISSION,
            [1, _number(doc["speed_mps"], f"{path}: speed_mps"), -1, 0, 0, 0, 0])
    for name, frame, params in wps:
        add(name, MAV.MAV_CMD_NAV_WAYPOINT, frame, params)
    if end == "land":
        if wps:
            frame, last = wps[-1][1], wps[-1][2]
            add("end (land)", MAV.MAV_CMD_NAV_LAND, frame, [0, 0, 0, NAN, last[4], last[5], 0])
        else:
            add("end (land)", MAV.MAV_CMD_NAV_LAND, frame0, [0, 0, 0, NAN, NAN, NAN, 0])
    elif end == "rtl":
        add("end (rtl)", MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH, MAV.MAV_FRAME_MISSION, [0] * 7)
    return mission, names


def read_toml(path: str) -> Plan:
    """Parse our TOML waypoint file (schema in the module docstring)."""
    try:
        with open(path, "rb") as fh:
            doc = tomllib.load(fh)
    except FileNotFoundError:
        raise PlanError(f"{path}: no such file") from None
    except tomllib.TOMLDecodeError as exc:
        raise PlanError(f"{path}: not valid TOML: {exc}") from None
    if set(doc) & SCENARIO_KEYS and not set(doc) & {"waypoint", "takeoff_alt_m", "end"}:
        return read_scenario(path)
    unknown = sorted(set(doc) - _TOP_KEYS)
    if unknown:
        raise PlanError(f"{path}: unknown key {unknown[0]!r}; valid keys: {', '.join(sorted(_TOP_KEYS))}")
    end = _choice(doc, "end", "none", ("land", "rtl", "none"), path)
    altitude = _choice(doc, "altitude", "relative", ("relative", "amsl"), path)
    gframe = REL if altitude == "relative" else AMSL
    kinds: set = set()
    wps = _waypoints(doc, path, gframe, kinds)
    circles = _circles(doc, path, kinds)
    if len(kinds) > 1:
        raise PlanError(f"{path}: mixes global (lat/lon) and local (north_m/east_m) positions; use one kind")
    mission, names = _mission(doc, path, wps, end, LOCAL if kinds == {"local"} else gframe)
    fence = [MissionItem.from_params(k, cmd, frame, params, mission_type=FENCE)
             for k, (_, frame, cmd, params) in enumerate(circles)]
    return Plan(_checked(mission, path, "mission", names), _checked(fence, path, "fence", [c[0] for c in circles]),
                [], None)




def read_scenario(path: str) -> Plan:
    """The plans of a scenario file: its reference as mission items and its obstacles as the fence (the tables they
    are made of checked, `ground.scenario.load_plans`; the flying tables are the flying commands' to check)."""
    from l1quad.config import ConfigError
    from ground import missions, scenario

    try:
        sc = scenario.load_plans(path)
    except (ConfigError, OSError, ValueError) as exc:
        raise PlanError(f"{path}: a scenario file that does not load: {exc}") from None
    r = sc.reference
    mission = missions.circle_plan(r.radius_m, r.period_s, r.altitude_m, sc.duration_s)  # as scenario_plans
    return Plan(mission, missions.fence_plan(sc.obstacles), [], None)
