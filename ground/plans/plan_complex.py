"""QGroundControl complex items of a `.plan` -> the simple items QGroundControl uploads for them.

* Survey (`"complexItemType": "survey"`) and corridor scan (`"CorridorScan"`) are transect-style items: QGC saves
  the mission items it generated in `TransectStyleComplexItem.Items` (SimpleItem objects: waypoints, and
  DO_SET_CAM_TRIGG_DIST or IMAGE_START_CAPTURE for the camera), and uploads exactly those. We do the same.
* Structure scan (`"StructureScan"`, version 3) is saved as its parameters only (`polygon` of the structure,
  `CameraCalc`, `EntranceAltitude`, `ScanBottomAlt`, `StructureHeight`, `Layers`, `GimbalPitch`, `StartFromTop`);
  QGC generates its items when it loads the plan, and so do we, as QGC does: the flight polygon is the structure
  polygon offset outwards by `CameraCalc.DistanceToSurface`; an entrance waypoint over its first vertex at
  `EntranceAltitude`; DO_SET_ROI_WPNEXT_OFFSET (gimbal pitch, yaw offset 90 deg: the camera looks at the
  structure, on the right of a clockwise flight); per layer, a waypoint at every vertex and back to the first, with
  DO_SET_CAM_TRIGG_DIST (`AdjustedFootprintSide`, trigger at once) after the first and a stop after the last,
  layers `AdjustedFootprintFrontal` apart from half a layer above `ScanBottomAlt` (or below `StructureHeight` with
  `StartFromTop`); DO_SET_ROI_NONE; the exit waypoint at the entrance. Altitudes relative to home.
"""
from __future__ import annotations

import math

from l1quad import geo
from l1quad.mavlink.mav import MAV

TRANSECT_STYLE = ("survey", "CorridorScan")
STRUCTURE_SCAN = "StructureScan"
REL = MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT
MISSION_FRAME = MAV.MAV_FRAME_MISSION


class ComplexItemError(ValueError):
    """A complex item cannot be turned into simple items; the message says why (the caller names the item)."""


def _num(d: dict, key: str, where: str) -> float:
    v = d.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ComplexItemError(f"{where}{key} must be a number, got {v!r}")
    return float(v)


def _simple(command, frame, params) -> dict:
    return {"type": "SimpleItem", "command": command, "frame": frame, "params": list(params), "autoContinue": True}


def expand(item: dict) -> list[dict]:
    """The SimpleItem dicts of one ComplexItem (module docstring); ComplexItemError if it cannot be flown."""
    kind = item.get("complexItemType", "?")
    if kind in TRANSECT_STYLE:
        inner = item.get("TransectStyleComplexItem")
        sub = inner.get("Items") if isinstance(inner, dict) else None
        if not isinstance(sub, list):
            raise ComplexItemError(f"complex item {kind!r} has no generated items (TransectStyleComplexItem.Items);"
                                   " open and save it in QGroundControl, or use simple items")
        return sub
    if kind == STRUCTURE_SCAN:
        return structure_scan(item)
    raise ComplexItemError(f"complex item {kind!r} is not for a multicopter (survey, CorridorScan and "
                           "StructureScan are)")


def offset_polygon(points_en, distance: float):
    """`points_en` [(east, north)] offset outwards by `distance` m: each edge moved out, consecutive edges
    intersected (vertex i of the result sits between the moved edges i-1 and i)."""
    n = len(points_en)
    area2 = sum(points_en[i][0] * points_en[(i + 1) % n][1] - points_en[(i + 1) % n][0] * points_en[i][1]
                for i in range(n))
    ccw = area2 > 0  # counter-clockwise: outwards is to the right of each edge, clockwise to the left
    edges = []
    for i in range(n):
        (x1, y1), (x2, y2) = points_en[i], points_en[(i + 1) % n]
        dx, dy = x2 - x1, y2 - y1
        length = math.hypot(dx, dy)
        if length == 0:
            raise ComplexItemError("the structure polygon has two equal consecutive vertices")
        nx, ny = (dy / length, -dx / length) if ccw else (-dy / length, dx / length)  # unit normal, outwards
        edges.append(((x1 + nx * distance, y1 + ny * distance), (dx, dy)))
    result = []
    for i in range(n):
        (p, d), (q, e) = edges[i - 1], edges[i]
        den = d[0] * e[1] - d[1] * e[0]
        if abs(den) < 1e-12:  # parallel edges: the moved vertex
            result.append(q)
            continue
        t = ((q[0] - p[0]) * e[1] - (q[1] - p[1]) * e[0]) / den
        result.append((p[0] + t * d[0], p[1] + t * d[1]))
    return result


def structure_scan(item: dict) -> list[dict]:
    """The items QGroundControl generates for a StructureScan complex item (module docstring)."""
    if item.get("version") != 3:
        raise ComplexItemError(f"StructureScan version {item.get('version')!r} is not supported (3 is)")
    cam = item.get("CameraCalc")
    if not isinstance(cam, dict):
        raise ComplexItemError("StructureScan without CameraCalc")
    poly = item.get("polygon")
    if not isinstance(poly, list) or len(poly) < 3 or not all(isinstance(v, list) and len(v) >= 2 for v in poly):
        raise ComplexItemError("StructureScan polygon must hold at least 3 [lat, lon] vertices")
    distance = _num(cam, "DistanceToSurface", "CameraCalc.")
    side = _num(cam, "AdjustedFootprintSide", "CameraCalc.")
    frontal = _num(cam, "AdjustedFootprintFrontal", "CameraCalc.")
    entrance = _num(item, "EntranceAltitude", "")
    bottom = _num(item, "ScanBottomAlt", "")
    height = _num(item, "StructureHeight", "")
    layers = int(_num(item, "Layers", ""))
    pitch = _num(item, "GimbalPitch", "")
    from_top = bool(item.get("StartFromTop", False))
    if layers < 1 or frontal <= 0 or side < 0:
        raise ComplexItemError("StructureScan needs Layers >= 1 and positive camera footprints")
    ref = (float(poly[0][0]), float(poly[0][1]), 0.0)
    en = []
    for lat, lon, *_ in poly:
        n, e, _ = geo.geodetic_to_ned(float(lat), float(lon), 0.0, ref)
        en.append((e, n))
    flight = []
    for e, n in offset_polygon(en, distance):
        lat, lon, _ = geo.ned_to_geodetic(n, e, 0.0, ref)
        flight.append((lat, lon))
    nan = None
    entry = flight[0]
    out = [_simple(MAV.MAV_CMD_NAV_WAYPOINT, REL, [0, 0, 0, nan, entry[0], entry[1], entrance]),
           _simple(MAV.MAV_CMD_DO_SET_ROI_WPNEXT_OFFSET, MISSION_FRAME, [0, 0, 0, 0, pitch, 0, 90])]
    half = frontal / 2.0
    alt = height - half if from_top else bottom + half
    for _ in range(layers):
        for k in range(len(flight) + 1):
            lat, lon = flight[k % len(flight)]
            out.append(_simple(MAV.MAV_CMD_NAV_WAYPOINT, REL, [0, 0, 0, nan, lat, lon, alt]))
            if k == 0:
                out.append(_simple(MAV.MAV_CMD_DO_SET_CAM_TRIGG_DIST, MISSION_FRAME, [side, 0, 1, 0, 0, 0, 0]))
        out.append(_simple(MAV.MAV_CMD_DO_SET_CAM_TRIGG_DIST, MISSION_FRAME, [0, 0, 0, 0, 0, 0, 0]))
        alt += -frontal if from_top else frontal
    out.append(_simple(MAV.MAV_CMD_DO_SET_ROI_NONE, MISSION_FRAME, [0, 0, 0, 0, 0, 0, 0]))
    out.append(_simple(MAV.MAV_CMD_NAV_WAYPOINT, REL, [0, 0, 0, nan, entry[0], entry[1], entrance]))
    return out
