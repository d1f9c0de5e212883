"""The simulated payload: a camera and a gimbal, pure state machines driven by mission items and commands.

No sockets, no clocks: vehicle time and the vehicle position (Z-up, metres from the local origin) come in with
`update`; the MAVLink side (the camera component, the gimbal's status stream) is `autopilot.gcs.camera`.

Camera (MAV_CMD semantics of the MAVLink spec; PX4's camera_trigger for the distance mode):
* DO_SET_CAM_TRIGG_DIST d > 0: a picture each time the vehicle has moved d metres horizontally from the last one
  (from where the command came); d = 0 stops; param3 = 1 also takes one picture at once (on start and on stop).
* IMAGE_START_CAPTURE interval, count: `count` pictures (0: until IMAGE_STOP_CAPTURE) every `interval` s of
  vehicle time, the first at once; count 1 is a single picture. IMAGE_STOP_CAPTURE ends time and distance modes.
* DO_DIGICAM_CONTROL param5 = 1: one picture (param7 = 1: a test shot, not counted nor reported).
Every picture is a `Capture` (index from 0, vehicle time, position, what took it) in `captures` (all of the
flight: the geotags) and `pending` (those the MAVLink side has not sent yet).

Gimbal: DO_MOUNT_CONTROL (param1 pitch, param3 yaw in degrees, param7 MAV_MOUNT_MODE: retract/neutral, MAVLink
targeting, GPS point / home = the region of interest / home), DO_GIMBAL_MANAGER_PITCHYAW (param1 pitch, param2
yaw, NaN keeps; param5 flags: YAW_LOCK = yaw from north, NEUTRAL/RETRACT), a region of interest (the gimbal points
at it, the vehicle faces it); angles move at `RATE_DPS` and are clamped to the mount's range.
"""
from __future__ import annotations

import collections
import math
from typing import NamedTuple

from l1quad.mavlink.mav import MAV

C = MAV
PITCH_RANGE_DEG = (-90.0, 30.0)
YAW_RANGE_DEG = (-180.0, 180.0)
RATE_DPS = 90.0


def camera_quaternion(heading_zup: float, gimbal) -> list:
    """NED quaternion (w, x, y, z) of the camera: the vehicle's heading plus the gimbal's yaw, the gimbal's pitch,
    no roll (a stabilised mount)."""
    pitch = math.radians(gimbal[0])
    yaw = -heading_zup + math.radians(gimbal[1])
    cp, sp, cy, sy = math.cos(pitch / 2), math.sin(pitch / 2), math.cos(yaw / 2), math.sin(yaw / 2)
    return [cp * cy, -sp * sy, sp * cy, cp * sy]


class Capture(NamedTuple):
    """One picture: `index` (0-based, CAMERA_IMAGE_CAPTURED.image_index), `time_usec` (vehicle clock), `pos`
    (Z-up m), `gimbal` ((pitch, yaw relative to the vehicle) deg), `by` (what took it)."""
    index: int
    time_usec: int
    pos: tuple
    gimbal: tuple
    by: str


class Camera:
    """Picture triggers by distance, by time and one at a time (module docstring)."""

    def __init__(self, max_pending: int = 1000):
        self.captures: list[Capture] = []
        self.pending: collections.deque = collections.deque(maxlen=max_pending)
        self.distance_m = 0.0
        self._last_shot_xy = None
        self.interval_s = 0.0
        self.remaining = 0   # pictures left in an interval sequence, 0: unlimited
        self._next_shot_t = None
        self.gimbal_angles = (0.0, 0.0)

    @property
    def images(self) -> int:
        """Pictures taken so far."""
        return len(self.captures)

    @property
    def interval_running(self) -> bool:
        """True while an interval sequence runs."""
        return self._next_shot_t is not None

    @property
    def capturing(self) -> bool:
        """True while an interval sequence or the distance trigger runs."""
        return self._next_shot_t is not None or self.distance_m > 0

    def shoot(self, t_s: float, pos, by: str) -> Capture:
        """Take one picture now."""
        cap = Capture(len(self.captures), int(round(t_s * 1e6)), tuple(pos), self.gimbal_angles, by)
        self.captures.append(cap)
        self.pending.append(cap)
        self._last_shot_xy = (pos[0], pos[1])
        return cap

    def set_trigger_distance(self, distance_m: float, once: bool, t_s: float, pos) -> None:
        """DO_SET_CAM_TRIGG_DIST: distance mode on (> 0) or off (0), with an immediate picture if `once`."""
        self.distance_m = max(0.0, float(distance_m)) if math.isfinite(distance_m) else 0.0
        self._last_shot_xy = (pos[0], pos[1])
        if once:
            self.shoot(t_s, pos, "trigger distance")

    def start_capture(self, interval_s: float, count: int, t_s: float, pos) -> None:
        """IMAGE_START_CAPTURE: `count` pictures (0: unlimited) every `interval_s`, the first now."""
        count = int(count) if math.isfinite(count) and count >= 0 else 0
        interval = float(interval_s) if math.isfinite(interval_s) and interval_s > 0 else 0.0
        self.shoot(t_s, pos, "capture")
        if count == 1 or interval <= 0:
            self._next_shot_t = None
            return
        self.interval_s = interval
        self.remaining = count - 1 if count > 0 else 0
        self._next_shot_t = t_s + interval

    def stop_capture(self) -> None:
        """IMAGE_STOP_CAPTURE: no more pictures by time or distance."""
        self._next_shot_t = None
        self.remaining = 0
        self.distance_m = 0.0

    def update(self, t_s: float, pos) -> None:
        """Take the pictures due at vehicle time t_s at position pos (Z-up)."""
        if self._next_shot_t is not None and t_s >= self._next_shot_t - 1e-9:
            self.shoot(t_s, pos, "interval")
            self._next_shot_t += self.interval_s
            if self.remaining:
                self.remaining -= 1
                if self.remaining == 0:
                    self._next_shot_t = None
        if self.distance_m > 0:
            last = self._last_shot_xy
            if last is None:
                self._last_shot_xy = (pos[0], pos[1])
            elif math.hypot(pos[0] - last[0], pos[1] - last[1]) >= self.distance_m:
                self.shoot(t_s, pos, "distance")


def _clamp(v, lo, hi):
    return lo if v < lo else hi if v > hi else v


class Gimbal:
    """Pitch/yaw of a two-axis mount (degrees; pitch down negative, yaw relative to the vehicle, clockwise)."""

    def __init__(self):
        self.pitch = 0.0
        self.yaw = 0.0
        self.target = (0.0, 0.0)  # (pitch, yaw) wanted
        self.yaw_lock = False     # yaw target from north (earth frame) instead of from the vehicle's nose
        self.mode = "neutral"     # neutral, angles, roi, home
        self.roi = None           # Z-up point
        self.t = None

    def neutral(self):
        self.mode, self.target, self.yaw_lock = "neutral", (0.0, 0.0), False

    def set_angles(self, pitch_deg, yaw_deg, yaw_lock=False):
        p = self.target[0] if not math.isfinite(pitch_deg) else pitch_deg
        y = self.target[1] if not math.isfinite(yaw_deg) else yaw_deg
        self.mode, self.target, self.yaw_lock = "angles", (p, y), bool(yaw_lock)

    def point_at(self, roi, mode="roi"):
        """Point at a Z-up position (None: back to neutral)."""
        if roi is None:
            if self.mode in ("roi", "home"):
                self.neutral()
            self.roi = None
            return
        self.roi, self.mode = tuple(roi), mode

    def update(self, t_s: float, pos, heading_zup: float):
        """Move towards the target at vehicle time t_s (vehicle at `pos`, heading `heading_zup` rad Z-up)."""
        if self.mode in ("roi", "home") and self.roi is not None:
            dx, dy, dz = self.roi[0] - pos[0], self.roi[1] - pos[1], self.roi[2] - pos[2]
            horiz = math.hypot(dx, dy)
            pitch = math.degrees(math.atan2(dz, horiz)) if horiz > 0.1 or abs(dz) > 0.1 else self.pitch
            bearing = math.atan2(dy, dx)  # Z-up
            yaw = -math.degrees((bearing - heading_zup + math.pi) % (2 * math.pi) - math.pi) if horiz > 0.1 \
                else self.yaw
            want = (pitch, yaw)
        elif self.yaw_lock:
            rel = (self.target[1] + math.degrees(heading_zup) + 180.0) % 360.0 - 180.0  # compass = -psi
            want = (self.target[0], rel)
        else:
            want = self.target
        dt = 0.0 if self.t is None else max(0.0, t_s - self.t)
        self.t = t_s
        step = RATE_DPS * dt
        p = _clamp(want[0], *PITCH_RANGE_DEG)
        y = _clamp(want[1], *YAW_RANGE_DEG)
        self.pitch += _clamp(p - self.pitch, -step, step)
        self.yaw += _clamp(y - self.yaw, -step, step)
        return self.pitch, self.yaw


class Payload:
    """The camera and the gimbal, and the mission items / commands that drive them (`apply`)."""

    def __init__(self):
        self.camera = Camera()
        self.gimbal = Gimbal()

    def apply(self, command: int, p, t_s: float, pos, roi=None, home=None):
        """Run one camera or gimbal command (`p`: its seven params, param5..7 as degrees / metres for the position
        ones); `roi`, `home`: the Z-up points the ROI and home mount modes aim at. (MAV_RESULT, reason)."""
        cam, g = self.camera, self.gimbal
        if command == C.MAV_CMD_DO_SET_CAM_TRIGG_DIST:
            if not (math.isfinite(p[0]) and p[0] >= 0):
                return C.MAV_RESULT_DENIED, "trigger distance must be >= 0 m"
            cam.set_trigger_distance(p[0], p[2] == 1, t_s, pos)
        elif command == C.MAV_CMD_IMAGE_START_CAPTURE:
            if math.isfinite(p[1]) and p[1] < 0:
                return C.MAV_RESULT_DENIED, "capture interval must be >= 0 s"
            cam.start_capture(p[1], p[2] if math.isfinite(p[2]) else 0, t_s, pos)
        elif command == C.MAV_CMD_IMAGE_STOP_CAPTURE:
            cam.stop_capture()
        elif command == C.MAV_CMD_DO_DIGICAM_CONTROL:
            if p[4] == 1 and p[6] != 1:
                cam.shoot(t_s, pos, "digicam")
        elif command == C.MAV_CMD_DO_MOUNT_CONTROL:
            mode = int(p[6]) if math.isfinite(p[6]) else C.MAV_MOUNT_MODE_MAVLINK_TARGETING
            if mode in (C.MAV_MOUNT_MODE_RETRACT, C.MAV_MOUNT_MODE_NEUTRAL):
                g.neutral()
            elif mode == C.MAV_MOUNT_MODE_MAVLINK_TARGETING:
                g.set_angles(p[0], p[2])
            elif mode == C.MAV_MOUNT_MODE_GPS_POINT and roi is not None:
                g.point_at(roi)
            elif mode == C.MAV_MOUNT_MODE_HOME_LOCATION and home is not None:
                g.point_at(home, "home")
            else:
                return C.MAV_RESULT_UNSUPPORTED, f"mount mode {mode} is not simulated"
        elif command == C.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW:
            flags = int(p[4]) if math.isfinite(p[4]) else 0
            if flags & (C.GIMBAL_MANAGER_FLAGS_RETRACT | C.GIMBAL_MANAGER_FLAGS_NEUTRAL):
                g.neutral()
            else:
                g.set_angles(p[0], p[1], bool(flags & C.GIMBAL_MANAGER_FLAGS_YAW_LOCK))
        else:
            return C.MAV_RESULT_UNSUPPORTED, f"command {command} is not a payload command"
        return C.MAV_RESULT_ACCEPTED, ""

    def update(self, t_s: float, pos, heading_zup: float) -> None:
        """Gimbal motion and the camera's due pictures at vehicle time t_s (each step of the control loop: an idle
        payload costs two tests)."""
        g, cam = self.gimbal, self.camera
        if g.mode in ("roi", "home") or g.yaw_lock or g.pitch != g.target[0] or g.yaw != g.target[1]:
            cam.gimbal_angles = g.update(t_s, pos, heading_zup)
        else:
            g.t = t_s
        if cam.distance_m > 0 or cam.interval_running:
            cam.update(t_s, pos)
