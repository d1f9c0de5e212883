"""Mission items -> a smooth reference p_d, v_d, a_d (Z-up, NWU), segment by segment.

u_eq feeds the reference acceleration forward, so the reference must have continuous position, velocity and
acceleration. Straight segments (takeoff, waypoints, landing, return) use minimum-jerk (quintic) time scaling, at
rest at both ends; loiter circles ramp their speed up and down with a quintic smooth step, so the centripetal
acceleration is continuous too. Holds keep the point. Speed is the mission speed (DO_CHANGE_SPEED, param2 > 0).

Two modes (parameter MIS_TIMED):
* normal (PX4-like): the reference starts where the vehicle is, a segment ends only when its time is up and the
  vehicle is within the item's acceptance radius, and the vehicle takes off first if it is on the ground;
* timed (the paper's scenarios): the reference starts at the first item when the mission starts, never waits for
  the vehicle and circles at constant speed from the first instant, so `NAV_WAYPOINT` at the circle's start
  followed by `NAV_LOITER_TURNS` reproduces X = r sin(2 pi t/T), Y = r cos(2 pi t/T) exactly.

Item geometry: global frames via `l1quad.geo` about the home point (relative or AMSL altitude), local NED metres
otherwise; converted to Z-up here through `l1quad.frames`.

Obstacles (normal mode only): `obstacles=[(centre Z-up, detour radius m)]` are vertical cylinders the straight legs
must not cross. A leg whose horizontal path passes closer than the detour radius to a centre goes around it on the
shorter side instead: a line to the tangent point, an arc at the detour radius, a line from the far tangent point
(all at rest at their joints, so the reference stays smooth). Without this a potential field alone stalls in front
of an obstacle that sits on the line to a waypoint the target waits at (the attraction and the repulsion cancel on
the line). Only the last piece of a leg waits for the vehicle (the item's acceptance radius); the pieces of a
detour run on time. Timed missions (the paper's) are never re-routed.
"""
from __future__ import annotations

import math

from l1quad import frames, geo
from l1quad.mav import MAV
from l1quad.mission import GLOBAL_FRAMES, MissionItem

DEFAULT_SPEED_MPS = 2.0
DEFAULT_ACCEPT_M = 0.5
LAND_SPEED_MPS = 0.7
RAMP_S = 2.0
POSITIONED = frozenset({MAV.MAV_CMD_NAV_WAYPOINT, MAV.MAV_CMD_NAV_LOITER_TIME, MAV.MAV_CMD_NAV_TAKEOFF,
                        MAV.MAV_CMD_NAV_LAND})


def _quintic(x):
    """Smooth step s(x) on [0, 1] and its first two derivatives (zero slope and curvature at both ends)."""
    x = 0.0 if x < 0 else 1.0 if x > 1 else x
    return (x * x * x * (10 - 15 * x + 6 * x * x), 30 * x * x * (1 - x) ** 2, 60 * x * (1 - x) * (1 - 2 * x))


class Hold:
    def __init__(self, p, duration_s):
        self.p, self.duration = tuple(p), duration_s
        self.end = self.p

    def sample(self, tau):
        return self.p, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)


class Line:
    """p0 -> p1, minimum-jerk profile whose peak speed is `speed`."""

    def __init__(self, p0, p1, speed):
        self.p0, self.end = tuple(p0), tuple(p1)
        self.d = tuple(b - a for a, b in zip(p0, p1))
        length = math.sqrt(sum(c * c for c in self.d))
        self.duration = 1.875 * length / max(speed, 1e-3) if length > 1e-9 else 0.0

    def sample(self, tau):
        if self.duration <= 0:
            return self.end, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        s, ds, dds = _quintic(tau / self.duration)
        T = self.duration
        return (tuple(a + c * s for a, c in zip(self.p0, self.d)), tuple(c * ds / T for c in self.d),
                tuple(c * dds / (T * T) for c in self.d))


class Arc:
    """Circle about `centre` (Z-up) at height z, from angle theta0 (from north towards east), `angle_rad` long,
    direction +1 clockwise seen from above (MAVLink: positive loiter radius); speed ramps over `ramp_s`."""

    def __init__(self, centre, radius, z, theta0, angle_rad, direction, speed, ramp_s):
        self.c, self.r, self.z, self.th0, self.dir = centre, radius, z, theta0, direction
        self.v = max(speed, 1e-3)
        length = radius * angle_rad
        self.ramp = min(ramp_s, length / self.v) if ramp_s > 0 else 0.0
        self.cruise = (length - self.v * self.ramp) / self.v
        self.duration = 2 * self.ramp + self.cruise
        self.length = length
        self.end = self._point(self.th0 + self.dir * angle_rad)

    def _point(self, th):
        n, e = self.r * math.cos(th), self.r * math.sin(th)
        return (self.c[0] + n, self.c[1] - e, self.z)

    def _distance(self, tau):
        v, T = self.v, self.ramp
        if T > 0 and tau < T:
            x = tau / T
            h = x ** 3 * (10 - 15 * x + 6 * x * x)
            return v * T * (2.5 * x ** 4 - 3 * x ** 5 + x ** 6), v * h, v * 30 * x * x * (1 - x) ** 2 / T
        if tau < T + self.cruise:
            return v * T / 2 + v * (tau - T), v, 0.0
        x = min(1.0, (tau - T - self.cruise) / T) if T > 0 else 1.0
        h = 1 - x ** 3 * (10 - 15 * x + 6 * x * x)
        dist = v * T / 2 + v * self.cruise + v * T * (x - (2.5 * x ** 4 - 3 * x ** 5 + x ** 6))
        return dist, v * h, (-v * 30 * x * x * (1 - x) ** 2 / T) if T > 0 else 0.0

    def sample(self, tau):
        s, ds, dds = self._distance(tau)
        th = self.th0 + self.dir * s / self.r
        c, sn = math.cos(th), math.sin(th)
        vn, ve = -sn * ds * self.dir, c * ds * self.dir
        an = -sn * dds * self.dir - c * ds * ds / self.r
        ae = c * dds * self.dir - sn * ds * ds / self.r
        return self._point(th), (vn, -ve, 0.0), (an, -ae, 0.0)


def _hdist(a, b):
    return math.hypot(a[0] - b[0], a[1] - b[1])


def _bearing(c, p):
    """Angle of p about c, from north towards east (the Arc convention; Z-up y is west)."""
    return math.atan2(-(p[1] - c[1]), p[0] - c[0])


def _on_circle(c, r, th, z):
    return (c[0] + r * math.cos(th), c[1] - r * math.sin(th), z)


def item_position(item: MissionItem, home, current):
    """Z-up position of an item (metres from the local origin); "here" and NaN coordinates keep `current`."""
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
        up = item.z
    else:
        up = -item.z
    return frames.ned_to_zup((n, e, -up))


class MissionTrajectory:
    """The reference of a mission; `sample(t, vehicle_pos)` advances through the items as their ends are reached.

    `current` is the index of the item being flown; `reached` collects item seqs as they complete (the link turns
    them into MISSION_ITEM_REACHED); `finished` once the last item is done (then the last point is held, or the
    vehicle is on the ground after a landing: `landed`).
    """

    def __init__(self, items, home, start_pos, t0_s, timed=False, speed_mps=DEFAULT_SPEED_MPS, on_ground=False,
                 obstacles=()):
        self.items = [it for it in items]
        self.obstacles = [] if timed else [(tuple(c), float(r)) for c, r in obstacles if r > 0]
        self.home = home
        self.timed = timed
        self.speed = speed_mps
        self.segs = []  # (segment, item index, accept radius)
        self.reached = []
        self.finished = not self.items
        self.landed = False
        self.current = 0
        self.t_seg = t0_s
        self.pos = tuple(start_pos)
        self.k = -1
        self._queue = []
        if on_ground and not timed and self.items and self.items[0].command != MAV.MAV_CMD_NAV_TAKEOFF:
            z = item_position(self.items[0], home, self.pos)[2]
            self._queue.append((Line(self.pos, (self.pos[0], self.pos[1], max(z, 2.0)), 1.0), -1, 0.5))
        self._idx = 0
        if timed:
            first = next((it for it in self.items if it.command in POSITIONED), None)
            if first is not None:
                self.pos = item_position(first, home, self.pos)
        self._seg = None
        self._seg_item = None
        self._last_t, self._last = None, None
        self._next()

    def _expand(self, i):
        """Segments of item i from the current reference point."""
        it = self.items[i]
        cmd = it.command
        p = self.pos
        acc = DEFAULT_ACCEPT_M
        if cmd == MAV.MAV_CMD_DO_CHANGE_SPEED:
            if it.param2 > 0:
                self.speed = float(it.param2)
            return []
        if cmd == MAV.MAV_CMD_NAV_TAKEOFF:
            tgt = item_position(it, self.home, p)
            return [(Line(p, (p[0], p[1], tgt[2]), min(self.speed, 1.5)), i, acc)]
        if cmd == MAV.MAV_CMD_NAV_WAYPOINT:
            tgt = item_position(it, self.home, p)
            acc = it.param2 if it.param2 > 0 else acc
            out = self._leg(p, tgt, i, acc)
            if it.param1 > 0:
                out.append((Hold(tgt, float(it.param1)), i, acc))
            return out
        if cmd == MAV.MAV_CMD_NAV_LOITER_TIME:
            tgt = item_position(it, self.home, p)
            return self._leg(p, tgt, i, acc) + [(Hold(tgt, max(0.0, float(it.param1))), i, acc)]
        if cmd == MAV.MAV_CMD_NAV_LOITER_TURNS:
            c = item_position(it, self.home, p)
            r = abs(it.param3) if it.param3 and not math.isnan(it.param3) else 5.0
            direction = 1.0 if not it.param3 or it.param3 > 0 else -1.0
            n, e = p[0] - c[0], -(p[1] - c[1])
            th0 = math.atan2(e, n) if math.hypot(n, e) > 1e-6 else 0.0
            entry = (c[0] + r * math.cos(th0), c[1] - r * math.sin(th0), c[2])
            out = []
            if math.dist(entry, p) > 1e-6:
                out.extend(self._leg(p, entry, i, acc))
            ramp = 0.0 if self.timed else RAMP_S
            out.append((Arc(c, r, c[2], th0, 2 * math.pi * max(it.param1, 0.0), direction, self.speed, ramp),
                        i, max(acc, 1.0)))
            return out
        if cmd in (MAV.MAV_CMD_NAV_LAND, MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH):
            if cmd == MAV.MAV_CMD_NAV_LAND:
                tgt = item_position(it, self.home, p)
            else:
                tgt = (0.0, 0.0, p[2])
            over = (tgt[0], tgt[1], p[2])
            return self._leg(p, over, i, acc) + [(Line(over, (over[0], over[1], 0.0), LAND_SPEED_MPS), i, acc)]
        return []

    def _leg(self, p, q, i, acc, depth=0):
        """Segments of a straight leg p -> q of item i, around the obstacles in its way (module docstring)."""
        hit = self._first_obstacle(p, q) if depth < 8 else None
        if hit is None:
            return [(Line(p, q, self.speed), i, acc)]
        c, r, frac = hit
        best = None
        for direction in (1.0, -1.0):  # +1: clockwise seen from above (the Arc convention)
            th1 = _bearing(c, p) + direction * math.acos(r / _hdist(c, p))
            th2 = _bearing(c, q) - direction * math.acos(r / _hdist(c, q))
            angle = (direction * (th2 - th1)) % (2 * math.pi)
            z = p[2] + (q[2] - p[2]) * frac
            t1, t2 = _on_circle(c, r, th1, z), _on_circle(c, r, th2, z)
            length = _hdist(p, t1) + r * angle + _hdist(t2, q)
            if best is None or length < best[0] - 1e-6:
                best = (length, direction, th1, angle, t1, t2)
        _, direction, th1, angle, t1, t2 = best
        out = self._leg(p, t1, i, math.inf, depth + 1)
        if angle > 1e-6:
            out.append((Arc(c, r, z, th1, angle, direction, self.speed, RAMP_S), i, math.inf))
        return out + self._leg(t2, q, i, acc, depth + 1)

    def _first_obstacle(self, p, q):
        """(centre, detour radius, fraction along p -> q) of the first obstacle the leg passes too close, or None.

        Obstacles whose detour circle holds p or q are left to the guidance (no tangent exists)."""
        dx, dy = q[0] - p[0], q[1] - p[1]
        length = math.hypot(dx, dy)
        if length < 1e-6:
            return None
        ux, uy = dx / length, dy / length
        best = None
        for c, r in self.obstacles:
            wx, wy = c[0] - p[0], c[1] - p[1]
            along = wx * ux + wy * uy
            if not 0.0 < along < length or abs(wx * uy - wy * ux) >= r:
                continue
            if _hdist(c, p) <= r * (1 + 1e-9) or _hdist(c, q) <= r * (1 + 1e-9):
                continue
            if best is None or along < best[2] * length:
                best = (c, r, along / length)
        return best

    def _next(self):
        while not self._queue and self._idx < len(self.items):
            self._queue.extend(self._expand(self._idx))
            if not self._queue:  # an item with no motion (DO_CHANGE_SPEED) is reached at once
                self.reached.append(self.items[self._idx].seq)
            self._idx += 1
        if not self._queue:
            self._seg = Hold(self.pos, math.inf)
            self._seg_item = None
            self.finished = True
            return
        self._seg, self._seg_item, self._accept = self._queue.pop(0)
        if self._seg_item is not None and self._seg_item >= 0:
            self.current = self._seg_item

    def sample(self, t_s: float, vehicle_pos=None):
        """(p_d, v_d, a_d, psi_d) at time t_s; vehicle_pos (Z-up) gates segment ends in normal mode. A timed
        trajectory remembers its last sample (a shared one is asked once per vehicle at the same t)."""
        if self.timed and t_s == self._last_t:
            return self._last
        out = self._sample(t_s, vehicle_pos)
        if self.timed:
            self._last_t, self._last = t_s, out
        return out

    def _sample(self, t_s: float, vehicle_pos):
        while True:
            tau = t_s - self.t_seg
            if tau < self._seg.duration or self.finished:
                break
            close = (self.timed or vehicle_pos is None or
                     math.dist(vehicle_pos, self._seg.end) <= self._accept)
            if not close:
                tau = self._seg.duration
                break
            self.t_seg += self._seg.duration
            self.pos = self._seg.end
            item = self._seg_item
            last_of_item = not self._queue or self._queue[0][1] != item
            if item is not None and item >= 0 and last_of_item:
                self.reached.append(self.items[item].seq)
                if self.items[item].command in (MAV.MAV_CMD_NAV_LAND, MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH):
                    self.landed = True
            self._next()
        p, v, a = self._seg.sample(min(tau, self._seg.duration))
        return p, v, a, 0.0
