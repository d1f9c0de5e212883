"""A scenario's reference and obstacles as MAVLink plans: what the ground uploads to the autopilot.

The paper's circle X = r sin(2 pi t/T), Y = r cos(2 pi t/T), Z = h becomes, in MAV_FRAME_LOCAL_NED:
DO_CHANGE_SPEED (2 pi r / T), NAV_WAYPOINT at the circle's start (north 0, east -r), NAV_LOITER_TURNS about the
origin with radius +r (clockwise seen from above, as the paper's circle turns) and enough turns for the run, flown
with MIS_TIMED = 1 so the reference starts on the circle at the mission start and never waits (the paper's reading:
the vehicle starts at the origin, 7.07 m from its reference). Each obstacle becomes a fence exclusion circle.
"""
from __future__ import annotations

import dataclasses
import math

from autopilot.groundphase import AIRBORNE_START, with_params
from autopilot.navigator.guidance import GuidanceConfig
from autopilot.navigator.trajectory import MissionTrajectory
from l1quad import frames
from l1quad.mavlink.mav import MAV
from l1quad.mavlink.mission import FENCE, MISSION, MissionItem

LOCAL = MAV.MAV_FRAME_LOCAL_NED


def circle_plan(radius_m: float, period_s: float, altitude_m: float, duration_s: float):
    """Mission items of the paper's circle (see module docstring)."""
    speed = 2 * math.pi * radius_m / period_s
    turns = max(1.0, math.ceil(duration_s / period_s + 1e-9))
    n0, e0, d0 = frames.zup_to_ned((0.0, radius_m, altitude_m))
    return [
        MissionItem.from_params(0, MAV.MAV_CMD_DO_CHANGE_SPEED, MAV.MAV_FRAME_MISSION,
                                [1, speed, -1, 0, 0, 0, 0]),
        MissionItem.from_params(1, MAV.MAV_CMD_NAV_WAYPOINT, LOCAL, [0, 0, 0, 0, n0, e0, d0]),
        MissionItem.from_params(2, MAV.MAV_CMD_NAV_LOITER_TURNS, LOCAL, [turns, 0, radius_m, 0, 0.0, 0.0, -altitude_m]),
    ]


def reference_end(sc):
    """Where the scenario's reference ends (Z-up, m): its timed mission's target at the end of the run, from the
    plan the autopilot flies (`autopilot.navigator.trajectory`), before any guidance bends it around an obstacle."""
    r = sc.reference
    items = circle_plan(r.radius_m, r.period_s, r.altitude_m, sc.duration_s)
    target = MissionTrajectory(items, sc.sim.home, (0.0, 0.0, 0.0), 0.0, timed=True)
    return target.sample(sc.duration_s)[0]


def fence_plan(obstacles):
    """Exclusion circles (local NED) of the scenario's obstacles."""
    out = []
    for i, o in enumerate(obstacles):
        n, e, _ = frames.zup_to_ned(o.center_m)
        out.append(MissionItem.from_params(i, MAV.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, LOCAL,
                                           [o.radius_m, 0, 0, 0, n, e, 0], mission_type=FENCE))
    return out


def guidance_config(sc) -> GuidanceConfig:
    """The scenario's [guidance] table (defaults where it is silent)."""
    from l1quad.config import build
    return build(GuidanceConfig, sc.raw.get("guidance", {}) or {}, sc.path, prefix="guidance.")


def scenario_plans(sc):
    """(mission items, fence items, parameters to set) of a scenario."""
    r = sc.reference
    mission = circle_plan(r.radius_m, r.period_s, r.altitude_m, sc.duration_s)
    fence = fence_plan(sc.obstacles)
    g = guidance_config(sc)
    params = {"MIS_TIMED": 1, "GUID_ENABLE": 1, "GUID_CS": g.c_s_mps, "GUID_LS": g.l_s_m2, "GUID_CR": g.c_r_m2ps,
              "GUID_LR": g.l_r_m2, "GUID_AT_VEH": int(g.gradient_at == "vehicle")}
    params.update(ground_params(sc))
    return mission, fence, params


def ground_params(sc) -> dict:
    """The ground phase's parameters a scenario implies: a vehicle that starts with its rotors at hover (the paper's
    start) is past spool-up and takes off without a ramp (`autopilot.groundphase.AIRBORNE_START`)."""
    return dict(AIRBORNE_START) if sc.sim.initial.rotors == "hover" else {}


def configure_commander(commander, sc):
    """Give a Commander the scenario's plans and parameters directly (the in-process fast path)."""
    mission, fence, params = scenario_plans(sc)
    commander.set_plan(MISSION, mission)
    commander.set_plan(FENCE, fence)
    commander.timed = bool(params["MIS_TIMED"])
    commander.guidance_enabled = bool(params["GUID_ENABLE"])
    commander.guidance_cfg = dataclasses.replace(guidance_config(sc))
    commander.ground.cfg = with_params(commander.ground.cfg, ground_params(sc))


def deliver(client, sc, timeout_s: float = 20.0) -> None:
    """Over MAVLink, as any ground station would: parameters, mission, fence, arm, start (l1quad run)."""
    import time

    mission, fence, params = scenario_plans(sc)
    for name, value in params.items():
        client.param_set(name, value)
    client.upload(mission, MISSION)
    client.upload(fence, FENCE) if fence else client.clear(FENCE)
    deadline = time.monotonic() + timeout_s
    while True:  # arming waits until the vehicle has its first state from the simulator
        res = client.command_long(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        if res == MAV.MAV_RESULT_ACCEPTED:
            break
        if time.monotonic() > deadline:
            raise RuntimeError(f"the vehicle refused to arm (MAV_RESULT {res}): {list(client.statustexts)[-3:]}")
        time.sleep(0.05)
    res = client.command_long(MAV.MAV_CMD_MISSION_START, 0, 0)
    if res != MAV.MAV_RESULT_ACCEPTED:
        raise RuntimeError(f"the vehicle refused to start the mission (MAV_RESULT {res}): "
                           f"{'; '.join(client.last_texts) or 'no reason given'}")
