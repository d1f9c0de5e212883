"""The autopilot's I/O: the simulator link (PX4's simulator API, client side), Zenoh internals, the 100 Hz loop.

The loop is driven by HIL_SENSOR timestamps: whenever the vehicle clock reaches the next control tick (every
T_s), the core runs once on the latest ground truth (ODOMETRY of the same time) and HIL_ACTUATOR_CONTROLS goes
back with the sensor's `time_usec`, which is what the simulator's lockstep waits for. The same code follows a
real-time simulator, which simply sends sensors at the wall-clock pace. Conversions from NED/FRD happen here,
through `l1quad.frames`, and nowhere else in the autopilot.
"""
from __future__ import annotations

import math
import select
import socket
import struct
import sys
import time

from l1quad import frames, mav
from l1quad.mav import AUTOPILOT_COMPONENT, HIL_ACTUATOR_LOCKSTEP, MAV, MODE_ARMED, SYSTEM_ID, Endpoint
from .core import FlightCore
from .deadreckon import DeadReckoning


class SimLinkError(RuntimeError):
    """The simulator could not be reached or went away."""


def parse_address(spec: str, default_port: int = 4560):
    """'tcp:127.0.0.1:4560' / 'udp:127.0.0.1:4560' / '127.0.0.1:4560' -> (transport, host, port)."""
    parts = spec.split(":")
    transport = "tcp"
    if parts[0] in ("tcp", "udp"):
        transport, parts = parts[0], parts[1:]
    host = parts[0] if parts and parts[0] else "127.0.0.1"
    try:
        port = int(parts[1]) if len(parts) > 1 else default_port
    except ValueError:
        raise ValueError(f"bad simulator address {spec!r}; expected tcp:HOST:PORT or udp:HOST:PORT") from None
    return transport, host, port


class SimClient:
    """Connection to the simulator with MAVLink framing.

    Only the messages in `WANTED` (those `ControlLoop.handle` uses) are decoded; the rest (HIL_STATE_QUATERNION,
    HIL_GPS, HEARTBEAT) are CRC-checked and counted in `endpoint.ignored_packets` (see `l1quad.mav`)."""

    WANTED = (MAV.MAVLINK_MSG_ID_ODOMETRY, MAV.MAVLINK_MSG_ID_HIL_SENSOR)

    def __init__(self, spec: str, timeout_s: float = 30.0, wanted=None):
        self.transport, self.host, self.port = parse_address(spec)
        self.endpoint = Endpoint(SYSTEM_ID, AUTOPILOT_COMPONENT, wanted=self.WANTED if wanted is None else wanted)
        self.spin = None  # an l1quad.sched.SpinWait: with a CPU of its own (autopilot.__main__)
        self._poller = None
        deadline = time.monotonic() + timeout_s
        if self.transport == "tcp":
            while True:
                try:
                    self.sock = socket.create_connection((self.host, self.port), timeout=1.0)
                    break
                except OSError as exc:
                    if time.monotonic() > deadline:
                        raise SimLinkError(f"cannot reach the simulator at tcp {self.host}:{self.port} "
                                           f"within {timeout_s:g} s ({exc}); start `l1quad-sim` first") from None
                    time.sleep(0.05)
            self.sock.settimeout(None)
            self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        else:
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.bind(("127.0.0.1", 0))
        self.send(self.endpoint.pack(MAV.MAVLink_heartbeat_message(
            MAV.MAV_TYPE_QUADROTOR, MAV.MAV_AUTOPILOT_GENERIC, 0, 0, MAV.MAV_STATE_STANDBY, 3)))

    def send(self, data: bytes) -> None:
        try:
            if self.transport == "tcp":
                self.sock.sendall(data)
            else:
                self.sock.sendto(data, (self.host, self.port))
        except OSError as exc:
            raise SimLinkError(f"simulator link lost: {exc}") from None

    def receive(self, timeout_s):
        """Messages within timeout_s (None = block). Returns None when the simulator closed the link."""
        spin = self.spin
        if timeout_s is not None or spin is not None:
            poller = self._poller
            if poller is None:
                poller = self._poller = select.poll()
                poller.register(self.sock, select.POLLIN)
            if not (spin.wait(poller, timeout_s) if spin is not None else
                    poller.poll(max(timeout_s, 0.0) * 1000.0)):
                return []
        try:
            data = self.sock.recv(65536)  # blocking socket: with no timeout this is the wait itself
        except OSError:
            return None
        if not data:
            return None
        return self.endpoint.parse(data)

    def close(self) -> None:
        self.sock.close()


def measurement_from_odometry(msg):
    """Z-up (pos, vel, eta, eta_dot) from an ODOMETRY message (pose in local NED, twist in body FRD).

    pos is None when x, y and z are all NaN: the estimator has no absolute position (GPS lost), which is not an
    error; any other non-finite value is (ValueError)."""
    w, x, y, z = frames.quat_ned_to_zup(msg.q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not (n > 0.0 and math.isfinite(n)):
        raise ValueError("ODOMETRY quaternion is zero or not finite")
    n = 1.0 / n
    w, x, y, z = w * n, x * n, y * n, z * n
    eta = frames.euler_from_quat((w, x, y, z))
    px, py, pz = msg.x, msg.y, msg.z
    pos = None if px != px and py != py and pz != pz else frames.ned_to_zup((px, py, pz))
    vx, vy, vz = frames.ned_to_zup((msg.vx, msg.vy, msg.vz))  # FRD -> FLU: the same C
    vel = ((1 - 2 * (y * y + z * z)) * vx + 2 * (x * y - w * z) * vy + 2 * (x * z + w * y) * vz,
           2 * (x * y + w * z) * vx + (1 - 2 * (x * x + z * z)) * vy + 2 * (y * z - w * x) * vz,
           2 * (x * z - w * y) * vx + 2 * (y * z + w * x) * vy + (1 - 2 * (x * x + y * y)) * vz)
    rates = frames.ned_to_zup((msg.rollspeed, msg.pitchspeed, msg.yawspeed))
    eta_dot = frames.euler_rates_from_body_rates(eta, rates)
    # one sum is finite exactly when all terms are (inputs are float32, far from float64 overflow)
    if not math.isfinite((sum(pos) if pos is not None else 0.0) + sum(vel) + sum(eta) + sum(eta_dot)):
        raise ValueError("ODOMETRY holds a non-finite value")
    return pos, vel, eta, eta_dot


# HIL_ACTUATOR_CONTROLS wire layout (pymavlink's struct "<QQ16fB"): time_usec, flags, controls[16], mode. We send
# four rotor commands; the other twelve controls are zero, packed once with the mode byte.
_ACT = mav.codec(MAV.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS)
if _ACT.struct.format not in ("<QQ16fB", b"<QQ16fB"):  # pragma: no cover - a dialect change must be noticed
    raise ImportError(f"unexpected HIL_ACTUATOR_CONTROLS layout {_ACT.struct.format!r}")
_MODE_DISARMED = MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
_MODE_ARMED = MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MODE_ARMED
_ACT_HEAD = struct.Struct("<QQ4f")
_ACT_TAIL = {m: bytes(48) + bytes((m,)) for m in (_MODE_DISARMED, _MODE_ARMED)}


def actuator_payload(time_usec: int, cmd, mode: int, flags: int = HIL_ACTUATOR_LOCKSTEP) -> bytes:
    """HIL_ACTUATOR_CONTROLS payload: controls[0:4] = cmd, the rest zero (frame it with Endpoint.frame)."""
    tail = _ACT_TAIL.get(mode)
    if tail is None:
        tail = bytes(48) + bytes((mode,))
    return _ACT_HEAD.pack(time_usec, flags, cmd[0], cmd[1], cmd[2], cmd[3]) + tail


GCS_PERIOD_S = 0.005
SIM_SILENCE_S = 1.0  # wall time without a simulator message, armed, before the loop announces the stream lost


def tilt_deg(eta) -> float:
    """Angle (deg) between the body z axis and the vertical, from ZYX Euler angles."""
    return math.degrees(math.acos(max(-1.0, min(1.0, math.cos(eta[0]) * math.cos(eta[1])))))


class ControlLoop:
    """Turns the simulator's message stream into control steps and actuator messages."""

    def __init__(self, core: FlightCore, sim: SimClient, pub=None, gcs=None, log=None, gate=None, failsafes=None):
        """`gate()`, when given, must be true before the loop answers the simulator: while it is false the first
        sensor message waits unanswered (the simulator's lockstep waits with it) and the GCS links are served, so
        a ground station can upload a plan, arm and start before the vehicle clock moves (l1quad run).
        `failsafes` (an `autopilot.failsafe.Failsafes`) is updated every control step; without ODOMETRY of the
        current instant the core flies on `autopilot.deadreckon.DeadReckoning`."""
        self.core = core
        self.gate = gate
        self.failsafes = failsafes
        self.pending_us = None
        self.sim = sim
        self.pub = pub
        self.gcs = gcs
        self.log = log or (lambda s: print(s, file=sys.stderr, flush=True))
        self.ts_us = int(round(core.params.ts_s * 1e6))
        self.next_tick_us = None
        self.meas = None
        self.meas_time_us = -1
        self.position_valid = True
        self.dead = DeadReckoning(core.params.vehicle.gravity_mps2)
        self.dead_reckoned_steps = 0
        self.bad_state = 0
        self.control_steps = 0
        self.time_usec = 0
        self.sim_silent = False
        self._frame = sim.endpoint.frame

    def handle(self, msg) -> None:
        """Process one message from the simulator."""
        mid = msg.get_msgId()
        if mid == MAV.MAVLINK_MSG_ID_ODOMETRY:
            try:
                meas = measurement_from_odometry(msg)
            except ValueError as exc:
                self.bad_state += 1
                if self.bad_state < 5:
                    self.log(f"autopilot: dropped ODOMETRY: {exc}")
                return
            t = msg.time_usec
            if meas[0] is None:
                meas = self.dead.without_position(meas, t)
                self.position_valid = False
                if meas is None:  # no fix ever: nothing to fly on yet
                    return
            else:
                self.dead.fix(meas, t)
                self.position_valid = True
            self.meas = meas
            self.meas_time_us = t
        elif mid == MAV.MAVLINK_MSG_ID_HIL_SENSOR:
            self.on_sensor(msg.time_usec, msg)

    def on_sensor(self, time_usec: int, sensor=None) -> None:
        """Run the control step when the vehicle clock reaches the next tick, and answer the simulator."""
        self.time_usec = time_usec
        if self.next_tick_us is None:
            self.next_tick_us = time_usec
        if time_usec < self.next_tick_us or self.meas is None:
            return
        if self.gate is not None:
            if not self.gate():
                self.pending_us = time_usec
                if self.gcs is not None:
                    self.gcs.observe(time_usec, self.meas)
                return
            self.gate = None
            self.pending_us = None
        self.next_tick_us = time_usec - (time_usec % self.ts_us) + self.ts_us
        core = self.core
        meas = self.meas
        if self.meas_time_us != time_usec and sensor is not None:
            # no ODOMETRY of this instant: the strapdown propagation of the last state with this IMU sample
            meas = self.dead.from_imu((sensor.xacc, sensor.yacc, sensor.zacc),
                                      (sensor.xgyro, sensor.ygyro, sensor.zgyro), time_usec) or meas
            self.dead_reckoned_steps += 1
        if self.gcs is not None:
            self.gcs.before_step(time_usec, meas)
        fs = self.failsafes
        if fs is not None:
            fs.update(time_usec * 1e-6, state_age_s=(time_usec - self.meas_time_us) * 1e-6,
                      position_valid=self.position_valid,
                      gcs_silence_s=self.gcs.gcs_silence_s() if self.gcs is not None else None,
                      pos=meas[0], tilt_deg=tilt_deg(meas[2]))
            if not fs.commander.armed:
                core.armed = False  # a terminate acts in this very step
        cmd = core.step(time_usec * 1e-6, *meas)
        mode = _MODE_ARMED if core.armed else _MODE_DISARMED
        self.sim.send(self._frame(_ACT, actuator_payload(time_usec, cmd, mode)))
        self.control_steps += 1
        if self.pub is not None:
            core.fill_control(self.pub.buffer, time_usec)
            self.pub.put()

    def _check_silence(self, last_msg_s: float) -> None:
        """Announce (once) that the simulator went silent while armed, and when it comes back."""
        silent = time.monotonic() - last_msg_s > SIM_SILENCE_S
        if silent != self.sim_silent:
            self.sim_silent = silent
            fs = self.failsafes
            text = "no data from the simulator: vehicle state stream lost" if silent else \
                "simulator stream back"
            self.log(f"autopilot: {text}")
            if fs is not None and (fs.commander.armed or not silent):
                fs.commander.say(MAV.MAV_SEVERITY_CRITICAL if silent else MAV.MAV_SEVERITY_INFO, text)

    def run(self) -> str:
        """Until the simulator closes the link: returns 'sim-closed'."""
        sim_sock = self.sim.sock
        next_gcs = 0.0
        last_msg = time.monotonic()
        idle = False
        if self.gcs is None:
            while True:
                msgs = self.sim.receive(None)
                if msgs is None:
                    return "sim-closed"
                for m in msgs:
                    self.handle(m)
        while True:
            # the GCS links are served at most every GCS_PERIOD_S between sensor messages (a select over all
            # sockets on every lockstep step costs more than the step itself); while the start gate holds the
            # loop or the simulator is silent, we wait on all sockets together
            now = time.monotonic()
            waiting = self.pending_us is not None or idle
            if waiting or now >= next_gcs:
                next_gcs = now + GCS_PERIOD_S
                ready = self.gcs.poll(sim_sock, 0.02 if waiting else 0.0)
                if self.pending_us is not None and self.gate is not None and self.gate():
                    self.on_sensor(self.pending_us)
                if waiting and sim_sock not in ready:
                    if idle:
                        self._check_silence(last_msg)
                    continue
            msgs = self.sim.receive(GCS_PERIOD_S)
            if msgs is None:
                return "sim-closed"
            idle = not msgs
            if msgs:
                last_msg = time.monotonic()
                if self.sim_silent:
                    self._check_silence(last_msg)
            for m in msgs:
                self.handle(m)
