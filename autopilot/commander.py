"""The autopilot's commander: arming, flight modes (PX4's), the reference each mode flies, landing detection.

Pure: time is the vehicle clock passed in; no sockets. `autopilot.gcs` turns MAVLink commands into calls here and
streams the state; `FlightCore` asks `sample(t, vehicle_pos)` for the reference of the current mode.

Modes (PX4 custom modes, so QGroundControl and MAVSDK show and set them): AUTO.LOITER (hold), AUTO.MISSION,
AUTO.TAKEOFF, AUTO.LAND, AUTO.RTL, and a DEMO mode flying the paper's built-in circle (`--arm` on the command line).
With exclusion fences loaded the mission reference goes through the potential-field guidance (`GUID_ENABLE`).

Fence circles of any size: the repulsion of `autopilot.guidance` has no radius in it (its length scale is
sqrt(L_r)), so `GUID_CR` / `GUID_LR` are taken as the values for a 1 m circle (the paper's obstacle) and scaled with
the largest exclusion radius r > 1 m (C_r * r, L_r * r^2: the same repulsive speed profile stretched by r, so the
guide point keeps about 1.46 r from a centre head-on instead of 1.46 m). Normal missions also route their straight
legs around each circle at r + that length scale (`MissionTrajectory(obstacles=...)`), so the target never sits
behind an obstacle on the line the guide point would stall on.
"""
from __future__ import annotations

import dataclasses
import math

from l1quad import frames, geo
from l1quad.mav import MAV
from l1quad.mission import FENCE, MISSION, MissionItem
from .core import CircleReference
from .guidance import GuidanceConfig, GuidedReference
from .trajectory import Hold, Line, MissionTrajectory, item_position

# PX4 main modes and AUTO sub modes
MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD = 1, 2, 3, 4, 5, 6
SUB_READY, SUB_TAKEOFF, SUB_LOITER, SUB_MISSION, SUB_RTL, SUB_LAND = 1, 2, 3, 4, 5, 6
MODES = {"hold": (MAIN_AUTO, SUB_LOITER), "mission": (MAIN_AUTO, SUB_MISSION), "takeoff": (MAIN_AUTO, SUB_TAKEOFF),
         "land": (MAIN_AUTO, SUB_LAND), "rtl": (MAIN_AUTO, SUB_RTL), "demo": (MAIN_OFFBOARD, 0)}
MODE_BY_PX4 = {v: k for k, v in MODES.items()}
LANDED_SPEED_MPS = 0.3


def px4_custom_mode(mode: str) -> int:
    """HEARTBEAT.custom_mode of a mode: main << 16 | sub << 24."""
    main, sub = MODES[mode]
    return (main << 16) | (sub << 24)


def fence_obstacles(fence_items, home):
    """Exclusion circles of a fence plan as [(centre Z-up (x, y, 0), radius m)]."""
    out = []
    for it in fence_items:
        if it.command == MAV.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION:
            c = item_position(it.replace(z=0.0), home, (0.0, 0.0, 0.0))
            out.append(((c[0], c[1], 0.0), float(it.param1)))
    return out


def obstacle_scale(obstacles) -> float:
    """Length scale (m) of the guidance around `obstacles`: the largest radius, at least 1 m."""
    return max([1.0] + [float(r) for _, r in obstacles])


def scaled_guidance(cfg: GuidanceConfig, obstacles) -> GuidanceConfig:
    """`cfg` (repulsion tuned for a 1 m circle) stretched to the obstacles' size (module docstring)."""
    s = obstacle_scale(obstacles)
    if s == 1.0:
        return cfg
    return dataclasses.replace(cfg, c_r_m2ps=cfg.c_r_m2ps * s, l_r_m2=cfg.l_r_m2 * s * s)


class _VehicleGated:
    """A mission trajectory whose segment ends wait for the vehicle, also under guidance.

    `GuidedReference` shows its target the guide point as the vehicle, so a guided mission would report items
    reached (and finish, and "land") wherever the real vehicle is, e.g. after a crash; this wrapper gates on the
    commander's latest measured position instead, as PX4 does."""

    def __init__(self, trajectory, commander):
        self.trajectory = trajectory
        self.commander = commander

    def sample(self, t, pos=None):
        vehicle = self.commander.pos
        return self.trajectory.sample(t, vehicle if vehicle is not None else pos)


class _HoldAt:
    """Reference holding a point (smoothly reached from where the reference was)."""

    def __init__(self, start, target, t0, speed):
        self.seg = Line(start, target, speed)
        self.hold = Hold(target, math.inf)
        self.t0 = t0

    def sample(self, t, pos=None):
        tau = t - self.t0
        if tau < self.seg.duration:
            p, v, a = self.seg.sample(tau)
        else:
            p, v, a = self.hold.sample(0.0)
        return p, v, a, 0.0


class Commander:
    """Arming state, mode, the reference of the mode, mission progress events."""

    def __init__(self, home=geo.DEFAULT_HOME, guidance: GuidanceConfig | None = None):
        self.home = home
        self.armed = False
        self.mode = "hold"
        self.landed = True
        self.ref = None
        self.last_ref = (0.0, 0.0, 0.0)
        self.plans = {MISSION: (), FENCE: ()}
        self.guidance_cfg = guidance if guidance is not None else GuidanceConfig()
        self.guidance_enabled = True
        self.timed = False
        self.speed_mps = 2.0
        self.takeoff_alt_m = 2.5
        self.trajectory = None
        self.reached_events: list[int] = []
        self.messages: list[tuple[int, str]] = []  # (severity, text) for STATUSTEXT
        self.mission_started_at = None
        self.t = 0.0
        self.pos = None
        self.vel = (0.0, 0.0, 0.0)
        self.tilt_deg = 0.0

    # ---- state from the loop
    def update(self, t_s, pos, vel, tilt_deg=0.0):
        """New measurement (Z-up) at vehicle time t_s: landing detection, mission events."""
        self.t, self.pos, self.vel, self.tilt_deg = t_s, tuple(pos), tuple(vel), tilt_deg
        speed = math.sqrt(sum(v * v for v in vel))
        if self.armed and self.trajectory is not None:
            tr = self.trajectory
            if tr.reached:
                self.reached_events.extend(tr.reached)
                tr.reached.clear()
            if self.mode == "takeoff" and tr.finished:  # as PX4: AUTO.TAKEOFF hands over to AUTO.LOITER at the top
                self.mode = "hold"
                self.say(MAV.MAV_SEVERITY_INFO, "takeoff complete, holding")
            if tr.landed and pos[2] < 0.15 and speed < LANDED_SPEED_MPS:
                self.say(MAV.MAV_SEVERITY_INFO, "landed, disarming")
                self.armed = False
                self.landed = True
                self.mode = "hold"
        if self.armed and pos[2] > 0.3:
            self.landed = False

    def say(self, severity, text):
        self.messages.append((severity, text))

    # ---- plans
    def set_plan(self, mission_type, items):
        if mission_type in self.plans:
            self.plans[mission_type] = tuple(items)

    def obstacles(self):
        return fence_obstacles(self.plans[FENCE], self.home) if self.guidance_enabled else []

    # ---- commands (each returns (MAV_RESULT, reason))
    def arm(self, ready_reason: str | None):
        if self.armed:
            return MAV.MAV_RESULT_ACCEPTED, "already armed"
        if ready_reason:
            return MAV.MAV_RESULT_TEMPORARILY_REJECTED, ready_reason
        self.armed = True
        self.say(MAV.MAV_SEVERITY_INFO, "armed")
        self._hold_here()
        return MAV.MAV_RESULT_ACCEPTED, "armed"

    def disarm(self, force=False):
        if self.armed and not self.landed and not force:
            return MAV.MAV_RESULT_DENIED, "disarm refused in flight (land first, or force with param2 = 21196)"
        self.armed = False
        self.mode = "hold"
        self.say(MAV.MAV_SEVERITY_INFO, "disarmed")
        return MAV.MAV_RESULT_ACCEPTED, "disarmed"

    def terminate(self):
        """Flight termination: rotors off at once, in the air or not (the failsafes' last resort)."""
        self.armed = False
        self.mode = "hold"
        self.trajectory = None
        self.say(MAV.MAV_SEVERITY_EMERGENCY, "flight terminated: rotors off")
        return MAV.MAV_RESULT_ACCEPTED, "terminated"

    def _pos(self):
        return self.pos if self.pos is not None else (0.0, 0.0, 0.0)

    def _hold_here(self):
        p = self._pos()
        self.trajectory = None
        self.ref = _HoldAt(p, p, self.t, self.speed_mps)
        self.mode = "hold"

    def start_mission(self):
        if not self.plans[MISSION]:
            return MAV.MAV_RESULT_DENIED, "no mission uploaded"
        if not self.armed:
            return MAV.MAV_RESULT_DENIED, "arm first"
        start = self._pos()
        obstacles = self.obstacles()
        scale = obstacle_scale(obstacles)
        tr = MissionTrajectory(self.plans[MISSION], self.home, start, self.t, timed=self.timed,
                               speed_mps=self.speed_mps, on_ground=self.landed and not self.timed,
                               obstacles=[(c, r + scale) for c, r in obstacles])
        self.trajectory = tr
        target = tr if self.timed else _VehicleGated(tr, self)
        self.ref = GuidedReference(target, scaled_guidance(self.guidance_cfg, obstacles), obstacles, start=start) \
            if obstacles else tr
        self.mode = "mission"
        self.mission_started_at = self.t
        self.say(MAV.MAV_SEVERITY_INFO, f"mission started ({len(self.plans[MISSION])} items"
                                        f"{', timed' if self.timed else ''}"
                                        f"{f', avoiding {len(obstacles)} obstacles' if obstacles else ''})")
        return MAV.MAV_RESULT_ACCEPTED, "mission started"

    def _simple(self, items, mode):
        p = self._pos()
        tr = MissionTrajectory(items, self.home, p, self.t, speed_mps=self.speed_mps)
        self.trajectory = tr
        self.ref = tr
        self.mode = mode

    def takeoff(self, alt_m=None):
        if not self.armed:
            return MAV.MAV_RESULT_DENIED, "arm first"
        alt = self.takeoff_alt_m if alt_m is None or not math.isfinite(alt_m) or alt_m <= 0 else alt_m
        n, e, _ = frames.zup_to_ned(self._pos())
        item = MissionItem.from_params(0, MAV.MAV_CMD_NAV_TAKEOFF, MAV.MAV_FRAME_LOCAL_NED,
                                       [0, 0, 0, 0, n, e, -alt])
        self._simple([item], "takeoff")
        return MAV.MAV_RESULT_ACCEPTED, f"taking off to {alt:.1f} m"

    def land(self):
        if not self.armed:
            return MAV.MAV_RESULT_DENIED, "not armed"
        n, e, _ = frames.zup_to_ned(self._pos())
        self._simple([MissionItem.from_params(0, MAV.MAV_CMD_NAV_LAND, MAV.MAV_FRAME_LOCAL_NED,
                                              [0, 0, 0, 0, n, e, 0])], "land")
        return MAV.MAV_RESULT_ACCEPTED, "landing"

    def rtl(self):
        if not self.armed:
            return MAV.MAV_RESULT_DENIED, "not armed"
        self._simple([MissionItem.from_params(0, MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH, MAV.MAV_FRAME_MISSION,
                                              [0] * 7)], "rtl")
        return MAV.MAV_RESULT_ACCEPTED, "returning to launch"

    def hold(self):
        if not self.armed:
            self.mode = "hold"
            return MAV.MAV_RESULT_ACCEPTED, "hold"
        self._hold_here()
        return MAV.MAV_RESULT_ACCEPTED, "holding position"

    def demo(self):
        """The paper's circle from t = 0 of the vehicle clock (the walking skeleton's built-in reference)."""
        self.ref = CircleReference()
        self.trajectory = None
        self.mode = "demo"
        return MAV.MAV_RESULT_ACCEPTED, "flying the built-in circle"

    def change_speed(self, speed_type, speed):
        """MAV_CMD_DO_CHANGE_SPEED as a command: the mission speed from now on."""
        if not (math.isfinite(speed) and 0 < speed <= 20):
            return MAV.MAV_RESULT_DENIED, "speed must be in (0, 20] m/s"
        self.speed_mps = float(speed)
        return MAV.MAV_RESULT_ACCEPTED, ""

    def set_mode(self, main, sub):
        if not (math.isfinite(main) and math.isfinite(sub)):
            return MAV.MAV_RESULT_DENIED, "main and sub mode must be numbers"
        mode = MODE_BY_PX4.get((int(main), int(sub)))
        if mode is None:
            return MAV.MAV_RESULT_UNSUPPORTED, f"PX4 mode {int(main)}.{int(sub)} is not supported"
        return {"hold": self.hold, "mission": self.start_mission, "takeoff": self.takeoff, "land": self.land,
                "rtl": self.rtl, "demo": self.demo}[mode]()

    # ---- the reference for FlightCore
    def sample(self, t_s, pos=None):
        if self.ref is None:
            p = self._pos()
            return p, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0
        out = self.ref.sample(t_s, pos)
        self.last_ref = out[0]
        return out

    def mission_state(self):
        """(current seq, total, finished) for MISSION_CURRENT."""
        n = len(self.plans[MISSION])
        tr = self.trajectory
        if self.mode != "mission" or tr is None:
            return 0, n, False
        if tr.finished:
            return n, n, True
        return tr.items[tr.current].seq if tr.items else 0, n, False
