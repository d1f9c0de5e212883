"""The ground campaign: seeded cycles of what a user does on the pad, flown by the batch engine
(`ground.campaign.batch.fly` with a script playing the ground station), for any law and profile (docs/ground.md).

One cycle per vehicle, every choice drawn from the vehicle's own `numpy.random.Generator(seed)`:

arm -> wait 0-15 s on the ground (beyond COM_DISARM_PRFLT the vehicle disarms itself: armed again and taken off
at once) -> takeoff to 3-8 m -> a leg of 5-25 m in a random direction, arriving at a random heading -> land there
or return to launch (at RTL_ALT_M) -> the auto-disarm after COM_DISARM_LAND -> armed again 1 s later and left
alone -> the auto-disarm after COM_DISARM_PRFLT.

Measured from the simulator's truth (`Cycle`): the largest tilt and horizontal drift while on the ground (the drift
of each stay from where the stay began, a landing's counted from its detection), flips (a tilt beyond 90 degrees
at any time), and each auto-disarm's lateness against its parameter, in vehicle time.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from autopilot.groundphase import ON_GROUND
from l1quad.mavlink.mav import MAV
from l1quad.mavlink.mission import MISSION, MissionItem
from sitl.plant import dynamics as dyn
from ground import scenario as scen
from ground.campaign.batch import fly

DURATION_S = 150.0  # a cycle takes 40-90 s; a vehicle still busy at the end is counted as unfinished
TS = 0.01
RTL_ALT_M = 8.0


def campaign_scenario(profile: str = "paper", model: str = "rigid-body", wind_w20_mps: float = 7.7,
                      duration_s: float = DURATION_S) -> scen.Scenario:
    """The scenario of the campaign: `l1quad sitl`'s vehicle (the contact ground, disarmed with its rotors stopped
    at home) in MIL-F-8785C's light turbulence (W20 = 15 kt) with a 3 m/s mean wind, coupled as drag."""
    raw = {"name": "ground", "description": "the ground campaign", "duration_s": duration_s, "seed": 1,
           "sim": {"model": model, "initial": {"pos_m": [0.0, 0.0, 0.0], "rotors": "stopped"},
                   "wind": {"enabled": True, "turbulence": True, "w20_mps": wind_w20_mps, "mean_speed_mps": 3.0,
                            "mean_from_deg": 250.0, "coupling": "drag"}},
           "autopilot": {"profile": profile}}
    return scen.from_mapping(raw, "<ground campaign>")


@dataclasses.dataclass
class Cycle:
    """One vehicle's cycle: its plan (drawn from its seed) and what was measured."""
    seed: int
    wait_s: float
    alt_m: float
    leg_m: tuple
    yaw_deg: float
    rtl: bool
    phase: str = "start"
    t_mark: float = 0.0
    max_ground_tilt_deg: float = 0.0
    max_ground_drift_m: float = 0.0
    max_tilt_deg: float = 0.0
    disarm_late_s: list = dataclasses.field(default_factory=list)  # (which, seconds after its parameter's time)
    stay_origin: tuple | None = None
    was_on_ground: bool = True

    @property
    def flipped(self) -> bool:
        return self.max_tilt_deg > 90.0

    @property
    def finished(self) -> bool:
        return self.phase == "done"


def draw_cycle(seed: int) -> Cycle:
    """The cycle of a vehicle, from its own Generator."""
    rng = np.random.default_rng(seed)
    wait, alt, dist, bearing, yaw = rng.uniform(0, 15), rng.uniform(3, 8), rng.uniform(5, 25), \
        rng.uniform(0, 2 * math.pi), rng.uniform(0, 360)
    return Cycle(seed, float(wait), float(alt), (dist * math.cos(bearing), dist * math.sin(bearing)), float(yaw),
                 bool(rng.uniform() < 0.5))


class CampaignScript:
    """The ground station of the campaign: `__call__(k, sim, ap)` each period (`ground.campaign.batch.fly`'s script)."""

    def __init__(self, cycles):
        self.cycles = cycles

    def __call__(self, k, sim, ap):
        t = k * TS
        for i, cyc in enumerate(self.cycles):
            c = ap.vehicles[i].commander
            self._measure(cyc, c, sim.T[i])
            getattr(self, "_" + cyc.phase)(cyc, c, t)

    @staticmethod
    def _measure(cyc, c, T):
        tilt = math.degrees(math.acos(max(-1.0, min(1.0, math.cos(T[dyn.T_ETA]) * math.cos(T[dyn.T_ETA + 1])))))
        cyc.max_tilt_deg = max(cyc.max_tilt_deg, tilt)
        on_ground = c.ground.state in ON_GROUND  # a landing's stay begins at its detection
        if on_ground:
            if not cyc.was_on_ground or cyc.stay_origin is None:
                cyc.stay_origin = (float(T[dyn.T_POS]), float(T[dyn.T_POS + 1]))
            x0, y0 = cyc.stay_origin
            cyc.max_ground_drift_m = max(cyc.max_ground_drift_m, math.hypot(T[dyn.T_POS] - x0, T[dyn.T_POS + 1] - y0))
            cyc.max_ground_tilt_deg = max(cyc.max_ground_tilt_deg, tilt)
        cyc.was_on_ground = on_ground

    # ---- the phases: each a method named after it
    def _start(self, cyc, c, t):
        if t >= 0.5:  # a return at the leg's height: RTL_RETURN_ALT's 60 m would triple the cycle's length
            c.nav = dataclasses.replace(c.nav, rtl_return_alt_m=RTL_ALT_M, rtl_descend_alt_m=RTL_ALT_M)
            c.arm(None)
            cyc.phase, cyc.t_mark = "wait", t

    def _wait(self, cyc, c, t):
        prflt = c.ground.cfg.disarm_preflight_s
        if not c.armed:  # the preflight auto-disarm came first
            cyc.disarm_late_s.append(("preflight", t - TS - cyc.t_mark - prflt))
            c.arm(None)
            self._takeoff(cyc, c, t)
        elif t >= cyc.t_mark + cyc.wait_s:
            self._takeoff(cyc, c, t)

    @staticmethod
    def _takeoff(cyc, c, t):
        c.takeoff(cyc.alt_m)
        cyc.phase, cyc.t_mark = "climb", t

    def _climb(self, cyc, c, t):
        if c.mode == "hold" and c.ground.state == "flight":
            n, e = cyc.leg_m
            x, y, _ = c.pos
            north, east = x + n, -y + e  # Z-up x north, y west
            item = MissionItem.from_params(0, MAV.MAV_CMD_NAV_WAYPOINT, MAV.MAV_FRAME_LOCAL_NED,
                                           [0, 0, 0, cyc.yaw_deg, north, east, -cyc.alt_m])
            c.set_plan(MISSION, [item])
            c.start_mission()
            cyc.phase = "leg"

    def _leg(self, cyc, c, t):
        tr = c.trajectory
        if tr is not None and tr.finished and c.mode == "mission":
            (c.rtl if cyc.rtl else c.land)()
            cyc.phase = "landing"

    def _landing(self, cyc, c, t):
        if not c.armed:
            cyc.disarm_late_s.append(("land", t - TS - c.ground.last_landing_s - c.ground.cfg.disarm_land_s))
            cyc.phase, cyc.t_mark = "rest", t

    def _rest(self, cyc, c, t):
        if t >= cyc.t_mark + 1.0:
            c.arm(None)
            cyc.phase, cyc.t_mark = "armed_again", t

    def _armed_again(self, cyc, c, t):
        if not c.armed:
            cyc.disarm_late_s.append(("preflight", t - TS - cyc.t_mark - c.ground.cfg.disarm_preflight_s))
            cyc.phase = "done"

    def _done(self, cyc, c, t):
        pass


def run(controller: str, profile: str, seeds, model: str = "rigid-body") -> list[Cycle]:
    """Fly one cycle per seed with `controller` and `profile`; the measured cycles."""
    sc = campaign_scenario(profile, model)
    cycles = [draw_cycle(s) for s in seeds]
    fly(sc, controller, seeds, script=CampaignScript(cycles))
    return cycles


def summary(cycles) -> dict:
    """The campaign's figures over its cycles."""
    late = np.array([s for c in cycles for _, s in c.disarm_late_s]) if cycles else np.zeros(0)
    return {"cycles": len(cycles), "finished": sum(c.finished for c in cycles),
            "flips": sum(c.flipped for c in cycles),
            "max_ground_tilt_deg": max(c.max_ground_tilt_deg for c in cycles),
            "max_ground_drift_m": max(c.max_ground_drift_m for c in cycles),
            "disarms": int(late.size), "disarm_late_min_s": float(late.min()) if late.size else None,
            "disarm_late_max_s": float(late.max()) if late.size else None}
