"""Zenoh telemetry: the key space, the payload schemas and the session configuration every process uses.

Key space (`<vehicle>` defaults to `v1`):

* `l1quad/<vehicle>/sim/truth`       ground truth, one sample per control step (schema TRUTH_FIELDS), batched
* `l1quad/<vehicle>/autopilot/control` controller internals, one sample per control step (CONTROL_FIELDS),
  batched as below
* `l1quad/<vehicle>/sim/status`, `l1quad/<vehicle>/autopilot/status`  events as UTF-8 JSON objects
  (`{"event": "started"|"watchdog"|"done"|"error"|..., ...}`), each with a schema of its own (`SimDone`,
  `AutopilotDone`, ... at the end of this module: `encode_event`, `decode_event`)
* `l1quad/<vehicle>/camera/captured`  one UTF-8 JSON object per picture of the simulated camera (`CameraCaptured`)
* `l1quad/<vehicle>/sim/reset`, `l1quad/<vehicle>/autopilot/reset`  queryables (`--serve`): the ground's request for
  a new run (`l1quad.procs.RunRequests`, docs/sitl-protocol.md "Run after run")

`decode(payload, key)` turns a payload of any of them into what it holds (the samples, or the typed event).

Sample payloads are little-endian IEEE-754 float64 arrays whose field order is the schema tuple below
(documented in docs/telemetry.md); field 0 is the vehicle clock in microseconds (exact in a double). Any language
decodes them as an array of doubles; the Zenoh encoding carries the schema name, e.g.
`application/octet-stream;l1quad.truth.v1`. Frames are the paper's Z-up frames (world NWU, body FLU).

One payload carries one or more consecutive samples, concatenated (k * len(schema) doubles, oldest first; decode
with `decode`, or `np.frombuffer(payload, "<f8").reshape(-1, len(fields))`). A publisher sends a payload when
`MAX_DELAY_S` of wall time has passed since its last one (so samples that come at most that often, real time at
1x, go one per payload, as live tools expect) or when it holds `MAX_BATCH` samples; once samples come faster than
one per `FAST_GAP_S` on average (lockstep at tens of times real time, where a put per control step would cost more
than the step and each put takes the CPU for Zenoh's own threads), a payload waits up to `MAX_LATENCY_S` instead.
Held samples also go out before a status event and on `flush()`. Batching keeps the order and loses nothing.

Sessions are on loopback with multicast scouting off (`session_config`): the process that listens on the one TCP
endpoint (the scoring side of `l1quad run`, the simulator of `l1quad sitl`) is a Zenoh router, the others connect
to it as clients (or to a user's router with `connect`), so any subscriber connected there gets every key.
Telemetry that scoring needs is published reliable with CongestionControl.BLOCK, so a slow subscriber slows the
publisher instead of losing samples.
"""
from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import time
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from l1quad.config import Field, Layout, vector_names

DEFAULT_VEHICLE = "v1"
DEFAULT_PORT = 7447
MAX_BATCH = 128        # samples per payload at most (72 kB of control samples)
MAX_DELAY_S = 0.005    # wall time between payloads below which samples are batched
FAST_GAP_S = 0.001     # mean wall time between samples below which they come fast (lockstep, > 10x at 100 Hz)
MAX_LATENCY_S = 0.04   # wall time between payloads of fast samples (a live plot of a lockstep run: 25 payloads/s)


_vec = vector_names


TRUTH_FIELDS = (
    ("time_usec",)
    + _vec("pos_m", 3) + _vec("vel_mps", 3) + _vec("eta_rad", 3, ("phi", "theta", "psi"))
    + _vec("quat", 4, ("w", "x", "y", "z")) + _vec("rates_radps", 3) + _vec("rotor_radps", 4) + _vec("acc_mps2", 3)
    + _vec("dist_force_n", 3) + _vec("dist_torque_nm", 3) + _vec("wind_mps", 3) + _vec("rotor_cmd_radps", 4)
    + _vec("thrust_eff", 4)
)
# The control sample. Its middle is the law's diagnostics row D, in D's order (`autopilot.laws.layout.DIAGNOSTICS`,
# which l1quad may not import: tests/test_layout.py holds the two equal, name by name, with sizes and units).
CONTROL_SAMPLE = Layout("control sample", (
    Field("time_usec", 1, "us", "vehicle clock of the sensor message answered"),
    Field("ref_pos_m", 3, "m"), Field("ref_vel_mps", 3, "m/s"), Field("ref_acc_mps2", 3, "m/s^2"),
    Field("err_pos_m", 3, "m"), Field("err_vel_mps", 3, "m/s"), Field("sigma_p", 3), Field("sigma_eta", 3),
    Field("ueq_p", 3, "m/s^2"), Field("ust_p", 3, "m/s^2"), Field("ul1_p", 3, "m/s^2"),
    Field("ueq_eta", 3, "rad/s^2"), Field("ust_eta", 3, "rad/s^2"), Field("ul1_eta", 3, "rad/s^2"),
    Field("dhat_p", 3, "m/s^2"), Field("dhat_eta", 3, "rad/s^2"), Field("wrench", 4, "N, N m"),
    Field("eta_cmd_rad", 3, "rad"), Field("eta_cmd_rate_radps", 3, "rad/s"), Field("err_eta_rad", 3, "rad"),
    Field("rotor_force_n", 4, "N"), Field("saturated_rotors", 1, "count"),
    Field("rotor_cmd_radps", 4, "rad/s", "the commands sent (0 disarmed)"),
    Field("controller", 1, "", "index in CONTROLLERS"), Field("armed", 1, "", "1 armed, 0 disarmed"),
), "one control step of the autopilot (docs/telemetry.md)")
CONTROL_FIELDS = CONTROL_SAMPLE.names()
TRUTH_INDEX = {name: i for i, name in enumerate(TRUTH_FIELDS)}
CONTROL_INDEX = {name: i for i, name in enumerate(CONTROL_FIELDS)}
SCHEMAS = {"truth": TRUTH_FIELDS, "control": CONTROL_FIELDS}


def key(vehicle: str, topic: str) -> str:
    """Key expression of `topic` ('sim/truth', 'autopilot/control', 'sim/status', ...) for `vehicle`."""
    return f"l1quad/{vehicle}/{topic}"


def session_config(listen: list[str] | None = None, connect: list[str] | None = None, mode: str | None = None,
                   connect_timeout_s: float = 10.0):
    """A zenoh.Config with multicast scouting off and explicit endpoints (an empty list: none).

    `mode` (default from the endpoints): a session that listens is a "router", so that every subscriber
    connected to it, peer or client, in any language, gets every key: Zenoh peers do not forward for other
    peers, and a router does not broker between peers that cannot reach each other; a session that only connects
    is a "client" of whatever it connects to (our router, or a user's zenohd), which routes for it. A client waits
    up to `connect_timeout_s` for its endpoint to come up (the process that listens may still be starting); then
    `zenoh.open` raises `zenoh.ZError`."""
    import zenoh

    listen, connect = list(listen or []), list(connect or [])
    if mode is None:
        mode = "router" if listen else "client"
    conf = {
        "mode": mode,
        # no scouting delay: with multicast off and explicit endpoints there is nothing to wait for, and a router's
        # `zenoh.open` waited Zenoh's default 500 ms for it (a client's connects before it returns, delay or not)
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": True}, "delay": 0},
        "listen": {"endpoints": listen},
        "connect": {"endpoints": connect},
    }
    if connect:
        conf["connect"]["timeout_ms"] = int(connect_timeout_s * 1000)
        conf["connect"]["exit_on_failure"] = True
        # Zenoh's default retry backs off 1, 2, 4 s: a subscriber started before a short `l1quad run` can sleep
        # through the whole of its router's life. Retry every 0.25-0.5 s instead (loopback: cheap).
        conf["connect"]["retry"] = {"period_init_ms": 250, "period_max_ms": 500, "period_increase_factor": 1.5}
    if mode == "peer":
        conf["open"] = {"return_conditions": {"connect_scouted": False}}
    return zenoh.Config.from_json5(json.dumps(conf))


class SessionError(RuntimeError):
    """A Zenoh session could not be opened; the message says which endpoint and what to do (one line)."""


def open_session(listen: list[str] | None = None, connect: list[str] | None = None, mode: str | None = None,
                 connect_timeout_s: float = 10.0):
    """`zenoh.open(session_config(...))`, with Zenoh's errors (a port in use, no router) turned into a one-line
    SessionError naming the endpoint."""
    import zenoh

    try:
        return zenoh.open(session_config(listen, connect, mode, connect_timeout_s))
    except zenoh.ZError as exc:
        text = str(exc)
        if "Address already in use" in text:
            raise SessionError(f"cannot listen for Zenoh on {', '.join(listen or [])}: the port is in use "
                               "(another l1quad process?)") from None
        if "Unable to connect" in text:
            raise SessionError(f"no Zenoh router answered on {', '.join(connect or [])} within "
                               f"{connect_timeout_s:g} s: start it, or check the endpoint") from None
        raise SessionError(f"cannot open a Zenoh session (listen {listen or []}, connect {connect or []}): "
                           f"{text.split(' at /')[0]}") from None


def endpoint(port: int, host: str = "127.0.0.1") -> str:
    """The Zenoh TCP locator of a loopback port."""
    return f"tcp/{host}:{port}"


class Publisher:
    """Publishes float64 samples of one schema and JSON events, reliable and blocking (no sample is dropped).

    Samples are batched as the module docstring says; `flush()` sends what is held (events flush first, so a
    status event follows the samples before it; call it before closing the session)."""

    _guard = staticmethod(contextlib.nullcontext)

    def __init__(self, session, vehicle: str, role: str, schema: str, max_batch: int = MAX_BATCH,
                 max_delay_s: float = MAX_DELAY_S, max_latency_s: float | None = None, guard=None):
        """`max_latency_s` (default the larger of MAX_LATENCY_S and `max_delay_s`): the delay of fast samples
        (module docstring). `guard()`: a context around each of Zenoh's puts (a vehicle process's
        `l1quad.procs.signals_held`: a signal raised inside Zenoh's Rust code would be lost)."""
        if guard is not None:
            self._guard = guard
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
        self.sent = 0  # samples put (sent or held for the next payload)
        self.payloads = 0
        self._batch = np.zeros((max(1, int(max_batch)), len(self.fields)))
        self._held = 0
        self._max_delay = max_delay_s
        self._max_latency = max(MAX_LATENCY_S, max_delay_s) if max_latency_s is None else max_latency_s
        self._last_flush = -math.inf
        self._last_put = -math.inf
        self._gap = max_delay_s  # mean wall time between samples (exponential, 1/16 per sample): slow at first
        self._delay = max_delay_s
        self._clock = time.perf_counter

    def put(self, buffer: np.ndarray | None = None) -> None:
        """Publish `buffer` (default: self.buffer, filled by the caller) as the next sample (copied)."""
        n = self._held
        self._batch[n] = self.buffer if buffer is None else buffer
        self._held = n = n + 1
        self.sent += 1
        now = self._clock()
        self._gap += (min(now - self._last_put, 1.0) - self._gap) * 0.0625
        self._last_put = now
        if n == len(self._batch) or now - self._last_flush >= self._delay:
            with self._guard():
                self._pub.put(self._batch[:n].tobytes())
            self.payloads += 1
            self._held = 0
            self._last_flush = now
            self._delay = self._max_latency if self._gap < FAST_GAP_S else self._max_delay

    def flush(self) -> None:
        """Send the samples held for batching, if any."""
        if self._held:
            with self._guard():
                self._pub.put(self._batch[:self._held].tobytes())
            self.payloads += 1
            self._held = 0
        self._last_flush = self._clock()

    def event(self, event) -> None:
        """Send a status event (one of the schemas below, e.g. `SimDone(...)`) as JSON, after the samples held."""
        self.flush()
        with self._guard():
            self._status.put(encode_event(event))

    def wait_for_subscriber(self, timeout_s: float) -> bool:
        """Block until a subscriber matches the sample key (so the first samples are not lost); False on timeout."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self._pub.matching_status.matching and self._status.matching_status.matching:
                return True
            time.sleep(0.01)
        return False


def decode(payload: bytes, schema: str):
    """What one payload of a key holds; `schema` is the key expression (`str(sample.key_expr)`) or its last part.
    `truth`, `control`: the (k, len(schema)) float64 samples (k >= 1, oldest first); `status`: the typed status
    event (`decode_event`; its source, sim or autopilot, from the key, else whichever schema fits); `captured`: a
    `CameraCaptured`. ValueError for a payload that is not what its key carries, or an unknown key."""
    parts = schema.split("/")
    name = parts[-1]
    if name not in SCHEMAS:
        sources = {"status": [parts[-2]] if len(parts) > 1 else ["sim", "autopilot"], "captured": ["camera"]}
        if name not in sources:
            raise ValueError(f"unknown telemetry key {schema!r}: the keys end in truth, control, status or captured")
        errors = []
        for source in sources[name]:
            try:
                return decode_event(source, payload)
            except ValueError as exc:
                errors.append(str(exc))
        raise ValueError(f"{schema}: {'; '.join(errors)}")
    n = len(SCHEMAS[name])
    if len(payload) == 0 or len(payload) % (8 * n):
        raise ValueError(f"{name} payload of {len(payload)} bytes is not a whole number of {8 * n}-byte samples")
    return np.frombuffer(payload, dtype="<f8").reshape(-1, n)


# ---------------------------------------------------------------------------------------------- status events
# The JSON events on `l1quad/<vehicle>/<role>/status`: {"event": NAME, field: value, ...}, one schema each below.
# Publishers build them (`Publisher.event(SimDone(...))`), the ground decodes them (`decode_event`); a payload that
# is not one of them (unknown event or field, missing field, wrong type) is refused by `decode_event`.

@dataclass(frozen=True)
class LinkDown:
    """The simulator link's impairment, autopilot to simulator: packets offered, dropped, delayed (acting at a later
    step than offered), in flight when the run ended."""
    offered: int
    dropped: int
    delayed: int
    in_flight_at_end: int


@dataclass(frozen=True)
class LinkUp(LinkDown):
    """Simulator to autopilot, as `LinkDown`, and `sent`: the bundles delivered to the autopilot."""
    sent: int = 0


@dataclass(frozen=True)
class LinkCounters:
    """The simulator link's impairment counters, both directions."""
    up: LinkUp
    down: LinkDown


@dataclass(frozen=True)
class GcsLinkCounters:
    """What one ground-station link of the autopilot received and what became of it (counts only)."""
    remote: str
    datagrams: int
    kernel_dropped: int
    messages: int
    bad_packets: int
    unknown_packets: int
    unsigned_refused: int
    bad_signature: int
    replayed: int


@dataclass(frozen=True)
class SimStarted:
    """The simulator accepted its autopilot and starts stepping."""
    EVENT: ClassVar[str] = "started"
    model: str
    steps: int
    ts_s: float
    seed: int


@dataclass(frozen=True)
class SimDone:
    """The simulator's step loop ended (`status` "done" or "diverged"): its summary."""
    EVENT: ClassVar[str] = "done"
    time_usec: int
    samples: int
    status: str
    steps: int
    sim_time_s: float
    wall_time_s: float
    bad_packets: int
    bad_actuator_values: int
    clipped_actuator_values: int
    stale_actuator_messages: int
    watchdog_events: int
    autopilot_disconnects: int
    sim_link: LinkCounters | None = None


@dataclass(frozen=True)
class SimError:
    """The simulator stopped on a link failure."""
    EVENT: ClassVar[str] = "error"
    message: str
    time_usec: int
    samples: int


@dataclass(frozen=True)
class SimInterrupted:
    """The simulator was interrupted (Ctrl-C, SIGTERM)."""
    EVENT: ClassVar[str] = "interrupted"
    time_usec: int
    samples: int


@dataclass(frozen=True)
class Watchdog:
    """The simulator's watchdog fired: `what` happened, `action` is what it does about it."""
    EVENT: ClassVar[str] = "watchdog"
    time_usec: int
    action: str
    what: str
    waited_s: float | None = None


@dataclass(frozen=True)
class AutopilotConnected:
    """An autopilot (re)connected to the simulator."""
    EVENT: ClassVar[str] = "autopilot-connected"
    time_usec: int


@dataclass(frozen=True)
class AutopilotStarted:
    """The autopilot reached the simulator and flies `controller`."""
    EVENT: ClassVar[str] = "started"
    controller: str


@dataclass(frozen=True)
class AutopilotDone:
    """The autopilot's loop ended (`reason`): its counters. `failsafes`: [t_s, failsafe, action] triggered."""
    EVENT: ClassVar[str] = "done"
    reason: str
    steps: int
    samples: int
    saturated_steps: int
    bad_state: int
    bad_packets: int
    dead_reckoned_steps: int
    failsafes: list
    gcs_links: list | None = None     # of GcsLinkCounters
    gcs_refused: dict | None = None   # signing refusals by reason (with --signing-key)
    camera: dict | None = None        # {"images": n, "geotags": [autopilot.gcs.camera.capture_event, ...]}


@dataclass(frozen=True)
class CameraCaptured:
    """One picture of the simulated camera (`l1quad/<vehicle>/camera/captured`, and `AutopilotDone.camera`'s
    geotags): its index from 0, the vehicle clock, the geotag (degrees; metres AMSL and above home), the position
    (world Z-up, m), the gimbal's pitch and yaw (deg) and what took it (`by`: the item or command)."""
    EVENT: ClassVar[str] = "captured"
    index: int
    time_usec: int
    lat: float
    lon: float
    alt_m: float
    relative_alt_m: float
    pos_m: list
    gimbal_pitch_deg: float
    gimbal_yaw_deg: float
    by: str


EVENTS = {("sim", cls.EVENT): cls for cls in (SimStarted, SimDone, SimError, SimInterrupted, Watchdog,
                                                 AutopilotConnected)}
EVENTS.update({("autopilot", cls.EVENT): cls for cls in (AutopilotStarted, AutopilotDone)})
EVENTS[("camera", CameraCaptured.EVENT)] = CameraCaptured
_NESTED = {"sim_link": LinkCounters, "up": LinkUp, "down": LinkDown}


def encode_event(event) -> str:
    """The JSON payload of a status event."""
    return json.dumps({"event": event.EVENT, **dataclasses.asdict(event)})


def event_from_dict(cls, doc: dict):
    """A `cls` status event from its fields (nested objects as dicts too); ValueError when they do not fit."""
    names = {f.name: f for f in dataclasses.fields(cls)}
    unknown = set(doc) - set(names)
    if unknown:
        raise ValueError(f"{cls.__name__}: unknown field {sorted(unknown)[0]}")
    kw = {}
    for name, value in doc.items():
        sub = _NESTED.get(name)
        if sub is not None and value is not None:
            if not isinstance(value, dict):
                raise ValueError(f"{cls.__name__}.{name} must be an object")
            value = event_from_dict(sub, value)
        elif name == "gcs_links" and value is not None:
            value = [event_from_dict(GcsLinkCounters, v) for v in value]
        kw[name] = value
    try:
        return cls(**kw)
    except TypeError as exc:  # a missing field
        raise ValueError(f"{cls.__name__}: {exc}") from None


def decode_event(source: str, payload: bytes):
    """The typed event of a payload published by `source` ("sim" or "autopilot": status, "camera": a picture);
    ValueError when it is not one of the schemas above."""
    try:
        doc = json.loads(payload)
    except (ValueError, UnicodeDecodeError) as exc:
        raise ValueError(f"status event is not JSON: {exc}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("event"), str):
        raise ValueError("status event is not an object with an 'event' name")
    name = doc.pop("event")
    cls = EVENTS.get((source, name))
    if cls is None:
        raise ValueError(f"unknown {source} status event {name!r}")
    return event_from_dict(cls, doc)
