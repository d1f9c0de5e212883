"""Mission feasibility as PX4 checks it (`autopilot.navigator.feasibility`), without processes: the distances against an
independent great-circle oracle and the local frame's own geometry, each check with its item, distance and limit,
the paper's scenarios feasible, and the refusal at start through the commander and the ground-station server
(the STATUSTEXTs, the COMMAND_ACK, the MISSION_ACK of an upload)."""
from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from autopilot.navigator import feasibility
from autopilot.commander import Commander
from autopilot.gcs.server import GcsServer, parameter_table
from autopilot.flight import Autopilot
from autopilot.laws.params import ControllerParams
from autopilot.navigator.trajectory import MissionTrajectory
from ground import missions, scenario
from ground.plans import planfile
from l1quad import geo
from l1quad.mavlink.mav import MAV
from l1quad.mavlink.mission import FENCE, MISSION, MissionItem, StatusTextAssembler

ROOT = Path(__file__).resolve().parents[1]
FAR_PLAN = ROOT / "tests" / "data" / "far_away.plan"  # SectionTest.plan-like: waypoints near Seattle
HOME = geo.DEFAULT_HOME  # Zurich, PX4 SITL's default home
REL = MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT
LOCAL = MAV.MAV_FRAME_LOCAL_NED
NAN = math.nan
R = geo.EARTH_RADIUS_M


def oracle_distance_m(lat1, lon1, lat2, lon2):
    """Great-circle distance by the angle between the points' unit vectors, atan2(|a x b|, a . b): another formula
    than the haversine under test, well conditioned at every separation."""
    def unit(lat, lon):
        la, lo = math.radians(lat), math.radians(lon)
        return np.array([math.cos(la) * math.cos(lo), math.cos(la) * math.sin(lo), math.sin(la)])
    a, b = unit(lat1, lon1), unit(lat2, lon2)
    return R * math.atan2(np.linalg.norm(np.cross(a, b)), float(a @ b))


def wp(seq, north_m, east_m, up_m=5.0, command=MAV.MAV_CMD_NAV_WAYPOINT):
    """A local-frame item (metres from the origin, NED on the wire)."""
    return MissionItem.from_params(seq, command, LOCAL, [0, 0, 0, NAN, north_m, east_m, -up_m])


def gwp(seq, lat, lon, alt_m=5.0, command=MAV.MAV_CMD_NAV_WAYPOINT):
    return MissionItem.from_params(seq, command, REL, [0, 0, 0, NAN, lat, lon, alt_m])


def speed(seq, mps=3.0):
    return MissionItem.from_params(seq, MAV.MAV_CMD_DO_CHANGE_SPEED, MAV.MAV_FRAME_MISSION, [1, mps, -1, 0, 0, 0, 0])


def fence_circle(seq, north_m, east_m, radius_m, inclusion=False):
    cmd = MAV.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION if inclusion else MAV.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
    return MissionItem.from_params(seq, cmd, LOCAL, [radius_m, 0, 0, 0, north_m, east_m, 0], mission_type=FENCE)


def fence_polygon(first_seq, vertices_ne, inclusion=True):
    cmd = (MAV.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION if inclusion
           else MAV.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION)
    return [MissionItem.from_params(first_seq + k, cmd, LOCAL, [len(vertices_ne), 0, 0, 0, n, e, 0],
                                    mission_type=FENCE) for k, (n, e) in enumerate(vertices_ne)]


def metres(text):
    """The distance a message prints first, in metres ('8428 km' or '12 m')."""
    value, unit = re.search(r"(\d+) (km|m)\b", text).groups()
    return float(value) * (1000.0 if unit == "km" else 1.0)


# ---- the distance -------------------------------------------------------------------------------------------

@pytest.mark.parametrize("a, b", [((47.397742, 8.545594), (47.6333, -122.0903)),   # Zurich - Seattle
                                  ((47.397742, 8.545594), (47.397742, 8.555594)),  # 750 m east
                                  ((0.0, 179.9), (0.0, -179.9)),                   # across the date line
                                  ((89.9, 0.0), (89.9, 180.0)),                    # over the pole
                                  ((10.0, 20.0), (10.0000001, 20.0))])             # 1 cm
def test_great_circle_distance_against_the_vector_formula(a, b):
    # both are exact on the same sphere: they agree to rounding, a few eps relative; the cross product of nearly
    # parallel vectors loses digits to eps * R ~ 1e-9 m absolute
    assert_allclose(geo.distance_m(*a, *b), oracle_distance_m(*a, *b), rtol=1e-12, atol=1e-8)  # eps R


@pytest.mark.parametrize("north_m, east_m", [(900.0, 0.0), (0.0, 900.0), (-350.0, 620.0)])
def test_great_circle_distance_agrees_with_the_local_frame_near_home(north_m, east_m):
    lat, lon, _ = geo.ned_to_geodetic(north_m, east_m, 0.0, HOME)
    d = math.hypot(north_m, east_m)
    # the flat-earth frame and the sphere share the radius: along a meridian they agree exactly, along home's
    # parallel the great circle is shorter by ~d^3 tan^2(lat) / (24 R^2) (3e-6 m at 1 km); off both, the frame
    # scales east by home's cos(lat) where the point's differs: e^2 |n| tan(lat) / (d R) bounds that (its cm)
    tol = 1e-5 + east_m ** 2 * abs(north_m) * math.tan(math.radians(HOME[0])) / (d * R)
    assert_allclose(geo.distance_m(HOME[0], HOME[1], lat, lon), d, atol=tol)


# ---- MIS_DIST_1WP -------------------------------------------------------------------------------------------

def test_a_plan_thousands_of_km_away_is_refused_naming_item_distance_and_limit():
    items, fence = planfile.load(str(FAR_PLAN))
    r = feasibility.check(items, fence, vehicle_pos=(0.0, 0.0, 0.0), origin=HOME)
    assert len(r.errors) == 1, r.errors
    text = r.errors[0]
    first = items[0]  # the plan's takeoff, at Seattle: QGroundControl's "mission item 1"
    want = oracle_distance_m(HOME[0], HOME[1], first.lat_deg, first.lon_deg)
    assert text.startswith("mission item 1: ") and text.endswith(" km from the vehicle, beyond MIS_DIST_1WP 900 m")
    assert abs(metres(text) - want) <= 500.0  # printed in whole km


def test_the_limit_is_measured_from_the_vehicle_and_fails_at_the_limit():
    at = (100.0, 0.0, 0.0)  # the vehicle 100 m north of home (Z-up x is north)
    assert feasibility.check([wp(0, 999.5, 0.0)], vehicle_pos=at, origin=HOME).errors == ()  # 899.5 m away
    (text,) = feasibility.check([wp(0, 1000.4, 0.0)], vehicle_pos=at, origin=HOME).errors      # 900.4 m
    assert text == "mission item 1: 900 m from the vehicle, beyond MIS_DIST_1WP 900 m"
    (text,) = feasibility.check([wp(0, 0.0, 0.0)], vehicle_pos=(0.0, -2000.0, 0.0), origin=HOME).errors
    assert metres(text) == 2000.0  # 2 km east of home (Z-up y is west), the waypoint at home


def test_only_the_first_positioned_item_is_measured_and_zero_disables_it():
    items = [speed(0), wp(1, 10.0, 0.0), wp(2, 5000.0, 0.0)]  # far legs later are no first waypoint
    assert feasibility.check(items, vehicle_pos=(0.0, 0.0, 0.0), origin=HOME).errors == ()
    far = [speed(0), wp(1, 5000.0, 0.0)]
    (text,) = feasibility.check(far, vehicle_pos=(0.0, 0.0, 0.0), origin=HOME).errors
    assert text.startswith("mission item 2: 5000 m")  # the speed change has no position
    for off in (0.0, -1.0):
        assert feasibility.check(far, vehicle_pos=(0.0, 0.0, 0.0), origin=HOME, dist_1wp_m=off).errors == ()
    assert feasibility.check(far, vehicle_pos=(0.0, 0.0, 0.0), origin=HOME, dist_1wp_m=6000.0).errors == ()
    assert feasibility.check(far, vehicle_pos=None, origin=HOME).errors == ()  # no position yet: not checked


def test_the_parameter_is_px4s():
    meta = parameter_table().meta("MIS_DIST_1WP")
    assert (meta.default, meta.lo, meta.hi, meta.unit, meta.type) == (900.0, -1.0, 10000.0, "m",
                                                                        MAV.MAV_PARAM_TYPE_REAL32)


# ---- the fence ----------------------------------------------------------------------------------------------

def test_an_item_inside_an_exclusion_circle_is_named_with_its_distance_and_the_radius():
    fence = [fence_circle(0, 200.0, 0.0, 20.0), fence_circle(1, 40.0, 30.0, 10.0)]
    items = [wp(0, 10.0, 0.0), wp(1, 40.0, 24.0), wp(2, 200.0, 0.0)]  # item 2 is 6 m from circle 2's centre
    (text,) = feasibility.check(items, fence, vehicle_pos=(0.0, 0.0, 0.0), origin=HOME).errors
    assert text == "mission item 2: 6 m from the centre of geofence circle 2 (exclusion), within its radius 10 m"


def test_an_item_outside_an_inclusion_polygon_is_named_with_its_distance_outside():
    square = [(-50.0, -50.0), (-50.0, 50.0), (50.0, 50.0), (50.0, -50.0)]
    fence = fence_polygon(0, square)
    items = [wp(0, 10.0, 0.0), wp(1, 80.0, 20.0), wp(2, 90.0, 0.0)]
    (text,) = feasibility.check(items, fence, vehicle_pos=(0.0, 0.0, 0.0), origin=HOME).errors
    # the nearest edge is the north one, 30 m south of the item (the first of the two outside)
    assert text == "mission item 2: 30 m outside geofence polygon 1 (inclusion)"
    corner = feasibility.check([wp(0, 53.0, 54.0)], fence, vehicle_pos=(0.0, 0.0, 0.0), origin=HOME).errors[0]
    assert metres(corner) == 5.0  # to the corner (50, 50): a 3-4-5 triangle


def test_exclusion_polygon_and_inclusion_circle():
    fence = [fence_circle(0, 0.0, 0.0, 100.0, inclusion=True)]
    fence += fence_polygon(1, [(20.0, 20.0), (20.0, 40.0), (40.0, 40.0), (40.0, 20.0)], inclusion=False)
    (text,) = feasibility.check([wp(0, 25.0, 30.0)], fence, vehicle_pos=(0.0, 0.0, 0.0), origin=HOME).errors
    assert text == "mission item 1: inside geofence polygon 1 (exclusion), 5 m from its edge"
    (text,) = feasibility.check([wp(0, 0.0, 130.0)], fence, vehicle_pos=(0.0, 0.0, 0.0), origin=HOME).errors
    assert text == "mission item 1: 130 m from the centre of geofence circle 1 (inclusion), beyond its radius 100 m"
    assert feasibility.check([wp(0, 0.0, 60.0)], fence, vehicle_pos=(0.0, 0.0, 0.0), origin=HOME).errors == ()


def test_fence_distances_of_global_items_against_the_oracle():
    centre = (47.3980, 8.5460)
    fence = [MissionItem.from_params(0, MAV.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, MAV.MAV_FRAME_GLOBAL,
                                     [40.0, 0, 0, 0, *centre, 0], mission_type=FENCE)]
    item = gwp(0, 47.39812, 8.54620)
    (text,) = feasibility.check([item], fence, vehicle_pos=(0.0, 0.0, 0.0), origin=HOME).errors
    want = oracle_distance_m(item.lat_deg, item.lon_deg, *centre)
    assert abs(metres(text) - want) <= 0.5 and "within its radius 40 m" in text  # printed in whole metres


def test_waypoints_are_checked_not_the_path_so_the_papers_avoidance_circle_is_feasible():
    sc = scenario.load("avoidance")
    mission, fence, _ = missions.scenario_plans(sc)
    assert feasibility.check(mission, fence, vehicle_pos=(0.0, 0.0, 0.0), origin=sc.sim.home) == ((), ())
    # ... though the reference itself runs through the obstacle (the paper's point: the guidance avoids it)
    (centre, radius), = [((o.center_m[0], o.center_m[1]), o.radius_m) for o in sc.obstacles]
    ref = MissionTrajectory(mission, sc.sim.home, (0.0, 0.0, 0.0), 0.0, timed=True)
    closest = min(math.dist(ref.sample(t)[0][:2], centre) for t in np.arange(0.0, sc.duration_s, 0.01))
    assert closest < radius


@pytest.mark.parametrize("name", ["circle", "avoidance", "wind", "damage"])
def test_the_papers_scenarios_are_feasible(name):
    sc = scenario.load(name)
    mission, fence, _ = missions.scenario_plans(sc)
    assert feasibility.check(mission, fence, vehicle_pos=tuple(sc.sim.initial.pos_m), origin=sc.sim.home,
                             home=sc.sim.home) == ((), ())


# ---- the other checks PX4 makes -----------------------------------------------------------------------------

def test_a_mission_that_starts_with_a_landing_is_refused_while_landed():
    items = [wp(0, 5.0, 0.0, 0.0, MAV.MAV_CMD_NAV_LAND)]
    (text,) = feasibility.check(items, vehicle_pos=(0.0, 0.0, 0.0), origin=HOME, landed=True).errors
    assert text.startswith("mission item 1: ") and "starts with a landing" in text
    assert feasibility.check(items, vehicle_pos=(0.0, 0.0, 5.0), origin=HOME, landed=False).errors == ()


def test_takeoff_above_home_and_first():
    tko = MAV.MAV_CMD_NAV_TAKEOFF
    assert feasibility.check([speed(0), wp(1, 0, 0, 5.0, tko), wp(2, 10, 0)], origin=HOME).errors == ()
    (text,) = feasibility.check([wp(0, 0, 0, 0.0, tko)], origin=HOME).errors
    assert text == "mission item 1: takeoff to 0.0 m, not above home"
    (text,) = feasibility.check([wp(0, 10, 0), wp(1, 0, 0, 5.0, tko)], origin=HOME).errors
    assert text.startswith("mission item 2: takeoff after mission item 1")
    # relative altitudes are above home, which DO_SET_HOME may have moved above the local origin
    raised = (HOME[0], HOME[1], HOME[2] + 10.0)
    high = gwp(0, HOME[0], HOME[1], 3.0, tko)
    assert feasibility.check([high], origin=HOME, home=raised).errors == ()
    amsl = MissionItem.from_params(0, tko, MAV.MAV_FRAME_GLOBAL, [0, 0, 0, NAN, HOME[0], HOME[1], HOME[2] + 5.0])
    (text,) = feasibility.check([amsl], origin=HOME, home=raised).errors
    assert text == "mission item 1: takeoff to -5.0 m, not above home"


def test_an_item_below_home_is_a_warning_only():
    r = feasibility.check([wp(0, 10.0, 0.0, -2.0)], vehicle_pos=(0.0, 0.0, 0.0), origin=HOME)
    assert r.errors == () and r.warnings == ("mission item 1: 2.0 m below home",)


# ---- the commander and the ground-station server ------------------------------------------------------------

def _armed_commander(items, fence=(), pos=(0.0, 0.0, 0.0)):
    c = Commander()
    c.set_plan(MISSION, items)
    c.set_plan(FENCE, fence)
    c.update(0.0, pos, (0.0, 0.0, 0.0))
    assert c.arm(None)[0] == MAV.MAV_RESULT_ACCEPTED
    c.messages.clear()
    return c


@pytest.mark.parametrize("start", ["mission_start", "set_mode"])
def test_the_commander_refuses_to_start_and_the_vehicle_stays(start):
    items, fence = planfile.load(str(FAR_PLAN))
    c = _armed_commander(items, fence)
    before = c.sample(0.01)
    result, reason = c.start_mission() if start == "mission_start" else c.set_mode(4, 4)  # AUTO.MISSION
    assert result == MAV.MAV_RESULT_DENIED and reason == ""  # the reason goes as the critical STATUSTEXT below
    (sev, text), = c.messages
    assert sev == MAV.MAV_SEVERITY_CRITICAL
    assert re.fullmatch(r"mission infeasible: mission item 1: \d+ km from the vehicle, beyond MIS_DIST_1WP 900 m",
                        text)
    assert c.mode == "hold" and c.trajectory is None
    for t in (1.0, 10.0, 100.0):  # the reference holds where the vehicle is
        assert c.sample(t)[0] == before[0]


def test_the_commander_starts_it_with_mis_dist_1wp_zero():
    items, fence = planfile.load(str(FAR_PLAN))
    c = _armed_commander(items, fence)
    c.nav = dataclasses.replace(c.nav, dist_1wp_m=0.0)
    assert c.start_mission()[0] == MAV.MAV_RESULT_ACCEPTED and c.mode == "mission"


def test_a_feasible_plan_near_home_still_starts():
    plan = ROOT / "examples" / "obstacles.plan"
    items, fence = planfile.load(str(plan))
    c = _armed_commander(items, fence)
    assert c.start_mission()[0] == MAV.MAV_RESULT_ACCEPTED and c.mode == "mission"


class _Link:
    """A GCS link that records what the server sends (in order), to one peer."""

    def __init__(self, sent):
        self.sent = sent

    def pack(self, msg, component=1):
        return msg

    def send(self, data, addr=None):
        self.sent.append(data)


def _server_with_state(pos=(0.0, 0.0, 0.0)):
    s = GcsServer([("127.0.0.1", 9)], Autopilot(ControllerParams()), log=lambda text: None)
    sent = []
    s.broadcast = lambda msg, component=1: sent.append(msg)
    s.meas = (pos, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))  # the vehicle's state: ready to arm
    s.commander.update(0.0, pos, (0.0, 0.0, 0.0))
    return s, sent


def _from_gcs(msg):
    msg._header = MAV.MAVLink_header(msg.id, srcSystem=255, srcComponent=190)
    return msg


def _upload(s, link, items, mission_type=MISSION):
    s.handle(link, _from_gcs(MAV.MAVLink_mission_count_message(1, 1, len(items), mission_type)), ("127.0.0.1", 9))
    for it in items:
        s.handle(link, _from_gcs(it.replace(mission_type=mission_type).to_msg(1, 1)), ("127.0.0.1", 9))


def _texts(msgs):
    """(severity, text) of the STATUSTEXTs among `msgs`, chunks reassembled (MAVLink 2 splits long texts)."""
    asm, out = StatusTextAssembler(), []
    for m in msgs:
        if m.get_type() == "STATUSTEXT":
            text = asm.add(m)
            if text is not None:
                out.append((m.severity, text))
    return out


def test_over_mavlink_the_upload_is_accepted_with_the_warning_and_the_start_denied():
    s, sent = _server_with_state()
    try:
        link = _Link(sent)
        items, _ = planfile.load(str(FAR_PLAN))
        _upload(s, link, items)
        acks = [k for k, m in enumerate(sent) if m.get_type() == "MISSION_ACK"]
        assert len(acks) == 1 and sent[acks[0]].type == MAV.MAV_MISSION_ACCEPTED  # stored, as PX4 stores it
        said = _texts(sent[:acks[0]])  # ... and said before its ACK: the uploader reads it with the result
        infeasible = [t for sev, t in said if sev == MAV.MAV_SEVERITY_CRITICAL]
        assert len(infeasible) == 1 and "mission item 1: " in infeasible[0] and "MIS_DIST_1WP 900 m" in infeasible[0]
        assert s.commander.plans[MISSION] == tuple(it.replace(current=0) for it in items)
        sent.clear()
        for cmd in (MAV.MAVLink_command_long_message(1, 1, MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0),
                    MAV.MAVLink_command_long_message(1, 1, MAV.MAV_CMD_MISSION_START, 0, 0, 0, 0, 0, 0, 0, 0),
                    MAV.MAVLink_command_long_message(1, 1, MAV.MAV_CMD_DO_SET_MODE, 0,
                                                     MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 4, 0, 0, 0, 0)):
            s.handle(link, _from_gcs(cmd), ("127.0.0.1", 9))
        results = [m.result for m in sent if m.get_type() == "COMMAND_ACK"]
        assert results == [MAV.MAV_RESULT_ACCEPTED, MAV.MAV_RESULT_DENIED, MAV.MAV_RESULT_DENIED]
        refused = [t for sev, t in _texts(sent) if sev == MAV.MAV_SEVERITY_CRITICAL]
        assert refused == infeasible * 2  # the same line at the upload and at each refused start, nothing else
        assert s.commander.mode == "hold" and s.commander.armed
        # MIS_DIST_1WP = 0 (PX4's "disabled") through the parameter protocol: the start is accepted
        s.handle(link, _from_gcs(MAV.MAVLink_param_set_message(1, 1, b"MIS_DIST_1WP", 0.0,
                                                               MAV.MAV_PARAM_TYPE_REAL32)), ("127.0.0.1", 9))
        assert s.commander.nav.dist_1wp_m == 0.0
        assert s.commander.start_mission()[0] == MAV.MAV_RESULT_ACCEPTED
    finally:
        s.close()


def test_a_fence_upload_rechecks_the_stored_mission():
    s, sent = _server_with_state()
    try:
        link = _Link(sent)
        _upload(s, link, [wp(0, 10.0, 0.0), wp(1, 40.0, 0.0)])
        assert [t for sev, t in _texts(sent) if sev <= MAV.MAV_SEVERITY_WARNING] == []
        sent.clear()
        _upload(s, link, [fence_circle(0, 42.0, 0.0, 5.0)], FENCE)
        (text,) = [t for sev, t in _texts(sent) if sev == MAV.MAV_SEVERITY_CRITICAL]
        assert text == "mission infeasible: mission item 2: 2 m from the centre of geofence circle 1 (exclusion), " \
                       "within its radius 5 m"
    finally:
        s.close()
