"""Failsafes of the autopilot: state or position lost, ground-station data link lost, geofence breach, tilt limit.

Pure: vehicle time and the ages of the inputs come in as arguments; no sockets or clocks. `autopilot.link` feeds
`Failsafes.update` once per control step; the reaction goes through the `Commander` (hold, return, land,
terminate) and is announced there as a STATUSTEXT. Each failsafe is a parameter (PX4's names where PX4 has one):

* estimation lost (`FS_STATE_TO`, `FS_LAND_DELAY`): the state stream (ODOMETRY) is older than FS_STATE_TO of vehicle
  time, or has no position (GPS lost): the autopilot flies on dead reckoning (`autopilot.deadreckon`), holds at
  once and lands after FS_LAND_DELAY if the estimate has not come back. When it comes back, it says so and stays
  in the mode the failsafe chose (PX4 does not resume a mission on its own either).
* data link lost (`NAV_DLL_ACT`, `COM_DL_LOSS_T`): armed, a ground station was heard, and no HEARTBEAT from any
  for COM_DL_LOSS_T seconds of wall time: 0 continue (PX4's default, "disabled": not watched, no message), 1 hold,
  2 return, 3 land. A ground station is what sends HEARTBEATs of MAV_TYPE_GCS (`l1quad-ground watch`, QGC, MAVSDK);
  the one-shot commands of `l1quad-ground` do not, so running one command at a time is not a link that can be lost.
* geofence (`GF_ACTION`): the vehicle inside an exclusion circle or polygon, or outside the inclusion fences:
  0 none, 1 warning, 2 hold, 3 return, 4 terminate, 5 land (PX4's numbering). Default warning: the paper's
  avoidance scenario measures the clearance and must not have the fence fly the vehicle for the controller.
* tilt (`FD_FAIL_TILT`, `FD_FAIL_TTRI`, `FD_ACT`): roll or pitch combined beyond the limit for the trigger time
  (PX4's failure detector): 0 none, 1 warning, 2 terminate (rotors off). Default warning, as PX4 ships with flight
  termination behind a circuit breaker.
* battery (`SIM_BAT_DRAIN`, `SIM_BAT_MIN_PCT`, `BAT_LOW_THR`, `BAT_CRIT_THR`, `BAT_EMERGEN_THR`, `COM_LOW_BAT_ACT`):
  PX4 SITL's simulated battery and PX4's low-battery failsafe, `autopilot.battery`; default warning only, and with
  PX4's defaults the battery stops at 50 %, above every threshold.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from l1quad.config import param
from l1quad.mavlink.mav import MAV
from l1quad.mavlink.mission import FENCE
from autopilot.battery import Battery, BatteryConfig
from autopilot.navigator.trajectory import item_position

DLL_ACTIONS = {0: "continue", 1: "hold", 2: "return", 3: "land"}
GF_ACTIONS = {0: "none", 1: "warning", 2: "hold", 3: "return", 4: "terminate", 5: "land"}
FD_ACTIONS = {0: "none", 1: "warning", 2: "terminate"}


@dataclass(frozen=True)
class FailsafeConfig:
    """Failsafe parameters (the GCS parameter names are in `PARAMS`)."""
    state_timeout_s: float = param(0.1, 0.02, 10.0, "s", "ODOMETRY older than this (vehicle time): estimate lost")
    land_delay_s: float = param(5.0, 0.0, 600.0, "s", "hold this long on dead reckoning, then land")
    dl_action: int = param(0, 0, 3, "", "data link lost: 0 continue, 1 hold, 2 return, 3 land")
    dl_timeout_s: float = param(10.0, 0.5, 300.0, "s", "no GCS HEARTBEAT for this long (wall clock): link lost")
    gf_action: int = param(1, 0, 5, "", "fence breach: 0 none, 1 warning, 2 hold, 3 return, 4 terminate, 5 land")
    tilt_max_deg: float = param(60.0, 5.0, 180.0, "deg", "tilt beyond this is a failure")
    tilt_trigger_s: float = param(0.3, 0.0, 10.0, "s", "tilt must last this long to trigger")
    tilt_action: int = param(1, 0, 2, "", "tilt failure: 0 none, 1 warning, 2 terminate")


# GCS parameter name -> (FailsafeConfig field, INT32?)
PARAMS = {"FS_STATE_TO": ("state_timeout_s", False), "FS_LAND_DELAY": ("land_delay_s", False),
          "NAV_DLL_ACT": ("dl_action", True), "COM_DL_LOSS_T": ("dl_timeout_s", False),
          "GF_ACTION": ("gf_action", True), "FD_FAIL_TILT": ("tilt_max_deg", False),
          "FD_FAIL_TTRI": ("tilt_trigger_s", False), "FD_ACT": ("tilt_action", True)}


def _inside_polygon(x: float, y: float, poly) -> bool:
    """Even-odd rule: is (x, y) inside the polygon [(x, y), ...]?"""
    inside = False
    n = len(poly)
    for i in range(n):
        x1, y1 = poly[i]
        x2, y2 = poly[(i + 1) % n]
        if (y1 > y) != (y2 > y) and x < x1 + (y - y1) * (x2 - x1) / (y2 - y1):
            inside = not inside
    return inside


class Geofence:
    """The horizontal geometry of a fence plan (Z-up metres from the local origin), and breach tests."""

    def __init__(self, items=(), home=(0.0, 0.0, 0.0)):
        # ("circle", (cx, cy), r, n) or ("polygon", [(x, y), ...], n): n numbers the circles and the polygons
        # from 1 in the plan's order, as QGroundControl's plan file does ("geofence circle 2")
        self.exclusions = []
        self.inclusions = {}          # group -> list of shapes; the vehicle must be inside one shape of each group
        poly, poly_cmd, group = [], None, 0
        count = {"circle": 0, "polygon": 0}
        for it in items:
            c = it.command
            x, y, _ = item_position(it.replace(z=0.0), home, (0.0, 0.0, 0.0))
            if c in (MAV.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, MAV.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION):
                count["circle"] += 1
                shape = ("circle", (x, y), float(it.param1), count["circle"])
                if c == MAV.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION:
                    self.exclusions.append(shape)
                else:
                    self.inclusions.setdefault(int(it.param2), []).append(shape)
            elif c in (MAV.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION, MAV.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION):
                poly.append((x, y))
                poly_cmd, group = c, int(it.param2) if c == MAV.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION else 0
                if len(poly) == int(it.param1):  # the validated plan guarantees complete vertex runs
                    count["polygon"] += 1
                    shape = ("polygon", poly, count["polygon"])
                    if poly_cmd == MAV.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION:
                        self.exclusions.append(shape)
                    else:
                        self.inclusions.setdefault(group, []).append(shape)
                    poly = []
        self.shapes = bool(self.exclusions or self.inclusions)  # a fence with nothing in it is never breached

    @staticmethod
    def inside(shape, x, y) -> bool:
        """Is (x, y) strictly inside `shape`?"""
        if shape[0] == "circle":
            (cx, cy), r = shape[1], shape[2]
            return (x - cx) ** 2 + (y - cy) ** 2 < r * r
        return _inside_polygon(x, y, shape[1])

    @staticmethod
    def nearest_edge_point(shape, x, y):
        """The point of `shape`'s boundary nearest to (x, y)."""
        if shape[0] == "circle":
            (cx, cy), r = shape[1], shape[2]
            d = math.hypot(x - cx, y - cy)
            return (cx + r, cy) if d == 0 else (cx + r * (x - cx) / d, cy + r * (y - cy) / d)
        best, best_d2 = None, math.inf
        pts = shape[1]
        for (x1, y1), (x2, y2) in zip(pts, pts[1:] + pts[:1]):
            ex, ey = x2 - x1, y2 - y1
            e2 = ex * ex + ey * ey
            t = 0.0 if e2 == 0 else min(1.0, max(0.0, ((x - x1) * ex + (y - y1) * ey) / e2))
            px, py = x1 + t * ex, y1 + t * ey
            d2 = (px - x) ** 2 + (py - y) ** 2
            if d2 < best_d2:
                best, best_d2 = (px, py), d2
        return best

    def violation(self, pos):
        """What `pos` (Z-up) breaks: ("exclusion", index, shape) inside an exclusion, ("inclusion", group,
        shapes) outside every shape of an inclusion group, or None."""
        x, y = pos[0], pos[1]
        for i, s in enumerate(self.exclusions):
            if self.inside(s, x, y):
                return "exclusion", i, s
        for g, shapes in self.inclusions.items():
            if not any(self.inside(s, x, y) for s in shapes):
                return "inclusion", g, shapes
        return None

    def breach(self, pos) -> str | None:
        """Why `pos` (Z-up) breaks the fence, or None."""
        v = self.violation(pos)
        if v is None:
            return None
        kind, k, what = v
        return f"inside exclusion {what[0]} {k}" if kind == "exclusion" else f"outside inclusion fence (group {k})"


class Failsafes:
    """Watches the inputs of one vehicle and makes the commander react (module docstring)."""

    def __init__(self, commander, cfg: FailsafeConfig = FailsafeConfig(), battery: BatteryConfig | None = None):
        self.commander = commander
        self.cfg = cfg
        self._battery = Battery(battery if battery is not None else BatteryConfig())
        self.fence = Geofence()
        self._fence_items = None
        self.estimate_lost_at = None   # vehicle time the estimate was lost, while it is
        self.estimate_landing = False
        self.dl_lost = False
        self.in_breach = False
        self.tilt_since = None
        self.tilt_tripped = False
        self.triggered: list[tuple[float, str, str]] = []  # (t_s, failsafe, action): what happened, for tests/logs

    def _act(self, t_s: float, what: str, action: str, reason: str) -> None:
        """Run `action` on the commander and announce it."""
        c = self.commander
        self.triggered.append((t_s, what, action))
        c.say(MAV.MAV_SEVERITY_CRITICAL if action != "warning" else MAV.MAV_SEVERITY_WARNING,
              f"failsafe: {reason}: {action if action != 'warning' else 'warning only'}")
        if not c.armed or action in ("warning", "none", "continue"):
            return
        if action == "hold":
            c.hold()
        elif action == "return":
            c.rtl()
        elif action == "land":
            c.land()
        elif action == "terminate":
            c.terminate()

    @property
    def cfg(self) -> FailsafeConfig:
        """The failsafe parameters (a PARAM_SET replaces them)."""
        return self._cfg

    @cfg.setter
    def cfg(self, cfg: FailsafeConfig) -> None:
        """New parameters: a vehicle on the steady fast path leaves it (its checks were made with the old ones)."""
        if self.commander._lazy is not None:
            self.commander._lazy()
        self._cfg = cfg

    @property
    def battery(self) -> Battery:
        """The simulated battery (its charge may be held by the steady fast path between steps: brought back)."""
        if self.commander._lazy_read is not None:
            self.commander._lazy_read()
        return self._battery

    @battery.setter
    def battery(self, battery) -> None:
        """Fit another battery (anything with Battery's `update`, `voltage_v`, `charge`, `warning`)."""
        if self.commander._lazy is not None:
            self.commander._lazy()
        self._battery = battery

    def update(self, t_s: float, *, state_age_s: float, position_valid: bool, gcs_silence_s: float | None,
               pos, tilt_deg: float) -> None:
        """One control step: `state_age_s` is the vehicle-time age of the last ODOMETRY; `position_valid` false
        while it carries no position; `gcs_silence_s` the wall time since the last GCS HEARTBEAT (None: no GCS
        was ever heard); `pos` the (possibly dead-reckoned) Z-up position; `tilt_deg` the tilt from vertical."""
        c = self.commander
        flying = c.armed and not c.landed
        self._estimate(t_s, state_age_s, position_valid, flying)
        if gcs_silence_s is not None and self.cfg.dl_action:  # NAV_DLL_ACT 0, PX4's "disabled": not watched
            self._datalink(t_s, gcs_silence_s, flying)
        self._geofence(t_s, pos, flying)
        self._tilt(t_s, tilt_deg, flying)
        self._battery_step(t_s)

    def _estimate(self, t_s: float, state_age_s: float, position_valid: bool, flying: bool) -> None:
        c, cfg = self.commander, self.cfg
        lost = state_age_s > cfg.state_timeout_s or not position_valid
        if lost and self.estimate_lost_at is None:
            self.estimate_lost_at = t_s
            self.estimate_landing = False
            what = "position lost (GPS)" if state_age_s <= cfg.state_timeout_s else "vehicle state stream lost"
            if flying:
                self._act(t_s, "estimate", "hold", f"{what}, flying on dead reckoning")
            else:
                c.say(MAV.MAV_SEVERITY_WARNING, f"{what}")
        elif lost and flying and not self.estimate_landing and t_s - self.estimate_lost_at >= cfg.land_delay_s:
            self.estimate_landing = True
            self._act(t_s, "estimate", "land", f"estimate still lost after {cfg.land_delay_s:g} s")
        elif not lost and self.estimate_lost_at is not None:
            self.estimate_lost_at = None
            c.say(MAV.MAV_SEVERITY_INFO, f"estimate regained; staying in {c.mode}")

    def _datalink(self, t_s: float, gcs_silence_s: float, flying: bool) -> None:
        cfg = self.cfg
        if gcs_silence_s > cfg.dl_timeout_s and not self.dl_lost and flying:
            self.dl_lost = True
            self._act(t_s, "datalink", DLL_ACTIONS[cfg.dl_action], f"no ground station for {cfg.dl_timeout_s:g} s")
        elif gcs_silence_s <= cfg.dl_timeout_s and self.dl_lost:
            self.dl_lost = False
            self.commander.say(MAV.MAV_SEVERITY_INFO, "ground station data link regained")

    def _geofence(self, t_s: float, pos, flying: bool) -> None:
        """The fence of the commander's plan; re-armed once the vehicle is back inside."""
        c, cfg = self.commander, self.cfg
        items = c.plans.get(FENCE, ())
        if items is not self._fence_items:
            self._fence_items = items
            self.fence = Geofence(items, c.origin)
        if cfg.gf_action and pos is not None and (self.fence.shapes or self.in_breach):
            why = self.fence.breach(pos)
            if why and not self.in_breach and flying:  # a breach on the ground acts once in the air
                self.in_breach = True
                self._act(t_s, "geofence", GF_ACTIONS[cfg.gf_action], f"geofence breached ({why})")
            elif not why:
                self.in_breach = False

    def _tilt(self, t_s: float, tilt_deg: float, flying: bool) -> None:
        cfg = self.cfg
        if flying and cfg.tilt_action and math.isfinite(tilt_deg) and tilt_deg > cfg.tilt_max_deg:
            if self.tilt_since is None:
                self.tilt_since = t_s
            if not self.tilt_tripped and t_s - self.tilt_since >= cfg.tilt_trigger_s:
                self.tilt_tripped = True
                self._act(t_s, "tilt", FD_ACTIONS[cfg.tilt_action],
                          f"tilt {tilt_deg:.0f} deg beyond {cfg.tilt_max_deg:g} deg")
        else:
            self.tilt_since = None
            if not flying or tilt_deg < cfg.tilt_max_deg:
                self.tilt_tripped = False

    def _battery_step(self, t_s: float) -> None:
        """Drained while armed; its reaction flies in the air, said as PX4 says it."""
        c = self.commander
        texts, action = self._battery.update(t_s, c.armed)
        for severity, text in texts:
            c.say(severity, text)
        if action is not None:
            self.triggered.append((t_s, "battery", action))
            if c.armed and not c.landed:
                {"return": c.rtl, "land": c.land}[action]()
