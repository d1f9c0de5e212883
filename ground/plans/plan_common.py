"""What the plan readers share: the `Plan` they return, `PlanError`, and their checks of numbers, coordinates and
items (`ground.plans.planfile` for QGroundControl plans, `ground.plans.plan_toml` for our TOML and scenario files)."""
from __future__ import annotations

import math
from typing import NamedTuple

from l1quad.mavlink.mav import MAV
from l1quad.mavlink.mission import validate_item, validate_sequence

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
            raise PlanError(f"{path}: {name}: {v.detail}")
    v, seq = validate_sequence(items)
    if not v.ok:
        where = names[seq] if 0 <= seq < len(names) and v.detail != v.reason else kind
        raise PlanError(f"{path}: {where}: {v.detail}")
    return items
