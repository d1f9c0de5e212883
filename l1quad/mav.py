"""pymavlink, pinned: MAVLink 2 with the `common` dialect, and the framing helpers every link module uses.

Every process talks MAVLink through this module only (`sitl.link`, `autopilot.link`, `ground.mavclient`), so the
dialect and protocol version are decided once. `Endpoint` wraps one pymavlink codec with counters of what could
not be parsed, so that bad input is counted, never raised.
"""
from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402  (MAVLINK20 must be set first)

MAV = mavlink
SYSTEM_ID = 1
AUTOPILOT_COMPONENT = 1  # MAV_COMP_ID_AUTOPILOT1
SIM_COMPONENT = 51  # a simulator's own component id (PX4 simulators use a non-autopilot id as well)
GCS_SYSTEM_ID = 255

# HIL_SENSOR.fields_updated: acc (0-2), gyro (3-5), mag (6-8), abs_pressure 9, pressure_alt 11, temperature 12
HIL_SENSOR_ALL = 0x1FF | (1 << 9) | (1 << 11) | (1 << 12)
HIL_ACTUATOR_LOCKSTEP = 1
MODE_ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED  # 128


class Endpoint:
    """One MAVLink codec (our system/component ids) with parse-error counters.

    `parse(data)` returns the well-formed messages in `data` and counts the rest; `pack(msg)` frames a message.
    """

    def __init__(self, system_id: int = SYSTEM_ID, component_id: int = AUTOPILOT_COMPONENT):
        self.mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        self.bad_packets = 0
        self.good_packets = 0

    def parse(self, data: bytes) -> list:
        """Messages decoded from `data`; malformed or unknown frames are counted in `bad_packets`."""
        try:
            msgs = self.mav.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some corrupt frames even in robust mode
            self.bad_packets += 1
            self.mav.buf = bytearray()
            self.mav.buf_index = 0
            return []
        good = []
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                self.bad_packets += 1
            else:
                good.append(m)
        self.good_packets += len(good)
        return good

    def pack(self, msg) -> bytes:
        """The MAVLink 2 frame of `msg`, with our ids and the next sequence number."""
        return msg.pack(self.mav)
