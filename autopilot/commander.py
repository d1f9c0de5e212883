"""The autopilot's commander: arming, flight modes (PX4's), the reference each mode flies; its ground phase.

Pure: time is the vehicle clock passed in; no sockets. `autopilot.gcs.server` turns MAVLink commands into calls here and
streams the state; `autopilot.flight.Autopilot` asks `sample(t, vehicle_pos)` for the reference of the current mode.

Modes (PX4 custom modes, so QGroundControl and MAVSDK show and set them): AUTO.LOITER (hold), AUTO.MISSION,
AUTO.TAKEOFF, AUTO.LAND, AUTO.RTL, and a DEMO mode flying the paper's built-in circle (`--arm` on the command line).
With exclusion fences loaded the mission reference goes through the potential-field guidance (`GUID_ENABLE`).

Fence circles of any size: the repulsion of `autopilot.navigator.guidance` has no radius in it (its length scale is
sqrt(L_r)), so `GUID_CR` / `GUID_LR` are taken as the values for a 1 m circle (the paper's obstacle) and scaled with
the largest exclusion radius r > 1 m (C_r * r, L_r * r^2: the same repulsive speed profile stretched by r, so the
guide point keeps about 1.46 r from a centre head-on instead of 1.46 m). Normal missions also route their straight
legs around each circle at r + that length scale (`MissionTrajectory(obstacles=...)`), so the target never sits
behind an obstacle on the line the guide point would stall on.
"""
from __future__ import annotations

import dataclasses
import functools
import math

from l1quad import frames, geo
from l1quad.mavlink.mav import MAV
from l1quad.mavlink.mission import FENCE, MISSION, MissionItem
from autopilot.navigator import feasibility
from autopilot.navigator.reference import CircleReference
from autopilot.groundphase import GroundPhase
from autopilot.navigator.guidance import GuidanceConfig, GuidedReference
from autopilot.payload import Payload
from autopilot.navigator.profiles import Hold, Line
from autopilot.navigator.navigation import DEFAULT_SPEED_MPS, NavConfig
from autopilot.navigator.trajectory import POSITIONED, MissionTrajectory, SharedReferences, item_position

# PX4 main modes and AUTO sub modes
MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD = 1, 2, 3, 4, 5, 6
SUB_READY, SUB_TAKEOFF, SUB_LOITER, SUB_MISSION, SUB_RTL, SUB_LAND = 1, 2, 3, 4, 5, 6
MODES = {"hold": (MAIN_AUTO, SUB_LOITER), "mission": (MAIN_AUTO, SUB_MISSION), "takeoff": (MAIN_AUTO, SUB_TAKEOFF),
         "land": (MAIN_AUTO, SUB_LAND), "rtl": (MAIN_AUTO, SUB_RTL), "demo": (MAIN_OFFBOARD, 0)}
MODE_BY_PX4 = {v: k for k, v in MODES.items()}
GUIDE_SPEED_MARGIN = 1.5  # normal missions: the guide point's top speed (GUID_CS) at least this times the mission's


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
    """Reference holding a point and a heading (the point smoothly reached from where the reference was)."""

    def __init__(self, start, target, t0, speed, yaw=0.0):
        self.seg = Line(start, target, speed)
        self.hold = Hold(target, math.inf)
        self.t0 = t0
        self.yaw = yaw

    def sample(self, t, pos=None):
        tau = t - self.t0
        if tau < self.seg.duration:
            p, v, a = self.seg.sample(tau)
        else:
            p, v, a = self.hold.sample(0.0)
        return p, v, a, self.yaw


def _synced(name: str) -> property:
    """An attribute the autopilot's steady fast path may hold for the commander (`autopilot.fastpath.steady`): read,
    it is brought back first (`_lazy_read`); written, the vehicle leaves the fast path first (`_lazy`)."""
    slot = "_v_" + name

    def get(self):
        if self._lazy_read is not None:
            self._lazy_read()
        return getattr(self, slot)

    def set(self, value):
        if self._lazy is not None:
            self._lazy()
        setattr(self, slot, value)
    return property(get, set, doc=f"`{name}` (held by the steady fast path between steps, `autopilot.fastpath.steady`)")


def _command(method):
    """A command of the commander: a vehicle on the steady fast path leaves it first (`autopilot.fastpath.steady`)."""
    @functools.wraps(method)
    def run(self, *args, **kwargs):
        if self._lazy is not None:
            self._lazy()
        return method(self, *args, **kwargs)
    return run


class Commander:
    """Arming state, mode, the reference of the mode, mission progress events."""

    t = _synced("t")
    pos = _synced("pos")
    vel = _synced("vel")
    last_ref = _synced("last_ref")
    last_yaw = _synced("last_yaw")

    def __init__(self, home=geo.DEFAULT_HOME, guidance: GuidanceConfig | None = None,
                 shared: SharedReferences | None = None):
        """`shared`: the timed references this commander may share with others (`SharedReferences`)."""
        self.origin = tuple(home)  # the local frame's geodetic origin: never moves
        self.home = tuple(home)    # the return point (DO_SET_HOME moves it)
        self.shared = shared
        # set while the steady fast path holds this vehicle (`autopilot.fastpath.steady`): brings it back
        self._lazy = None
        self._lazy_read = None  # the same for a read (watched: it is written back and stays)
        self._reached_seen = 0  # items of the trajectory's `reached` already turned into events
        self._actions_seen = 0  # and of its `actions` already run (a shared trajectory's lists are never cleared)
        self.armed = False
        self.armings = 0    # times armed: the ground phase sees an arming even between two of its steps
        self.mode = "hold"
        self.landed = True  # the ground phase's (`autopilot.groundphase`): on the ground, armed or not
        self.ground = GroundPhase()
        self.ref = None
        self.last_ref = (0.0, 0.0, 0.0)
        self.plans = {MISSION: (), FENCE: ()}
        self.guidance_cfg = guidance if guidance is not None else GuidanceConfig()
        self.guidance_enabled = True
        self.timed = False
        self.nav = NavConfig()
        self.speed_mps = DEFAULT_SPEED_MPS  # the cruise speed (MPC_XY_CRUISE, DO_CHANGE_SPEED)
        self.takeoff_alt_m = 2.5
        self.last_yaw = 0.0   # psi_d of the last reference (Z-up rad)
        self.roi = None       # region of interest (Z-up point) set by command, or None
        self.payload = Payload()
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
        """New measurement (Z-up) at vehicle time t_s: mission events, the payload (landing: `self.ground`)."""
        self.t, self.pos, self.vel, self.tilt_deg = t_s, tuple(pos), tuple(vel), tilt_deg
        tr = self.trajectory
        # the events of a shared trajectory's sample reach each vehicle at its next step, whichever vehicle's step
        # sampled it first (`MissionTrajectory.reached_before`), as an own trajectory's do
        own = self.shared is None
        actions = 0 if tr is None else len(tr.actions) if own else tr.actions_before(t_s)
        if actions > self._actions_seen:
            new = tr.actions[self._actions_seen:actions]
            self._actions_seen = actions
            for it in new:
                self._mission_action(it)
        if self.armed and tr is not None:
            reached = len(tr.reached) if own else tr.reached_before(t_s)  # (a shared list: read, never cleared)
            if reached > self._reached_seen:
                self.reached_events.extend(tr.reached[self._reached_seen:reached])
                self._reached_seen = reached
            if self.mode == "takeoff" and tr.finished:  # as PX4: AUTO.TAKEOFF hands over to AUTO.LOITER at the top
                self.mode = "hold"
                self.say(MAV.MAV_SEVERITY_INFO, "takeoff complete, holding")
        self.payload.update(t_s, self.pos, self.last_yaw)

    def say(self, severity, text):
        self.messages.append((severity, text))

    # ---- plans
    @_command
    def set_plan(self, mission_type, items):
        if mission_type in self.plans:
            self.plans[mission_type] = tuple(items)

    def obstacles(self):
        return fence_obstacles(self.plans[FENCE], self.origin) if self.guidance_enabled else []

    # ---- commands (each returns (MAV_RESULT, reason))
    @_command
    def arm(self, ready_reason: str | None):
        if self.armed:
            return MAV.MAV_RESULT_ACCEPTED, "already armed"
        if ready_reason:
            return MAV.MAV_RESULT_TEMPORARILY_REJECTED, ready_reason
        self.armed = True
        self.armings += 1
        self.say(MAV.MAV_SEVERITY_INFO, "armed")
        self._hold_here()
        return MAV.MAV_RESULT_ACCEPTED, "armed"

    @_command
    def disarm(self, force=False, reason: str = "disarmed"):
        """Disarm on the ground (or anywhere with `force`); `reason` is the STATUSTEXT said."""
        if self.armed and not self.landed and not force:
            return MAV.MAV_RESULT_DENIED, "disarm refused in flight (land first, or force with param2 = 21196)"
        self.armed = False
        self.mode = "hold"
        self.say(MAV.MAV_SEVERITY_INFO, reason)
        return MAV.MAV_RESULT_ACCEPTED, "disarmed"

    @_command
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
        self.ref = _HoldAt(p, p, self.t, self.speed_mps, self.last_yaw)
        self.mode = "hold"

    def _trajectory(self, items, start, **kw):
        """A MissionTrajectory of `items` from `start` with this vehicle's navigation settings."""
        kw.setdefault("speed_mps", self.speed_mps)
        return MissionTrajectory(items, self.home, start, self.t, nav=self.nav, origin=self.origin,
                                 start_yaw=self.last_yaw, **kw)

    @_command
    def start_mission(self):
        if not self.plans[MISSION]:
            return MAV.MAV_RESULT_DENIED, "no mission uploaded"
        if not self.armed:
            return MAV.MAV_RESULT_DENIED, "arm first"
        infeasible = feasibility.of_commander(self).errors  # as PX4: each reason said, critical; nothing flies
        if infeasible:
            for text in infeasible:
                self.say(MAV.MAV_SEVERITY_CRITICAL, feasibility.INFEASIBLE + text)
            return MAV.MAV_RESULT_DENIED, ""
        start = self._pos()
        obstacles = self.obstacles()
        scale = obstacle_scale(obstacles)
        self.roi = None  # as PX4: a mission starts without the region of interest of an earlier one
        self.payload.gimbal.point_at(None)
        cfg = scaled_guidance(self.guidance_cfg, obstacles)
        if not self.timed:  # the guide point must keep up with the mission's fastest leg, or it cuts the detours
            cfg = dataclasses.replace(cfg, c_s_mps=max(cfg.c_s_mps, GUIDE_SPEED_MARGIN * self._plan_speed()))

        def build():
            tr = self._trajectory(self.plans[MISSION], start, timed=self.timed,
                                  on_ground=self.landed and not self.timed,
                                  obstacles=[(c, r + scale) for c, r in obstacles])
            target = tr if self.timed else _VehicleGated(tr, self)
            return tr, (GuidedReference(target, cfg, obstacles, start=start) if obstacles else tr)

        if self.timed and self.shared is not None and cfg.gradient_at != "vehicle":
            # a timed reference at the guide point never looks at the vehicle: shareable
            # it starts from the vehicle's position only when the guide point starts there, or nothing is positioned
            from_start = bool(obstacles) or not any(it.command in POSITIONED for it in self.plans[MISSION])
            key = (self.plans[MISSION], tuple(obstacles), cfg, self.home, self.origin, self.t, self.speed_mps,
                   self.nav, self.last_yaw, tuple(start) if from_start else None)
            self.trajectory, self.ref = self.shared.get(key, build)
        else:
            self.trajectory, self.ref = build()
        self._reached_seen = self._actions_seen = 0
        self.mode = "mission"
        self.mission_started_at = self.t
        self.say(MAV.MAV_SEVERITY_INFO, f"mission started ({len(self.plans[MISSION])} items"
                                        f"{', timed' if self.timed else ''}"
                                        f"{f', avoiding {len(obstacles)} obstacles' if obstacles else ''})")
        return MAV.MAV_RESULT_ACCEPTED, "mission started"

    def _plan_speed(self) -> float:
        """The fastest horizontal speed the mission asks for (the cruise speed or a DO_CHANGE_SPEED)."""
        speeds = [self.speed_mps] + [float(it.param2) for it in self.plans[MISSION]
                                     if it.command == MAV.MAV_CMD_DO_CHANGE_SPEED and it.param1 in (0, 1)
                                     and it.param2 > 0]
        return max(speeds)

    def _simple(self, items, mode, **kw):
        tr = self._trajectory(items, self._pos(), roi=self.roi, **kw)
        self.trajectory = tr
        self._reached_seen = self._actions_seen = 0
        self.ref = tr
        self.mode = mode

    @_command
    def takeoff(self, alt_m=None):
        if not self.armed:
            return MAV.MAV_RESULT_DENIED, "arm first"
        alt = self.takeoff_alt_m if alt_m is None or not math.isfinite(alt_m) or alt_m <= 0 else alt_m
        n, e, _ = frames.zup_to_ned(self._pos())
        item = MissionItem.from_params(0, MAV.MAV_CMD_NAV_TAKEOFF, MAV.MAV_FRAME_LOCAL_NED,
                                       [0, 0, 0, math.nan, n, e, -alt])
        self._simple([item], "takeoff")
        return MAV.MAV_RESULT_ACCEPTED, f"taking off to {alt:.1f} m"

    @_command
    def goto(self, point, yaw_deg: float = math.nan, speed_mps: float | None = None):
        """Fly to `point` (Z-up) and hold there, in Hold (DO_REPOSITION, `autopilot.navigator.reposition`): a waypoint
        leg at `speed_mps` (None: the cruise speed) turning to `yaw_deg` (compass; NaN: MPC_YAW_MODE), climbing first
        when on the ground."""
        if not self.armed:
            return MAV.MAV_RESULT_DENIED, "arm first"
        n, e, d = frames.zup_to_ned(point)
        item = MissionItem.from_params(0, MAV.MAV_CMD_NAV_WAYPOINT, MAV.MAV_FRAME_LOCAL_NED,
                                       [0, 0, 0, yaw_deg, n, e, d])
        self._simple([item], "hold", speed_mps=speed_mps or self.speed_mps, on_ground=self.landed)
        return MAV.MAV_RESULT_ACCEPTED, f"going to {n:.1f} m N, {e:.1f} m E, {-d:.1f} m up"

    @_command
    def land(self):
        if not self.armed:
            return MAV.MAV_RESULT_DENIED, "not armed"
        n, e, _ = frames.zup_to_ned(self._pos())
        self._simple([MissionItem.from_params(0, MAV.MAV_CMD_NAV_LAND, MAV.MAV_FRAME_LOCAL_NED,
                                              [0, 0, 0, math.nan, n, e, 0])], "land")
        return MAV.MAV_RESULT_ACCEPTED, "landing"

    @_command
    def rtl(self):
        if not self.armed:
            return MAV.MAV_RESULT_DENIED, "not armed"
        self._simple([MissionItem.from_params(0, MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH, MAV.MAV_FRAME_MISSION,
                                              [0] * 7)], "rtl")
        return MAV.MAV_RESULT_ACCEPTED, "returning to launch"

    @_command
    def hold(self):
        if not self.armed:
            self.mode = "hold"
            return MAV.MAV_RESULT_ACCEPTED, "hold"
        self._hold_here()
        return MAV.MAV_RESULT_ACCEPTED, "holding position"

    @_command
    def demo(self):
        """The paper's circle from t = 0 of the vehicle clock (the walking skeleton's built-in reference)."""
        self.ref = CircleReference()
        self.trajectory = None
        self.mode = "demo"
        return MAV.MAV_RESULT_ACCEPTED, "flying the built-in circle"

    @_command
    def change_speed(self, speed_type, speed):
        """MAV_CMD_DO_CHANGE_SPEED as a command: the cruise speed from the next leg on (-2: MPC_XY_CRUISE)."""
        if speed == -1:
            return MAV.MAV_RESULT_ACCEPTED, ""
        if speed == -2:
            speed = self.nav.speed_mps
        if not (math.isfinite(speed) and 0 < speed <= 20):
            return MAV.MAV_RESULT_DENIED, "speed must be in (0, 20] m/s, -1 (no change) or -2 (default)"
        kind = int(speed_type) if math.isfinite(speed_type) else 1
        tr = self.trajectory
        if kind in (2, 3):
            if tr is not None:
                if kind == 2:
                    tr.climb = float(speed)
                else:
                    tr.descent = float(speed)
            return MAV.MAV_RESULT_ACCEPTED, ""
        self.speed_mps = float(speed)
        if tr is not None:
            tr.speed = float(speed)
        return MAV.MAV_RESULT_ACCEPTED, ""

    @_command
    def set_mode(self, main, sub):
        if not (math.isfinite(main) and math.isfinite(sub)):
            return MAV.MAV_RESULT_DENIED, "main and sub mode must be numbers"
        mode = MODE_BY_PX4.get((int(main), int(sub)))
        if mode is None:
            return MAV.MAV_RESULT_UNSUPPORTED, f"PX4 mode {int(main)}.{int(sub)} is not supported"
        return {"hold": self.hold, "mission": self.start_mission, "takeoff": self.takeoff, "land": self.land,
                "rtl": self.rtl, "demo": self.demo}[mode]()

    # ---- region of interest, home, payload (commands and mission items)
    def home_point(self):
        """Z-up position of home (on the ground at the home's altitude)."""
        return self.point_of(*self.home)

    def point_of(self, lat, lon, alt_amsl):
        """Z-up position of a geodetic point (AMSL altitude)."""
        n, e, _ = geo.geodetic_to_ned(lat, lon, self.origin[2], self.origin)
        return frames.ned_to_zup((n, e, -(alt_amsl - self.origin[2])))

    @_command
    def set_roi(self, point):
        """Face `point` (Z-up) from now on, and point the gimbal at it (None: no region of interest)."""
        self.roi = tuple(point) if point is not None else None
        if self.trajectory is not None:
            self.trajectory.roi = self.roi
        self.payload.gimbal.point_at(self.roi)
        return MAV.MAV_RESULT_ACCEPTED, ""

    @_command
    def set_home(self, lat, lon, alt_amsl, announce=True):
        """Move home (the return point) to a geodetic position."""
        if not (-90 <= lat <= 90 and -180 <= lon <= 180 and math.isfinite(alt_amsl)):
            return MAV.MAV_RESULT_DENIED, "home position out of range"
        self.home = (float(lat), float(lon), float(alt_amsl))
        if self.trajectory is not None:
            self.trajectory.home = self.home
        if announce:
            self.say(MAV.MAV_SEVERITY_INFO, f"home set to {lat:.7f}, {lon:.7f}, {alt_amsl:.1f} m")
        return MAV.MAV_RESULT_ACCEPTED, ""

    def here(self):
        """The vehicle's geodetic position (lat, lon, alt AMSL)."""
        n, e, d = frames.zup_to_ned(self._pos())
        return geo.ned_to_geodetic(n, e, d, self.origin)

    @_command
    def payload_command(self, command, p):
        """A camera or gimbal command (seven params in human units): (MAV_RESULT, reason)."""
        return self.payload.apply(command, p, self.t, self._pos(), roi=self.roi, home=self.home_point())

    def _mission_action(self, it):
        """A payload item the mission reached (autopilot.navigator.trajectory): camera, gimbal, ROI, home."""
        cmd = it.command
        if cmd in (MAV.MAV_CMD_DO_SET_ROI_LOCATION, MAV.MAV_CMD_DO_SET_ROI_NONE, MAV.MAV_CMD_DO_SET_ROI):
            self.roi = self.trajectory.roi
            self.payload.gimbal.point_at(self.roi)
            if cmd == MAV.MAV_CMD_DO_SET_ROI_NONE:
                self.payload.gimbal.neutral()
        elif cmd == MAV.MAV_CMD_DO_SET_ROI_WPNEXT_OFFSET:  # the vehicle turns by the yaw offset, the mount pitches
            self.roi = None
            self.payload.gimbal.set_angles(float(it.params7()[4]), 0.0)
        elif cmd == MAV.MAV_CMD_DO_SET_HOME:
            self.set_home(*self.trajectory.home)
        else:
            result, reason = self.payload_command(cmd, it.params7())
            if result != MAV.MAV_RESULT_ACCEPTED:
                self.say(MAV.MAV_SEVERITY_WARNING, f"mission item {it.seq}: {reason}")

    # ---- the reference for the autopilot's step
    def sample(self, t_s, pos=None):
        if self.ref is None:
            p = self._pos()
            return p, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), self.last_yaw
        out = self.ref.sample(t_s, pos)
        self.last_ref = out[0]
        self.last_yaw = out[3]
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
