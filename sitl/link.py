"""The simulator's I/O: PX4's simulator MAVLink API towards the autopilot, Zenoh ground truth, the step loop.

Protocol (docs/sitl-protocol.md): the simulator listens (TCP 127.0.0.1:4560 by default, or UDP) and the autopilot
connects and sends HEARTBEAT. Every control period the simulator sends ODOMETRY (float ground truth, local NED,
twist in body FRD), HIL_STATE_QUATERNION, HIL_GPS (at its rate) and last HIL_SENSOR, whose `time_usec` is the
vehicle clock. In lockstep it then waits for the HIL_ACTUATOR_CONTROLS whose `time_usec` equals that clock and only
then integrates the period, so a run is deterministic and as fast as both processes allow. In real time it paces
the periods to the wall clock (times a speed factor) and applies the latest controls it has.

Robustness: malformed frames and non-finite or out-of-range controls are counted, never raised; a watchdog reports
a missing answer after `watchdog_s` (log and a `watchdog` status event) and then holds the last command, cuts the
rotors ("fall") or stops the run with an error, as configured.
"""
from __future__ import annotations

import math
import select
import socket
import sys
import time

import numpy as np

from l1quad import frames, telemetry
from l1quad.mav import HIL_ACTUATOR_LOCKSTEP, HIL_SENSOR_ALL, MAV, MODE_ARMED, SIM_COMPONENT, SYSTEM_ID, Endpoint
from . import dynamics as dyn
from . import sensors
from .sim import Simulation


class LinkError(RuntimeError):
    """The autopilot link failed in a way the run cannot continue from."""


class SimLink:
    """Socket to the autopilot (TCP server or UDP), MAVLink framing and counters."""

    def __init__(self, transport: str = "tcp", host: str = "127.0.0.1", port: int = 4560):
        self.transport = transport
        self.endpoint = Endpoint(SYSTEM_ID, SIM_COMPONENT)
        self.peer = None
        self.sock = None
        if transport == "tcp":
            self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.server.bind((host, port))
            self.server.listen(1)
        elif transport == "udp":
            self.server = None
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.bind((host, port))
        else:
            raise ValueError(f"unknown sim transport {transport!r}; use tcp or udp")
        self.port = (self.server or self.sock).getsockname()[1]
        self.pending: list = []

    def accept(self, timeout_s: float) -> None:
        """Wait for the autopilot: a TCP connection, or the first UDP datagram (whose source becomes the peer)."""
        if self.transport == "tcp":
            self.server.settimeout(timeout_s)
            try:
                self.sock, self.peer = self.server.accept()
            except socket.timeout:
                raise LinkError(f"no autopilot connected to tcp 127.0.0.1:{self.port} within {timeout_s:g} s; "
                                "start it with `l1quad-autopilot --sim tcp:127.0.0.1:%d`" % self.port) from None
            self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        else:
            r, _, _ = select.select([self.sock], [], [], timeout_s)
            if not r:
                raise LinkError(f"no autopilot datagram on udp 127.0.0.1:{self.port} within {timeout_s:g} s")
            data, self.peer = self.sock.recvfrom(65536)
            self.pending.extend(self.endpoint.parse(data))

    def send(self, data: bytes) -> None:
        """Send framed bytes to the autopilot; a vanished peer is a LinkError."""
        try:
            if self.transport == "tcp":
                self.sock.sendall(data)
            else:
                self.sock.sendto(data, self.peer)
        except OSError as exc:
            raise LinkError(f"autopilot link lost while sending: {exc}") from None

    def receive(self, timeout_s: float) -> list:
        """Messages that arrive within timeout_s (0 = poll). A closed TCP connection is a LinkError."""
        if self.pending:
            out, self.pending = self.pending, []
            return out
        r, _, _ = select.select([self.sock], [], [], timeout_s)
        if not r:
            return []
        try:
            data = self.sock.recv(65536) if self.transport == "tcp" else self.sock.recvfrom(65536)[0]
        except OSError as exc:
            raise LinkError(f"autopilot link lost: {exc}") from None
        if self.transport == "tcp" and not data:
            raise LinkError("the autopilot closed the simulator link")
        return self.endpoint.parse(data)

    def close(self) -> None:
        for s in (self.sock, self.server):
            if s is not None:
                s.close()


class MessageBuilder:
    """Encodes the simulator's outgoing messages from a truth row (conversion to NED/FRD here, via frames)."""

    def __init__(self, sim: Simulation, endpoint: Endpoint):
        self.sim = sim
        self.ep = endpoint
        self.g = sim.vehicle.gravity_mps2
        self.home = sim.cfg.home
        self.zero_cov = [float("nan")] + [0.0] * 20  # NaN first element: covariance unknown (MAVLink spec)

    def sensor_frames(self, with_gps: bool) -> bytes:
        """ODOMETRY + HIL_STATE_QUATERNION (+ HIL_GPS) + HIL_SENSOR of the current instant."""
        sim = self.sim
        t = sim.truth()
        tu = sim.time_usec
        q_ned = frames.quat_zup_to_ned(t[dyn.T_QUAT:dyn.T_QUAT + 4])
        pos_ned = frames.zup_to_ned(t[dyn.T_POS:dyn.T_POS + 3])
        vel_ned = frames.zup_to_ned(t[dyn.T_VEL:dyn.T_VEL + 3])
        vel_frd = _ned_to_body(q_ned, vel_ned)
        acc_frd, gyro_frd, mag_frd = sensors.imu(t, self.g)
        out = [MAV.MAVLink_odometry_message(
            tu, MAV.MAV_FRAME_LOCAL_NED, MAV.MAV_FRAME_BODY_FRD, pos_ned[0], pos_ned[1], pos_ned[2], q_ned,
            vel_frd[0], vel_frd[1], vel_frd[2], gyro_frd[0], gyro_frd[1], gyro_frd[2], self.zero_cov,
            self.zero_cov, 0, MAV.MAV_ESTIMATOR_TYPE_NAIVE, 100).pack(self.ep.mav)]
        lat, lon, alt, _ = sensors.gps(t, self.home)
        acc_ned = frames.zup_to_ned(t[dyn.T_ACC:dyn.T_ACC + 3])
        out.append(MAV.MAVLink_hil_state_quaternion_message(
            tu, q_ned, gyro_frd[0], gyro_frd[1], gyro_frd[2], int(lat * 1e7), int(lon * 1e7), int(alt * 1000),
            _i16(vel_ned[0] * 100), _i16(vel_ned[1] * 100), _i16(vel_ned[2] * 100),
            _u16(math.sqrt(vel_ned[0] ** 2 + vel_ned[1] ** 2 + vel_ned[2] ** 2) * 100), 0,
            _i16(acc_ned[0] / 9.80665 * 1000), _i16(acc_ned[1] / 9.80665 * 1000),
            _i16((acc_ned[2] - self.g) / 9.80665 * 1000)).pack(self.ep.mav))
        if with_gps:
            speed, cog = sensors.ground_speed_course(vel_ned)
            out.append(MAV.MAVLink_hil_gps_message(
                tu, 3, int(lat * 1e7), int(lon * 1e7), int(alt * 1000), 30, 50, _u16(speed * 100),
                _i16(vel_ned[0] * 100), _i16(vel_ned[1] * 100), _i16(vel_ned[2] * 100), _u16(cog * 100), 12,
                0, 0).pack(self.ep.mav))
        p_hpa, p_alt, temp = sensors.baro(t, self.home[2])
        out.append(MAV.MAVLink_hil_sensor_message(
            tu, acc_frd[0], acc_frd[1], acc_frd[2], gyro_frd[0], gyro_frd[1], gyro_frd[2],
            mag_frd[0], mag_frd[1], mag_frd[2], p_hpa, 0.0, p_alt, temp, HIL_SENSOR_ALL, 0).pack(self.ep.mav))
        return b"".join(out)

    def heartbeat(self) -> bytes:
        return MAV.MAVLink_heartbeat_message(MAV.MAV_TYPE_GENERIC, MAV.MAV_AUTOPILOT_INVALID, 0, 0,
                                             MAV.MAV_STATE_ACTIVE, 3).pack(self.ep.mav)


def _ned_to_body(q, v):
    w, x, y, z = q
    vx, vy, vz = v
    return ((1 - 2 * (y * y + z * z)) * vx + 2 * (x * y + w * z) * vy + 2 * (x * z - w * y) * vz,
            2 * (x * y - w * z) * vx + (1 - 2 * (x * x + z * z)) * vy + 2 * (y * z + w * x) * vz,
            2 * (x * z + w * y) * vx + 2 * (y * z - w * x) * vy + (1 - 2 * (x * x + y * y)) * vz)


def _i16(v: float) -> int:
    return int(max(-32768, min(32767, round(v)))) if v == v else 0


def _u16(v: float) -> int:
    return int(max(0, min(65535, round(v)))) if v == v else 0


class ActuatorInput:
    """Validates HIL_ACTUATOR_CONTROLS and turns them into rotor-speed commands (rad/s)."""

    def __init__(self, omega_max_radps: float):
        self.omega_max = omega_max_radps
        self.bad_values = 0
        self.clipped = 0
        self.stale = 0
        self.last_time_usec = -1
        self.armed = False

    def apply(self, msg, sim: Simulation) -> bool:
        """Set sim's command from msg; False (and counted) when a control value is not finite."""
        c = msg.controls[:4]
        if not all(math.isfinite(x) for x in c):
            self.bad_values += 1
            return False
        self.armed = bool(msg.mode & MODE_ARMED)
        cmd = []
        for x in c:
            if x < 0.0 or x > 1.0:
                self.clipped += 1
                x = min(1.0, max(0.0, x))
            cmd.append(x * self.omega_max if self.armed else 0.0)
        sim.command(cmd)
        self.last_time_usec = msg.time_usec
        return True


def run(sim: Simulation, link: SimLink, pub, *, lockstep: bool = True, speed: float = 1.0,
        watchdog_s: float = 2.0, watchdog_action: str = "stop", progress=None, log=None) -> dict:
    """The step loop. Returns a summary dict; raises LinkError on an unrecoverable link failure."""
    log = log or (lambda s: print(s, file=sys.stderr, flush=True))
    builder = MessageBuilder(sim, link.endpoint)
    act = ActuatorInput(sim.vehicle.omega_max_radps)
    steps = sim.cfg.steps
    gps_every = max(1, int(round(1.0 / (sim.cfg.gps_rate_hz * sim.cfg.ts_s)))) if sim.cfg.gps_rate_hz > 0 else 0
    hb_every = max(1, int(round(1.0 / sim.cfg.ts_s)))
    buf = pub.buffer if pub is not None else np.zeros(len(telemetry.TRUTH_FIELDS))
    watchdog_events = 0
    wall0 = time.perf_counter()
    status = "done"
    while steps == 0 or sim.k < steps:
        k = sim.k
        if sim.diverged():
            status = "diverged"
            log(f"sim: vehicle state diverged at t = {sim.time_s:.2f} s; stopping")
            break
        out = builder.sensor_frames(gps_every and k % gps_every == 0)
        if k % hb_every == 0:
            out = builder.heartbeat() + out
        link.send(out)
        if pub is not None:
            sim.fill_truth(buf)
            pub.put(buf)
        tu = sim.time_usec
        if lockstep:
            deadline = time.perf_counter() + watchdog_s
            answered = False
            while not answered:
                remaining = deadline - time.perf_counter()
                if remaining <= 0:
                    watchdog_events += 1
                    log(f"sim: watchdog: no HIL_ACTUATOR_CONTROLS for t = {tu} us within {watchdog_s:g} s "
                        f"(action: {watchdog_action})")
                    if pub is not None:
                        pub.event("watchdog", time_usec=tu, waited_s=watchdog_s, action=watchdog_action)
                    if watchdog_action == "stop":
                        raise LinkError(f"lockstep watchdog: the autopilot did not answer the sensor message of "
                                        f"t = {tu / 1e6:.3f} s within {watchdog_s:g} s")
                    if watchdog_action == "fall":
                        sim.command((0.0, 0.0, 0.0, 0.0))
                    break
                for msg in link.receive(remaining):
                    if msg.get_msgId() == MAV.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:
                        if msg.time_usec == tu:
                            answered = act.apply(msg, sim) or answered
                        else:
                            act.stale += 1
        else:
            target = wall0 + (k + 1) * sim.cfg.ts_s / speed
            while True:
                now = time.perf_counter()
                wait = target - now
                for msg in link.receive(max(0.0, wait - 0.001) if wait > 0.002 else 0.0):
                    if msg.get_msgId() == MAV.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:
                        act.apply(msg, sim)
                if time.perf_counter() >= target:
                    break
        sim.advance()
        if progress is not None and sim.k % 500 == 0:
            progress(sim.k, steps)
    wall = time.perf_counter() - wall0
    summary = {"status": status, "steps": sim.k, "sim_time_s": sim.time_s, "wall_time_s": wall,
               "bad_packets": link.endpoint.bad_packets, "bad_actuator_values": act.bad_values,
               "clipped_actuator_values": act.clipped, "stale_actuator_messages": act.stale,
               "watchdog_events": watchdog_events}
    return summary
