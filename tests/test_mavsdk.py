"""MAVSDK flies a mission on the vehicle (`l1quad sitl`), as a MAVSDK user would against PX4 SITL: connect on
udpin, wait for health and home, upload waypoints, download them back, arm, start, follow mission_progress to
current == total, then land.

Uses the PyPI package `mavsdk` 4.x (the native binding: `Mavsdk(Configuration)`, `add_any_connection`,
`first_autopilot`, plugins in `mavsdk.asyncio.plugins`), driven with asyncio. Skipped, with the reason, where it is
not installed (it is in the `test` extra) or is the older gRPC package.
"""
from __future__ import annotations

import asyncio
import math

import pytest

mavsdk = pytest.importorskip("mavsdk", reason="MAVSDK-Python is not installed (pip install 'mavsdk>=4')")
try:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.mission import MissionAsync, MissionItem, MissionPlan
    from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync
    from mavsdk import Autopilot, Vehicle
except ImportError as exc:  # pragma: no cover - the gRPC package (mavsdk < 4) or a broken native library
    pytest.skip(f"mavsdk {getattr(mavsdk, '__version__', '?')} is not the native 4.x binding this test drives: "
                f"{exc}", allow_module_level=True)

from testing.mavsdkwait import autopilot_type_once, listen_udp  # noqa: E402
from testing.sitlproc import SitlProcess  # noqa: E402
from l1quad import geo  # noqa: E402

pytestmark = [pytest.mark.integration, pytest.mark.slow]

SPEED = 6.0
HOME = geo.DEFAULT_HOME
WAYPOINTS_NE = [(12.0, 0.0), (12.0, 10.0), (2.0, 10.0)]
ALT_M = 5.0


def _ll(n, e):
    lat, lon, _ = geo.ned_to_geodetic(n, e, 0.0, HOME)
    return lat, lon


async def _first(gen, cond=lambda x: True, timeout=10.0):
    """The first item of an async generator that satisfies `cond` (TimeoutError after `timeout` s)."""
    async def run():
        async for x in gen:
            if cond(x):
                return x
    try:
        return await asyncio.wait_for(run(), timeout)
    finally:
        await gen.aclose()


async def fly(log):
    """MAVSDK listening first (`listen_udp`), then the vehicle started towards it (`log`: its output), then the
    flight."""
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as sdk:
        port = await listen_udp(sdk)
        with SitlProcess([port], speed=SPEED, log=log):
            await _mission(sdk)


async def _mission(sdk):
    """The flight of the module docstring, on the vehicle `sdk` hears."""
    system = await sdk.first_autopilot(timeout_s=60.0)
    assert system is not None, "MAVSDK found no autopilot"
    # first_autopilot returns on component 1's first message of any kind; MAVSDK learns the autopilot type from
    # its HEARTBEAT, which may come a heartbeat period later (a stream message can be the first to arrive)
    assert await autopilot_type_once(system, Autopilot.PX4) == Autopilot.PX4  # so it speaks PX4 modes to us
    assert await system.vehicle_type() == Vehicle.MULTICOPTER
    tel, action, mission = TelemetryAsync(system), ActionAsync(system), MissionAsync(system)

    # the classic "wait until ready" of MAVSDK's examples, then everything MAVSDK checks
    health = await _first(tel.subscribe_health(), lambda h: h.is_global_position_ok and h.is_home_position_ok,
                          20.0)
    assert health.is_local_position_ok and health.is_gyrometer_calibration_ok
    assert await _first(tel.subscribe_health_all_ok(), bool, 10.0)  # armable included (SYS_STATUS pre-arm)
    home = await _first(tel.subscribe_home(), timeout=10.0)
    assert (home.latitude_deg, home.longitude_deg) == pytest.approx(HOME[:2], abs=1e-6)
    assert home.absolute_altitude_m == pytest.approx(HOME[2], abs=0.01)
    assert await _first(tel.subscribe_landed_state(), timeout=5.0) == LandedState.ON_GROUND

    items = []
    for k, (n, e) in enumerate(WAYPOINTS_NE):
        lat, lon = _ll(n, e)
        items.append(MissionItem(latitude_deg=lat, longitude_deg=lon, relative_altitude_m=ALT_M,
                                 speed_m_s=3.0 if k == 0 else float("nan"), is_fly_through=k < 2,
                                 acceptance_radius_m=1.0))
    await mission.set_return_to_launch_after_mission(False)
    await mission.upload_mission(MissionPlan(items))
    back = (await mission.download_mission()).mission_items
    assert len(back) == len(items)
    for a, b in zip(items, back):
        assert (b.latitude_deg, b.longitude_deg) == pytest.approx((a.latitude_deg, a.longitude_deg), abs=1e-7)
        assert b.relative_altitude_m == pytest.approx(ALT_M)
    assert back[0].speed_m_s == pytest.approx(3.0)

    progress = []

    async def follow():
        async for p in mission.subscribe_mission_progress():
            progress.append((p.current, p.total))
            if p.total and p.current == p.total:
                return

    watcher = asyncio.ensure_future(follow())
    await asyncio.sleep(0)  # subscribed before the mission can move
    await action.arm()
    await mission.start_mission()
    assert await _first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.MISSION, 5.0)
    await asyncio.wait_for(watcher, 60.0)     # a hang guard only (the mission takes ~25 s), not a speed claim
    assert progress[-1] == (3, 3) and [c for c, _ in progress] == sorted(c for c, _ in progress), progress
    assert await mission.is_mission_finished()
    # in the air (the landed state streams at 1 Hz of wall time: waited for, not read from MAVSDK's cache, which
    # lagged on a loaded machine)
    assert await _first(tel.subscribe_in_air(), bool, 5.0)

    pos = await _first(tel.subscribe_position(), timeout=5.0)
    n, e, _ = geo.geodetic_to_ned(pos.latitude_deg, pos.longitude_deg, HOME[2], HOME)
    last = WAYPOINTS_NE[-1]
    assert math.hypot(n - last[0], e - last[1]) < 1.5, (n, e)
    assert pos.relative_altitude_m == pytest.approx(ALT_M, abs=0.5)

    await action.land()
    assert await _first(tel.subscribe_armed(), lambda armed: not armed, 30.0) is False
    assert await _first(tel.subscribe_landed_state(), lambda s: s == LandedState.ON_GROUND, 5.0)


def test_mavsdk_flies_a_mission_to_the_last_waypoint(tmp_path):
    log = tmp_path / "sitl.log"
    try:
        asyncio.run(asyncio.wait_for(fly(log), 150.0))      # a hang guard only, not a speed claim
    except BaseException:
        if log.exists():
            print(log.read_text()[-3000:])
        raise


def test_a_taken_port_costs_mavsdk_only_another_try(monkeypatch):
    import socket

    import testing.sitlproc
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", 0))  # what an ephemeral bind elsewhere did to the port found free
    offered = [taken.getsockname()[1], testing.sitlproc.free_udp_port()]
    ports = iter(offered)
    monkeypatch.setattr(testing.sitlproc, "free_udp_port", lambda: next(ports))

    async def listen():
        async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
            return await listen_udp(sdk)
    try:
        port = asyncio.run(asyncio.wait_for(listen(), 30.0))
    finally:
        taken.close()
    assert port == offered[1]  # MAVSDK's BIND_ERROR on the first, the second bound
