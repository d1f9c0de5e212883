"""Plan files -> MissionItem lists: QGroundControl `.plan` (JSON) and our own TOML waypoint file.

`load(path) -> (mission_items, fence_items)` picks the reader by extension (`.plan`/`.json` or `.toml`);
`read_plan(path) -> Plan` also returns rally points and the planned home. Every produced item is checked with
`l1quad.mission.validate_item` / `validate_sequence`, so a plan the vehicle would refuse fails here, with an error
that names the file and the item.

QGroundControl `.plan` (fileType "Plan"): `mission.items[]` of `"type": "SimpleItem"` with `command`, `frame`,
`params` [7] (null = NaN; param5/6 in degrees for global frames), `autoContinue`; ComplexItems (survey...) are
flattened when they carry their generated `TransectStyleComplexItem.Items`. `mission.plannedHomePosition`
[lat, lon, alt AMSL] is returned as `Plan.home`, not as an item (PX4 style: item 0 is the first real item).
`geoFence.circles[]` {"circle": {"center": [lat, lon], "radius": r}, "inclusion": bool} and
`geoFence.polygons[]` {"polygon": [[lat, lon], ...], "inclusion": bool} become MAV_CMD_NAV_FENCE_CIRCLE_* and
MAV_CMD_NAV_FENCE_POLYGON_VERTEX_* items; `geoFence.breachReturn` [lat, lon, alt] a return point;
`rallyPoints.points[]` [lat, lon, alt] rally points.

Our TOML waypoint file (all keys optional unless said; unknown keys are errors)::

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
"""
from __future__ import annotations

import json
import math
import os
from typing import Any, NamedTuple

from l1quad.config import tomllib
from l1quad.mav import MAV
from l1quad.mission import (FENCE, MISSION, RALLY, MissionItem, command_name, validate_item,
                            validate_sequence)

REL, AMSL, LOCAL = MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, MAV.MAV_FRAME_GLOBAL_INT, MAV.MAV_FRAME_LOCAL_NED
NAN = math.nan


class PlanError(ValueError):
    """A plan file cannot be read; the message names the file and the item."""


class Plan(NamedTuple):
    """Everything a plan file holds."""
    mission: list
    fence: list
    rally: list
    home: tuple | None  # (lat, lon, alt) or None


def load(path: str) -> tuple[list, list]:
    """(mission items, fence items) of a `.plan`/`.json` (QGroundControl) or `.toml` (ours) file."""
    p = read_plan(path)
    return p.mission, p.fence


def read_plan(path: str) -> Plan:
    """A `Plan` from a QGroundControl plan or a TOML waypoint file, chosen by extension."""
    ext = os.path.splitext(path)[1].lower()
    if ext in (".plan", ".json"):
        return read_qgc_plan(path)
    if ext == ".toml":
        return read_toml(path)
    raise PlanError(f"{path}: unknown plan file type {ext or '(none)'}; use a QGroundControl .plan or a .toml")


def _number(v, where: str, allow_null: bool = False) -> float:
    if v is None and allow_null:
        return NAN
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise PlanError(f"{where} must be a number, got {v!r}")
    return float(v)


def _latlon(v, where: str) -> tuple[float, float]:
    if not isinstance(v, (list, tuple)) or len(v) < 2:
        raise PlanError(f"{where} must be [lat, lon], got {v!r}")
    lat, lon = _number(v[0], f"{where}[0] (latitude)"), _number(v[1], f"{where}[1] (longitude)")
    if not -90 <= lat <= 90:
        raise PlanError(f"{where}: latitude {lat:g} is outside [-90, 90]")
    if not -180 <= lon <= 180:
        raise PlanError(f"{where}: longitude {lon:g} is outside [-180, 180]")
    return lat, lon


def _checked(items: list, path: str, kind: str, names: list) -> list:
    for it, name in zip(items, names):
        v = validate_item(it)
        if not v.ok:
            raise PlanError(f"{path}: {name}: {v.reason}")
    v, seq = validate_sequence(items)
    if not v.ok:
        raise PlanError(f"{path}: {kind}: {v.reason}")
    return items


# --- QGroundControl ----------------------------------------------------------------------------------------------

def read_qgc_plan(path: str) -> Plan:
    """Parse a QGroundControl `.plan` file."""
    try:
        with open(path, encoding="utf-8") as fh:
            doc = json.load(fh)
    except FileNotFoundError:
        raise PlanError(f"{path}: no such file") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise PlanError(f"{path}: not a JSON plan file: {exc}") from None
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
        raise PlanError(f"{path}: not a QGroundControl plan (\"fileType\": \"Plan\" missing)")
    mission = doc.get("mission", {})
    if not isinstance(mission, dict):
        raise PlanError(f"{path}: \"mission\" must be an object")
    raw = mission.get("items", [])
    if not isinstance(raw, list):
        raise PlanError(f"{path}: mission.items must be a list")
    simple: list[tuple[str, dict]] = []
    for i, it in enumerate(raw):
        where = f"mission item {i + 1}"
        if not isinstance(it, dict):
            raise PlanError(f"{path}: {where} must be an object")
        kind = it.get("type", "SimpleItem")
        if kind == "SimpleItem":
            simple.append((where, it))
        elif kind == "ComplexItem":
            sub = it.get("TransectStyleComplexItem", {}).get("Items") if isinstance(
                it.get("TransectStyleComplexItem"), dict) else None
            if not isinstance(sub, list):
                raise PlanError(f"{path}: {where}: complex item {it.get('complexItemType', '?')!r} has no "
                                f"generated items; open and save it in QGroundControl, or use simple items")
            simple.extend((f"{where} ({it.get('complexItemType', 'complex')} part {k + 1})", s)
                          for k, s in enumerate(sub))
        else:
            raise PlanError(f"{path}: {where}: unknown item type {kind!r}")
    items, names = [], []
    for seq, (where, it) in enumerate(simple):
        try:
            command, frame = it["command"], it["frame"]
            params = it["params"]
        except KeyError as exc:
            raise PlanError(f"{path}: {where}: missing {exc.args[0]!r}") from None
        if not isinstance(command, int) or not isinstance(frame, int):
            raise PlanError(f"{path}: {where}: command and frame must be integers")
        if not isinstance(params, list) or len(params) != 7:
            raise PlanError(f"{path}: {where}: params must be a list of 7 numbers (null for none)")
        p = [_number(v, f"{path}: {where}: params[{k}]", allow_null=True) for k, v in enumerate(params)]
        try:
            item = MissionItem.from_params(seq, command, frame, p, mission_type=MISSION,
                                           autocontinue=bool(it.get("autoContinue", True)), current=(seq == 0))
        except ValueError as exc:
            raise PlanError(f"{path}: {where} ({command_name(command)}): {exc}") from None
        items.append(item)
        names.append(f"{where} ({command_name(command)})")
    home = mission.get("plannedHomePosition")
    if home is not None:
        if not isinstance(home, list) or len(home) != 3:
            raise PlanError(f"{path}: mission.plannedHomePosition must be [lat, lon, alt]")
        lat, lon = _latlon(home, f"{path}: mission.plannedHomePosition")
        home = (lat, lon, _number(home[2], f"{path}: mission.plannedHomePosition[2]"))
    fence, fnames = _qgc_fence(doc.get("geoFence", {}), path)
    rally, rnames = _qgc_rally(doc.get("rallyPoints", {}), path)
    return Plan(_checked(items, path, "mission", names), _checked(fence, path, "geofence", fnames),
                _checked(rally, path, "rally points", rnames), home)


def _qgc_fence(gf: Any, path: str) -> tuple[list, list]:
    if not isinstance(gf, dict):
        raise PlanError(f"{path}: \"geoFence\" must be an object")
    items, names = [], []
    for i, c in enumerate(gf.get("circles", [])):
        where = f"{path}: geofence circle {i + 1}"
        if not isinstance(c, dict) or not isinstance(c.get("circle"), dict):
            raise PlanError(f"{where} must be {{\"circle\": {{\"center\": [lat, lon], \"radius\": r}}, ...}}")
        lat, lon = _latlon(c["circle"].get("center"), f"{where}: center")
        r = _number(c["circle"].get("radius"), f"{where}: radius")
        if not r > 0:
            raise PlanError(f"{where}: radius {r:g} m must be > 0")
        cmd = MAV.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION if c.get("inclusion", True) else \
            MAV.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
        items.append(MissionItem.from_params(len(items), cmd, AMSL, [r, 0, 0, 0, lat, lon, 0], mission_type=FENCE))
        names.append(f"geofence circle {i + 1}")
    for i, poly in enumerate(gf.get("polygons", [])):
        where = f"{path}: geofence polygon {i + 1}"
        if not isinstance(poly, dict) or not isinstance(poly.get("polygon"), list):
            raise PlanError(f"{where} must be {{\"polygon\": [[lat, lon], ...], \"inclusion\": bool}}")
        verts = poly["polygon"]
        if len(verts) < 3:
            raise PlanError(f"{where}: a polygon needs at least 3 vertices, got {len(verts)}")
        cmd = MAV.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION if poly.get("inclusion", True) else \
            MAV.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
        for k, v in enumerate(verts):
            lat, lon = _latlon(v, f"{where}: vertex {k + 1}")
            items.append(MissionItem.from_params(len(items), cmd, AMSL, [len(verts), 0, 0, 0, lat, lon, 0],
                                                 mission_type=FENCE))
            names.append(f"geofence polygon {i + 1} vertex {k + 1}")
    br = gf.get("breachReturn")
    if br is not None:
        if not isinstance(br, list) or len(br) != 3:
            raise PlanError(f"{path}: geoFence.breachReturn must be [lat, lon, alt]")
        lat, lon = _latlon(br, f"{path}: geoFence.breachReturn")
        alt = _number(br[2], f"{path}: geoFence.breachReturn[2]")
        items.append(MissionItem.from_params(len(items), MAV.MAV_CMD_NAV_FENCE_RETURN_POINT, AMSL,
                                             [0, 0, 0, 0, lat, lon, alt], mission_type=FENCE))
        names.append("geofence breach return point")
    return items, names


def _qgc_rally(rp: Any, path: str) -> tuple[list, list]:
    if not isinstance(rp, dict):
        raise PlanError(f"{path}: \"rallyPoints\" must be an object")
    items, names = [], []
    for i, pt in enumerate(rp.get("points", [])):
        where = f"{path}: rally point {i + 1}"
        if not isinstance(pt, list) or len(pt) != 3:
            raise PlanError(f"{where} must be [lat, lon, alt]")
        lat, lon = _latlon(pt, where)
        alt = _number(pt[2], f"{where}: altitude")
        items.append(MissionItem.from_params(i, MAV.MAV_CMD_NAV_RALLY_POINT, REL, [0, 0, 0, 0, lat, lon, alt],
                                             mission_type=RALLY))
        names.append(f"rally point {i + 1}")
    return items, names


# --- our TOML ----------------------------------------------------------------------------------------------------

_TOP_KEYS = {"takeoff_alt_m", "speed_mps", "end", "altitude", "waypoint", "obstacle", "keep_in"}
_WP_KEYS = {"lat", "lon", "alt_m", "north_m", "east_m", "up_m", "hold_s", "accept_radius_m", "yaw_deg"}
_CIRCLE_KEYS = {"lat", "lon", "north_m", "east_m", "radius_m"}


def _table_list(doc: dict, key: str, path: str) -> list:
    v = doc.get(key, [])
    if not isinstance(v, list) or not all(isinstance(t, dict) for t in v):
        raise PlanError(f"{path}: {key} must be a list of tables ([[{key}]])")
    return v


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


def read_toml(path: str) -> Plan:
    """Parse our TOML waypoint file (schema in the module docstring)."""
    try:
        with open(path, "rb") as fh:
            doc = tomllib.load(fh)
    except FileNotFoundError:
        raise PlanError(f"{path}: no such file") from None
    except tomllib.TOMLDecodeError as exc:
        raise PlanError(f"{path}: not valid TOML: {exc}") from None
    unknown = sorted(set(doc) - _TOP_KEYS)
    if unknown:
        raise PlanError(f"{path}: unknown key {unknown[0]!r}; valid keys: {', '.join(sorted(_TOP_KEYS))}")
    end = doc.get("end", "none")
    if end not in ("land", "rtl", "none"):
        raise PlanError(f"{path}: end = {end!r} must be \"land\", \"rtl\" or \"none\"")
    altitude = doc.get("altitude", "relative")
    if altitude not in ("relative", "amsl"):
        raise PlanError(f"{path}: altitude = {altitude!r} must be \"relative\" or \"amsl\"")
    gframe = REL if altitude == "relative" else AMSL
    kinds: set = set()
    wps = []
    for i, t in enumerate(_table_list(doc, "waypoint", path)):
        where = f"{path}: waypoint {i + 1}"
        bad = sorted(set(t) - _WP_KEYS)
        if bad:
            raise PlanError(f"{where}: unknown key {bad[0]!r}; valid keys: {', '.join(sorted(_WP_KEYS))}")
        kind, a, b, alt = _pos(t, where, with_alt=True)
        kinds.add(kind)
        hold = _number(t.get("hold_s", 0.0), f"{where}: hold_s")
        acc = _number(t.get("accept_radius_m", 0.0), f"{where}: accept_radius_m")
        yaw = _number(t["yaw_deg"], f"{where}: yaw_deg") if "yaw_deg" in t else NAN
        if kind == "local":
            frame, z = LOCAL, -alt
        else:
            frame, z = gframe, alt
        wps.append((f"waypoint {i + 1}", frame, [hold, acc, 0, yaw, a, b, z]))
    circles = []
    for key, cmd in (("obstacle", MAV.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION),
                     ("keep_in", MAV.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION)):
        for i, t in enumerate(_table_list(doc, key, path)):
            where = f"{path}: {key} {i + 1}"
            bad = sorted(set(t) - _CIRCLE_KEYS)
            if bad:
                raise PlanError(f"{where}: unknown key {bad[0]!r}; valid keys: {', '.join(sorted(_CIRCLE_KEYS))}")
            kind, a, b, _ = _pos(t, where, with_alt=False)
            kinds.add(kind)
            if "radius_m" not in t:
                raise PlanError(f"{where}: missing radius_m")
            r = _number(t["radius_m"], f"{where}: radius_m")
            if not r > 0:
                raise PlanError(f"{where}: radius_m = {r:g} must be > 0")
            circles.append((f"{key} {i + 1}", LOCAL if kind == "local" else AMSL, cmd, [r, 0, 0, 0, a, b, 0]))
    if len(kinds) > 1:
        raise PlanError(f"{path}: mixes global (lat/lon) and local (north_m/east_m) positions; use one kind")
    local = kinds == {"local"}
    mission, names = [], []

    def add(name, cmd, frame, params):
        mission.append(MissionItem.from_params(len(mission), cmd, frame, params, current=not mission))
        names.append(name)

    if "takeoff_alt_m" in doc:
        alt = _number(doc["takeoff_alt_m"], f"{path}: takeoff_alt_m")
        if local:
            add("takeoff", MAV.MAV_CMD_NAV_TAKEOFF, LOCAL, [0, 0, 0, NAN, NAN, NAN, -alt])
        else:
            add("takeoff", MAV.MAV_CMD_NAV_TAKEOFF, gframe, [0, 0, 0, NAN, NAN, NAN, alt])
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
            add("end (land)", MAV.MAV_CMD_NAV_LAND, LOCAL if local else gframe, [0, 0, 0, NAN, NAN, NAN, 0])
    elif end == "rtl":
        add("end (rtl)", MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH, MAV.MAV_FRAME_MISSION, [0] * 7)
    fence, fnames = [], []
    for name, frame, cmd, params in circles:
        fence.append(MissionItem.from_params(len(fence), cmd, frame, params, mission_type=FENCE))
        fnames.append(name)
    return Plan(_checked(mission, path, "mission", names), _checked(fence, path, "fence", fnames), [], None)


def to_qgc_plan(mission: list, fence: list = (), rally: list = (), home: tuple | None = None) -> dict:
    """A QGroundControl plan document (dict, for json.dump) of global-frame items; the inverse of the reader."""
    def simple(it: MissionItem) -> dict:
        p = [None if isinstance(v, float) and math.isnan(v) else v for v in it.params7()]
        return {"type": "SimpleItem", "command": it.command, "frame": it.frame, "params": p,
                "autoContinue": bool(it.autocontinue), "doJumpId": it.seq + 1}
    circles, polygons, i = [], [], 0
    fence = list(fence)
    while i < len(fence):
        it = fence[i]
        if it.command in (MAV.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, MAV.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION):
            circles.append({"circle": {"center": [it.lat_deg, it.lon_deg], "radius": it.param1},
                            "inclusion": it.command == MAV.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, "version": 1})
            i += 1
        elif it.command in (MAV.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                            MAV.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION):
            n = int(it.param1)
            polygons.append({"polygon": [[v.lat_deg, v.lon_deg] for v in fence[i:i + n]],
                             "inclusion": it.command == MAV.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                             "version": 1})
            i += n
        else:
            i += 1
    return {"fileType": "Plan", "groundStation": "l1quad", "version": 1,
            "mission": {"version": 2, "firmwareType": 12, "vehicleType": 2, "cruiseSpeed": 5, "hoverSpeed": 5,
                        "items": [simple(it) for it in mission],
                        "plannedHomePosition": list(home) if home else [0, 0, 0]},
            "geoFence": {"version": 2, "circles": circles, "polygons": polygons},
            "rallyPoints": {"version": 2, "points": [[r.lat_deg, r.lon_deg, r.z] for r in rally]}}
