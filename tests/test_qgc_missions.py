"""Real ground-station plans fly unmodified on `l1quad sitl`: QGroundControl plans with camera items, a region of
interest, speed changes, an AMSL waypoint, loiter, a DO_JUMP loop and a landing (examples/camera_mission.plan)
through `l1quad-ground mission upload` + `arm` + `start`; a QGroundControl survey (examples/survey.plan) through
MAVSDK's mission_raw QGroundControl import. A pymavlink monitor on a second link (and MAVSDK's camera plugin)
checks every picture against what the plan implies (tests/plan_oracle.py, from the plan's geometry alone), the
speed after DO_CHANGE_SPEED 10, the landing and the disarm; the pictures' geotags arrive on Zenoh too."""
from __future__ import annotations

import asyncio
import json
import math
import os
import threading
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import pytest  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from ground.plans import planfile  # noqa: E402
from testing.sitlproc import SitlProcess, free_udp_port  # noqa: E402
from l1quad import geo, telemetry  # noqa: E402
from ground.run import free_port  # noqa: E402
from plan_oracle import walk  # noqa: E402
from test_sitl_mission import arm_and_start, ground, segment_distance  # noqa: E402

pytestmark = [pytest.mark.integration, pytest.mark.slow]

M = mavutil.mavlink
ROOT = Path(__file__).resolve().parents[1]
HOME = geo.DEFAULT_HOME
SPEED = 16.0


class Monitor:
    """A pymavlink ground station on its own port that records the flight (read all the time: UDP drops what a
    slow reader leaves in the socket buffer)."""

    def __init__(self, port):
        self.port = port
        self.m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=254, source_component=190,
                                            dialect="common")
        self.track, self.speed, self.reached, self.texts, self.images, self.triggers = [], [], [], [], [], []
        self.armed_seen = False
        self.disarmed_after_flight = threading.Event()
        self.landed_state = None
        self._stop = False
        self._thread = None

    def start(self):
        hb = self.m.recv_match(type="HEARTBEAT", blocking=True, timeout=60)
        assert hb is not None, "no vehicle"
        for mid in (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT):
            self.m.mav.command_long_send(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mid, 20000, 0, 0, 0, 0, 0)
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def _run(self):
        while not self._stop:
            m = self.m.recv_match(blocking=True, timeout=0.2)
            if m is None or m.get_srcSystem() != 1:
                continue
            t, comp = m.get_type(), m.get_srcComponent()
            if t == "LOCAL_POSITION_NED":
                self.track.append((m.x, m.y, -m.z))
                self.speed.append(math.hypot(m.vx, m.vy))
            elif t == "MISSION_ITEM_REACHED":
                self.reached.append(m.seq)
            elif t == "STATUSTEXT":
                self.texts.append(m.text)
            elif t == "CAMERA_IMAGE_CAPTURED" and comp == M.MAV_COMP_ID_CAMERA:
                self.images.append(m)
            elif t == "CAMERA_TRIGGER":
                self.triggers.append(m.seq)
            elif t == "EXTENDED_SYS_STATE":
                self.landed_state = m.landed_state
            elif t == "HEARTBEAT" and comp == 1:
                armed = bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
                self.armed_seen |= armed
                if self.armed_seen and not armed:
                    self.disarmed_after_flight.set()

    def close(self):
        self._stop = True
        if self._thread is not None:
            self._thread.join(2.0)
        self.m.close()


def zenoh_collector(port):
    """(session, events) of a client session subscribed to the camera's pictures on the vehicle's Zenoh port."""
    import zenoh
    session = zenoh.open(telemetry.session_config(connect=[telemetry.endpoint(port)], mode="client"))
    events = []
    sub = session.declare_subscriber(telemetry.key("v1", "camera/captured"),
                                     lambda s: events.append(json.loads(bytes(s.payload.to_bytes()))))
    return session, sub, events


def check_pictures(images, triggers, shots, track):
    """Every picture reported once, in order, geotagged where the vehicle was; as many as the plan implies."""
    assert [m.image_index for m in images] == list(range(len(images)))
    assert sorted(triggers) == list(range(len(images)))  # CAMERA_TRIGGER of each picture
    assert abs(len(images) - len(shots)) <= 1, (len(images), len(shots))
    for m in images:
        n, e, _ = geo.geodetic_to_ned(m.lat / 1e7, m.lon / 1e7, HOME[2], HOME)
        # to the flown path between the monitor's samples (a 50 Hz stream at 16x is one sample per 0.32 s of flight)
        d = min(segment_distance((n, e), a, b) for a, b in zip(track, track[1:]))
        assert d < 1.0 and m.capture_result == 1, (m.image_index, d)
        assert abs(m.alt / 1000.0 - HOME[2] - m.relative_alt / 1000.0) < 0.01


def test_camera_mission_flies_to_the_end_through_l1quad_ground(tmp_path):
    plan = ROOT / "examples" / "camera_mission.plan"
    mission = planfile.read_plan(str(plan)).mission
    _, shots = walk(mission, HOME)
    p_ground, p_monitor, zp = free_udp_port(), free_udp_port(), free_port()
    log = tmp_path / "sitl.log"
    sitl = SitlProcess([p_ground, p_monitor], speed=SPEED, log=log, extra=["--zenoh-port", str(zp)]).start()
    mon = session = None
    try:
        mon = Monitor(p_monitor).start()
        session, sub, events = zenoh_collector(zp)
        up = ground(p_ground, "mission", "upload", str(plan))
        assert up.returncode == 0 and f"mission: {len(mission)} items uploaded" in up.stdout, up.stdout + up.stderr
        arm_and_start(p_ground)
        assert mon.disarmed_after_flight.wait(120.0), f"no landing: {mon.reached[-5:]} {mon.texts[-5:]}"
        time.sleep(1.0)
    finally:
        if mon is not None:
            mon.close()
        code = sitl.stop()
    assert code == 0, log.read_text()[-2000:]
    n = len(mission)
    assert mon.reached[-1] == n - 1 and mon.reached.count(8) == 2  # the DO_JUMP loop flown twice, then the end
    assert mon.landed_state == M.MAV_LANDED_STATE_ON_GROUND
    end = mon.track[-1]
    assert math.hypot(end[0], end[1]) < 1.0 and abs(end[2]) < 0.3
    assert max(mon.speed) > 9.5  # DO_CHANGE_SPEED 10 on the long first leg
    near_amsl = [p[2] for p in mon.track if math.hypot(p[0] - 150.0, p[1] - 30.0) < 0.5]
    assert near_amsl and abs(min(near_amsl) - 12.0) < 0.5  # the AMSL waypoint: 12 m above home
    check_pictures(mon.images, mon.triggers, shots, mon.track)
    assert f"camera: {len(mon.images)} pictures" in log.read_text()  # the summary of the flight
    time.sleep(0.5)
    got = sorted(e["index"] for e in events)
    session.close()
    assert got == list(range(len(mon.images)))  # every geotag on Zenoh too
    ev = events[0]
    assert ev["event"] == "captured" and {"lat", "lon", "alt_m", "relative_alt_m", "time_usec"} <= set(ev)


mavsdk = pytest.importorskip("mavsdk", reason="MAVSDK-Python is not installed (pip install 'mavsdk>=4')")


async def _fly_survey(plan, log, mon):
    """MAVSDK listening first (`listen_udp`; `mon`, a `Monitor`, bound before too), then the vehicle started towards
    both (`log`: its output), then the survey: (the plan's item count, MAVSDK's captures)."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.camera import CameraAsync
    from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk import Autopilot
    from testing.mavsdkwait import autopilot_type_once, listen_udp

    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as sdk:
        port = await listen_udp(sdk)
        with SitlProcess([port, mon.port], speed=SPEED, log=log):
            mon.start()
            system = await sdk.first_autopilot(timeout_s=60.0)
            assert system is not None
            assert await autopilot_type_once(system, Autopilot.PX4) == Autopilot.PX4
            tel, action = TelemetryAsync(system), ActionAsync(system)
            raw, cam = MissionRawAsync(system), CameraAsync(system)
            async for h in tel.subscribe_health_all_ok():
                if h:
                    break
            imported = await raw.import_qgroundcontrol_mission(str(plan))
            await raw.upload_mission(imported.mission_items)
            captures = []

            async def collect():
                async for info in cam.subscribe_capture_info():
                    captures.append(info)
            collector = asyncio.ensure_future(collect())
            await action.arm()
            await raw.start_mission()
            async for armed in tel.subscribe_armed():
                if not armed:
                    break
            await asyncio.sleep(1.0)
            collector.cancel()
            return len(imported.mission_items), captures


def test_survey_plan_flies_through_mavsdk_and_its_pictures_cover_the_polygon(tmp_path):
    plan = ROOT / "examples" / "survey.plan"
    doc = json.loads(plan.read_text())
    survey = doc["mission"]["items"][2]
    mission = planfile.read_plan(str(plan)).mission
    _, shots = walk(mission, HOME)
    log = tmp_path / "sitl.log"
    mon = Monitor(free_udp_port())  # bound before the vehicle streams to it, as MAVSDK's port
    try:
        n_items, captures = asyncio.run(asyncio.wait_for(_fly_survey(plan, log, mon), 150.0))
    except BaseException:
        if log.exists():
            print(log.read_text()[-3000:])
        raise
    finally:
        mon.close()
    assert n_items == len(mission)
    assert mon.reached[-1] == len(mission) - 1
    check_pictures(mon.images, mon.triggers, shots, mon.track)
    assert len(captures) == len(mon.images) and all(c.is_success for c in captures)  # MAVSDK's camera plugin
    # coverage: every point of the polygon lies in a nadir picture's footprint (15 m up, the SimCam's lens)
    from autopilot.gcs.camera import SENSOR
    alt = survey["TransectStyleComplexItem"]["CameraCalc"]["DistanceToSurface"]
    half = 0.5 * alt * min(SENSOR["sensor_mm"]) / SENSOR["focal_length_mm"]  # the narrow side, any heading
    pics = [geo.geodetic_to_ned(m.lat / 1e7, m.lon / 1e7, HOME[2], HOME)[:2] for m in mon.images]
    poly = [geo.geodetic_to_ned(lat, lon, HOME[2], HOME)[:2] for lat, lon in survey["polygon"]]
    ns, es = [p[0] for p in poly], [p[1] for p in poly]
    uncovered = [(n, e) for n in range(int(min(ns)), int(max(ns)) + 1) for e in range(int(min(es)), int(max(es)) + 1)
                 if not any(abs(n - a) <= half and abs(e - b) <= half for a, b in pics)]
    assert not uncovered, uncovered[:5]
    assert all(abs(c.attitude_euler_angle.pitch_deg + 90.0) < 2.0 for c in captures[1:])  # the mount looks down
