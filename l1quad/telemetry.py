"""Zenoh telemetry: the key space, the payload schemas and the session configuration every process uses.

Key space (`<vehicle>` defaults to `v1`):

* `l1quad/<vehicle>/sim/truth`       ground truth, one sample per control step (schema TRUTH_FIELDS)
* `l1quad/<vehicle>/autopilot/control` controller internals, one sample per control step (CONTROL_FIELDS)
* `l1quad/<vehicle>/sim/status`, `l1quad/<vehicle>/autopilot/status`  events as UTF-8 JSON objects
  (`{"event": "started"|"watchdog"|"done"|"error"|..., "time_usec": ..., ...}`)

Sample payloads are little-endian IEEE-754 float64 arrays whose field order is the schema tuple below
(documented in docs/telemetry.md); field 0 is the vehicle clock in microseconds (exact in a double). Any language
decodes them as an array of doubles; the Zenoh encoding carries the schema name, e.g.
`application/octet-stream;l1quad.truth.v1`. Frames are the paper's Z-up frames (world NWU, body FLU).

Sessions are peers on loopback with multicast scouting off: the scoring side listens on one TCP endpoint, the
publishers connect to it (or to a user's router with `connect`). Telemetry that scoring needs is published
reliable with CongestionControl.BLOCK, so a slow subscriber slows the publisher instead of losing samples.
"""
from __future__ import annotations

import json
import time

import numpy as np

DEFAULT_VEHICLE = "v1"
DEFAULT_PORT = 7447


def _vec(name: str, n: int, suffixes=("x", "y", "z")) -> tuple:
    """Field names name_x, name_y, name_z (or name_1..name_n when n != len(suffixes))."""
    return tuple(f"{name}_{suffixes[i] if len(suffixes) == n else i + 1}" for i in range(n))


TRUTH_FIELDS = (
    ("time_usec",)
    + _vec("pos_m", 3) + _vec("vel_mps", 3) + _vec("eta_rad", 3, ("phi", "theta", "psi"))
    + _vec("quat", 4, ("w", "x", "y", "z")) + _vec("rates_radps", 3) + _vec("rotor_radps", 4) + _vec("acc_mps2", 3)
    + _vec("dist_force_n", 3) + _vec("dist_torque_nm", 3) + _vec("wind_mps", 3) + _vec("rotor_cmd_radps", 4)
    + _vec("thrust_eff", 4)
)
CONTROL_FIELDS = (
    ("time_usec",)
    + _vec("ref_pos_m", 3) + _vec("ref_vel_mps", 3) + _vec("ref_acc_mps2", 3)
    + _vec("err_pos_m", 3) + _vec("err_vel_mps", 3) + _vec("sigma_p", 3) + _vec("sigma_eta", 3)
    + _vec("ueq_p", 3) + _vec("ust_p", 3) + _vec("ul1_p", 3) + _vec("ueq_eta", 3) + _vec("ust_eta", 3)
    + _vec("ul1_eta", 3) + _vec("dhat_p", 3) + _vec("dhat_eta", 3) + _vec("wrench", 4)
    + _vec("eta_cmd_rad", 3) + _vec("eta_cmd_rate_radps", 3) + _vec("err_eta_rad", 3) + _vec("rotor_force_n", 4)
    + ("saturated_rotors",) + _vec("rotor_cmd_radps", 4) + ("controller", "armed")
)
TRUTH_INDEX = {name: i for i, name in enumerate(TRUTH_FIELDS)}
CONTROL_INDEX = {name: i for i, name in enumerate(CONTROL_FIELDS)}
SCHEMAS = {"truth": TRUTH_FIELDS, "control": CONTROL_FIELDS}


def key(vehicle: str, topic: str) -> str:
    """Key expression of `topic` ('sim/truth', 'autopilot/control', 'sim/status', ...) for `vehicle`."""
    return f"l1quad/{vehicle}/{topic}"


def session_config(listen: list[str] | None = None, connect: list[str] | None = None, mode: str = "peer"):
    """A zenoh.Config: `mode`, multicast scouting off, explicit listen/connect endpoints (empty list = none)."""
    import zenoh

    conf = {
        "mode": mode,
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": True}},
        "listen": {"endpoints": list(listen or [])},
        "connect": {"endpoints": list(connect or [])},
    }
    return zenoh.Config.from_json5(json.dumps(conf))


def endpoint(port: int, host: str = "127.0.0.1") -> str:
    """The Zenoh TCP locator of a loopback port."""
    return f"tcp/{host}:{port}"


class Publisher:
    """Publishes float64 samples of one schema and JSON events, reliable and blocking (no sample is dropped)."""

    def __init__(self, session, vehicle: str, role: str, schema: str):
        import zenoh

        self.fields = SCHEMAS[schema]
        enc = zenoh.Encoding.APPLICATION_OCTET_STREAM.with_schema(f"l1quad.{schema}.v1")
        self._pub = session.declare_publisher(
            key(vehicle, f"{role}/{schema}"), encoding=enc,
            congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE)
        self._status = session.declare_publisher(
            key(vehicle, f"{role}/status"), encoding=zenoh.Encoding.APPLICATION_JSON,
            congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE)
        self.buffer = np.zeros(len(self.fields))
        self.sent = 0

    def put(self, buffer: np.ndarray | None = None) -> None:
        """Send `buffer` (default: self.buffer, filled by the caller) as one sample."""
        self._pub.put((self.buffer if buffer is None else buffer).tobytes())
        self.sent += 1

    def event(self, event: str, **fields) -> None:
        """Send a JSON status event."""
        self._status.put(json.dumps({"event": event, **fields}))

    def wait_for_subscriber(self, timeout_s: float) -> bool:
        """Block until a subscriber matches the sample key (so the first samples are not lost); False on timeout."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self._pub.matching_status.matching and self._status.matching_status.matching:
                return True
            time.sleep(0.01)
        return False


def decode(payload: bytes, schema: str) -> np.ndarray:
    """The float64 array of one sample; raises ValueError when the size does not match the schema."""
    n = len(SCHEMAS[schema])
    if len(payload) != 8 * n:
        raise ValueError(f"{schema} sample of {len(payload)} bytes, expected {8 * n}")
    return np.frombuffer(payload, dtype="<f8")
