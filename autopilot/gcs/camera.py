"""The simulated camera as its own MAVLink component (MAV_COMP_ID_CAMERA = 100) on the autopilot's GCS links.

It speaks the MAVLink camera protocol as far as QGroundControl's camera page and MAVSDK's camera plugin use it:
a HEARTBEAT of MAV_TYPE_CAMERA every second; CAMERA_INFORMATION, CAMERA_SETTINGS, STORAGE_INFORMATION,
CAMERA_CAPTURE_STATUS and CAMERA_IMAGE_CAPTURED (by index) on MAV_CMD_REQUEST_MESSAGE or the older
MAV_CMD_REQUEST_CAMERA_* commands; MAV_CMD_SET_CAMERA_MODE (image mode only), MAV_CMD_IMAGE_START_CAPTURE /
_STOP_CAPTURE, MAV_CMD_DO_DIGICAM_CONTROL, MAV_CMD_DO_SET_CAM_TRIGG_DIST, MAV_CMD_STORAGE_FORMAT (clears the
count). The pictures themselves are `autopilot.payload.Camera`'s, whichever way they were asked for (mission
items, commands to the autopilot, commands to the camera): for each one the camera sends CAMERA_IMAGE_CAPTURED
with the vehicle's position (geotag) and the camera's attitude, and the autopilot CAMERA_TRIGGER (PX4's
camera_trigger does the same).
"""
from __future__ import annotations

import math

from l1quad import frames, geo
from l1quad.mavlink.mav import MAV
from autopilot.gcs.commands import Command, as_int
from autopilot.payload import camera_quaternion

C = MAV
CAMERA_COMPONENT = MAV.MAV_COMP_ID_CAMERA
SENSOR = {"vendor": b"l1quad", "model": b"SimCam", "focal_length_mm": 4.5, "sensor_mm": (6.17, 4.55),
          "resolution": (4000, 3000)}
STORAGE_MIB = 64 * 1024.0
IMAGE_MIB = 4.0
CAMERA_FLAGS = C.CAMERA_CAP_FLAGS_CAPTURE_IMAGE
LEGACY_REQUESTS = {C.MAV_CMD_REQUEST_CAMERA_INFORMATION: C.MAVLINK_MSG_ID_CAMERA_INFORMATION,
                   C.MAV_CMD_REQUEST_CAMERA_SETTINGS: C.MAVLINK_MSG_ID_CAMERA_SETTINGS,
                   C.MAV_CMD_REQUEST_STORAGE_INFORMATION: C.MAVLINK_MSG_ID_STORAGE_INFORMATION,
                   C.MAV_CMD_REQUEST_CAMERA_CAPTURE_STATUS: C.MAVLINK_MSG_ID_CAMERA_CAPTURE_STATUS}


def geotag(cap, origin, home) -> dict:
    """The geodetic position of a `payload.Capture`: lat, lon (deg), alt (m AMSL), relative_alt (m above home)."""
    n, e, d = frames.zup_to_ned(cap.pos)
    lat, lon, alt = geo.ned_to_geodetic(n, e, d, origin)
    return {"lat": lat, "lon": lon, "alt_m": alt, "relative_alt_m": alt - home[2]}


def capture_event(cap, origin, home) -> dict:
    """The JSON event of one picture (Zenoh `l1quad/<vehicle>/camera/captured`, the run's results)."""
    return {"event": "captured", "index": cap.index, "time_usec": cap.time_usec, **geotag(cap, origin, home),
            "pos_m": list(cap.pos), "gimbal_pitch_deg": cap.gimbal[0], "gimbal_yaw_deg": cap.gimbal[1],
            "by": cap.by}


class CameraComponent:
    """MAVLink side of the payload camera (module docstring). `server` is the `GcsServer` it lives in: its
    `commander` (the payload, origin and home), `time_usec`, `meas`, `boot`."""

    def __init__(self, server):
        self.server = server

    @property
    def camera(self):
        return self.server.commander.payload.camera

    def _t_ms(self) -> int:
        return int(self.server.time_usec / 1000) & 0xFFFFFFFF

    # ---- messages
    def heartbeat(self):
        return MAV.MAVLink_heartbeat_message(C.MAV_TYPE_CAMERA, C.MAV_AUTOPILOT_INVALID, 0, 0, C.MAV_STATE_ACTIVE, 3)

    def information(self):
        sw, sh = SENSOR["sensor_mm"]
        rw, rh = SENSOR["resolution"]
        return MAV.MAVLink_camera_information_message(self._t_ms(), SENSOR["vendor"].ljust(32, b"\0"),
                                                      SENSOR["model"].ljust(32, b"\0"), 1, SENSOR["focal_length_mm"],
                                                      sw, sh, rw, rh, 0, CAMERA_FLAGS, 0, b"", 0, 0)

    def settings(self):
        return MAV.MAVLink_camera_settings_message(self._t_ms(), C.CAMERA_MODE_IMAGE, math.nan, math.nan, 0)

    def storage(self):
        used = min(self.camera.images * IMAGE_MIB, STORAGE_MIB)
        return MAV.MAVLink_storage_information_message(self._t_ms(), 1, 1, C.STORAGE_STATUS_READY, STORAGE_MIB,
                                                       used, STORAGE_MIB - used, 100.0, 100.0,
                                                       C.STORAGE_TYPE_OTHER, b"sim", 0)

    def capture_status(self):
        cam = self.camera
        # image_status: 0 idle, 1 capture in progress (distance mode), 3 interval set and capturing
        status = 3 if cam.interval_running else 1 if cam.capturing else 0
        left = STORAGE_MIB - min(cam.images * IMAGE_MIB, STORAGE_MIB)
        return MAV.MAVLink_camera_capture_status_message(self._t_ms(), status, 0,
                                                         cam.interval_s if status == 3 else 0.0, 0, left,
                                                         cam.images, 0)

    def image_captured(self, cap):
        c = self.server.commander
        g = geotag(cap, c.origin, c.home)
        meas = self.server.meas
        heading = meas[2][2] if meas is not None else c.last_yaw
        return MAV.MAVLink_camera_image_captured_message(
            int(cap.time_usec / 1000) & 0xFFFFFFFF, 0, 0, int(round(g["lat"] * 1e7)), int(round(g["lon"] * 1e7)),
            int(round(g["alt_m"] * 1000)), int(round(g["relative_alt_m"] * 1000)),
            camera_quaternion(heading, cap.gimbal), cap.index, 1, f"sim://image/{cap.index:05d}.jpg".encode())

    def build(self, msg_id: int, index=None):
        """The message `msg_id` of this component, or None if it has no such message (or no such image)."""
        if msg_id == C.MAVLINK_MSG_ID_CAMERA_IMAGE_CAPTURED:
            caps = self.camera.captures
            i = len(caps) - 1 if index is None or index < 0 else index
            return self.image_captured(caps[i]) if 0 <= i < len(caps) else None
        builder = {C.MAVLINK_MSG_ID_HEARTBEAT: self.heartbeat, C.MAVLINK_MSG_ID_CAMERA_INFORMATION: self.information,
                   C.MAVLINK_MSG_ID_CAMERA_SETTINGS: self.settings, C.MAVLINK_MSG_ID_STORAGE_INFORMATION: self.storage,
                   C.MAVLINK_MSG_ID_CAMERA_CAPTURE_STATUS: self.capture_status}.get(msg_id)
        return builder() if builder is not None else None

    # ---- commands addressed to the camera
    def command(self, c: Command):
        """(MAV_RESULT, reason) of one command for the camera; messages to send after the ACK go to
        `server.after_ack`."""
        s = self.server
        if c.command in (C.MAV_CMD_REQUEST_MESSAGE, *LEGACY_REQUESTS):
            mid = c.i0 if c.command == C.MAV_CMD_REQUEST_MESSAGE else LEGACY_REQUESTS[c.command]
            if mid is None:
                return C.MAV_RESULT_DENIED, f"param1 must be a message id, got {c.p[0]}"
            index = as_int(c.p[1]) if mid == C.MAVLINK_MSG_ID_CAMERA_IMAGE_CAPTURED else None
            msg = self.build(mid, index)
            if msg is None:
                return C.MAV_RESULT_DENIED if mid == C.MAVLINK_MSG_ID_CAMERA_IMAGE_CAPTURED else \
                    C.MAV_RESULT_UNSUPPORTED, f"the camera has no message {mid}" + (
                        f" for image {index}" if index is not None else "")
            s.after_ack(msg)
            return C.MAV_RESULT_ACCEPTED, ""
        if c.command == C.MAV_CMD_SET_CAMERA_MODE:
            if c.p[1] in (C.CAMERA_MODE_IMAGE, C.CAMERA_MODE_IMAGE_SURVEY):
                return C.MAV_RESULT_ACCEPTED, ""
            return C.MAV_RESULT_UNSUPPORTED, "the simulated camera takes pictures only (no video mode)"
        if c.command == C.MAV_CMD_STORAGE_FORMAT:
            return C.MAV_RESULT_ACCEPTED, ""
        if c.command in (C.MAV_CMD_IMAGE_START_CAPTURE, C.MAV_CMD_IMAGE_STOP_CAPTURE, C.MAV_CMD_DO_DIGICAM_CONTROL,
                         C.MAV_CMD_DO_SET_CAM_TRIGG_DIST):
            return s.commander.payload_command(c.command, c.p)
        return C.MAV_RESULT_UNSUPPORTED, f"command {c.command} is not supported by the camera"
