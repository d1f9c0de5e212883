"""The autopilot's I/O: the simulator link (PX4's simulator API, client side), Zenoh internals, and the autopilot's
side of the vehicle-time loop (`l1quad.vehicletime`: ticks on HIL_SENSOR's `time_usec`, the start gate, TIMESYNC
answers before the step, the answer with the sensor's `time_usec`). Frames are converted by `l1quad.frames`.
"""
from __future__ import annotations

import select
import socket
import struct
import sys
import time

import numpy as np

from l1quad import frames
from l1quad.mavlink import mav
from l1quad.mavlink.reader import FrameReader
from l1quad.transport import Channel, parse_address
from l1quad.vehicletime import StartGate, Ticks
from l1quad.mavlink.mav import AUTOPILOT_COMPONENT, HIL_ACTUATOR_LOCKSTEP, MAV, MODE_ARMED, SYSTEM_ID, Endpoint
from autopilot.flight import Autopilot
from autopilot.fastpath.step import ProcessStep


HELLO_EVERY_S = 0.1  # UDP: the opening HEARTBEAT's period until the simulator answers


class SimLinkError(RuntimeError):
    """The simulator could not be reached or went away."""


class SimClient(Channel):
    """Connection to the simulator with MAVLink framing.

    Only the messages in `WANTED` (those `ControlLoop.handle` uses) are decoded; the rest (HIL_STATE_QUATERNION,
    HIL_GPS, HEARTBEAT) are CRC-checked and counted in `endpoint.ignored_packets` (see `l1quad.mavlink.mav`)."""

    WANTED = (MAV.MAVLINK_MSG_ID_ODOMETRY, MAV.MAVLINK_MSG_ID_HIL_SENSOR, MAV.MAVLINK_MSG_ID_TIMESYNC)

    def __init__(self, spec: str, timeout_s: float = 30.0, wanted=None):
        self.transport, self.host, self.port = parse_address(spec)
        self.endpoint = Endpoint(SYSTEM_ID, AUTOPILOT_COMPONENT, wanted=self.WANTED if wanted is None else wanted)
        self.reader = bundle_reader(self.endpoint)
        # spin: an l1quad.sched.SpinWait, set when the autopilot has a CPU of its own (autopilot.__main__)
        deadline = time.monotonic() + timeout_s
        if self.stream:
            while True:
                try:
                    self.sock = self._connect()
                    break
                except OSError as exc:
                    if time.monotonic() > deadline:
                        where = self.host if self.transport == "unix" else f"{self.host}:{self.port}"
                        raise SimLinkError(f"cannot reach the simulator at {self.transport} {where} "
                                           f"within {timeout_s:g} s ({exc}); start `l1quad-sim` first") from None
                    time.sleep(0.05)
            self.sock.settimeout(None)
            self.no_delay()
        else:
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.bind(("127.0.0.1", 0))
            self.peer = (self.host, self.port)
            self._greet(deadline, timeout_s)
            return
        self.hello()

    def _connect(self) -> socket.socket:
        """A stream to the simulator: TCP to host:port, or the Unix socket at `host` (the path)."""
        if self.transport == "tcp":
            return socket.create_connection((self.host, self.port), timeout=1.0)
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            sock.connect(self.host)
        except OSError:
            sock.close()
            raise
        return sock

    def _greet(self, deadline: float, timeout_s: float) -> None:
        """UDP: the opening HEARTBEAT, again every HELLO_EVERY_S until the simulator's first datagram waits to be
        read (left for `receive_bytes`): one sent before the simulator's socket is bound is lost, nothing resends a
        datagram, and the simulator waits for one to learn its peer (as TCP's connect is retried above)."""
        while True:
            self.hello()
            if self.readable(HELLO_EVERY_S):
                return
            if time.monotonic() > deadline:
                raise SimLinkError(f"no answer from the simulator at udp {self.host}:{self.port} within "
                                   f"{timeout_s:g} s; start `l1quad-sim --transport udp --port {self.port}`")

    def hello(self) -> None:
        """The HEARTBEAT that opens a run on the link (the simulator's UDP transport learns its peer from it)."""
        self.send(self.endpoint.pack(MAV.MAVLink_heartbeat_message(
            MAV.MAV_TYPE_QUADROTOR, MAV.MAV_AUTOPILOT_GENERIC, 0, 0, MAV.MAV_STATE_STANDBY, 3)))

    def send(self, data: bytes) -> None:
        try:
            self.send_bytes(data)
        except OSError as exc:
            raise SimLinkError(f"simulator link lost: {exc}") from None

    def receive_bytes(self, timeout_s):
        """The bytes that come within timeout_s (None = block): b"" when none came, None when the simulator closed
        the link."""
        if (timeout_s is not None or self.spin is not None) and not self.readable(timeout_s):
            return b""
        try:
            data = self.recv_bytes()  # blocking socket: with no timeout this is the wait itself
        except OSError:
            return None
        return data or None

    def new_run(self) -> None:
        """A new run over this connection (`l1quad-autopilot --serve`): the framing and its counters as a fresh
        process's, opened with a HEARTBEAT as at the connection."""
        self.endpoint = Endpoint(SYSTEM_ID, AUTOPILOT_COMPONENT, wanted=self.endpoint.wanted)
        self.reader = bundle_reader(self.endpoint)
        self.hello()

    def close(self) -> None:
        self.sock.close()


# What `ControlLoop.feed` reads of the simulator's bundle with one compiled call (`l1quad.mavlink.reader`): the
# kinds in this order, ODOMETRY's floats in `l1quad.frames.ODOMETRY_FIELDS` order (odometry_row's), HIL_SENSOR's
# accelerometer and gyroscope, TIMESYNC's two stamps.
K_ODOMETRY, K_SENSOR, K_TIMESYNC = range(3)
BUNDLE_FIELDS = {
    MAV.MAVLINK_MSG_ID_ODOMETRY: (("time_usec",), ("x", "y", "z", "q", "vx", "vy", "vz", "rollspeed", "pitchspeed",
                                                   "yawspeed")),
    MAV.MAVLINK_MSG_ID_HIL_SENSOR: (("time_usec",), ("xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro")),
    MAV.MAVLINK_MSG_ID_TIMESYNC: (("tc1", "ts1"), ()),
}


def bundle_reader(endpoint: Endpoint) -> FrameReader:
    """The compiled reader of the simulator's bundle for `endpoint` (`BUNDLE_FIELDS`), its kernel loaded."""
    reader = FrameReader(endpoint, BUNDLE_FIELDS)
    reader.warm_up()
    return reader


def odometry_row(msg, out) -> None:
    """The `l1quad.frames.ODOMETRY_FIELDS` values of an ODOMETRY message into `out` (13,)."""
    q = msg.q
    out[0], out[1], out[2] = msg.x, msg.y, msg.z
    out[3], out[4], out[5], out[6] = q[0], q[1], q[2], q[3]
    out[7], out[8], out[9] = msg.vx, msg.vy, msg.vz
    out[10], out[11], out[12] = msg.rollspeed, msg.pitchspeed, msg.yawspeed


def measurement_from_odometry(msg):
    """Z-up (pos, vel, eta, eta_dot) from an ODOMETRY message (pose in local NED, twist in body FRD), through
    `l1quad.frames.odometry_to_zup`. pos is None when x, y and z are all NaN (the estimator has no absolute
    position, GPS lost: not an error); any other non-finite value, or a zero quaternion, is a ValueError."""
    odo = np.empty((1, 13))
    odometry_row(msg, odo[0])
    y = np.empty((1, 12))
    status = np.empty(1, dtype=np.int64)
    frames.odometry_to_zup(odo, y, status)
    if status[0] == frames.ODOMETRY_INVALID:
        raise ValueError("ODOMETRY holds a non-finite value or a zero quaternion")
    v = [float(x) for x in y[0]]
    pos = None if status[0] == frames.ODOMETRY_NO_POSITION else tuple(v[0:3])
    return pos, tuple(v[3:6]), tuple(v[6:9]), tuple(v[9:12])


# HIL_ACTUATOR_CONTROLS wire layout (pymavlink's struct "<QQ16fB"): time_usec, flags, controls[16], mode. We send
# four rotor commands; the other twelve controls are zero, packed once with the mode byte.
_ACT = mav.codec(MAV.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS)
if _ACT.struct.format not in ("<QQ16fB", b"<QQ16fB"):  # pragma: no cover - a dialect change must be noticed
    raise ImportError(f"unexpected HIL_ACTUATOR_CONTROLS layout {_ACT.struct.format!r}")
_MODE_DISARMED = MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
_MODE_ARMED = MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MODE_ARMED
_ACT_HEAD = struct.Struct("<QQ4f")
_SYNC = mav.codec(MAV.MAVLINK_MSG_ID_TIMESYNC)
_ACT_TAIL = {m: bytes(48) + bytes((m,)) for m in (_MODE_DISARMED, _MODE_ARMED)}


def actuator_payload(time_usec: int, cmd, mode: int, flags: int = HIL_ACTUATOR_LOCKSTEP) -> bytes:
    """HIL_ACTUATOR_CONTROLS payload: controls[0:4] = cmd, the rest zero (frame it with Endpoint.frame)."""
    tail = _ACT_TAIL.get(mode)
    if tail is None:
        tail = bytes(48) + bytes((mode,))
    return _ACT_HEAD.pack(time_usec, flags, cmd[0], cmd[1], cmd[2], cmd[3]) + tail


GCS_PERIOD_S = 0.005
WAIT_S = 0.005  # the longest select while the loop waits (start gate, simulator silent): how late the ground's run
                # requests (`l1quad.procs.RunRequests`, polled in between) are seen; the GCS links wake it at once
SIM_SILENCE_S = 1.0  # wall time without a simulator message, armed, before the loop announces the stream lost


class ControlLoop:
    """Turns the simulator's message stream into control steps of the `autopilot.flight.Autopilot` and actuator
    messages."""

    def __init__(self, autopilot: Autopilot, sim: SimClient, pub=None, gcs=None, log=None, gate=None,
                 flight_log=None, requests=None):
        """`gate()`, when given, must be true before the loop answers the simulator: while it is false the first
        sensor message waits unanswered (the simulator's lockstep waits with it) and the GCS links are served, so
        a ground station can upload a plan, arm and start before the vehicle clock moves (l1quad run).
        `flight_log`: an `autopilot.flightlog.FlightLogger` that records every control step. `requests`: the
        ground's run requests (`l1quad.procs.RunRequests`, --serve), polled while the loop waits (at the start
        gate, or the simulator silent): `run` returns 'request' with it in `request`."""
        self.autopilot = autopilot
        self.flight_log = flight_log
        self.start = StartGate(1, None if gate is None else lambda i, t_us: gate())
        self.sim = sim
        self.pub = pub
        self.gcs = gcs
        self.log = log or (lambda s: print(s, file=sys.stderr, flush=True))
        self.ts_us = autopilot.ts_us
        self.ticks = Ticks(autopilot.ts_us)
        self.control_steps = 0
        self.time_usec = 0
        self.sim_silent = False
        self.requests, self.request = requests, None
        self._frame = sim.endpoint.frame
        self._odo = np.zeros((1, 13))
        self._vehicle = autopilot.vehicles[0]
        self._steady = ProcessStep(autopilot, K_ODOMETRY, K_SENSOR)
        if autopilot.fast.on:
            self._steady.warm_up(sim.reader)
        self._timesync: list = []  # TIMESYNC answers of this bundle, handled at its HIL_SENSOR (its time)
        self._last_msg_s = time.monotonic()  # when the simulator's last message came (`run`)

    @property
    def bad_state(self) -> int:
        """ODOMETRY messages refused (non-finite values, zero quaternion)."""
        return self._vehicle.bad_state

    @property
    def dead_reckoned_steps(self) -> int:
        return self._vehicle.dead_reckoned_steps

    @property
    def position_valid(self) -> bool:
        return bool(self.autopilot.position_valid[0])

    def handle(self, msg) -> None:
        """Process one message from the simulator."""
        mid = msg.get_msgId()
        if mid == MAV.MAVLINK_MSG_ID_ODOMETRY:
            odometry_row(msg, self._odo[0])
            self._odometry(msg.time_usec, self._odo)
        elif mid == MAV.MAVLINK_MSG_ID_HIL_SENSOR:
            self.on_sensor(msg.time_usec, ((msg.xacc, msg.yacc, msg.zacc), (msg.xgyro, msg.ygyro, msg.zgyro)))
        elif mid == MAV.MAVLINK_MSG_ID_TIMESYNC and msg.tc1 != 0:  # an answer to one of our requests
            self._timesync.append((msg.tc1, msg.ts1))

    def feed(self, data: bytes, heard=None) -> int:
        """The simulator's bytes: each wanted message handled in order, as `handle` handles it (read by the
        compiled `SimClient.reader` when the bytes are plain frames, else parsed; a steady flight's bundle read and
        stepped in one compiled call, `_steady_feed`); `heard()`, when given, is called first if there is any.
        Returns how many there were."""
        reader = self.sim.reader
        k, stepped = self._steady_feed(data, reader)
        if stepped:
            if heard is not None:
                heard()
            self._answered_steady()
            return 2
        if k is None:
            k = reader.read(data)
        if k is None:
            msgs = self.sim.endpoint.parse(data)
            if msgs and heard is not None:
                heard()
            for m in msgs:
                self.handle(m)
            return len(msgs)
        kinds = reader.kinds[:k].tolist()
        if heard is not None and max(kinds) >= 0:
            heard()
        ints, floats = reader.ints, reader.floats
        wanted = 0
        for j, kind in enumerate(kinds):
            if kind == K_ODOMETRY:
                self._odometry(int(ints[j, 0]), floats[j:j + 1])
            elif kind == K_SENSOR:
                f = floats[j, :6].tolist()
                self.on_sensor(int(ints[j, 0]), ((f[0], f[1], f[2]), (f[3], f[4], f[5])))
            elif kind == K_TIMESYNC:
                tc1, ts1 = ints[j, :2].tolist()
                if tc1 != 0:  # an answer to one of our requests
                    self._timesync.append((tc1, ts1))
            else:
                continue
            wanted += 1
        return wanted

    def _steady_feed(self, data, reader):
        """`ProcessStep.bundle` of the simulator's bytes when they may be a steady flight's bundle of the next tick
        (the start gate open, no TIMESYNC answer pending, no loop delay measured, no parameter change waiting, the
        stream not announced lost): (frames read or None, whether it was stepped there)."""
        t_us = self.ticks.next_us
        ap, gcs = self.autopilot, self.gcs
        if (t_us is None or self._timesync or self.sim_silent or not self.start.open[0] or ap.measures_delay
                or not ap.has_estimate[0] or (gcs is not None and gcs.params_changed())):
            return None, False
        k, stepped = self._steady.bundle(data, reader, t_us, gcs.gcs_silence_s() if gcs is not None else None)
        if stepped:
            self.time_usec = t_us
        return k, stepped

    def _answered_steady(self) -> None:
        """After `_steady_feed` stepped the bundle of `time_usec`: what `on_sensor` does after the step (the tick,
        the ground stations' `before_step`, the answer), then the next tick's reference sampled ahead."""
        t_us = self.time_usec
        self.ticks.stepped(t_us)
        if self.gcs is not None:
            self.gcs.before_step(t_us)
        self._answer(t_us)
        self._steady.look_ahead(self.ticks.next_us)

    def _odometry(self, time_usec: int, odo) -> None:
        """An ODOMETRY (`odo` (1, 13) in `l1quad.frames.ODOMETRY_FIELDS` order) to the autopilot; the first few
        refused are said."""
        before = self._vehicle.bad_state
        self.autopilot.odometry(time_usec, odo)
        if self._vehicle.bad_state != before and before < 4:
            self.log("autopilot: dropped ODOMETRY: a non-finite value or a zero quaternion")

    def on_sensor(self, time_usec: int, imu=None) -> None:
        """Run the control step when the vehicle clock reaches the next tick, and answer the simulator. `imu`:
        HIL_SENSOR's ((xacc, yacc, zacc), (xgyro, ygyro, zgyro)), body FRD (None: the start gate's opening)."""
        self.time_usec = time_usec
        ap = self.autopilot
        if not self.ticks.due(time_usec) or not ap.ready():
            return
        if self.start.held(0, time_usec):
            ap.observe(time_usec)
            if self.gcs is not None:
                self.gcs.observe(time_usec)
            return
        self.ticks.stepped(time_usec)
        if self._timesync:
            for tc1, ts1 in self._timesync:
                ap.timesync(tc1, ts1, time_usec)
            self._timesync.clear()
        gcs = self.gcs
        if gcs is not None:
            gcs.before_step(time_usec)
        ap.step(time_usec, imu=imu, gcs_silence_s=gcs.gcs_silence_s() if gcs is not None else None)
        self._answer(time_usec)

    def _answer(self, time_usec: int) -> None:
        """After the control step of time_usec: the simulator answered, then the ground stations' hooks, the flight
        log's row and the telemetry."""
        ap, gcs = self.autopilot, self.gcs
        cmd = ap.out[0]
        mode = _MODE_ARMED if ap.armed else _MODE_DISARMED
        out = self._frame(_ACT, actuator_payload(time_usec, cmd, mode))
        if ap.measures_delay:  # the link's loop delay: a TIMESYNC request rides with the command (one packet)
            out += self._frame(_SYNC, _SYNC.struct.pack(*ap.timesync_request(time_usec)))
        self.sim.send(out)
        self.control_steps += 1
        if gcs is not None:
            gcs.after_step(time_usec)
        row = self.flight_log.step(time_usec) if self.flight_log is not None else None
        if self.pub is not None:
            if row is None:
                ap.fill_control(self.pub.buffer, time_usec)
                self.pub.put()
            else:  # the sample the log recorded, filled once
                self.pub.put(row)

    def _heard(self) -> None:
        """Simulator messages came: the time noted, a silence announced over."""
        self._last_msg_s = time.monotonic()
        if self.sim_silent:
            self._check_silence(self._last_msg_s)

    def _check_silence(self, last_msg_s: float) -> None:
        """Announce (once) that the simulator went silent while armed, and when it comes back."""
        silent = time.monotonic() - last_msg_s > SIM_SILENCE_S
        if silent != self.sim_silent:
            self.sim_silent = silent
            c = self.autopilot.commander
            text = "no data from the simulator: vehicle state stream lost" if silent else \
                "simulator stream back"
            self.log(f"autopilot: {text}")
            if c.armed or not silent:
                c.say(MAV.MAV_SEVERITY_CRITICAL if silent else MAV.MAV_SEVERITY_INFO, text)

    def _waited(self, idle: bool, last_msg_s: float) -> bool:
        """A wait without simulator data: the silence announced (when idle), the ground's run requests polled;
        True when one came (in `request`)."""
        if idle:
            self._check_silence(last_msg_s)
        if self.requests is None:
            return False
        self.request = self.requests.poll()
        return self.request is not None

    def run(self) -> str:
        """Until the simulator closes the link ('sim-closed') or the ground sends a run request ('request')."""
        sim_sock = self.sim.sock
        next_gcs = 0.0
        self._last_msg_s = time.monotonic()
        idle = False
        if self.gcs is None:
            while True:
                data = self.sim.receive_bytes(None)
                if data is None:
                    return "sim-closed"
                if data:
                    self.feed(data)
        socks = [sim_sock] + self.gcs.sockets()
        while True:
            # the GCS links are served at most every GCS_PERIOD_S between sensor messages (a select over all
            # sockets on every lockstep step costs more than the step itself); while the start gate holds the
            # loop or the simulator is silent, we wait on all sockets together
            now = time.monotonic()
            pending = self.start.pending_us[0]
            waiting = pending is not None or idle
            if waiting or now >= next_gcs:
                next_gcs = now + GCS_PERIOD_S
                ready, _, _ = select.select(socks, [], [], WAIT_S if waiting else 0.0)
                self.gcs.serve(ready)
                if pending is not None and self.start.opens(0, pending):
                    self.on_sensor(pending)
                if waiting and sim_sock not in ready:
                    if self._waited(idle, self._last_msg_s):
                        return "request"
                    continue
            data = self.sim.receive_bytes(GCS_PERIOD_S)
            if data is None:
                return "sim-closed"
            idle = not (self.feed(data, self._heard) if data else 0)
