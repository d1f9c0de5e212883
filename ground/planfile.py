"""Plan files -> MissionItem lists: QGroundControl `.plan` (JSON), our TOML waypoint file, a scenario file.

`load(path) -> (mission_items, fence_items)` picks the reader by extension (`.plan`/`.json` or `.toml`);
`read_plan(path) -> Plan` also returns rally points and the planned home. Every produced item is checked with
`l1quad.mission.validate_item` / `validate_sequence` before any vehicle is contacted, so a plan the vehicle would
refuse fails here, with an error that names the file and the item in the plan's own numbering (QGroundControl
numbers the items of `mission.items` from 1; generated items of a complex item count within it).

QGroundControl `.plan` (fileType "Plan"): `mission.items[]` of `"type": "SimpleItem"` with `command`, `frame`,
`params` [7] (null = NaN; param5/6 in degrees for global frames), `autoContinue`, `doJumpId`; DO_JUMP's param1 is
the `doJumpId` of its target, turned into the target's sequence number as QGroundControl does when it loads a
plan. ComplexItems (survey, corridor scan, structure scan) become the items QGroundControl uploads for them
(`ground.plan_complex`). Altitudes QGroundControl computes from terrain (`AltitudeMode` 3 with `params[6]` null,
or `CameraCalc.DistanceMode` 3) and the terrain frame (MAV_FRAME_GLOBAL_TERRAIN_ALT) are refused: they need terrain
heights we do not have offline. `mission.plannedHomePosition` [lat, lon, alt AMSL] is returned as `Plan.home`, not
as an item (PX4 style: item 0 is the first real item). `geoFence.circles[]` {"circle": {"center": [lat, lon],
"radius": r}, "inclusion": bool} and `geoFence.polygons[]` {"polygon": [[lat, lon], ...], "inclusion": bool}
become MAV_CMD_NAV_FENCE_CIRCLE_* and MAV_CMD_NAV_FENCE_POLYGON_VERTEX_* items; `geoFence.breachReturn`
[lat, lon, alt] a return point; `rallyPoints.points[]` [lat, lon, alt] rally points.

Our TOML waypoint file and scenario files: `ground.plan_toml` (the format: docs/plans.md).
"""
from __future__ import annotations

import json
import math
import os
from typing import Any

from l1quad import geo
from l1quad.mav import MAV
from l1quad.mission import (FENCE, MISSION, RALLY, MissionItem, command_name)
from .plan_common import AMSL, REL, Plan, PlanError, _checked, _latlon, _number  # noqa: F401  (Plan, PlanError: API)
from .plan_complex import ComplexItemError, expand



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
        from .plan_toml import read_toml
        return read_toml(path)
    raise PlanError(f"{path}: unknown plan file type {ext or '(none)'}; use a QGroundControl .plan or a .toml")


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
    items, names = _qgc_mission(raw, path)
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


TERRAIN_ALTITUDE_MODE = 3  # QGroundControl's AltitudeModeCalcAboveTerrain: AMSL computed from terrain heights


def _terrain_refusal(where: str) -> PlanError:
    return PlanError(f"{where}: its altitude is above terrain (QGroundControl computes it from terrain heights, "
                     "AltitudeMode 3), and there are no terrain heights offline; set the altitude relative to home "
                     "or AMSL in QGroundControl")


def _qgc_mission(raw: list, path: str) -> tuple[list, list]:
    """MissionItems and their names (the plan's numbering) of `mission.items`."""
    simple: list[tuple[str, dict, bool]] = []  # (name prefix, SimpleItem dict, top-level)
    for i, it in enumerate(raw):
        where = f"mission item {i + 1}"
        if not isinstance(it, dict):
            raise PlanError(f"{path}: {where} must be an object")
        kind = it.get("type", "SimpleItem")
        if kind == "SimpleItem":
            simple.append((where, it, True))
        elif kind == "ComplexItem":
            label = f"{where} ({it.get('complexItemType', 'complex item')})"
            try:
                sub = expand(it)
            except ComplexItemError as exc:
                raise PlanError(f"{path}: {label}: {exc}") from None
            terrain = isinstance(it.get("CameraCalc"), dict) and \
                it["CameraCalc"].get("DistanceMode") == TERRAIN_ALTITUDE_MODE
            inner = it.get("TransectStyleComplexItem")
            if isinstance(inner, dict) and isinstance(inner.get("CameraCalc"), dict):
                terrain |= inner["CameraCalc"].get("DistanceMode") == TERRAIN_ALTITUDE_MODE
            for k, s in enumerate(sub):
                if not isinstance(s, dict):
                    raise PlanError(f"{path}: {label}: generated item {k + 1} must be an object")
                if terrain:
                    s = dict(s, AltitudeMode=TERRAIN_ALTITUDE_MODE)
                simple.append((f"{label}, generated item {k + 1}", s, False))
        else:
            raise PlanError(f"{path}: {where}: unknown item type {kind!r}")
    jump_ids = {}
    for seq, (_, it, top) in enumerate(simple):
        if top and isinstance(it.get("doJumpId"), int):
            jump_ids.setdefault(it["doJumpId"], seq)
    items, names = [], []
    for seq, (where, it, _) in enumerate(simple):
        try:
            command, frame = it["command"], it["frame"]
            params = it["params"]
        except KeyError as exc:
            raise PlanError(f"{path}: {where}: missing {exc.args[0]!r}") from None
        if not isinstance(command, int) or not isinstance(frame, int):
            raise PlanError(f"{path}: {where}: command and frame must be integers")
        name = f"{where} ({command_name(command)})"
        if not isinstance(params, list) or len(params) != 7:
            raise PlanError(f"{path}: {where}: params must be a list of 7 numbers (null for none)")
        if it.get("AltitudeMode") == TERRAIN_ALTITUDE_MODE and params[6] is None:
            raise _terrain_refusal(f"{path}: {name}")
        p = [_number(v, f"{path}: {where}: params[{k}]", allow_null=True) for k, v in enumerate(params)]
        if command == MAV.MAV_CMD_DO_JUMP:
            target = jump_ids.get(int(p[0])) if math.isfinite(p[0]) and p[0].is_integer() else None
            if target is None:
                raise PlanError(f"{path}: {name}: jumps to doJumpId {params[0]!r}, which no item of the plan has")
            p[0] = float(target)
        try:
            item = MissionItem.from_params(seq, command, frame, p, mission_type=MISSION,
                                           autocontinue=bool(it.get("autoContinue", True)), current=(seq == 0))
        except ValueError as exc:
            raise PlanError(f"{path}: {name}: {exc}") from None
        items.append(item)
        names.append(name)
    return items, names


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


# --- writer ------------------------------------------------------------------------------------------------------

def _as_global(it: MissionItem, origin) -> MissionItem:
    """`it` with a MAV_FRAME_LOCAL_NED position expressed about `origin` (lat, lon, alt AMSL) in the relative-
    altitude global frame (a QGroundControl plan holds global positions only); others unchanged."""
    if it.frame != MAV.MAV_FRAME_LOCAL_NED or origin is None:
        return it
    p = list(it.params7())
    if it.is_here or math.isnan(p[4]) or math.isnan(p[5]):
        p[4] = p[5] = math.nan
    else:
        p[4], p[5], _ = geo.ned_to_geodetic(p[4], p[5], 0.0, origin)
    p[6] = -p[6] if math.isfinite(p[6]) else p[6]
    return MissionItem.from_params(it.seq, it.command, MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT, p,
                                   mission_type=it.mission_type, autocontinue=bool(it.autocontinue),
                                   current=bool(it.current))


def to_qgc_plan(mission: list, fence: list = (), rally: list = (), home: tuple | None = None,
                origin: tuple | None = None) -> dict:
    """A QGroundControl plan document (dict, for json.dump) of the mission, the fence (circles, polygons, the breach
    return point) and the rally points; the inverse of the reader. Local-frame items are written as global ones
    about `origin` (default `home`), the vehicle's local origin."""
    origin = origin if origin is not None else home
    mission = [_as_global(it, origin) for it in mission]
    fence = [_as_global(it, origin) for it in fence]

    def simple(it: MissionItem) -> dict:
        p = [None if isinstance(v, float) and math.isnan(v) else v for v in it.params7()]
        if it.command == MAV.MAV_CMD_DO_JUMP:  # the plan names the target by its doJumpId (seq + 1 here)
            p[0] = int(p[0]) + 1
        return {"type": "SimpleItem", "command": it.command, "frame": it.frame, "params": p,
                "autoContinue": bool(it.autocontinue), "doJumpId": it.seq + 1}
    circles, polygons, i = [], [], 0
    geofence: dict = {"version": 2}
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
            if it.command == MAV.MAV_CMD_NAV_FENCE_RETURN_POINT:
                alt = it.z if it.frame in (MAV.MAV_FRAME_GLOBAL, MAV.MAV_FRAME_GLOBAL_INT) or home is None \
                    else it.z + home[2]
                geofence["breachReturn"] = [it.lat_deg, it.lon_deg, alt]
            i += 1
    geofence.update(circles=circles, polygons=polygons)
    return {"fileType": "Plan", "groundStation": "l1quad", "version": 1,
            "mission": {"version": 2, "firmwareType": 12, "vehicleType": 2, "cruiseSpeed": 5, "hoverSpeed": 5,
                        "items": [simple(it) for it in mission],
                        "plannedHomePosition": list(home) if home else [0, 0, 0]},
            "geoFence": geofence,
            "rallyPoints": {"version": 2, "points": [[r.lat_deg, r.lon_deg, r.z] for r in rally]}}
