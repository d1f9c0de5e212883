"""A hostile ground station: floods a vehicle's GCS link with malformed and absurd MAVLink, for soak tests.

`HostileGcs(port, seed)` listens on udp 127.0.0.1:`port` (give it to the autopilot as a `--gcs` link), learns the
vehicle's address from its first datagram, then sends `count` datagrams at about `rate_hz`, each one of:

* ``garbage``: random bytes without a start marker (one corrupt stretch);
* ``bitflip``: a valid frame with one bit flipped (CRC-16 catches every single-bit error);
* ``truncated``: a valid frame cut short;
* ``unknown``: a well-formed MAVLink 2 frame of a message id the dialect does not have;
* ``absurd``: a valid frame (MAVLink 1 or 2) of a harmless-but-absurd request: COMMAND_LONG of an integer
  command with NaN / inf params, PARAM_SET to NaN, a MISSION_ITEM at latitude 900 deg outside any upload,
  PARAM_REQUEST_READ of a parameter that does not exist, a MISSION_COUNT of 65535 rally items.

Nothing it sends may change the flight: no valid arming, mode, mission or clearing command (that is what
signing is for, not a malformation). Counts per kind are kept to check the vehicle's counters against.
Seeded (`numpy.random.Generator`), so a soak is repeatable.
"""
from __future__ import annotations

import math
import os
import socket
import threading
import time

import numpy as np

os.environ.setdefault("MAVLINK20", "1")

from l1quad.mavlink.mav import MAV, Endpoint  # noqa: E402

KINDS = ("garbage", "bitflip", "truncated", "unknown", "absurd")
CORRUPT = ("garbage", "bitflip", "truncated", "unknown")  # dropped by the parser: counted as bad or unknown
_UNKNOWN_ID = 0xABCDE  # no message of the common dialect has this id


class HostileGcs:
    """The flood (module docstring). `start()` runs it in a thread; `stop()` ends it; `sent` counts per kind."""

    def __init__(self, port: int = 0, seed: int = 1, count: int = 100_000, rate_hz: float = 20_000.0):
        self.rng = np.random.default_rng(seed)
        self.count = count
        self.rate_hz = rate_hz
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.ep = Endpoint(255, 190)
        self.mav1 = MAV.MAVLink(None, srcSystem=255, srcComponent=190)
        self.sent = {k: 0 for k in KINDS}
        self.vehicle = None
        self.error = None
        self._stop = threading.Event()
        self._thread = None
        self.wall_s = 0.0

    # ---- the datagrams
    def _valid_frame(self) -> bytes:
        r = self.rng
        nan = math.nan
        choice = int(r.integers(5))
        if choice == 0:
            cmd = (MAV.MAV_CMD_REQUEST_MESSAGE, MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MAV.MAV_CMD_DO_SET_MODE,
                   MAV.MAV_CMD_DO_SET_MISSION_CURRENT)[int(r.integers(4))]
            bad = (nan, math.inf, -math.inf, 1e38)[int(r.integers(4))]
            msg = MAV.MAVLink_command_long_message(1, 1, cmd, 0, bad, bad, 0, 0, 0, 0, 0)
        elif choice == 1:
            msg = MAV.MAVLink_param_set_message(1, 1, b"TR_K1", nan, MAV.MAV_PARAM_TYPE_REAL32)
        elif choice == 2:
            # the legacy float MISSION_ITEM: latitude 900 deg cannot even be written as MISSION_ITEM_INT's int32
            msg = MAV.MAVLink_mission_item_message(1, 1, 0, MAV.MAV_FRAME_GLOBAL, MAV.MAV_CMD_NAV_WAYPOINT, 0, 1,
                                                   0, 0, 0, 0, 900.0, 8.5, 5.0, MAV.MAV_MISSION_TYPE_MISSION)
        elif choice == 3:
            msg = MAV.MAVLink_param_request_read_message(1, 1, b"NO_SUCH_PARAM", -1)
        else:
            msg = MAV.MAVLink_mission_count_message(1, 1, 65535, MAV.MAV_MISSION_TYPE_RALLY)
        if r.random() < 0.5:
            return msg.pack(self.mav1, force_mavlink1=True)  # MAVLink 1 and 2 mixed
        return self.ep.pack(msg)

    def datagram(self, kind: str) -> bytes:
        """One hostile datagram of `kind`."""
        r = self.rng
        if kind == "garbage":
            data = r.integers(0, 256, int(r.integers(1, 300)), dtype=np.uint8)
            data[(data == 0xFD) | (data == 0xFE)] = 0x55  # no start marker: one corrupt stretch, never a frame
            return data.tobytes()
        if kind == "unknown":
            payload = r.integers(0, 256, int(r.integers(1, 60)), dtype=np.uint8).tobytes()
            header = bytes((0xFD, len(payload), 0, 0, int(r.integers(256)), 255, 190, _UNKNOWN_ID & 0xFF,
                            (_UNKNOWN_ID >> 8) & 0xFF, _UNKNOWN_ID >> 16))
            return header + payload + bytes((int(r.integers(256)), int(r.integers(256))))
        frame = bytearray(self._valid_frame())
        if kind == "bitflip":
            i = int(r.integers(1, len(frame)))  # not the start marker: the frame stays a (corrupt) frame
            frame[i] ^= 1 << int(r.integers(8))
            return bytes(frame)
        if kind == "truncated":
            return bytes(frame[: int(r.integers(1, len(frame)))])
        return bytes(frame)

    # ---- the flood
    def _run(self) -> None:
        try:
            while self.vehicle is None and not self._stop.is_set():
                try:
                    _, self.vehicle = self.sock.recvfrom(65536)
                except socket.timeout:
                    continue
            t0 = time.perf_counter()
            period = 1.0 / self.rate_hz
            kinds = self.rng.integers(0, len(KINDS), self.count)
            for n, k in enumerate(kinds):
                if self._stop.is_set():
                    break
                kind = KINDS[int(k)]
                self.sock.sendto(self.datagram(kind), self.vehicle)
                self.sent[kind] += 1
                if n % 64 == 63:  # pace in small bursts (a sleep per datagram costs more than the send)
                    self._drain()
                    ahead = t0 + (n + 1) * period - time.perf_counter()
                    if ahead > 0:
                        time.sleep(ahead)
            self.wall_s = time.perf_counter() - t0
        except Exception as exc:  # noqa: BLE001 - reported by the soak, not swallowed
            self.error = exc

    def _drain(self) -> None:
        """Read (and forget) what the vehicle streams to us, so our socket never backs up."""
        self.sock.setblocking(False)
        try:
            while True:
                self.sock.recvfrom(65536)
        except (BlockingIOError, OSError):
            pass
        finally:
            self.sock.settimeout(0.2)

    @property
    def total(self) -> int:
        return sum(self.sent.values())

    @property
    def done(self) -> bool:
        return self._thread is not None and not self._thread.is_alive()

    def start(self) -> "HostileGcs":
        self._thread = threading.Thread(target=self._run, name="hostile-gcs", daemon=True)
        self._thread.start()
        return self

    def wait(self, timeout_s: float) -> bool:
        """Wait until everything is sent; False on timeout."""
        self._thread.join(timeout_s)
        return not self._thread.is_alive()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        self.sock.close()
