"""QGC WPL text files (`.waypoints`, `.txt`) -> a `Plan`, as QGroundControl's MissionController::_loadTextMissionFile
reads them (MAVProxy's `wp save` and Mission Planner write them too).

The first line is `QGC WPL 110` (the first item is the home position, ArduPilot's convention) or `QGC WPL 120`
(QGroundControl's older files: no home). Each further line is one item, 12 fields separated by tabs (or spaces):
seq, current, frame, command, param1..param7 (param5/6 degrees in global frames), autocontinue. The home of a 110
file becomes `Plan.home`, not an item (PX4 style: item 0 is the first real item); a DO_JUMP's param1, a sequence
number in the file's own numbering, is moved with it (110: one less, as QGroundControl does when it leaves the home
out of an upload to PX4; 120 files number from the first real item already). Every item is checked as those of a
`.plan` (`ground.plans.plan_common._checked`), and an error names the file and the line.
"""
from __future__ import annotations

import math

from l1quad.mavlink.mav import MAV
from l1quad.mavlink.mission import MISSION, MissionItem, command_name
from ground.plans.plan_common import Plan, PlanError, _checked

FIELDS = 12
VERSIONS = {"110": True, "120": False}  # version -> its first item is the home position


def read_wpl(path: str) -> Plan:
    """Parse a QGC WPL 110/120 file (module docstring)."""
    try:
        with open(path, encoding="utf-8") as fh:
            lines = fh.read().splitlines()
    except FileNotFoundError:
        raise PlanError(f"{path}: no such file") from None
    except UnicodeDecodeError as exc:
        raise PlanError(f"{path}: not a QGC WPL text file: {exc}") from None
    head = lines[0].split() if lines else []
    if len(head) != 3 or head[:2] != ["QGC", "WPL"] or head[2] not in VERSIONS:
        raise PlanError(f"{path}: not a QGC WPL file: its first line must be 'QGC WPL 110' or 'QGC WPL 120'")
    has_home = VERSIONS[head[2]]
    rows = [(n, line.split()) for n, line in enumerate(lines[1:], start=2) if line.strip()]
    home = None
    if has_home and rows:
        n, f = rows.pop(0)
        p = _values(f, path, n)
        home = (p[8], p[9], p[10])
    items, names = [], []
    for n, f in rows:
        p = _values(f, path, n)
        command, frame = int(p[3]), int(p[2])
        params = p[4:11]
        name = f"line {n} ({command_name(command)})"
        if command == MAV.MAV_CMD_DO_JUMP and has_home and math.isfinite(params[0]):
            params[0] -= 1  # the home left out: every sequence number one less
        try:
            items.append(MissionItem.from_params(len(items), command, frame, params, mission_type=MISSION,
                                                 autocontinue=bool(p[11]), current=not items))
        except ValueError as exc:
            raise PlanError(f"{path}: {name}: {exc}") from None
        names.append(name)
    return Plan(_checked(items, path, "mission", names), [], [], home)


def _values(fields: list, path: str, n: int) -> list:
    """The 12 numbers of line `n`; PlanError naming the line otherwise."""
    if len(fields) != FIELDS:
        raise PlanError(f"{path}: line {n}: expected {FIELDS} fields (seq, current, frame, command, param1..param7, "
                        f"autocontinue), got {len(fields)}")
    try:
        out = [float(x) for x in fields]
    except ValueError:
        raise PlanError(f"{path}: line {n}: every field must be a number") from None
    for k in (0, 1, 2, 3, 11):
        if not out[k].is_integer():
            raise PlanError(f"{path}: line {n}: field {k + 1} must be an integer, got {fields[k]}")
    return out
