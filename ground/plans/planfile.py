"""Plan files -> MissionItem lists: QGroundControl `.plan` (JSON) and its older `.mission` files, QGC WPL text
files, our TOML waypoint file, a scenario file.

`load(path) -> (mission_items, fence_items)` picks the reader by extension (`.plan`/`.json`/`.mission`, `.waypoints`/
`.txt` or `.toml`);
`read_plan(path) -> Plan` also returns rally points and the planned home. Every produced item is checked with
`l1quad.mavlink.mission.validate_item` / `validate_sequence` before any vehicle is contacted, so a plan the vehicle
would refuse fails here, with an error that names the file and the item in the plan's own numbering (QGroundControl
numbers the items of `mission.items` from 1; generated items of a complex item count within it).

QGroundControl `.plan` (fileType "Plan", `version` 1 or "1.0"; a newer version is refused, as QGroundControl
refuses it): `mission.items[]` of `"type": "SimpleItem"` with `command`, `frame`, `params` [7] (null = NaN; param5/6 in
degrees for global frames), `autoContinue`, `doJumpId`, or the older forms QGroundControl's MissionItem::load converts
(`_qgc_simple`): `coordinate` [lat, lon, alt] with 4 `params`, and `"type": "missionItem"` with `param1`..`param4`;
DO_JUMP's param1 is the `doJumpId` of its target, turned into the target's sequence number as QGroundControl does when
it loads a plan. ComplexItems (survey, corridor scan, structure scan) become the items QGroundControl uploads for them
(`ground.plans.plan_complex`). Altitudes QGroundControl computes from terrain (`AltitudeMode` 3 with `params[6]` null,
or `CameraCalc.DistanceMode` 3) and the terrain frame (MAV_FRAME_GLOBAL_TERRAIN_ALT) are refused: they need terrain
heights we do not have offline. `mission.plannedHomePosition` [lat, lon, alt AMSL] is returned as `Plan.home`, not
as an item (PX4 style: item 0 is the first real item; the older form, a SimpleItem object, gives its coordinate).
`geoFence.circles[]` {"circle": {"center": [lat, lon], "radius": r}, "inclusion": bool} and
`geoFence.polygons[]` {"polygon": [[lat, lon], ...], "inclusion": bool} become MAV_CMD_NAV_FENCE_CIRCLE_* and
MAV_CMD_NAV_FENCE_POLYGON_VERTEX_* items; `geoFence.breachReturn` [lat, lon, alt] a return point; a version-1
`geoFence` (QGroundControl 3.2's: one `polygon` [[lat, lon], ...], the vehicle's keep-in area, and `breachReturn`
[lat, lon] or [lat, lon, alt]) an inclusion polygon, as the QGroundControl that wrote it uploaded it (today's
QGroundControl drops a version-1 fence on load: an empty one is all it can have held). `rallyPoints.points[]`
[lat, lon, alt] rally points (version 1 and 2 alike). A `.mission` file (QGroundControl's mission-only file
before plans: fileType "Mission" or none, `version` 1/"1.0" or 2) is the `mission` object alone.

QGC WPL 110/120 text files: `ground.plans.plan_wpl`. Our TOML waypoint file and scenario files: `ground.plans.plan_toml`
(the format: docs/plans.md).
"""
from __future__ import annotations

import json
import math
import os
from typing import Any

from l1quad import geo
from l1quad.mavlink.mav import MAV
from l1quad.mavlink.mission import (FENCE, MISSION, RALLY, MissionItem, command_name)
from ground.plans.plan_common import AMSL, REL, Plan, PlanError, _checked, _latlon, _number  # noqa: F401  (Plan, PlanError: API)
from ground.plans.plan_complex import ComplexItemError, expand



def load(path: str) -> tuple[list, list]:
    """(mission items, fence items) of a `.plan`/`.json` (QGroundControl) or `.toml` (ours) file."""
    p = read_plan(path)
    return p.mission, p.fence


def read_plan(path: str) -> Plan:
    """A `Plan` from a QGroundControl plan or a TOML waypoint file, chosen by extension."""
    ext = os.path.splitext(path)[1].lower()
    if ext in (".plan", ".json", ".mission"):
        return read_qgc_plan(path)
    if ext in (".waypoints", ".txt"):
        from ground.plans.plan_wpl import read_wpl
        return read_wpl(path)
    if ext == ".toml":
        from ground.plans.plan_toml import read_toml
        return read_toml(path)
    raise PlanError(f"{path}: unknown plan file type {ext or '(none)'}; use a QGroundControl .plan (or .mission, "
                    ".waypoints) or a .toml")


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
    kind = doc.get("fileType", "Mission" if isinstance(doc, dict) and "items" in doc else None) \
        if isinstance(doc, dict) else None
    if kind not in ("Plan", "Mission"):
        raise PlanError(f"{path}: not a QGroundControl plan (\"fileType\": \"Plan\" missing)")
    version = doc.get("version", 1)
    newest = 1 if kind == "Plan" else 2  # QGroundControl's kPlanFileVersion; mission files went to 2
    if version != "1.0" and (isinstance(version, bool) or not isinstance(version, (int, float))
                             or version not in range(1, newest + 1)):
        raise PlanError(f"{path}: file version {version!r} is not one QGroundControl reads ({kind} files are "
                        f"version 1{' or 2' if newest == 2 else ''})")
    mission = doc.get("mission", {}) if kind == "Plan" else doc
    if not isinstance(mission, dict):
        raise PlanError(f"{path}: \"mission\" must be an object")
    raw = mission.get("items", [])
    if not isinstance(raw, list):
        raise PlanError(f"{path}: mission.items must be a list")
    if mission.get("complexItems"):  # a version-1 mission file's survey, kept apart from the items
        raise PlanError(f"{path}: complexItems (a survey of a version-1 mission file) are not read; open the file in "
                        "QGroundControl 3.x and save it as a .plan")
    items, names = _qgc_mission(raw, path)
    home = _planned_home(mission.get("plannedHomePosition"), f"{path}: mission.plannedHomePosition")
    fence, fnames = _qgc_fence(doc.get("geoFence", {}), path)
    rally, rnames = _qgc_rally(doc.get("rallyPoints", {}), path)
    return Plan(_checked(items, path, "mission", names), _checked(fence, path, "geofence", fnames),
                _checked(rally, path, "rally points", rnames), home)


def _planned_home(home, where: str):
    """(lat, lon, alt AMSL) of `plannedHomePosition`: [lat, lon, alt], or the older form, a SimpleItem object (its
    coordinate); None when absent."""
    if home is None:
        return None
    if isinstance(home, dict):
        home = _qgc_simple(home, where)["params"][4:7]
    if not isinstance(home, list) or len(home) != 3:
        raise PlanError(f"{where} must be [lat, lon, alt]")
    lat, lon = _latlon(home, where)
    return lat, lon, _number(home[2], f"{where}[2]")


def _qgc_simple(it: dict, where: str) -> dict:
    """A SimpleItem with its 7 `params`, the older forms converted as QGroundControl's MissionItem::load converts
    them: version 1 (`"type": "missionItem"`, `param1`..`param4` keys) to version 2, whose `coordinate` [lat, lon,
    alt] becomes params 5-7 after the 4 `params` (version 3, what QGroundControl saves today)."""
    if "params" not in it and any(f"param{k}" in it for k in range(1, 5)):
        missing = [f"param{k}" for k in range(1, 5) if f"param{k}" not in it]
        if missing:
            raise PlanError(f"{where}: an older item needs param1..param4; {missing[0]} is missing")
        it = dict(it, type="SimpleItem", params=[it[f"param{k}"] for k in range(1, 5)])
    if "coordinate" in it:
        c, params = it["coordinate"], it.get("params")
        if not isinstance(c, list) or len(c) != 3:
            raise PlanError(f"{where}: coordinate must be [lat, lon, alt], got {c!r}")
        if not isinstance(params, list) or len(params) != 4:
            raise PlanError(f"{where}: with a coordinate [lat, lon, alt], params must be the 4 numbers param1..param4 "
                            f"(null for none), got {params!r}")
        it = dict(it, params=params + c)
    return it


TERRAIN_ALTITUDE_MODE = 3  # QGroundControl's AltitudeModeCalcAboveTerrain: AMSL computed from terrain heights


def _terrain_refusal(where: str) -> PlanError:
    return PlanError(f"{where}: its altitude is above terrain (QGroundControl computes it from terrain heights, "
                     "AltitudeMode 3), and there are no terrain heights offline; set the altitude relative to home "
                     "or AMSL in QGroundControl")


def _is_terrain(it: dict) -> bool:
    """Whether a complex item's camera (its own or its transect style's) keeps the altitude above terrain."""
    terrain = isinstance(it.get("CameraCalc"), dict) and \
        it["CameraCalc"].get("DistanceMode") == TERRAIN_ALTITUDE_MODE
    inner = it.get("TransectStyleComplexItem")
    if isinstance(inner, dict) and isinstance(inner.get("CameraCalc"), dict):
        terrain |= inner["CameraCalc"].get("DistanceMode") == TERRAIN_ALTITUDE_MODE
    return terrain


def _qgc_complex(it: dict, where: str, path: str) -> list:
    """(name, SimpleItem dict, False) of the items a ComplexItem generates."""
    label = f"{where} ({it.get('complexItemType', 'complex item')})"
    try:
        sub = expand(it)
    except ComplexItemError as exc:
        raise PlanError(f"{path}: {label}: {exc}") from None
    terrain = _is_terrain(it)
    out = []
    for k, s in enumerate(sub):
        if not isinstance(s, dict):
            raise PlanError(f"{path}: {label}: generated item {k + 1} must be an object")
        if terrain:
            s = dict(s, AltitudeMode=TERRAIN_ALTITUDE_MODE)
        name = f"{label}, generated item {k + 1}"
        out.append((name, _qgc_simple(s, f"{path}: {name}"), False))
    return out


def _qgc_simple_items(raw: list, path: str) -> list[tuple[str, dict, bool]]:
    """(name prefix, SimpleItem dict, top-level) of `mission.items`, the complex items expanded."""
    simple: list[tuple[str, dict, bool]] = []
    for i, it in enumerate(raw):
        where = f"mission item {i + 1}"
        if not isinstance(it, dict):
            raise PlanError(f"{path}: {where} must be an object")
        kind = it.get("type", "SimpleItem")
        if kind in ("SimpleItem", "missionItem"):  # "missionItem": a version-1 item (_qgc_simple)
            simple.append((where, _qgc_simple(it, f"{path}: {where}"), True))
        elif kind == "ComplexItem":
            simple += _qgc_complex(it, where, path)
        else:
            raise PlanError(f"{path}: {where}: unknown item type {kind!r}")
    return simple


def _qgc_item(seq: int, where: str, it: dict, jump_ids: dict, path: str) -> tuple[MissionItem, str]:
    """The MissionItem of one SimpleItem dict and its name; a DO_JUMP's doJumpId becomes its target's sequence."""
    try:
        command, frame = it["command"], it["frame"]
        params = it["params"]
    except KeyError as exc:
        raise PlanError(f"{path}: {where}: missing {exc.args[0]!r}") from None
    if not isinstance(command, int) or not isinstance(frame, int):
        raise PlanError(f"{path}: {where}: command and frame must be integers")
    name = f"{where} ({command_name(command)})"
    if not isinstance(params, list) or len(params) != 7:
        raise PlanError(f"{path}: {where}: params must be a list of 7 numbers (null for none), or of 4 with a "
                        "coordinate [lat, lon, alt] (the older form)")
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
    return item, name


def _qgc_mission(raw: list, path: str) -> tuple[list, list]:
    """MissionItems and their names (the plan's numbering) of `mission.items`."""
    simple = _qgc_simple_items(raw, path)
    jump_ids = {}
    for seq, (_, it, top) in enumerate(simple):
        jump_id = it.get("doJumpId", it.get("id"))  # a version-1 item's "id" is its sequence number: the same role
        if top and isinstance(jump_id, int):
            jump_ids.setdefault(jump_id, seq)
    pairs = [_qgc_item(seq, where, it, jump_ids, path) for seq, (where, it, _) in enumerate(simple)]
    return [item for item, _ in pairs], [name for _, name in pairs]


def _qgc_fence(gf: Any, path: str) -> tuple[list, list]:
    if not isinstance(gf, dict):
        raise PlanError(f"{path}: \"geoFence\" must be an object")
    br_frame = AMSL
    if "polygon" in gf and gf.get("version", 1) == 1:  # QGroundControl 3.2's: one keep-in polygon (module docstring)
        br = gf.get("breachReturn")
        if isinstance(br, list) and len(br) == 2:  # it saved no altitude: the return point at home's height
            br, br_frame = [*br, 0.0], REL
        gf = {"polygons": [{"polygon": gf["polygon"], "inclusion": True}] if gf["polygon"] else [],
              **({"breachReturn": br} if br is not None else {})}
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
        items.append(MissionItem.from_params(len(items), MAV.MAV_CMD_NAV_FENCE_RETURN_POINT, br_frame,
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
