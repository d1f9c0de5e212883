"""The wire contract for mission items, shared by the autopilot (`autopilot.gcs.mission`) and the ground side.

A `MissionItem` is exactly what one MISSION_ITEM_INT carries, nothing decoded away:

* `x`, `y` are the raw int32 fields. For the global frames (`MAV_FRAME_GLOBAL`, `_GLOBAL_RELATIVE_ALT` and their
  `_INT` variants) they are latitude / longitude in degE7 -- also for the two non-INT global frames, as PX4 and
  QGroundControl do on MISSION_ITEM_INT. For `MAV_FRAME_LOCAL_NED` they are north / east in metres * 1e4 (the
  MISSION_ITEM_INT spec), z is metres down. For `MAV_FRAME_MISSION` they are plain integers (param5 / param6).
  (QGroundControl decodes x/y of every frame but MAV_FRAME_MISSION as degE7, so local-frame plans are for our own
  tools; QGC plans use MAV_FRAME_GLOBAL_RELATIVE_ALT.)
  `x == y == INT32_MAX` on a takeoff, land or loiter item means "at the current position" (the spec's default
  marker); `lat_deg` / `lon_deg` are then None.
* `param1..param4` and `z` are float32 on the wire; the constructor rounds them to float32 so that an item
  compares equal to itself after a round trip. Equality treats NaN as equal to NaN (NaN is a legal "default").

`validate_item(item)` is the single definition of what this autopilot accepts (commands per mission type, frames,
NaN only where the spec allows it, coordinate ranges, radii); `validate_sequence(items)` adds the checks that need
the whole list (polygon vertex runs, a single fence return point). Both answer with a MAV_MISSION_RESULT so that the
vehicle can put it in its MISSION_ACK and a ground tool can explain a refusal before it uploads.

`status_text(severity, text)` splits a long STATUSTEXT into MAVLink 2 chunks (both servers use it; it lives in
`l1quad.mavlink.statustext`, re-exported here).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Iterable, NamedTuple, Sequence

from l1quad.mavlink.mav import MAV, to_float32
from l1quad.mavlink.statustext import STATUSTEXT_LEN, StatusTextAssembler, status_text  # noqa: F401  (re-exported)

INT32_MAX = 2**31 - 1
INT32_MIN = -2**31

MISSION, FENCE, RALLY = (MAV.MAV_MISSION_TYPE_MISSION, MAV.MAV_MISSION_TYPE_FENCE, MAV.MAV_MISSION_TYPE_RALLY)
MISSION_TYPES = (MISSION, FENCE, RALLY)
MISSION_TYPE_NAMES = {MISSION: "mission", FENCE: "fence", RALLY: "rally"}

GLOBAL_FRAMES = frozenset({MAV.MAV_FRAME_GLOBAL, MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV.MAV_FRAME_GLOBAL_INT,
                           MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
LOCAL_FRAMES = frozenset({MAV.MAV_FRAME_LOCAL_NED})  # the local frame this autopilot flies
SCALED_LOCAL_FRAMES = frozenset({MAV.MAV_FRAME_LOCAL_NED, MAV.MAV_FRAME_LOCAL_ENU, MAV.MAV_FRAME_LOCAL_OFFSET_NED,
                                 MAV.MAV_FRAME_LOCAL_FRD, MAV.MAV_FRAME_LOCAL_FLU})  # x/y in metres * 1e4 on the wire
POSITION_FRAMES = GLOBAL_FRAMES | LOCAL_FRAMES
LOCAL_SCALE = 1e4  # MISSION_ITEM_INT: local x/y in metres * 1e4
DEG_SCALE = 1e7

C = MAV  # short alias for the command ids below
# Supported commands per mission type.
COMMANDS = {
    MISSION: frozenset({C.MAV_CMD_NAV_TAKEOFF, C.MAV_CMD_NAV_WAYPOINT, C.MAV_CMD_NAV_LOITER_TURNS,
                        C.MAV_CMD_NAV_LOITER_TIME, C.MAV_CMD_DO_CHANGE_SPEED, C.MAV_CMD_NAV_LAND,
                        C.MAV_CMD_NAV_RETURN_TO_LAUNCH, C.MAV_CMD_DO_JUMP, C.MAV_CMD_NAV_DELAY,
                        C.MAV_CMD_CONDITION_YAW, C.MAV_CMD_CONDITION_GATE, C.MAV_CMD_DO_SET_ROI_LOCATION,
                        C.MAV_CMD_DO_SET_ROI_NONE, C.MAV_CMD_DO_SET_ROI, C.MAV_CMD_DO_MOUNT_CONTROL,
                        C.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, C.MAV_CMD_DO_SET_CAM_TRIGG_DIST,
                        C.MAV_CMD_IMAGE_START_CAPTURE, C.MAV_CMD_IMAGE_STOP_CAPTURE, C.MAV_CMD_DO_DIGICAM_CONTROL,
                        C.MAV_CMD_DO_SET_HOME, C.MAV_CMD_DO_SET_ROI_WPNEXT_OFFSET}),
    FENCE: frozenset({C.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, C.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
                      C.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION, C.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                      C.MAV_CMD_NAV_FENCE_RETURN_POINT}),
    RALLY: frozenset({C.MAV_CMD_NAV_RALLY_POINT}),
}
POLYGON_VERTICES = frozenset({C.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                              C.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION})
CIRCLES = frozenset({C.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, C.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION})
# Commands whose x/y may be INT32_MAX ("here"), and commands that carry no position at all.
HERE_ALLOWED = frozenset({C.MAV_CMD_NAV_TAKEOFF, C.MAV_CMD_NAV_LAND, C.MAV_CMD_NAV_LOITER_TURNS,
                          C.MAV_CMD_NAV_LOITER_TIME, C.MAV_CMD_DO_SET_HOME})
NO_POSITION = frozenset({C.MAV_CMD_DO_CHANGE_SPEED, C.MAV_CMD_NAV_RETURN_TO_LAUNCH, C.MAV_CMD_DO_JUMP,
                         C.MAV_CMD_NAV_DELAY, C.MAV_CMD_CONDITION_YAW, C.MAV_CMD_DO_SET_ROI_NONE,
                         C.MAV_CMD_DO_MOUNT_CONTROL, C.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
                         C.MAV_CMD_DO_SET_CAM_TRIGG_DIST, C.MAV_CMD_IMAGE_START_CAPTURE,
                         C.MAV_CMD_IMAGE_STOP_CAPTURE, C.MAV_CMD_DO_DIGICAM_CONTROL,
                         C.MAV_CMD_DO_SET_ROI_WPNEXT_OFFSET})
# with a position in a position frame, without one in MAV_FRAME_MISSION
OPTIONAL_POSITION = frozenset({C.MAV_CMD_DO_SET_HOME, C.MAV_CMD_DO_SET_ROI})
TERRAIN_FRAMES = frozenset({C.MAV_FRAME_GLOBAL_TERRAIN_ALT, C.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT})

# Per command, a rule for param1..4 and z (index 7): "any" finite, ">=0", ">0", "alt" (finite, plausible), "intA..B",
# "int>=0", "vertices" (integer >= 3), "speed"/"throttle" (DO_CHANGE_SPEED, -1 / -2 special), "nan" (finite or NaN:
# the spec's "NaN to use the default"), "...|nan" (the rule, or NaN), "empty" (an Empty/Reserved param: ignored,
# 0, NaN or any finite value accepted, infinity refused), "repeat" (an integer >= -1), "delay" (seconds >= 0; -1,
# the time-of-day form, needs a UTC clock the vehicle has not got), "deg360" (0..360). NaN is refused wherever the
# rule does not say "nan".
_R = {
    C.MAV_CMD_NAV_WAYPOINT: {1: ">=0", 2: ">=0", 3: "any", 4: "nan", 7: "alt"},
    C.MAV_CMD_NAV_LOITER_TURNS: {1: ">=0", 2: "empty", 3: "any", 4: "nan", 7: "alt"},
    C.MAV_CMD_NAV_LOITER_TIME: {1: ">=0", 2: "empty", 3: "any", 4: "nan", 7: "alt"},
    C.MAV_CMD_NAV_RETURN_TO_LAUNCH: {1: "empty", 2: "empty", 3: "empty", 4: "empty", 7: "empty"},
    C.MAV_CMD_NAV_LAND: {1: ">=0", 2: "int0..2|nan", 3: "empty", 4: "nan", 7: "alt"},
    C.MAV_CMD_NAV_TAKEOFF: {1: "any", 2: "empty", 3: "int>=0|nan", 4: "nan", 7: "alt"},
    C.MAV_CMD_DO_CHANGE_SPEED: {1: "int0..3", 2: "speed", 3: "throttle", 4: "empty", 7: "empty"},
    C.MAV_CMD_DO_JUMP: {1: "int>=0", 2: "repeat", 3: "empty", 4: "empty", 7: "empty"},
    C.MAV_CMD_NAV_DELAY: {1: "delay", 2: "empty", 3: "empty", 4: "empty", 7: "empty"},
    C.MAV_CMD_CONDITION_YAW: {1: "deg360", 2: ">=0", 3: "int-1..1", 4: "int0..1", 7: "empty"},
    C.MAV_CMD_CONDITION_GATE: {1: "empty", 2: "empty", 3: "empty", 4: "empty", 7: "alt"},
    C.MAV_CMD_DO_SET_ROI_LOCATION: {1: "empty", 2: "empty", 3: "empty", 4: "empty", 7: "alt|nan"},
    C.MAV_CMD_DO_SET_ROI_NONE: {1: "empty", 2: "empty", 3: "empty", 4: "empty", 7: "empty"},
    C.MAV_CMD_DO_SET_ROI: {1: "roimode", 2: "empty", 3: "empty", 4: "empty", 7: "nan"},
    C.MAV_CMD_DO_SET_ROI_WPNEXT_OFFSET: {1: "empty", 2: "empty", 3: "empty", 4: "empty", 7: "nan"},
    C.MAV_CMD_DO_MOUNT_CONTROL: {1: "nan", 2: "nan", 3: "nan", 4: "empty", 7: "int0..7|nan"},
    C.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW: {1: "nan", 2: "nan", 3: "nan", 4: "nan", 7: "empty"},
    C.MAV_CMD_DO_SET_CAM_TRIGG_DIST: {1: ">=0", 2: "empty", 3: "int0..1|nan", 4: "empty", 7: "empty"},
    C.MAV_CMD_IMAGE_START_CAPTURE: {1: "empty", 2: ">=0|nan", 3: "int>=0|nan", 4: "empty", 7: "empty"},
    C.MAV_CMD_IMAGE_STOP_CAPTURE: {1: "empty", 2: "empty", 3: "empty", 4: "empty", 7: "empty"},
    C.MAV_CMD_DO_DIGICAM_CONTROL: {1: "empty", 2: "empty", 3: "empty", 4: "empty", 7: "empty"},
    C.MAV_CMD_DO_SET_HOME: {1: "int0..1", 2: "empty", 3: "empty", 4: "empty", 7: "alt|nan"},
    C.MAV_CMD_NAV_FENCE_RETURN_POINT: {1: "empty", 2: "empty", 3: "empty", 4: "empty", 7: "alt"},
    C.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION: {1: "vertices", 2: "int>=0", 3: "empty", 4: "empty", 7: "empty"},
    C.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION: {1: "vertices", 2: "empty", 3: "empty", 4: "empty", 7: "empty"},
    C.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION: {1: ">0", 2: "int>=0", 3: "empty", 4: "empty", 7: "empty"},
    C.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION: {1: ">0", 2: "empty", 3: "empty", 4: "empty", 7: "empty"},
    C.MAV_CMD_NAV_RALLY_POINT: {1: "empty", 2: "empty", 3: "empty", 4: "empty", 7: "alt"},
}
_PARAM_RESULT = {1: MAV.MAV_MISSION_INVALID_PARAM1, 2: MAV.MAV_MISSION_INVALID_PARAM2,
                 3: MAV.MAV_MISSION_INVALID_PARAM3, 4: MAV.MAV_MISSION_INVALID_PARAM4,
                 7: MAV.MAV_MISSION_INVALID_PARAM7}
MAX_ALT_M = 1.0e5
MAX_SPEED_MPS = 100.0


def _key(v):
    return ("nan",) if isinstance(v, float) and math.isnan(v) else v


def command_name(command: int) -> str:
    """`MAV_CMD_NAV_WAYPOINT` for 16, or the number if the common dialect does not know it."""
    e = MAV.enums["MAV_CMD"].get(command)
    return e.name if e is not None else str(command)


def result_name(result: int) -> str:
    """`MAV_MISSION_UNSUPPORTED_FRAME` for 2, etc."""
    e = MAV.enums["MAV_MISSION_RESULT"].get(result)
    return e.name if e is not None else f"MAV_MISSION_RESULT({result})"


def frame_name(frame: int) -> str:
    """`MAV_FRAME_GLOBAL_RELATIVE_ALT_INT` for 6, etc."""
    e = MAV.enums["MAV_FRAME"].get(frame)
    return e.name if e is not None else f"MAV_FRAME({frame})"


class ItemError(ValueError):
    """A message could not be turned into a MissionItem; `result` is the MAV_MISSION_RESULT to answer with."""

    def __init__(self, result: int, reason: str):
        super().__init__(reason)
        self.result = result


@dataclass(frozen=True, eq=False)
class MissionItem:
    """One MISSION_ITEM_INT, raw (x/y int32 as on the wire, floats rounded to float32)."""
    seq: int
    frame: int
    command: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    autocontinue: int = 1
    mission_type: int = MISSION
    current: int = 0

    def __post_init__(self):
        for name, lo, hi in (("seq", 0, 65535), ("frame", 0, 255), ("command", 0, 65535),
                             ("autocontinue", 0, 255), ("mission_type", 0, 255), ("current", 0, 255),
                             ("x", INT32_MIN, INT32_MAX), ("y", INT32_MIN, INT32_MAX)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int):
                if isinstance(v, float) and v.is_integer():
                    v = int(v)
                    object.__setattr__(self, name, v)
                else:
                    raise ValueError(f"MissionItem.{name} must be an integer, got {v!r}")
            if not lo <= v <= hi:
                raise ValueError(f"MissionItem.{name} = {v} does not fit the wire field [{lo}, {hi}]")
        for name in ("param1", "param2", "param3", "param4", "z"):
            object.__setattr__(self, name, to_float32(getattr(self, name)))

    # -- equality that treats NaN == NaN (NaN is a legal "use the default" value) --
    def _cmp(self):
        return tuple(_key(getattr(self, f.name)) for f in dataclasses.fields(self))

    def __eq__(self, other):
        return isinstance(other, MissionItem) and self._cmp() == other._cmp()

    def __hash__(self):
        return hash(self._cmp())

    # -- wire --
    @classmethod
    def from_msg(cls, msg) -> "MissionItem":
        """Item from a MISSION_ITEM_INT, or from a legacy MISSION_ITEM (float x/y are encoded as the INT form).

        Raises `ItemError` (with the MAV_MISSION_RESULT) if a legacy float coordinate cannot be encoded.
        """
        t = msg.get_type()
        if t == "MISSION_ITEM_INT":
            x, y = int(msg.x), int(msg.y)
        elif t == "MISSION_ITEM":
            if msg.frame in GLOBAL_FRAMES:
                for v, lim, res, what in ((msg.x, 90, MAV.MAV_MISSION_INVALID_PARAM5_X, "latitude"),
                                          (msg.y, 180, MAV.MAV_MISSION_INVALID_PARAM6_Y, "longitude")):
                    if math.isinf(v) or abs(v) > lim:
                        raise ItemError(res, f"item {msg.seq}: {what} {v:g} deg is outside [-{lim}, {lim}]")
            scale = DEG_SCALE if msg.frame in GLOBAL_FRAMES else \
                LOCAL_SCALE if msg.frame in SCALED_LOCAL_FRAMES else 1.0
            try:
                x = _encode_float_coord(msg.x, scale)
            except ValueError as exc:
                raise ItemError(MAV.MAV_MISSION_INVALID_PARAM5_X, f"item {msg.seq}: x {exc}") from None
            try:
                y = _encode_float_coord(msg.y, scale)
            except ValueError as exc:
                raise ItemError(MAV.MAV_MISSION_INVALID_PARAM6_Y, f"item {msg.seq}: y {exc}") from None
        else:
            raise ValueError(f"not a mission item message: {t}")
        return cls(seq=msg.seq, frame=msg.frame, command=msg.command, param1=msg.param1, param2=msg.param2,
                   param3=msg.param3, param4=msg.param4, x=x, y=y, z=msg.z, autocontinue=msg.autocontinue,
                   mission_type=getattr(msg, "mission_type", MISSION) or 0, current=msg.current)

    def to_msg(self, target_system: int, target_component: int):
        """The MISSION_ITEM_INT carrying this item to (target_system, target_component)."""
        return MAV.MAVLink_mission_item_int_message(
            target_system, target_component, self.seq, self.frame, self.command, self.current, self.autocontinue,
            self.param1, self.param2, self.param3, self.param4, self.x, self.y, self.z, self.mission_type)

    # -- human units --
    @classmethod
    def from_params(cls, seq: int, command: int, frame: int, params: Sequence[float], *, mission_type: int = MISSION,
                    autocontinue: bool = True, current: bool = False) -> "MissionItem":
        """Item from the 7 "human" params of a QGC plan: param5/6 in degrees (global frames) or metres (local).

        NaN or None in param5/6 of a global frame means "here" (INT32_MAX); None elsewhere means NaN.
        """
        if len(params) != 7:
            raise ValueError(f"a mission item has 7 params, got {len(params)}")
        p = [math.nan if v is None else float(v) for v in params]
        if frame in GLOBAL_FRAMES:
            x, y = _encode_float_coord(p[4], DEG_SCALE), _encode_float_coord(p[5], DEG_SCALE)
        elif frame in SCALED_LOCAL_FRAMES:
            x, y = _encode_float_coord(p[4], LOCAL_SCALE), _encode_float_coord(p[5], LOCAL_SCALE)
        else:
            x, y = _encode_float_coord(p[4], 1.0), _encode_float_coord(p[5], 1.0)
        return cls(seq=seq, frame=frame, command=command, param1=p[0], param2=p[1], param3=p[2], param4=p[3],
                   x=x, y=y, z=p[6], autocontinue=int(bool(autocontinue)), mission_type=mission_type,
                   current=int(bool(current)))

    @property
    def is_global(self) -> bool:
        """True if x/y are latitude/longitude in degE7."""
        return self.frame in GLOBAL_FRAMES

    @property
    def is_here(self) -> bool:
        """True if x/y are the "current position" marker (INT32_MAX)."""
        return self.x == INT32_MAX and self.y == INT32_MAX

    @property
    def lat_deg(self) -> float | None:
        """Latitude in degrees for global frames, else None (also None for the "here" marker)."""
        return self.x / DEG_SCALE if self.is_global and not self.is_here else None

    @property
    def lon_deg(self) -> float | None:
        """Longitude in degrees for global frames, else None."""
        return self.y / DEG_SCALE if self.is_global and not self.is_here else None

    @property
    def north_m(self) -> float | None:
        """North in metres for MAV_FRAME_LOCAL_NED, else None."""
        return self.x / LOCAL_SCALE if self.frame in LOCAL_FRAMES else None

    @property
    def east_m(self) -> float | None:
        """East in metres for MAV_FRAME_LOCAL_NED, else None."""
        return self.y / LOCAL_SCALE if self.frame in LOCAL_FRAMES else None

    def params7(self) -> tuple:
        """The 7 params in human units (inverse of `from_params`; "here" gives NaN, NaN)."""
        if self.frame in GLOBAL_FRAMES:
            p5, p6 = (math.nan, math.nan) if self.is_here else (self.x / DEG_SCALE, self.y / DEG_SCALE)
        elif self.frame in SCALED_LOCAL_FRAMES:
            p5, p6 = (math.nan, math.nan) if self.is_here else (self.x / LOCAL_SCALE, self.y / LOCAL_SCALE)
        else:
            p5, p6 = float(self.x), float(self.y)
        return (self.param1, self.param2, self.param3, self.param4, p5, p6, self.z)

    def replace(self, **changes) -> "MissionItem":
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)

    def describe(self) -> str:
        """Short text naming the item, for error messages."""
        return f"item {self.seq} ({command_name(self.command)}, {frame_name(self.frame)})"


def _encode_float_coord(v: float, scale: float) -> int:
    v = float(v)
    if math.isnan(v):
        return INT32_MAX
    s = v * scale
    if not math.isfinite(s) or not INT32_MIN <= round(s) <= INT32_MAX:
        raise ValueError(f"coordinate {v} does not fit the int32 field at scale {scale:g}")
    return int(round(s))


class Validation(NamedTuple):
    """Outcome of a check: `ok`, the MAV_MISSION_RESULT for the MISSION_ACK, a human reason (naming the item by
    its seq) and `detail`, the same reason without the item's name (for tools that number items their own way)."""
    ok: bool
    result: int
    reason: str
    detail: str = ""


OK = Validation(True, MAV.MAV_MISSION_ACCEPTED, "")


def _bad(result: int, reason: str, detail: str = "") -> Validation:
    return Validation(False, result, reason, detail or reason)


def _bad_item(item, result: int, detail: str) -> Validation:
    return Validation(False, result, f"{item.describe()}: {detail}", detail)


def _delay_rule(v: float) -> str | None:
    if v == -1:
        return "= -1 asks for a UTC time of day, which the simulated vehicle has no clock for; give seconds"
    return None if v >= 0 else f"= {v:g} s must be >= 0"


# the rules of `_PARAMS` for finite values: value -> None if it satisfies the rule, else the reason
_FINITE_RULES = {
    "any": lambda v: None,
    ">=0": lambda v: None if v >= 0 else f"= {v:g} must be >= 0",
    ">0": lambda v: None if v > 0 else f"= {v:g} must be > 0",
    "alt": lambda v: None if abs(v) <= MAX_ALT_M else f"= {v:g} m is not a plausible altitude",
    "int>=0": lambda v: None if v >= 0 and v.is_integer() else f"= {v:g} must be a non-negative integer",
    "repeat": lambda v: None if v >= -1 and v.is_integer() else
    f"= {v:g} must be a repeat count (an integer >= 0, -1 forever)",
    "delay": _delay_rule,
    "deg360": lambda v: None if 0 <= v <= 360 else f"= {v:g} deg must be in [0, 360]",
    "roimode": lambda v: None if v in (C.MAV_ROI_NONE, C.MAV_ROI_LOCATION) else
    f"= {v:g} must be MAV_ROI_NONE (0) or MAV_ROI_LOCATION (3)",
    "vertices": lambda v: None if v.is_integer() and v >= 3 else f"= {v:g} must be a vertex count >= 3",
    "speed": lambda v: None if v in (-1.0, -2.0) or 0 < v <= MAX_SPEED_MPS else
    f"= {v:g} m/s must be in (0, {MAX_SPEED_MPS:g}] or -1 (no change) / -2 (default)",
    "throttle": lambda v: None if v in (-1.0, -2.0) or 0 <= v <= 100 else f"= {v:g} % must be in [0, 100], -1 or -2",
}


def _check_param(rule: str, v: float) -> str | None:
    """None if `v` satisfies `rule`, else the reason."""
    if rule.endswith("|nan"):
        return None if math.isnan(v) else _check_param(rule[:-4], v)
    if rule == "empty":
        return "must not be infinite" if math.isinf(v) else None
    if rule == "nan":
        return None if not math.isinf(v) else "must be finite or NaN (default)"
    if math.isnan(v) or math.isinf(v):
        return f"is {v}; a number is required here (NaN is not a default for this param)"
    if rule in _FINITE_RULES:
        return _FINITE_RULES[rule](v)
    if rule.startswith("int") and ".." in rule:  # intLO..HI
        lo, hi = (int(s) for s in rule[3:].rsplit("..", 1))
        return None if v.is_integer() and lo <= v <= hi else f"= {v:g} must be an integer in {lo}..{hi}"
    raise AssertionError(rule)


def _frame_refusal(item: MissionItem) -> Validation | None:
    """Why `item`'s frame does not fit its command, or None."""
    cmd = item.command
    if item.frame in TERRAIN_FRAMES:
        return _bad_item(item, MAV.MAV_MISSION_UNSUPPORTED_FRAME,
                         "altitude above terrain needs terrain heights, which this vehicle has not got (no terrain "
                         "data offline); give the altitude relative to home or AMSL")
    if cmd in NO_POSITION:
        allowed = POSITION_FRAMES | {MAV.MAV_FRAME_MISSION}
    elif cmd in OPTIONAL_POSITION:
        allowed = GLOBAL_FRAMES | {MAV.MAV_FRAME_MISSION}
    else:
        allowed = POSITION_FRAMES
    if item.frame not in allowed:
        return _bad_item(item, MAV.MAV_MISSION_UNSUPPORTED_FRAME, "frame not supported (use "
                         + ("MAV_FRAME_MISSION or a global frame" if cmd in NO_POSITION | OPTIONAL_POSITION else
                            "MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, MAV_FRAME_GLOBAL_INT or MAV_FRAME_LOCAL_NED") + ")")
    return None


def _position_refusal(item: MissionItem) -> Validation | None:
    """Why `item`'s position (or its lack) is not acceptable, or None."""
    cmd = item.command
    positioned = cmd not in NO_POSITION and not (cmd in OPTIONAL_POSITION and item.frame == MAV.MAV_FRAME_MISSION)
    if cmd == C.MAV_CMD_DO_SET_HOME and item.frame == MAV.MAV_FRAME_MISSION and item.param1 != 1:
        return _bad_item(item, MAV.MAV_MISSION_UNSUPPORTED_FRAME,
                         "DO_SET_HOME to a location needs a global frame (or param1 = 1: the current position)")
    if cmd == C.MAV_CMD_DO_SET_ROI and item.frame == MAV.MAV_FRAME_MISSION and item.param1 == C.MAV_ROI_LOCATION:
        return _bad_item(item, MAV.MAV_MISSION_UNSUPPORTED_FRAME, "DO_SET_ROI to a location needs a global frame")
    if not positioned:
        return None
    if item.is_here:
        if cmd not in HERE_ALLOWED:
            return _bad_item(item, MAV.MAV_MISSION_INVALID_PARAM5_X, "a position is required (x/y = INT32_MAX)")
    elif item.frame in GLOBAL_FRAMES:
        if not -90 * DEG_SCALE <= item.x <= 90 * DEG_SCALE:
            return _bad_item(item, MAV.MAV_MISSION_INVALID_PARAM5_X,
                             f"latitude {item.x / DEG_SCALE:g} deg is outside [-90, 90]")
        if not -180 * DEG_SCALE <= item.y <= 180 * DEG_SCALE:
            return _bad_item(item, MAV.MAV_MISSION_INVALID_PARAM6_Y,
                             f"longitude {item.y / DEG_SCALE:g} deg is outside [-180, 180]")
    return None


def validate_item(item: MissionItem) -> Validation:
    """Is `item` acceptable to this autopilot? Returns (ok, MAV_MISSION_RESULT, reason, detail)."""
    if item.mission_type not in MISSION_TYPES:
        return _bad_item(item, MAV.MAV_MISSION_UNSUPPORTED, f"mission type {item.mission_type} is not supported")
    if item.command not in COMMANDS[item.mission_type]:
        return _bad_item(item, MAV.MAV_MISSION_UNSUPPORTED,
                         f"command not supported in a {MISSION_TYPE_NAMES[item.mission_type]} plan")
    refusal = _frame_refusal(item)
    if refusal is not None:
        return refusal
    rules = _R[item.command]
    for idx in (1, 2, 3, 4, 7):
        v = item.z if idx == 7 else getattr(item, f"param{idx}")
        why = _check_param(rules[idx], v)
        if why is not None:
            return _bad_item(item, _PARAM_RESULT[idx], f"param{idx} {why}")
    if item.command == C.MAV_CMD_DO_JUMP and item.param1 == item.seq:
        return _bad_item(item, MAV.MAV_MISSION_INVALID_PARAM1, "a DO_JUMP cannot jump to itself")
    refusal = _position_refusal(item)
    return OK if refusal is None else refusal


def validate_sequence(items: Sequence[MissionItem], complete: bool = True) -> tuple[Validation, int]:
    """Checks across items: seq numbering, polygon vertex runs, at most one fence return point.

    Returns (validation, seq of the offending item or -1). With `complete=False` (a prefix still being uploaded)
    an open polygon at the end is not an error yet.
    """
    run = None  # (command, vertex count, first seq, inclusion group) of the polygon being read
    returns = 0

    def short(start, n, got, at):
        return _bad(MAV.MAV_MISSION_INVALID_PARAM1,
                    f"polygon starting at item {start} declares {n} vertices, but {got} follow"), at

    for i, it in enumerate(items):
        if it.seq != i:
            return _bad(MAV.MAV_MISSION_INVALID_SEQUENCE, f"item at position {i} has seq {it.seq}"), i
        if complete and it.command == C.MAV_CMD_DO_JUMP and not it.param1 < len(items):
            return _bad_item(it, MAV.MAV_MISSION_INVALID_PARAM1,
                             f"jumps to item {it.param1:g}, which is not in the {len(items)}-item mission"), i
        if it.command == MAV.MAV_CMD_NAV_FENCE_RETURN_POINT:
            returns += 1
            if returns > 1:
                return _bad(MAV.MAV_MISSION_INVALID, f"{it.describe()}: a fence has at most one return point"), i
        if it.command in POLYGON_VERTICES:
            n = int(it.param1) if math.isfinite(it.param1) else 0
            group = it.param2 if it.command == MAV.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION else 0.0
            if run is None:
                run = (it.command, n, i, group)
            elif it.command != run[0] or n != run[1]:
                return short(run[2], run[1], i - run[2], i)
            elif group != run[3]:
                return _bad(MAV.MAV_MISSION_INVALID_PARAM2,
                            f"{it.describe()}: inclusion group differs within the polygon starting at item "
                            f"{run[2]}"), i
            if i - run[2] + 1 == run[1]:
                run = None
        elif run is not None:
            return short(run[2], run[1], i - run[2], i)
    if complete and run is not None:
        return short(run[2], run[1], len(items) - run[2], len(items) - 1)
    return OK, -1


def validate_all(items: Iterable[MissionItem]) -> tuple[Validation, int]:
    """`validate_item` on each item, then `validate_sequence`; the first failure and its seq, or (OK, -1)."""
    items = list(items)
    for it in items:
        v = validate_item(it)
        if not v.ok:
            return v, it.seq
    return validate_sequence(items)
