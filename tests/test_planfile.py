"""Plan files: QGroundControl .plan and our TOML waypoint file -> MissionItem lists, with clear errors."""
from __future__ import annotations

import copy
import json
import math

import pytest

from ground.plans.planfile import PlanError, load, read_plan, to_qgc_plan
from l1quad.mavlink.mav import MAV
from l1quad.mavlink.mission import FENCE, INT32_MAX, MISSION, RALLY, validate_item

HOME = [47.397742, 8.545594, 488.0]

QGC_PLAN = {
    "fileType": "Plan",
    "groundStation": "QGroundControl",
    "version": 1,
    "mission": {
        "cruiseSpeed": 15, "firmwareType": 12, "hoverSpeed": 5, "vehicleType": 2, "version": 2,
        "plannedHomePosition": HOME,
        "items": [
            {"AMSLAltAboveTerrain": None, "Altitude": 10, "AltitudeMode": 1, "autoContinue": True, "command": 22,
             "doJumpId": 1, "frame": 3, "params": [0, 0, 0, None, 47.397742, 8.545594, 10], "type": "SimpleItem"},
            {"autoContinue": True, "command": 178, "doJumpId": 2, "frame": 2, "params": [1, 3, -1, 0, 0, 0, 0],
             "type": "SimpleItem"},
            {"AMSLAltAboveTerrain": None, "Altitude": 10, "AltitudeMode": 1, "autoContinue": True, "command": 16,
             "doJumpId": 3, "frame": 3, "params": [2, 0.5, 0, None, 47.398, 8.5456, 12], "type": "SimpleItem"},
            {"autoContinue": True, "command": 19, "doJumpId": 4, "frame": 3,
             "params": [5, 0, 0, None, 47.3982, 8.5459, 12], "type": "SimpleItem"},
            {"autoContinue": True, "command": 20, "doJumpId": 5, "frame": 2, "params": [0, 0, 0, 0, 0, 0, 0],
             "type": "SimpleItem"},
        ],
    },
    "geoFence": {
        "version": 2,
        "circles": [
            {"circle": {"center": [47.3977, 8.5456], "radius": 120.0}, "inclusion": True, "version": 1},
            {"circle": {"center": [47.3979, 8.5457], "radius": 4.5}, "inclusion": False, "version": 1},
        ],
        "polygons": [
            {"inclusion": False, "version": 1,
             "polygon": [[47.3981, 8.5450], [47.3981, 8.5452], [47.3983, 8.5452], [47.3983, 8.5450]]},
        ],
    },
    "rallyPoints": {"version": 2, "points": [[47.3975, 8.5455, 20.0]]},
}


def write_json(tmp_path, doc, name="test.plan"):
    p = tmp_path / name
    p.write_text(json.dumps(doc))
    return str(p)


def test_qgc_plan_parses_mission_fence_rally_home(tmp_path):
    path = write_json(tmp_path, QGC_PLAN)
    plan = read_plan(path)
    m = plan.mission
    assert [i.command for i in m] == [22, 178, 16, 19, 20]
    assert [i.seq for i in m] == list(range(5)) and all(i.mission_type == MISSION for i in m)
    assert m[0].current == 1 and m[1].current == 0
    assert m[0].frame == MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT and m[0].x == 473977420 and m[0].y == 85455940
    assert math.isnan(m[0].param4) and m[0].z == 10.0
    assert (m[1].frame, m[1].param1, m[1].param2, m[1].param3) == (MAV.MAV_FRAME_MISSION, 1, 3, -1)
    assert (m[2].param1, m[2].param2, m[2].lat_deg, m[2].z) == (2, 0.5, pytest.approx(47.398), 12)
    assert all(validate_item(i).ok for i in m)
    f = plan.fence
    assert [i.command for i in f] == [5003, 5004, 5002, 5002, 5002, 5002]
    assert all(i.mission_type == FENCE for i in f) and [i.seq for i in f] == list(range(6))
    assert f[0].param1 == 120.0 and f[1].param1 == 4.5 and f[1].lat_deg == pytest.approx(47.3979)
    assert {i.param1 for i in f[2:]} == {4.0}
    assert [(r.command, r.mission_type, r.z) for r in plan.rally] == [(MAV.MAV_CMD_NAV_RALLY_POINT, RALLY, 20.0)]
    assert plan.home == tuple(HOME)
    mission, fence = load(path)
    assert mission == m and fence == f


def test_qgc_round_trip_through_writer(tmp_path):
    plan = read_plan(write_json(tmp_path, QGC_PLAN))
    doc = to_qgc_plan(plan.mission, plan.fence, plan.rally, plan.home)
    again = read_plan(write_json(tmp_path, doc, "again.plan"))
    assert again.mission == plan.mission and again.fence == plan.fence and again.rally == plan.rally


def broken(mutate):
    doc = copy.deepcopy(QGC_PLAN)
    mutate(doc)
    return doc


@pytest.mark.parametrize("mutate,expect", [
    (lambda d: d["mission"]["items"][2].__setitem__("params", [0, 0, 0, 0, 47.0, 8.0]),
     r"mission item 3: params must be a list of 7"),
    (lambda d: d["mission"]["items"][2]["params"].__setitem__(4, 900.0),
     r"mission item 3 \(MAV_CMD_NAV_WAYPOINT\): .*latitude|mission item 3.*900"),
    (lambda d: d["mission"]["items"][1].__setitem__("command", 31),
         r"mission item 2 \(MAV_CMD_NAV_LOITER_TO_ALT\): command not supported in a mission plan$"),
    (lambda d: d["mission"]["items"][2].__setitem__("frame", 4),
     r"mission item 3 .*frame not supported"),
    (lambda d: d["mission"]["items"][0].pop("command"), r"mission item 1: missing 'command'"),
    (lambda d: d["mission"]["items"][2]["params"].__setitem__(0, "two"), r"params\[0\] must be a number"),
    (lambda d: d["geoFence"]["circles"][1]["circle"].__setitem__("radius", 0), r"geofence circle 2: radius 0"),
    (lambda d: d["geoFence"]["polygons"][0].__setitem__("polygon", [[47.0, 8.0], [47.1, 8.0]]),
     r"geofence polygon 1: a polygon needs at least 3 vertices"),
    (lambda d: d["geoFence"]["circles"][0]["circle"].__setitem__("center", [47.0, 200.0]),
     r"geofence circle 1: center: longitude 200"),
    (lambda d: d["mission"]["items"].append({"type": "ComplexItem", "complexItemType": "survey"}),
     r"mission item 6 \(survey\): complex item 'survey' has no generated items"),
    (lambda d: d.__setitem__("fileType", "GeoFence"), r"not a QGroundControl plan"),
])
def test_bad_qgc_plans_name_file_and_item(tmp_path, mutate, expect):
    path = write_json(tmp_path, broken(mutate))
    with pytest.raises(PlanError, match=expect) as exc:
        read_plan(path)
    assert str(exc.value).startswith(path)


def test_unreadable_files(tmp_path):
    with pytest.raises(PlanError, match="no such file"):
        load(str(tmp_path / "missing.plan"))
    bad = tmp_path / "bad.plan"
    bad.write_text("{not json")
    with pytest.raises(PlanError, match=r"bad.plan: not a JSON plan file"):
        load(str(bad))
    with pytest.raises(PlanError, match="unknown plan file type .kml"):
        load(str(tmp_path / "x.kml"))
    t = tmp_path / "bad.toml"
    t.write_text("[[waypoint]\nlat = 1")
    with pytest.raises(PlanError, match=r"bad.toml: not valid TOML"):
        load(str(t))


def test_complex_item_with_generated_items_is_flattened(tmp_path):
    doc = copy.deepcopy(QGC_PLAN)
    sub = [{"autoContinue": True, "command": 16, "frame": 3, "params": [0, 0, 0, None, 47.3985 + k * 1e-4, 8.5456,
                                                                         15], "type": "SimpleItem"}
           for k in range(3)]
    doc["mission"]["items"].insert(4, {"type": "ComplexItem", "complexItemType": "survey",
                                       "TransectStyleComplexItem": {"Items": sub}})
    m = read_plan(write_json(tmp_path, doc)).mission
    assert [i.command for i in m] == [22, 178, 16, 19, 16, 16, 16, 20] and m[-1].seq == 7


TOML_GLOBAL = """
takeoff_alt_m = 8.0
speed_mps = 2.5
end = "land"

[[waypoint]]
lat = 47.3977
lon = 8.5456
alt_m = 8.0
hold_s = 1.0
accept_radius_m = 0.5

[[waypoint]]
lat = 47.3980
lon = 8.5460
alt_m = 10.0
yaw_deg = 90.0

[[obstacle]]
lat = 47.3978
lon = 8.5458
radius_m = 2.0

[[keep_in]]
lat = 47.3977
lon = 8.5456
radius_m = 200.0
"""


def test_toml_global(tmp_path):
    p = tmp_path / "wp.toml"
    p.write_text(TOML_GLOBAL)
    mission, fence = load(str(p))
    assert [i.command for i in mission] == [22, 178, 16, 16, 21]
    take, speed, w1, w2, land = mission
    assert take.is_here and take.z == 8.0 and take.frame == MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    assert (speed.param1, speed.param2) == (1, 2.5)
    assert (w1.param1, w1.param2, w1.x, w1.z) == (1.0, 0.5, 473977000, 8.0) and math.isnan(w1.param4)
    assert w2.param4 == 90.0 and (land.x, land.y) == (w2.x, w2.y)
    assert [(f.command, f.param1) for f in fence] == [(5004, 2.0), (5003, 200.0)]
    assert all(validate_item(i).ok for i in mission + fence)


def test_toml_local(tmp_path):
    p = tmp_path / "local.toml"
    p.write_text("""
takeoff_alt_m = 5.0
end = "rtl"
[[waypoint]]
north_m = 10.0
east_m = -2.5
up_m = 5.0
[[obstacle]]
north_m = 5.0
east_m = 0.0
radius_m = 1.0
""")
    mission, fence = load(str(p))
    take, w, rtl = mission
    assert take.frame == MAV.MAV_FRAME_LOCAL_NED and (take.x, take.y, take.z) == (INT32_MAX, INT32_MAX, -5.0)
    assert (w.frame, w.x, w.y, w.z, w.north_m, w.east_m) == (MAV.MAV_FRAME_LOCAL_NED, 100000, -25000, -5.0,
                                                             10.0, -2.5)
    assert rtl.command == MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH and rtl.frame == MAV.MAV_FRAME_MISSION
    assert fence[0].frame == MAV.MAV_FRAME_LOCAL_NED and fence[0].x == 50000


@pytest.mark.parametrize("text,expect", [
    ("[[waypoint]]\nlat = 47.0\nlon = 8.0\n", r"waypoint 1: .*alt_m"),
    ("[[waypoint]]\nlat = 47.0\nlon = 8.0\nalt_m = 5\nspeed = 3\n", r"waypoint 1: unknown key 'speed'"),
    ("[[waypoint]]\nlat = 97.0\nlon = 8.0\nalt_m = 5\n", r"waypoint 1: latitude 97"),
    ("[[waypoint]]\nnorth_m = 1.0\nup_m = 5\n", r"waypoint 1: local positions need both"),
    ("[[waypoint]]\nlat = 47.0\nlon = 8.0\nalt_m = 5\n[[obstacle]]\nnorth_m = 1\neast_m = 1\nradius_m = 1\n",
     r"mixes global"),
    ("[[obstacle]]\nlat = 47.0\nlon = 8.0\nradius_m = -1\n", r"obstacle 1: radius_m = -1"),
    ("[[obstacle]]\nlat = 47.0\nlon = 8.0\n", r"obstacle 1: missing radius_m"),
    ("end = \"crash\"\n", r"end = 'crash'"),
    ("waypoints = []\n", r"unknown key 'waypoints'"),
    ("speed_mps = 500\n", r"speed_mps: .*m/s"),
    ("[[waypoint]]\nlat = 47.0\nlon = 8.0\nalt_m = 5\nhold_s = -1\n", r"waypoint 1.*param1"),
])
def test_bad_toml_names_file_and_item(tmp_path, text, expect):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(PlanError, match=expect) as exc:
        load(str(p))
    assert str(exc.value).startswith(str(p))


@pytest.mark.parametrize("name", ["circle", "wind", "avoidance", "damage"])
def test_a_scenario_file_uploads_the_plans_the_run_flies(name):
    """`mission upload` of a scenario file (its plan tables alone, no numba) gives the mission and fence that
    `l1quad run` delivers from the fully resolved scenario (`ground.missions.scenario_plans`)."""
    from pathlib import Path
    from ground import missions, scenario
    path = str(Path(__file__).resolve().parents[1] / "scenarios" / f"{name}.toml")
    mission, fence, _ = missions.scenario_plans(scenario.load(path))
    assert load(path) == (mission, fence)


@pytest.mark.parametrize("text, expect", [
    ("duration_s = -1.0\n[reference]\nradius_m = 5.0\n", "duration_s = -1.0: must be a number of seconds >= 0"),
    ("duration_s = 'long'\n[reference]\nradius_m = 5.0\n", "duration_s = 'long'"),
    ("[reference]\nradius_m = -5.0\n", "reference.radius_m"),
    ("[reference]\nradius_m = 5.0\n[[obstacles]]\nradius_m = 'big'\n", r"obstacles\[0\].radius_m"),
    ("[reference]\nradius_m = 5.0\nspeed = 3\n", "reference.speed"),
    ("[reference]\nradius_m = 5.0\n[guidance]\nc_s = 1\n", "guidance.c_s"),
    ("reference = 1\nwind = 3\n", "unknown key wind"),
])
def test_a_scenario_file_with_a_bad_plan_table_is_refused(tmp_path, text, expect):
    """The tables a scenario's plans are made of are checked before any vehicle is contacted: one line naming the
    file and the key."""
    p = tmp_path / "sc.toml"
    p.write_text(text)
    with pytest.raises(PlanError, match=expect) as exc:
        load(str(p))
    assert str(exc.value).startswith(f"{p}: a scenario file that does not load: {p}")
