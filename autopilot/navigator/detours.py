"""Straight mission legs routed around obstacles (vertical cylinders): the detour a leg of
`autopilot.navigator.trajectory.MissionTrajectory` takes when its horizontal path passes closer than an obstacle's
detour radius (that module's docstring says why and how)."""
from __future__ import annotations

import math

from autopilot.navigator.navigation import KEEP, RAMP_S, Seg
from autopilot.navigator.profiles import Arc


def _hdist(a, b):
    return math.hypot(a[0] - b[0], a[1] - b[1])


def _bearing(c, p):
    """Angle of p about c, from north towards east (the Arc convention; Z-up y is west)."""
    return math.atan2(-(p[1] - c[1]), p[0] - c[0])


def _on_circle(c, r, th, z):
    return (c[0] + r * math.cos(th), c[1] - r * math.sin(th), z)


class DetourLegs:
    """Mixin of MissionTrajectory: `_leg` (it uses the trajectory's `_line`, `speed` and `obstacles`)."""

    def _leg(self, p, q, i, acc, yaw=None, depth=0):
        """Segments of a straight leg p -> q of item i, around the obstacles in its way (module docstring)."""
        yaw = KEEP if yaw is None else yaw
        hit = self._first_obstacle(p, q) if depth < 8 else None
        if hit is None:
            return [Seg(self._line(p, q), i, acc, yaw)]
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
        piece = yaw._replace(gate=False)
        out = self._leg(p, t1, i, math.inf, piece, depth + 1)
        if angle > 1e-6:
            out.append(Seg(Arc(c, r, z, th1, angle, direction, self.speed, RAMP_S), i, math.inf, piece))
        return out + self._leg(t2, q, i, acc, yaw, depth + 1)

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
