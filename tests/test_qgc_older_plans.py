"""QGroundControl's plan formats as QGroundControl reads them, the older ones included: items with a `coordinate`
and 4 `params` (MissionItem::load's version-2 form, in QGroundControl's own unit-test plans), version-1 items
(`"type": "missionItem"`, `param1`..`param4`), a version-1 `geoFence` with its one `polygon`, version-1 rally
points, the `.mission` files before plans, QGC WPL 110/120 text files; a bad older plan gets one line naming the item
and what to fix. The test plans in tests/data/ are written in those forms; the oracle is QGroundControl's rule (the
coordinate becomes params 5-7, a doJumpId the target's sequence number) applied by hand to each item below. Across
the processes: the older-format plan uploads with `l1quad-ground mission upload` and flies to its landing."""
from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from numpy.testing import assert_allclose

from ground.plans.planfile import PlanError, read_plan, to_qgc_plan
from l1quad.mavlink.mav import MAV
from l1quad.mavlink.mission import FENCE, RALLY

DATA = Path(__file__).resolve().parent / "data"
ROOT = DATA.parents[1]
COORDINATE_PLAN = DATA / "qgc_coordinate_items.plan"
HOME = (47.397742, 8.545594, 488.0)
DEG_E7 = 0.5e-7  # the wire's coordinates are integer degrees x 1e7: rounding to the nearest


def test_coordinate_items_become_params_5_to_7_after_the_4_params():
    doc = json.loads(COORDINATE_PLAN.read_text())
    plan = read_plan(str(COORDINATE_PLAN))
    raw = doc["mission"]["items"]
    assert len(plan.mission) == len(raw)
    for it, r in zip(plan.mission, raw):
        assert (it.command, it.frame) == (r["command"], r["frame"])
        expect = [math.nan if v is None else v for v in r["params"] + r["coordinate"]]
        assert_allclose(it.params7(), expect, rtol=0, atol=DEG_E7, err_msg=str(r))
    assert math.isnan(plan.mission[0].param4)  # null: "not given" (the heading of MPC_YAW_MODE)
    assert plan.home == HOME


def test_a_version_1_geofence_polygon_is_the_keep_in_area_and_version_1_rally_points_read():
    doc = json.loads(COORDINATE_PLAN.read_text())
    plan = read_plan(str(COORDINATE_PLAN))
    verts = doc["geoFence"]["polygon"]
    assert [it.command for it in plan.fence] == [MAV.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION] * len(verts)
    assert all(it.mission_type == FENCE and it.param1 == len(verts) for it in plan.fence)
    assert_allclose([[it.lat_deg, it.lon_deg] for it in plan.fence], verts, rtol=0, atol=DEG_E7)
    (r,) = plan.rally
    assert r.mission_type == RALLY
    assert_allclose([r.lat_deg, r.lon_deg, r.z], doc["rallyPoints"]["points"][0], rtol=0, atol=DEG_E7)


def test_an_older_plan_round_trips_through_todays_form(tmp_path):
    """Written back as QGroundControl saves today (7 params, version-2 fence), it reads as the same items."""
    plan = read_plan(str(COORDINATE_PLAN))
    out = tmp_path / "today.plan"
    out.write_text(json.dumps(to_qgc_plan(plan.mission, plan.fence, plan.rally, plan.home)))
    again = read_plan(str(out))
    assert (again.mission, again.fence, again.rally, again.home) == (plan.mission, plan.fence, plan.rally, plan.home)


def test_qgroundcontrols_own_empty_version_1_fence_and_rally_are_empty(tmp_path):
    """QGroundControl's SectionTest.plan form: `"geoFence": {"polygon": [], "version": 1}`."""
    doc = json.loads(COORDINATE_PLAN.read_text())
    doc["geoFence"] = {"polygon": [], "version": 1}
    doc["rallyPoints"] = {"points": [], "version": 1}
    p = tmp_path / "section.plan"
    p.write_text(json.dumps(doc))
    plan = read_plan(str(p))
    assert plan.fence == [] and plan.rally == [] and len(plan.mission) == 5


def test_a_version_1_breach_return_without_altitude_is_at_homes_height(tmp_path):
    doc = json.loads(COORDINATE_PLAN.read_text())
    doc["geoFence"]["breachReturn"] = [47.3978, 8.5457]  # QGroundControl 3.2 saved [lat, lon]
    p = tmp_path / "br.plan"
    p.write_text(json.dumps(doc))
    ret = read_plan(str(p)).fence[-1]
    assert ret.command == MAV.MAV_CMD_NAV_FENCE_RETURN_POINT and ret.frame == MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    assert_allclose([ret.lat_deg, ret.lon_deg, ret.z], [47.3978, 8.5457, 0.0], rtol=0, atol=DEG_E7)


def test_a_mission_file_of_before_plans_reads_with_its_jump_and_home():
    """QGroundControl's OldFileFormat.mission form: the mission object alone, version 2, coordinate items."""
    doc = json.loads((DATA / "qgc_old_format.mission").read_text())
    plan = read_plan(str(DATA / "qgc_old_format.mission"))
    assert plan.fence == [] and plan.home == HOME
    assert [it.command for it in plan.mission] == [r["command"] for r in doc["items"]]
    jump = plan.mission[3]
    assert jump.command == MAV.MAV_CMD_DO_JUMP and (jump.param1, jump.param2) == (1, 1)  # doJumpId 2 -> item 1
    assert_allclose(plan.mission[2].params7(), [2, 0, 0, 0, 47.397922, 8.545861, 12], rtol=0, atol=DEG_E7)


def test_version_1_items_with_param_keys_and_a_home_item_read():
    """A version-1 mission file ("1.0"): `"type": "missionItem"`, `param1`..`param4`, the home as an item."""
    plan = read_plan(str(DATA / "qgc_version1.mission"))
    assert plan.home == HOME
    assert [it.command for it in plan.mission] == [MAV.MAV_CMD_NAV_TAKEOFF, MAV.MAV_CMD_NAV_WAYPOINT,
                                                   MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH]
    assert_allclose(plan.mission[1].params7(), [3, 0, 0, 90, 47.397922, 8.545594, 8], rtol=0, atol=DEG_E7)


def _wpl(tmp_path, version, rows):
    p = tmp_path / "m.waypoints"
    p.write_text(f"QGC WPL {version}\n" + "".join("\t".join(str(v) for v in r) + "\n" for r in rows))
    return str(p)


def test_qgc_wpl_110_has_its_home_first_and_120_none():
    plan = read_plan(str(ROOT / "examples" / "mission.waypoints"))
    rows = [line.split("\t") for line in (ROOT / "examples" / "mission.waypoints").read_text().splitlines()[1:]]
    assert plan.home == tuple(float(v) for v in rows[0][8:11])
    assert [it.command for it in plan.mission] == [int(r[3]) for r in rows[1:]]
    assert_allclose([[it.lat_deg, it.lon_deg, it.z] for it in plan.mission],
                    [[float(v) for v in r[8:11]] for r in rows[1:]], rtol=0, atol=DEG_E7)


@pytest.mark.parametrize("version, target, expect", [("110", 2, 1), ("120", 1, 1)])
def test_a_wpl_jump_keeps_its_target_whether_the_file_has_a_home_or_not(tmp_path, version, target, expect):
    """110 numbers the home 0 (the jump's target one less without it), 120 from the first real item."""
    wp = [0, 0, 3, 16, 0, 0, 0, 0, 47.3979, 8.5456, 5, 1]
    rows = [[0, 1, 0, 16, 0, 0, 0, 0, *HOME, 1]] if version == "110" else []
    rows += [[0, 0, 3, 22, 0, 0, 0, 0, *HOME[:2], 5, 1], wp, wp, [0, 0, 2, 177, target, 2, 0, 0, 0, 0, 0, 1]]
    plan = read_plan(_wpl(tmp_path, version, rows))
    assert plan.mission[-1].command == MAV.MAV_CMD_DO_JUMP and plan.mission[-1].param1 == expect
    assert plan.home == (HOME if version == "110" else None)


def _broken(tmp_path, mutate, name="old.plan"):
    doc = json.loads(COORDINATE_PLAN.read_text())
    mutate(doc)
    p = tmp_path / name
    p.write_text(json.dumps(doc))
    return str(p)


@pytest.mark.parametrize("mutate, expect", [
    (lambda d: d["mission"]["items"][2].__setitem__("params", [0, 0, 0, None, 0, 0, 0]),
     r"mission item 3: with a coordinate \[lat, lon, alt\], params must be the 4 numbers param1..param4"),
    (lambda d: d["mission"]["items"][2].__setitem__("coordinate", [47.3979, 8.5456]),
     r"mission item 3: coordinate must be \[lat, lon, alt\]"),
    (lambda d: d["mission"]["items"][2].pop("coordinate"),
     r"mission item 3: params must be a list of 7 numbers \(null for none\), or of 4 with a coordinate"),
    (lambda d: d["mission"]["items"][2]["coordinate"].__setitem__(0, 147.0),
     r"mission item 3 \(MAV_CMD_NAV_WAYPOINT\): .*147|latitude"),
    (lambda d: d["mission"]["items"][0].update(type="missionItem", params=None, param1=0, param2=0, param4=0)
     or d["mission"]["items"][0].pop("params"),
     r"mission item 1: an older item needs param1..param4; param3 is missing"),
    (lambda d: d["geoFence"].__setitem__("polygon", [[47.3979, 8.5456], [47.398, 8.5456]]),
     r"geofence polygon 1: a polygon needs at least 3 vertices"),
    (lambda d: d.__setitem__("version", 2), r"file version 2 is not one QGroundControl reads \(Plan files are "
                                            r"version 1\)"),
    (lambda d: d["mission"].__setitem__("plannedHomePosition", {"type": "missionItem", "coordinate": [47, 8]}),
     r"mission.plannedHomePosition: coordinate must be \[lat, lon, alt\]"),
])
def test_a_bad_older_plan_gets_one_line_naming_the_item(tmp_path, mutate, expect):
    path = _broken(tmp_path, mutate)
    with pytest.raises(PlanError, match=expect) as exc:
        read_plan(path)
    assert str(exc.value).startswith(path) and "\n" not in str(exc.value)


@pytest.mark.parametrize("text, expect", [
    ("QGC WPL 130\n", r"its first line must be 'QGC WPL 110' or 'QGC WPL 120'"),
    ("QGC WPL 120\n0\t0\t3\t16\t0\t0\t0\t0\t47.39\t8.54\n", r"line 2: expected 12 fields"),
    ("QGC WPL 120\n0\t0\t3\t16\t0\t0\t0\t0\t47.39\t8.54\tfive\t1\n", r"line 2: every field must be a number"),
    ("QGC WPL 120\n\n0\t0\t3\t16\t0\t0\t0\t0\t147.39\t8.54\t5\t1\n", r"line 3 \(MAV_CMD_NAV_WAYPOINT\): .*147"),
])
def test_a_bad_wpl_file_names_the_line(tmp_path, text, expect):
    p = tmp_path / "bad.waypoints"
    p.write_text(text)
    with pytest.raises(PlanError, match=expect):
        read_plan(str(p))


@pytest.mark.integration
@pytest.mark.slow
def test_an_older_format_plan_near_home_uploads_and_flies_across_the_processes(tmp_path):
    """`l1quad sitl` + `l1quad-ground mission upload` of the coordinate-item plan + arm and start: every item
    reached in order, at the older DO_CHANGE_SPEED's 3 m/s (not the default 5), landed and disarmed at its LAND
    coordinate."""
    import os
    import threading
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil
    from testing.sitlproc import SitlProcess, free_udp_port
    from l1quad import geo
    from test_sitl_mission import arm_and_start, ground

    plan = read_plan(str(COORDINATE_PLAN))
    p_ground, p_monitor = free_udp_port(), free_udp_port()
    log = tmp_path / "sitl.log"
    track, speeds, reached, disarmed = [], [], [], threading.Event()
    stop = threading.Event()
    mon = mavutil.mavlink_connection(f"udpin:127.0.0.1:{p_monitor}", source_system=254, dialect="common")

    def monitor():
        armed_seen = False
        while not stop.is_set():
            m = mon.recv_match(blocking=True, timeout=0.2)
            if m is None or m.get_srcComponent() != 1:
                continue
            t = m.get_type()
            if t == "LOCAL_POSITION_NED":
                track.append((m.x, m.y, -m.z))
                speeds.append(math.hypot(m.vx, m.vy))
            elif t == "MISSION_ITEM_REACHED":
                reached.append(m.seq)
            elif t == "HEARTBEAT":
                armed = bool(m.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED)
                armed_seen |= armed
                if armed_seen and not armed:
                    disarmed.set()
    thread = threading.Thread(target=monitor, daemon=True)
    with SitlProcess([p_ground, p_monitor], speed=6.0, log=log):
        thread.start()
        try:
            up = ground(p_ground, "mission", "upload", str(COORDINATE_PLAN))
            assert up.returncode == 0, up.stdout + up.stderr
            assert f"mission: {len(plan.mission)} items uploaded" in up.stdout and "fence: 4 items" in up.stdout
            arm_and_start(p_ground)
            assert disarmed.wait(120.0), f"no landing: reached {reached}\n{log.read_text()[-1500:]}"
        finally:
            stop.set()
            thread.join(2.0)
            mon.close()
    assert reached == list(range(len(plan.mission)))
    land = plan.mission[-1]
    n, e, _ = geo.geodetic_to_ned(land.lat_deg, land.lon_deg, HOME[2], HOME)
    end = track[-1]
    assert math.hypot(end[0] - n, end[1] - e) < 1.0 and abs(end[2]) < 0.3  # PX4's landing at its coordinate
    assert 2.5 < max(speeds) < 4.0  # the item's 3 m/s, well clear of MPC_XY_CRUISE's 5 (a misread param2)
