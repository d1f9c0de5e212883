"""The MAVLink pin: MAVLink 2 and pymavlink's `common` dialect, decided once for every process.

Imported first by `l1quad.mavlink.mav` (the endpoint and the constants every link uses) and `l1quad.mavlink.mavcodec`;
nothing else imports pymavlink's dialect directly.
"""
from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402,F401  (MAVLINK20 must be set first)

# framing (the MAVLink 2 and 1 start markers, header lengths, the signature and the signed flag)
STX_V2 = 0xFD
STX_V1 = 0xFE
HEADER_LEN_V2 = 10
HEADER_LEN_V1 = 6
SIGNATURE_LEN = 13
IFLAG_SIGNED = 1
LAZY_ARRAY_MIN = 20  # arrays at least this long are decoded on first access (ODOMETRY's 21-float covariances)
