"""The simulator's I/O: PX4's simulator MAVLink API towards the autopilot (docs/sitl-protocol.md), Zenoh ground truth,
and the simulator's side of the vehicle-time loop (`l1quad.vehicletime`) with its lockstep, paced and real-time
policies, the watchdog and reconnects. Malformed frames and bad controls are counted, never raised.
"""
from __future__ import annotations

import contextlib
import math
import os
import select
import socket
import stat
import sys
import time

import numpy as np

from l1quad import telemetry
from l1quad.mavlink.mav import MAV, MODE_ARMED, SIM_COMPONENT, SYSTEM_ID, Endpoint
from l1quad.netem import VehicleTimeLink
from l1quad.procs import signals_held
from l1quad.transport import Channel
from l1quad.vehicletime import VehicleTime, policy
from sitl.messages import MessageBuilder
from sitl.sim import Simulation


class LinkError(RuntimeError):
    """The autopilot link failed in a way the run cannot continue from."""


class SimLink(Channel):
    """Socket to the autopilot (TCP server or UDP), MAVLink framing and counters.

    Only the messages in `WANTED` are decoded; the rest are CRC-checked and counted in
    `endpoint.ignored_packets` (see `l1quad.mavlink.mav`)."""

    WANTED = (MAV.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS, MAV.MAVLINK_MSG_ID_TIMESYNC)

    def __init__(self, transport: str = "tcp", host: str = "127.0.0.1", port: int = 4560, path: str | None = None):
        """Listening on `host`:`port` (tcp, udp), or at the socket `path` (unix: a stream as TCP, `l1quad.transport`;
        a file left there by a simulator that was killed is replaced)."""
        self.transport = transport
        self.endpoint = Endpoint(SYSTEM_ID, SIM_COMPONENT, wanted=self.WANTED)
        self.path = None
        if transport == "tcp":
            self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.server.bind((host, port))
            self.server.listen(1)
        elif transport == "udp":
            self.server = None
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.bind((host, port))
        elif transport == "unix" and path:
            self.server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            if os.path.exists(path) and stat.S_ISSOCK(os.stat(path).st_mode):
                os.unlink(path)
            self.server.bind(path)
            self.server.listen(1)
            self.path = path
        else:
            raise ValueError(f"unknown sim transport {transport!r}; use tcp, udp or unix (with a socket path)")
        self.port = 0 if self.path else (self.server or self.sock).getsockname()[1]
        self.pending: list = []
        self.tlog = None  # an l1quad.mavlink.tlog.TlogWriter: every frame in both directions, when set
        self._received: list = []  # (time, bytes) received and not logged yet
        # spin: an l1quad.sched.SpinWait, set when lockstep has a CPU of its own (sitl.__main__)

    @property
    def address(self) -> str:
        """The autopilot's `--sim` spec for this link (tcp:HOST:PORT, udp:HOST:PORT, unix:PATH)."""
        if self.path:
            return f"unix:{self.path}"
        return f"{self.transport}:127.0.0.1:{self.port}"

    def accept(self, timeout_s: float) -> None:
        """Wait for the autopilot: a stream connection (TCP, Unix), or the first UDP datagram (whose source becomes
        the peer)."""
        if self.stream:
            self.server.settimeout(timeout_s)
            try:
                self.sock, self.peer = self.server.accept()
            except socket.timeout:
                raise LinkError(f"no autopilot connected to {self.address} within {timeout_s:g} s; "
                                f"start it with `l1quad-autopilot --sim {self.address}`") from None
            self.no_delay()
        else:
            r, _, _ = select.select([self.sock], [], [], timeout_s)
            if not r:
                raise LinkError(f"no autopilot datagram on udp 127.0.0.1:{self.port} within {timeout_s:g} s")
            data, self.peer = self.sock.recvfrom(65536)
            self.pending.extend(self.endpoint.parse(data))

    @property
    def connected(self) -> bool:
        return self.sock is not None

    def disconnect(self) -> None:
        """Forget a stream's autopilot that went away (its half-received frame too); the server keeps listening."""
        if self.stream and self.sock is not None:
            self.sock.close()
            self.sock = None
            self.forget_poller()
            self.pending = []
            self.endpoint = Endpoint(SYSTEM_ID, SIM_COMPONENT, wanted=self.WANTED)

    def try_accept(self) -> bool:
        """A new autopilot connection if one is waiting (a stream's, non-blocking); True once connected."""
        if self.sock is not None:
            return True
        r, _, _ = select.select([self.server], [], [], 0.0)
        if r:
            self.sock, self.peer = self.server.accept()
            self.sock.setblocking(True)
            self.no_delay()
        return self.sock is not None

    def send(self, data: bytes) -> None:
        """Send framed bytes to the autopilot; a vanished peer is a LinkError."""
        try:
            self.send_bytes(data)
        except OSError as exc:
            raise LinkError(f"autopilot link lost while sending: {exc}") from None
        if self.tlog is not None:
            self._log(data)

    def _log(self, sent) -> None:
        """The .tlog records of what was received since the last send (stamped when it came), then of `sent`.

        Logging happens after sending, while the autopilot works on the message, not on the lockstep's
        round trip; the records keep the order of the link. A Ctrl-C waits for the end (`signals_held`): cut
        between a record written and the list cleared, the close's last `_log` wrote those records again (a
        .tlog with a frame twice, its sequence number repeated)."""
        tlog = self.tlog
        with signals_held():
            if self._received:
                for t_s, data in self._received:
                    tlog.write(data, t_s)
                self._received.clear()
            if sent is not None:
                tlog.write(sent)

    def receive(self, timeout_s: float) -> list:
        """Messages that arrive within timeout_s (0 = poll). A closed TCP connection is a LinkError."""
        if self.pending:
            out, self.pending = self.pending, []
            return out
        if not self.readable(timeout_s):
            return []
        try:
            data = self.recv_bytes()
        except OSError as exc:
            raise LinkError(f"autopilot link lost: {exc}") from None
        if self.stream and not data:
            raise LinkError("the autopilot closed the simulator link")
        if self.tlog is not None:
            self._received.append((self.tlog.clock(), data))  # logged at the next send (_log)
        return self.endpoint.parse(data)

    def new_run(self, tlog) -> None:
        """A new run over this connection (`l1quad-sim --serve`): the framing and its counters as a fresh
        process's (sequence numbers from 0), the last run's tlog completed and `tlog` (or none) recording this
        one."""
        if self.tlog is not None:
            self._log(None)
            self.tlog.close()
        self.tlog = tlog
        self._received.clear()
        self.pending = []
        self.endpoint = Endpoint(SYSTEM_ID, SIM_COMPONENT, wanted=self.WANTED)

    def close(self) -> None:
        if self.tlog is not None:
            self._log(None)
            self.tlog.close()
        for s in (self.sock, self.server):
            if s is not None:
                s.close()
        if self.path:
            with contextlib.suppress(OSError):
                os.unlink(self.path)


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
        c = msg.controls
        c0, c1, c2, c3 = c[0], c[1], c[2], c[3]
        isfinite = math.isfinite
        if not (isfinite(c0) and isfinite(c1) and isfinite(c2) and isfinite(c3)):
            self.bad_values += 1
            return False
        self.armed = armed = bool(msg.mode & MODE_ARMED)
        if armed:
            w = self.omega_max
            cmd = []
            for x in (c0, c1, c2, c3):
                if x < 0.0 or x > 1.0:
                    self.clipped += 1
                    x = 1.0 if x > 1.0 else 0.0
                cmd.append(x * w)
        else:
            for x in (c0, c1, c2, c3):
                if x < 0.0 or x > 1.0:
                    self.clipped += 1
            cmd = (0.0, 0.0, 0.0, 0.0)
        sim.command(cmd)
        self.last_time_usec = msg.time_usec
        return True


class Watchdog:
    """What the step loop does when the autopilot stops answering or disconnects (module docstring)."""

    def __init__(self, sim, pub, log, timeout_s: float, action: str):
        self.sim, self.pub, self.log = sim, pub, log
        self.timeout_s = timeout_s
        self.action = action
        self.events = 0
        self.disconnects = 0
        self.tripped = False  # real time: fired, and not re-armed by a new actuator message yet

    def fire(self, what: str, **info) -> None:
        """Report, then stop (LinkError), hold the last command or cut the rotors, as configured."""
        self.events += 1
        self.log(f"sim: watchdog: {what} (action: {self.action})")
        if self.pub is not None:
            self.pub.event(telemetry.Watchdog(time_usec=self.sim.time_usec, action=self.action, what=what, **info))
        if self.action == "stop":
            raise LinkError(f"watchdog: {what}")
        if self.action == "fall":
            self.sim.command((0.0, 0.0, 0.0, 0.0))  # the rotors spin down with their lag; the vehicle falls

    def lost(self, link, exc: LinkError, reconnect: bool) -> None:
        """The autopilot link broke: without `reconnect` that ends the run; with it, report and keep listening."""
        if not reconnect or not link.stream:
            raise exc
        self.disconnects += 1
        link.disconnect()
        self.fire(f"the autopilot disconnected at t = {self.sim.time_s:.2f} s ({exc}); waiting for it to "
                  f"reconnect on tcp 127.0.0.1:{link.port}")


SPIN_BEFORE_S = 0.001  # real time: the last stretch before a deadline is spun


def receive_until(link: SimLink, target: float):
    """The messages that arrive until the wall clock (`time.perf_counter`) reaches `target`, yielded as they come:
    the link is polled, blocking, in whole milliseconds (poll's resolution, rounded down so it never overshoots)
    until about SPIN_BEFORE_S before the deadline, and polled without blocking for the rest. A vCPU that slept
    wakes ~0.1-1 ms late on a virtual machine, so the deadline itself is met spinning; sleeping up to it would
    make that latency the simulator's period error (90 s at 1x: p99 0.83 ms sleeping, 0.09 ms spinning)."""
    perf = time.perf_counter
    while True:
        ms = int((target - perf() - SPIN_BEFORE_S) * 1000.0)
        if ms < 1:
            break
        yield from link.receive((ms - 0.5) / 1000.0)  # poll rounds its timeout up to whole milliseconds
    while perf() < target:
        yield from link.receive(0.0)


ACT_ID = MAV.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS
SYNC_ID = MAV.MAVLINK_MSG_ID_TIMESYNC


class _Run:
    """The simulator's side of the vehicle-time loop (`l1quad.vehicletime`) over a SimLink: the bundle's bytes and
    the actuator messages in the loop's slots, the policy's waits on the wall clock, the watchdog and reconnects."""

    def __init__(self, sim: Simulation, link: SimLink, pub, pol, dog: Watchdog, faults, reconnect: bool, log):
        self.sim, self.link, self.pub, self.pol, self.dog, self.log = sim, link, pub, pol, dog, log
        self.reconnect = reconnect
        self.builder = MessageBuilder(sim, link.endpoint, faults)
        self.act = ActuatorInput(sim.vehicle.omega_max_radps)
        impaired = faults is not None and faults.sim_link.active
        self.vt = VehicleTime(VehicleTimeLink(faults.sim_link, [sim.cfg.seed], sim.cfg.ts_s) if impaired else None, 1)
        self.row = self.vt.all_rows
        self.bundles: dict = {}   # up slot -> bytes of a bundle in flight
        self.answers: dict = {}   # down slot -> HIL_ACTUATOR_CONTROLS in flight
        self.awaited: set = set()  # time_usec of the bundles delivered this step and not answered yet
        cfg = sim.cfg
        self.gps_every = max(1, int(round(1.0 / (cfg.gps_rate_hz * cfg.ts_s)))) if cfg.gps_rate_hz > 0 else 0
        self.hb_every = max(1, int(round(1.0 / cfg.ts_s)))
        self.buf = pub.buffer if pub is not None else np.zeros(len(telemetry.TRUTH_FIELDS))
        self.waiting = True  # lockstep: wait for answers (false after the watchdog fired, until the autopilot answers)
        self.wall0 = self.last_answer = time.perf_counter()

    def period(self, k: int) -> None:
        """One period: bundle, deliver, (the truth sample), act, the policy's exchange, integrate."""
        sim = self.sim
        tu = sim.time_usec
        connected = self._connected()
        slot = self.vt.bundle(k, tu, self.row, sent=connected)
        b = self.builder
        out = (b.heartbeat() if self._heartbeat_at(k) else b"") + b.sensor_frames(self._gps_at(k), self.vt.carried(0))
        connected = connected and self._deliver(k, tu, slot, out)
        if self.pub is not None:
            sim.fill_truth(self.buf)
            self.pub.put(self.buf)
        if self.vt.link is not None:  # held-back answers due now (after the truth sample: it shows the last period)
            self._act(k)
        if connected and self.pol.awaits:
            self._await(tu)
        elif not self.pol.awaits:
            self._realtime(k, connected)
        # lockstep without an autopilot (reconnect): the vehicle flies on its last command, or falls
        if self.pol.paced:
            pause = self.pol.sleep_s(k, time.perf_counter() - self.wall0)
            if pause > 0:
                time.sleep(pause)  # sleeping, not spinning: the two cores are shared with the autopilot
        if self._heartbeat_at(k + 1) or self._gps_at(k + 1) or self.vt.carried(0):
            sim.advance()
        else:
            self.builder.advance()  # the next bundle, none of these in it, encoded in the same call

    def _heartbeat_at(self, k: int) -> bool:
        """Period k's bundle starts with a HEARTBEAT (1 Hz)."""
        return k % self.hb_every == 0

    def _gps_at(self, k: int) -> bool:
        """Period k's bundle carries HIL_GPS (at `gps_rate_hz`; never when it is 0)."""
        return bool(self.gps_every) and k % self.gps_every == 0

    def _connected(self) -> bool:
        link = self.link
        if link.sock is not None:
            return True
        if not link.try_accept():
            return False
        self.log(f"sim: an autopilot reconnected at t = {self.sim.time_s:.2f} s; lockstep resumes")
        if self.pub is not None:
            self.pub.event(telemetry.AutopilotConnected(time_usec=self.sim.time_usec))
        return True

    def _deliver(self, k: int, tu: int, slot, out: bytes) -> bool:
        """The bundles delivered at k go out in one write (this instant's on a direct link); False: the autopilot
        went away."""
        if slot is None:
            self.awaited = {tu}
        else:
            if slot[0] >= 0:
                self.bundles[int(slot[0])] = (tu, out)
            due = [self.bundles.pop(int(sr[0])) for _, sr, _ in self.vt.rounds(k, self.row)]
            self.awaited = {t for t, _ in due}
            out = b"".join(b for _, b in due)
        try:
            if out:
                self.link.send(out)
        except LinkError as exc:
            self.dog.lost(self.link, exc, self.reconnect)
            return False
        return True

    def _act(self, k: int) -> None:
        """The answers that act at k, in order (the rotors hold the newest)."""
        counts, slots = self.vt.act(k, self.row)
        for s in slots[0, :counts[0]].tolist():
            self.act.apply(self.answers.pop(s), self.sim)

    def _downlink(self, msg) -> None:
        """An answer offered down now: it acts now (a direct link, or no delay), later or never."""
        if self.vt.link is None:
            self.act.apply(msg, self.sim)
            return
        slot = int(self.vt.answer(self.sim.k, self.row)[0])
        if slot >= 0:
            self.answers[slot] = msg
            self._act(self.sim.k)

    def on_answer(self, msg) -> None:
        """Lockstep: HIL_ACTUATOR_CONTROLS answering an awaited bundle acts (through the link), another is stale."""
        t = msg.time_usec
        if self.vt.link is None:  # direct: this instant's answer acts (a refused one is not an answer)
            if t != self.sim.time_usec:
                self.act.stale += 1
            elif self.act.apply(msg, self.sim):
                self.awaited.clear()
        elif t in self.awaited:
            self.awaited.discard(t)
            self._downlink(msg)
        else:
            self.act.stale += 1

    def on_latest(self, msg) -> None:
        """Real time: HIL_ACTUATOR_CONTROLS is the latest command (through the link)."""
        self.last_answer = time.perf_counter()
        self.dog.tripped = False
        self._downlink(msg)

    def on_timesync(self, msg) -> None:
        """A TIMESYNC request from the autopilot: it arrives with the command it rides with (now, later or never)."""
        if msg.tc1 == 0:
            self.vt.request(0, msg.ts1)

    def _dispatch(self, msgs, on_actuator) -> None:
        for msg in msgs:
            mid = msg.get_msgId()
            if mid == ACT_ID:
                on_actuator(msg)
            elif mid == SYNC_ID:
                self.on_timesync(msg)

    def _await(self, tu: int) -> None:
        """Lockstep: wait for the answers to the bundles delivered (the watchdog bounds the wait)."""
        dog, perf, awaited, receive = self.dog, time.perf_counter, self.awaited, self.link.receive
        deadline = perf() + (dog.timeout_s if self.waiting else 0.0)
        try:
            while awaited:
                remaining = deadline - perf()
                if remaining <= 0:
                    if self.waiting:
                        dog.fire(f"no HIL_ACTUATOR_CONTROLS for t = {tu} us within {dog.timeout_s:g} s: the "
                                 f"autopilot did not answer the sensor message of t = {tu / 1e6:.3f} s",
                                 waited_s=dog.timeout_s)
                        self.waiting = False  # go on without waiting until it answers again
                    return
                self._dispatch(receive(remaining), self.on_answer)
            self.waiting = True
        except LinkError as exc:
            dog.lost(self.link, exc, self.reconnect)

    def _realtime(self, k: int, connected: bool) -> None:
        """Real time: the messages until the period's end on the wall clock; the latest controls act."""
        target = self.wall0 + self.pol.end_s(k)
        dog = self.dog
        if connected:
            try:
                self._dispatch(receive_until(self.link, target), self.on_latest)
            except LinkError as exc:
                dog.lost(self.link, exc, self.reconnect)
                connected = False
        if not connected:  # nobody to listen to (reconnect): keep the period
            wait = target - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
        if not dog.tripped and time.perf_counter() - self.last_answer > dog.timeout_s:
            dog.tripped = True
            dog.fire(f"no HIL_ACTUATOR_CONTROLS for {dog.timeout_s:g} s of wall time", waited_s=dog.timeout_s)

    def summary(self, status: str) -> dict:
        sim, act, dog = self.sim, self.act, self.dog
        out = {"status": status, "steps": sim.k, "sim_time_s": sim.time_s,
               "wall_time_s": time.perf_counter() - self.wall0, "bad_packets": self.link.endpoint.bad_packets,
               "bad_actuator_values": act.bad_values, "clipped_actuator_values": act.clipped,
               "stale_actuator_messages": act.stale, "watchdog_events": dog.events,
               "autopilot_disconnects": dog.disconnects}
        if self.vt.link is not None:
            out["sim_link"] = self.vt.link.counters(0)
        return out


def run(sim: Simulation, link: SimLink, pub, *, lockstep: bool = True, speed: float = 1.0,
        watchdog_s: float = 2.0, watchdog_action: str = "stop", progress=None, log=None,
        paced: bool = False, reconnect: bool = False, faults=None) -> dict:
    """The step loop. Returns a summary dict; raises LinkError on an unrecoverable link failure.

    lockstep and not paced: as fast as possible. lockstep and paced: lockstep, and no faster than `speed` times
    the wall clock (PX4 SITL's lockstep with a speed factor): a stalled autopilot pauses the vehicle clock instead
    of letting the vehicle fly on stale commands. Not lockstep: real time, the latest controls applied.

    Watchdog: in lockstep, no answer within `watchdog_s` fires it (and, unless the action is stop, the clock goes
    on without waiting until the autopilot answers again); in real time, no actuator message for `watchdog_s`.
    `reconnect` (TCP): a disconnected autopilot fires the watchdog instead of ending the run, the vehicle flies on
    (falls, with action fall) and a restarted autopilot that connects takes over, in lockstep again.
    `faults` (an `l1quad.faults.FaultsConfig`): sensor faults and the link's impairment (`sitl.faults`)."""
    log = log or (lambda s: print(s, file=sys.stderr, flush=True))
    dog = Watchdog(sim, pub, log, watchdog_s, watchdog_action)
    r = _Run(sim, link, pub, policy(lockstep, paced, sim.cfg.ts_s, speed), dog, faults, reconnect, log)
    steps = sim.cfg.steps
    status = "done"
    while steps == 0 or sim.k < steps:
        if sim.diverged():
            status = "diverged"
            log(f"sim: vehicle state diverged at t = {sim.time_s:.2f} s; stopping")
            break
        r.period(sim.k)
        if progress is not None and sim.k % 500 == 0:
            progress(sim.k, steps)
    return r.summary(status)
