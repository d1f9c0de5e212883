"""Mission items -> a smooth reference p_d, v_d, a_d, psi_d (Z-up, NWU), segment by segment.

The pieces and their time laws are `autopilot.navigator.profiles`; the speeds are PX4's parameters (`NavConfig`). Two
modes (MIS_TIMED): normal (PX4-like: the reference starts where the vehicle is and waits for it at each item) and timed
(the paper's scenarios: it never waits). Item geometry goes through `l1quad.geo` and `l1quad.frames`; in normal mode the
legs go around the obstacles (`autopilot.navigator.detours`). What each item does, the two modes and the detours:
docs/plans.md ("Mission items").
"""
from __future__ import annotations

import math

from l1quad import frames, geo
from l1quad.mavlink.mav import MAV
from l1quad.mavlink.mission import GLOBAL_FRAMES, MissionItem
from autopilot.navigator.detours import DetourLegs, _hdist
from autopilot.navigator.navigation import (KEEP, RAMP_S, YAW_ALONG_PATH, YAW_AWAY_FROM_HOME,
    YAW_TOWARDS_HOME, YAW_TOWARDS_WAYPOINT, NavConfig, Seg, Yaw)
from autopilot.navigator.profiles import Arc, Hold, HeadingTracker, Line

C = MAV
DEFAULT_ACCEPT_M = 0.5  # the items other than waypoints (takeoff, loiter, land, return): PX4 has no radius for them
YAW_ACCEPT_RAD = math.radians(1.0)  # the reference's heading within this of the item's: the item's yaw is reached
MAX_JUMPS_IN_A_ROW = 1000  # DO_JUMP chains with no motion in between: the mission ends there (a loop of jumps)
POSITIONED = frozenset({C.MAV_CMD_NAV_WAYPOINT, C.MAV_CMD_NAV_LOITER_TIME, C.MAV_CMD_NAV_TAKEOFF,
                        C.MAV_CMD_NAV_LAND})
PAYLOAD = frozenset({C.MAV_CMD_IMAGE_START_CAPTURE, C.MAV_CMD_IMAGE_STOP_CAPTURE, C.MAV_CMD_DO_DIGICAM_CONTROL,
                     C.MAV_CMD_DO_SET_CAM_TRIGG_DIST, C.MAV_CMD_DO_MOUNT_CONTROL,
                     C.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, C.MAV_CMD_DO_SET_ROI_LOCATION, C.MAV_CMD_DO_SET_ROI_NONE,
                     C.MAV_CMD_DO_SET_ROI, C.MAV_CMD_DO_SET_ROI_WPNEXT_OFFSET, C.MAV_CMD_DO_SET_HOME})
NO_ROI_HEADING = frozenset({C.MAV_CMD_NAV_TAKEOFF, C.MAV_CMD_NAV_LAND})
YAW_GATED = frozenset({C.MAV_CMD_NAV_WAYPOINT, C.MAV_CMD_NAV_LOITER_TIME, C.MAV_CMD_CONDITION_YAW})


class SharedReferences:
    """Timed mission references shared by the commanders of one batch (`autopilot.flight.Autopilot`). A timed mission
    never looks at the vehicle (`autopilot.navigator.trajectory`, `autopilot.navigator.guidance` on its own guide
    point), so commanders that start the same plan at the same instant from the same point fly the very same reference:
    it is built once, and sampled once per step (the references remember their last sample)."""

    def __init__(self):
        self._refs: dict = {}
        self._held: set = set()  # id of every reference held (they live as long as this object)

    def get(self, key, build):
        """The (trajectory, reference) of `key`, made by `build()` the first time."""
        ref = self._refs.get(key)
        if ref is None:
            ref = self._refs[key] = build()
            self._held.add(id(ref[1]))
        return ref

    def holds(self, reference) -> bool:
        """True when `reference` is one of the shared ones (it never looks at the vehicle)."""
        return id(reference) in self._held


def heading_to(p, q):
    """Z-up yaw (rad) of the direction p -> q (0 north, positive towards west)."""
    return math.atan2(q[1] - p[1], q[0] - p[0])


def item_position(item: MissionItem, home, current, home_alt_m: float | None = None):
    """Z-up position of an item (metres from the local origin `home`); "here" and NaN coordinates keep `current`.
    `home_alt_m`: the AMSL altitude relative altitudes refer to (default: the origin's)."""
    if item.is_here:
        n, e = current[0], -current[1]
    elif item.frame in GLOBAL_FRAMES:
        n, e, _ = geo.geodetic_to_ned(item.lat_deg, item.lon_deg, home[2], home)
    else:
        n, e = item.north_m, item.east_m
    if math.isnan(item.z):
        up = current[2]
    elif item.frame in (MAV.MAV_FRAME_GLOBAL, MAV.MAV_FRAME_GLOBAL_INT):
        up = item.z - home[2]
    elif item.frame in GLOBAL_FRAMES:
        up = item.z if home_alt_m is None else item.z + (home_alt_m - home[2])
    else:
        up = -item.z
    return frames.ned_to_zup((n, e, -up))


def _yaw_param(v) -> float | None:
    """Z-up yaw (rad) of a MAVLink yaw in degrees (compass, clockwise from north), None for NaN."""
    return None if not math.isfinite(v) else -math.radians(v)


class MissionTrajectory(DetourLegs):
    """The reference of a mission; `sample(t, vehicle_pos)` advances through the items as their ends are reached.

    `current` is the index of the item being flown; `reached` collects item seqs as they complete (the link turns
    them into MISSION_ITEM_REACHED); `actions` the payload items reached (for the commander); `finished` once the
    last item is done (then the last point is held, or the vehicle is on the ground after a landing: `landed`).
    `origin` is the local frame's geodetic origin, `home` the home the items' relative altitudes and the return
    refer to (both (lat, lon, alt AMSL); `home` defaults to the origin, `origin` to `home`).
    """

    def __init__(self, items, home, start_pos, t0_s, timed=False, speed_mps=None, on_ground=False,
                 obstacles=(), nav: NavConfig | None = None, origin=None, start_yaw: float = 0.0, roi=None):
        self.nav = nav if nav is not None else NavConfig()
        self.items = [it for it in items]
        self.obstacles = [] if timed else [(tuple(c), float(r)) for c, r in obstacles if r > 0]
        self.origin = tuple(origin) if origin is not None else tuple(home)
        self.home = tuple(home)
        self.timed = timed
        self.speed = float(speed_mps) if speed_mps is not None else self.nav.speed_mps
        self.climb = self.nav.climb_mps
        self.descent = self.nav.descent_mps
        self.segs = []
        self.reached = []
        self.actions: list[MissionItem] = []
        self.finished = not self.items
        self.landed = False
        self.current = 0
        self.t_seg = t0_s
        self.pos = tuple(start_pos)
        self.roi = roi  # Z-up point the vehicle faces, or None
        self.roi_next_offset = None  # DO_SET_ROI_WPNEXT_OFFSET: face the next waypoint turned by this (psi, rad)
        self.heading = HeadingTracker(start_yaw, math.radians(self.nav.yaw_rate_dps))
        self.psi = float(start_yaw)
        self._jumps: dict[int, int] = {}
        self._index_of = {it.seq: k for k, it in enumerate(self.items)}
        self._queue: list[Seg] = []
        if on_ground and not timed and self.items and self.items[0].command != C.MAV_CMD_NAV_TAKEOFF:
            z = self._position(self.items[0], self.pos)[2]
            self._queue.append(Seg(Line(self.pos, (self.pos[0], self.pos[1], max(z, 2.0)), 1.0,
                                        self.nav.accel_mps2), -1, 0.5, Yaw(roi=False)))
        self._idx = 0
        if timed:
            first = next((it for it in self.items if it.command in POSITIONED), None)
            if first is not None:
                self.pos = self._position(first, self.pos)
        self._seg = None
        self._last_t, self._last = None, None
        self._before = (None, 0, 0)  # (t, reached, actions) before the sample of time t
        self._next()

    # ---- geometry
    def _position(self, item, current):
        return item_position(item, self.origin, current, self.home[2])

    def home_point(self):
        """Z-up position of the current home (on the ground)."""
        n, e, _ = geo.geodetic_to_ned(self.home[0], self.home[1], self.origin[2], self.origin)
        return frames.ned_to_zup((n, e, -(self.home[2] - self.origin[2])))

    def _line(self, p, q, speed=None):
        return Line(p, q, self.speed if speed is None else speed, self.nav.accel_mps2)

    def _nan_yaw(self, target) -> Yaw:
        """The heading of a leg to `target` whose item leaves the yaw to the vehicle (MPC_YAW_MODE)."""
        mode = self.nav.yaw_mode
        if mode == YAW_TOWARDS_WAYPOINT:
            return Yaw("toward", target)
        if mode in (YAW_TOWARDS_HOME, YAW_AWAY_FROM_HOME):
            return Yaw("toward" if mode == YAW_TOWARDS_HOME else "away", self.home_point())
        if mode == YAW_ALONG_PATH:
            return Yaw("along")
        return KEEP

    def _item_yaw(self, it, target) -> Yaw:
        psi = _yaw_param(it.param4)
        if psi is None:
            return self._nan_yaw(target)
        return Yaw("fixed", psi, gate=it.command in YAW_GATED)

    # ---- expansion of items into segments
    def _expand(self, i) -> list:
        """Segments of item i from the current reference point (payload items go to `actions`)."""
        it = self.items[i]
        cmd = it.command
        p = self.pos
        acc = DEFAULT_ACCEPT_M
        handler = self._EXPAND.get(cmd)
        if handler is not None:
            out = handler(self, i, it, p, acc)
        elif cmd in PAYLOAD:
            self._payload(it, p)
            out = []
        else:
            out = []
        if out and not it.autocontinue:
            out.append(Seg(Hold(out[-1].seg.end, math.inf), -2, math.inf, out[-1].yaw))
        return out

    def _payload(self, it, p):
        cmd = it.command
        if cmd == C.MAV_CMD_DO_SET_ROI_LOCATION or (cmd == C.MAV_CMD_DO_SET_ROI and
                                                    int(it.param1) == C.MAV_ROI_LOCATION):
            self.roi, self.roi_next_offset = self._position(it, p), None
        elif cmd == C.MAV_CMD_DO_SET_ROI_WPNEXT_OFFSET:  # param7: yaw offset (deg, clockwise) from the next waypoint
            self.roi = None
            self.roi_next_offset = -math.radians(it.z) if math.isfinite(it.z) else 0.0
        elif cmd == C.MAV_CMD_DO_SET_ROI_NONE or cmd == C.MAV_CMD_DO_SET_ROI:
            self.roi, self.roi_next_offset = None, None
        elif cmd == C.MAV_CMD_DO_SET_HOME:
            if it.param1 == 1 or it.is_here or not it.is_global:
                n, e, d = frames.zup_to_ned(p)
                lat, lon, alt = geo.ned_to_geodetic(n, e, d, self.origin)
                self.home = (lat, lon, alt)
            else:
                alt = it.z if it.frame in (C.MAV_FRAME_GLOBAL, C.MAV_FRAME_GLOBAL_INT) else it.z + self.home[2]
                self.home = (it.lat_deg, it.lon_deg, alt)
            it = it.replace(frame=C.MAV_FRAME_GLOBAL_INT, x=round(self.home[0] * 1e7), y=round(self.home[1] * 1e7),
                            z=self.home[2], param1=0.0)
        self.actions.append(it)

    def _change_speed(self, i, it, p, acc):
        kind = int(it.param1) if math.isfinite(it.param1) else 1
        v = float(it.param2)
        if v == -2:
            v = {2: self.nav.climb_mps, 3: self.nav.descent_mps}.get(kind, self.nav.speed_mps)
        if v > 0:
            if kind == 2:
                self.climb = v
            elif kind == 3:
                self.descent = v
            else:
                self.speed = v
        return []

    def _takeoff(self, i, it, p, acc):
        tgt = self._position(it, p)
        psi = _yaw_param(it.param4)
        yaw = Yaw("fixed", psi, roi=False) if psi is not None else Yaw(roi=False)
        return [Seg(self._line(p, (p[0], p[1], tgt[2]), self.nav.takeoff_speed_mps), i, acc, yaw)]

    def _waypoint(self, i, it, p, acc):
        tgt = self._position(it, p)
        acc = it.param2 if it.param2 > 0 else self.nav.accept_radius_m  # NAV_ACC_RAD, as PX4
        yaw = self._item_yaw(it, tgt)
        out = self._leg(p, tgt, i, acc, yaw)
        if it.command == C.MAV_CMD_NAV_WAYPOINT and it.param1 > 0:
            out.append(Seg(Hold(tgt, float(it.param1)), i, acc, yaw._replace(gate=False)))
        return out

    def _loiter_time(self, i, it, p, acc):
        tgt = self._position(it, p)
        yaw = self._item_yaw(it, tgt)
        return self._leg(p, tgt, i, acc, yaw) + [Seg(Hold(tgt, max(0.0, float(it.param1))), i, acc,
                                                       yaw._replace(gate=False))]

    def _loiter_turns(self, i, it, p, acc):
        c = self._position(it, p)
        r = abs(it.param3) if it.param3 and not math.isnan(it.param3) else 5.0
        direction = 1.0 if not it.param3 or it.param3 > 0 else -1.0
        n, e = p[0] - c[0], -(p[1] - c[1])
        th0 = math.atan2(e, n) if math.hypot(n, e) > 1e-6 else 0.0
        entry = (c[0] + r * math.cos(th0), c[1] - r * math.sin(th0), c[2])
        out = []
        if math.dist(entry, p) > 1e-6:
            out.extend(self._leg(p, entry, i, acc, self._nan_yaw(entry)))
        ramp = 0.0 if self.timed else RAMP_S
        along = Yaw("along") if self.nav.yaw_mode == YAW_ALONG_PATH else KEEP
        out.append(Seg(Arc(c, r, c[2], th0, 2 * math.pi * max(it.param1, 0.0), direction, self.speed, ramp),
                       i, max(acc, 1.0), along))
        return out

    def _descend(self, i, over, acc, ground_z=0.0):
        """Straight down from `over` to the ground: at the descent speed to MPC_LAND_ALT2, then the landing speed."""
        out = []
        slow_from = ground_z + self.nav.land_alt2_m
        top = over
        if over[2] > slow_from + 0.5:
            top = (over[0], over[1], slow_from)
            out.append(Seg(self._line(over, top, self.descent), i, math.inf, Yaw(roi=False)))
        out.append(Seg(self._line(top, (over[0], over[1], ground_z), self.nav.land_speed_mps), i, acc,
                       Yaw(roi=False)))
        return out

    def _land(self, i, it, p, acc):
        tgt = self._position(it, p)
        over = (tgt[0], tgt[1], p[2])
        return self._leg(p, over, i, acc, self._nan_yaw(over)) + self._descend(i, over, acc)

    def _rtl(self, i, it, p, acc):
        home = self.home_point()
        nav = self.nav
        out = []
        cruise_z = max(p[2], home[2] + nav.rtl_return_alt_m)
        q = p
        if cruise_z > p[2] + 0.05:
            q = (p[0], p[1], cruise_z)
            out.append(Seg(self._line(p, q, self.climb), i, math.inf))
        over = (home[0], home[1], q[2])
        out += self._leg(q, over, i, math.inf, self._nan_yaw(over))
        low = home[2] + nav.rtl_descend_alt_m
        if over[2] > low + 0.05:
            below = (over[0], over[1], low)
            out.append(Seg(self._line(over, below, self.descent), i, math.inf))
            over = below
        if out:
            last = out[-1]
            out[-1] = last._replace(accept=acc)  # the vehicle must be over home before it descends to land
        return out + self._descend(i, over, acc)

    def _delay(self, i, it, p, acc):
        return [Seg(Hold(p, max(0.0, float(it.param1))), i, math.inf)]

    def _condition_yaw(self, i, it, p, acc):
        psi0 = self.psi
        angle = math.radians(float(it.param1))
        direction = int(it.param3) if math.isfinite(it.param3) else 0
        if it.param4 == 1:  # relative to the current heading; compass clockwise is -psi
            delta = -angle if direction >= 0 else angle
        else:
            want = -angle
            if direction > 0:    # clockwise: psi decreases
                delta = -((psi0 - want) % (2 * math.pi))
            elif direction < 0:  # counter-clockwise: psi increases
                delta = (want - psi0) % (2 * math.pi)
            else:
                delta = frames.wrap_pi(want - psi0)
        rate = math.radians(it.param2) if math.isfinite(it.param2) and it.param2 > 0 else None
        return [Seg(Hold(p, 0.0), i, math.inf, Yaw("turn", psi0 + delta, gate=True, rate=rate, roi=False))]

    _EXPAND = {C.MAV_CMD_DO_CHANGE_SPEED: _change_speed, C.MAV_CMD_NAV_TAKEOFF: _takeoff,
               C.MAV_CMD_NAV_WAYPOINT: _waypoint, C.MAV_CMD_CONDITION_GATE: _waypoint,
               C.MAV_CMD_NAV_LOITER_TIME: _loiter_time, C.MAV_CMD_NAV_LOITER_TURNS: _loiter_turns,
               C.MAV_CMD_NAV_LAND: _land, C.MAV_CMD_NAV_RETURN_TO_LAUNCH: _rtl, C.MAV_CMD_NAV_DELAY: _delay,
               C.MAV_CMD_CONDITION_YAW: _condition_yaw}

    def _jump(self, i) -> int:
        """Index of the item after DO_JUMP item i (its target while it has repeats left, as PX4)."""
        it = self.items[i]
        repeat = int(it.param2) if math.isfinite(it.param2) else 0
        done = self._jumps.get(i, 0)
        target = self._index_of.get(int(it.param1)) if math.isfinite(it.param1) else None
        if target is None or not (repeat < 0 or done < repeat):
            return i + 1
        self._jumps[i] = done + 1
        return target

    def _next(self):
        steps = 0
        while not self._queue and self._idx < len(self.items) and steps < MAX_JUMPS_IN_A_ROW:
            steps += 1
            i = self._idx
            if self.items[i].command == C.MAV_CMD_DO_JUMP:
                self._idx = self._jump(i)
                continue
            self._queue.extend(self._expand(i))
            if not self._queue:  # an item with no motion (DO_CHANGE_SPEED, camera...) is reached at once
                self.reached.append(self.items[i].seq)
            self._idx += 1
        if not self._queue:
            self._seg = Seg(Hold(self.pos, math.inf), -3, math.inf)
            self.finished = True
            return
        self._seg = self._queue.pop(0)
        if self._seg.item >= 0:
            self.current = self._seg.item

    # ---- the reference
    def _heading_target(self, p, v):
        """The unwrapped psi target of the current segment at reference point p (None: keep the heading)."""
        y = self._seg.yaw
        psi = self.heading.psi
        if self.roi is not None and y.roi and _hdist(p, self.roi) > 1.0:
            return psi + frames.wrap_pi(heading_to(p, self.roi) - psi)
        if self.roi_next_offset is not None and y.roi:
            end = self._seg.seg.end
            if _hdist(p, end) > 1.0:
                return psi + frames.wrap_pi(heading_to(p, end) + self.roi_next_offset - psi)
            return None
        kind = y.kind
        if kind == "turn":  # CONDITION_YAW: unwrapped already, in the direction it asked for
            return y.value
        if kind == "fixed":
            return psi + frames.wrap_pi(y.value - psi)
        if kind in ("toward", "away") and _hdist(p, y.value) > 1.0:
            b = heading_to(p, y.value) if kind == "toward" else heading_to(y.value, p)
            return psi + frames.wrap_pi(b - psi)
        if kind == "along" and math.hypot(v[0], v[1]) > 0.5:
            return psi + frames.wrap_pi(math.atan2(v[1], v[0]) - psi)
        return None

    def _heading_done(self, seg) -> bool:
        """True unless the segment must end on a heading the reference has not reached yet (at rest at its end)."""
        y = self._seg.yaw
        if not y.gate or self.timed:
            return True
        target = self._heading_target(seg.end, (0.0, 0.0, 0.0))
        return target is None or (abs(target - self.heading.psi) <= YAW_ACCEPT_RAD and abs(self.heading.rate) < 0.05)

    def sample(self, t_s: float, vehicle_pos=None):
        """(p_d, v_d, a_d, psi_d) at time t_s; vehicle_pos (Z-up) gates segment ends in normal mode. A timed
        trajectory remembers its last sample (a shared one is asked once per vehicle at the same t)."""
        if self.timed and t_s == self._last_t:
            return self._last
        self._before = (t_s, len(self.reached), len(self.actions))
        out = self._sample(t_s, vehicle_pos)
        if self.timed:
            self._last_t, self._last = t_s, out
        return out

    def peek(self, t_s: float):
        """What `sample(t_s)` of a timed trajectory will return when t_s falls in the current segment (no segment
        ends, so no event): the sample, with nothing of the trajectory changed; None otherwise. `take` then takes it
        as `sample` would, while `_seg` and `t_seg` are still what they were."""
        seg = self._seg.seg
        tau = t_s - self.t_seg
        if not self.timed or not (tau < seg.duration or self.finished):
            return None
        p, v, a = seg.sample(min(tau, seg.duration))
        return p, v, a, 0.0

    def take(self, t_s: float, out):
        """`sample(t_s)` of a timed trajectory whose `peek(t_s)` gave `out`, the segment unchanged since: the same
        answer and the same memory of it."""
        if t_s == self._last_t:
            return self._last
        self._before = (t_s, len(self.reached), len(self.actions))
        self._last_t, self._last = t_s, out
        return out

    def reached_before(self, t_s: float) -> int:
        """How many of `reached` the samples before time t_s made: a shared trajectory already sampled at t_s by
        another vehicle's step shows each vehicle its events of a sample at its next step, as an own one does."""
        return self._before[1] if self._before[0] == t_s else len(self.reached)

    def actions_before(self, t_s: float) -> int:
        """How many of `actions` the samples before time t_s made (`reached_before`)."""
        return self._before[2] if self._before[0] == t_s else len(self.actions)

    def _sample(self, t_s: float, vehicle_pos):
        while True:
            seg = self._seg.seg
            tau = t_s - self.t_seg
            if tau < seg.duration or self.finished:
                break
            close = (self.timed or vehicle_pos is None or
                     math.dist(vehicle_pos, seg.end) <= self._seg.accept)
            if not close or not self._heading_done(seg):
                tau = seg.duration
                break
            self.t_seg += seg.duration
            self.pos = seg.end
            item = self._seg.item
            last_of_item = not self._queue or self._queue[0].item != item
            if item >= 0 and last_of_item:
                self.reached.append(self.items[item].seq)
                if self.items[item].command in (C.MAV_CMD_NAV_LAND, C.MAV_CMD_NAV_RETURN_TO_LAUNCH):
                    self.landed = True
            self._next()
        p, v, a = self._seg.seg.sample(min(tau, self._seg.seg.duration))
        if self.timed:
            return p, v, a, 0.0
        self.psi = self.heading.step(t_s, self._heading_target(p, v), self._seg.yaw.rate)
        return p, v, a, self.psi
