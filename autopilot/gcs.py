"""Ground-station links of the autopilot: a MAVLink vehicle on UDP, as PX4 SITL is.

Each link is a UDP socket bound on 127.0.0.1 that streams to a configured remote (QGroundControl's 14550, an API
client's 14540) and answers whoever sends to it. MAVLink 2, system 1, component 1 (autopilot), HEARTBEAT with
MAV_TYPE_QUADROTOR / MAV_AUTOPILOT_PX4 and PX4 custom modes. Streams are scheduled on the wall clock (they are for
people and tools that run in wall time, also when the vehicle runs in lockstep faster than real time); their rates
change with MAV_CMD_SET_MESSAGE_INTERVAL and any of them is sent once on MAV_CMD_REQUEST_MESSAGE.

Protocol work is delegated: parameters to `ParamServer`, missions/fences/rally to `MissionServer`, flight logic to
`Commander`. Malformed input is counted (`bad_packets`, published in SYS_STATUS drop counts), never raised.

Signing (`GcsServer(..., signing=l1quad.signing.Signing)`, `l1quad-autopilot --signing-key FILE`): every frame we
send is signed (link id = the link's index) and every frame received must carry a valid signature with a fresh
timestamp; the rest is dropped in `Endpoint.parse`, before any handler (commands, PARAM_SET, MISSION_*, PING,
HEARTBEAT alike). The only exception is what the Signing allows unsigned: `l1quad-autopilot` allows RADIO_STATUS
(`mav.SIGNING_UNSIGNED_OK`, which radios inject unsigned; no handler acts on it). A sender becomes a peer (gets
the streams) only with a verified frame. Refusals count in the SYS_STATUS drop counts, and a STATUSTEXT tells
the sender why, at most once per `REFUSAL_TEXT_PERIOD_S` per link, so an operator whose GCS does not sign sees
why nothing happens.
"""
from __future__ import annotations

import dataclasses
import math
import select
import socket
import sys
import time

from l1quad import frames, geo, netem
from l1quad.mav import AUTOPILOT_COMPONENT, MAV, SYSTEM_ID, Endpoint, clamp_i16
from l1quad.mission import FENCE, MISSION, status_text
from .commander import Commander, px4_custom_mode
from .failsafe import PARAMS as FAILSAFE_PARAMS, FailsafeConfig, Failsafes
from .guidance import GuidanceConfig
from .mission import MissionServer
from .paramserver import ENCODING_CAPABILITY, INT32, REAL32, ParamServer

DEFAULT_RATES_HZ = {
    "HEARTBEAT": 1.0, "SYS_STATUS": 1.0, "ATTITUDE": 10.0, "LOCAL_POSITION_NED": 10.0, "GLOBAL_POSITION_INT": 5.0,
    "HOME_POSITION": 0.5, "EXTENDED_SYS_STATE": 1.0, "MISSION_CURRENT": 1.0, "VFR_HUD": 4.0,
}
CAPABILITIES = (MAV.MAV_PROTOCOL_CAPABILITY_MISSION_INT | MAV.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | MAV.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE | MAV.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
                | MAV.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | ENCODING_CAPABILITY | MAV.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
MSG_IDS = {name: getattr(MAV, f"MAVLINK_MSG_ID_{name}") for name in
           list(DEFAULT_RATES_HZ) + ["AUTOPILOT_VERSION"]}
NAMES_BY_ID = {v: k for k, v in MSG_IDS.items()}
FORCE_DISARM = 21196
SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40)  # Linux's value; Python exposes it only on some builds
_ANC_SIZE = socket.CMSG_SPACE(4)
REFUSAL_TEXT_PERIOD_S = 5.0  # at most one "refused" STATUSTEXT per link in this period (never a flood back)
REFUSAL_TEXTS = {"unsigned_refused": "unsigned message refused: signing is enabled",
                 "bad_signature": "badly signed message refused: wrong signing key?",
                 "replayed": "replayed message refused: old signing timestamp"}


def parse_udp(spec: str, default_port: int):
    """'udp:127.0.0.1:14550' or '127.0.0.1:14550' or '14550' -> (host, port)."""
    parts = [p for p in spec.split(":") if p and p != "udp"]
    if len(parts) == 1 and parts[0].isdigit():
        return "127.0.0.1", int(parts[0])
    host = parts[0] if parts else "127.0.0.1"
    try:
        port = int(parts[1]) if len(parts) > 1 else default_port
    except ValueError:
        raise ValueError(f"bad ground-station address {spec!r}; expected udp:HOST:PORT, e.g. udp:127.0.0.1:14550") \
            from None
    if not 0 < port < 65536:
        raise ValueError(f"bad ground-station address {spec!r}: port {port} is not in 1..65535")
    return host, port


class GcsLink:
    """One UDP socket: streams to `remote`, answers every peer heard from.

    `faults` (an `l1quad.netem.LinkFaults`, with `seed` and `name` its random stream): datagrams both ways go
    through `l1quad.netem.DatagramLink` on the wall clock; `flush()` (the server's periodic tick) sends the queued
    outgoing ones and returns the incoming ones that became due. `signing` (an `l1quad.signing.Signing`): frames
    are signed and verified with link id `link_id` (verification happens at delivery, after the impairment)."""

    def __init__(self, remote, bind=("127.0.0.1", 0), signing=None, link_id: int = 0, faults=None, seed: int = 1,
                 name: str = "gcs_link"):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(bind)
        self.sock.setblocking(False)
        try:  # the kernel's count of datagrams dropped for a full receive buffer, with each datagram (Linux)
            self.sock.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
            # room for a burst between two polls (5 ms); the kernel caps it at net.core.rmem_max
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        except OSError:
            pass
        self.datagrams = 0       # datagrams received
        self.messages = 0        # messages decoded from them (after the signing check)
        self.kernel_dropped = 0  # datagrams the kernel dropped before we read them (SO_RXQ_OVFL)
        self.remote = remote
        self.peers = {remote}
        self.endpoint = Endpoint(SYSTEM_ID, AUTOPILOT_COMPONENT)
        self.signing = signing
        if signing is not None:
            self.endpoint.attach_signing(signing, link_id)
        self.refusal = None  # (counter name, sender address) of the last refused frame, for GcsServer to report
        self.last_refusal_text = -math.inf
        self.netem = netem.DatagramLink(faults, seed, name, self._sendto) if faults is not None and faults.active \
            else None

    def counters(self) -> dict:
        """What this link received and what became of it (counts only): for the `done` event and the soak."""
        e = self.endpoint
        return {"remote": f"{self.remote[0]}:{self.remote[1]}", "datagrams": self.datagrams,
                "kernel_dropped": self.kernel_dropped, "messages": self.messages, "bad_packets": e.bad_packets,
                "unknown_packets": e.unknown_packets, **self.refused()}

    def refused(self) -> dict:
        """Frames refused by the signing check, by reason (counts only)."""
        e = self.endpoint
        return {"unsigned_refused": e.unsigned_refused, "bad_signature": e.bad_signature, "replayed": e.replayed}

    @property
    def dropped(self) -> int:
        """Frames received and dropped: malformed, of unknown ids, refused by the signing check, and the datagrams
        the kernel dropped (published as SYS_STATUS errors_comm)."""
        e = self.endpoint
        return e.bad_packets + e.unknown_packets + e.unsigned_refused + e.bad_signature + e.replayed + \
            self.kernel_dropped

    def send(self, data: bytes, to=None) -> None:
        for addr in ([to] if to is not None else self.peers):
            if self.netem is not None:
                self.netem.send(data, addr)  # now, later (flush) or never
                continue
            self._sendto(data, addr)

    def _sendto(self, data: bytes, addr) -> None:
        try:
            self.sock.sendto(data, addr)
        except OSError:
            pass  # nobody listening there (ICMP port unreachable): a GCS may come later

    def receive(self):
        """[(message, sender address)] of what is waiting."""
        out = []
        sock = self.sock
        for _ in range(256):
            try:
                data, anc, _, addr = sock.recvmsg(65536, _ANC_SIZE)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break  # e.g. ICMP errors surfaced on Linux UDP sockets
            self.datagrams += 1
            for level, kind, value in anc:  # the socket's running count of datagrams the kernel dropped
                if level == socket.SOL_SOCKET and kind == SO_RXQ_OVFL and len(value) >= 4:
                    self.kernel_dropped = int.from_bytes(value[:4], "little")
            if self.netem is not None:
                self.netem.arrive(data, addr)  # delivered when due (flush)
                continue
            out.extend(self._deliver(data, addr))
        return out + self.flush() if self.netem is not None else out

    def _deliver(self, data: bytes, addr) -> list:
        """[(message, sender)] of one received datagram; its sender becomes a peer (with signing: once verified)."""
        if self.signing is None:
            self.peers.add(addr)
            msgs = self.endpoint.parse_datagram(data)
            self.messages += len(msgs)
            return [(m, addr) for m in msgs]
        before = self.refused()
        msgs = self.endpoint.parse_datagram(data)
        self.messages += len(msgs)
        if any(m.get_msgId() not in self.signing.allow_unsigned for m in msgs):  # verified: a real GCS
            self.peers.add(addr)
        after = self.refused()
        for name in after:
            if after[name] > before[name]:
                self.refusal = (name, addr)
        return [(m, addr) for m in msgs]

    def flush(self):
        """With faults: send the queued datagrams that are due; [(message, sender)] of those received and due."""
        if self.netem is None:
            return []
        self.netem.flush()
        out = []
        for data, addr in self.netem.due_in():
            out.extend(self._deliver(data, addr))
        return out


class GcsServer:
    """All GCS links, the protocol servers and the commander. Driven by `autopilot.link.ControlLoop`."""

    def __init__(self, remotes, core, commander: Commander | None = None, log=None, home=geo.DEFAULT_HOME,
                 failsafes: Failsafes | None = None, signing=None, faults=None, seed: int = 1):
        """`faults`: an `l1quad.netem.LinkFaults` for every link (link i draws from stream gcs_link.i)."""
        self.log = log or (lambda s: print(s, file=sys.stderr, flush=True))
        self.failsafes = failsafes
        self.last_gcs_heartbeat = None  # monotonic time of the last HEARTBEAT heard from a ground station
        self.signing = signing
        self.links = [GcsLink(r, signing=signing, link_id=i, faults=faults, seed=seed, name=f"gcs_link.{i}")
                      for i, r in enumerate(remotes)]
        self.core = core
        self.commander = commander or Commander(home=home)
        self.params = ParamServer(core.params, on_change=self._param_changed)
        self._register_params()
        self.missions = MissionServer(on_change=self._plan_changed)
        self.rates = dict(DEFAULT_RATES_HZ)
        self.next_due = {name: 0.0 for name in self.rates}
        self.meas = None
        self.time_usec = 0
        self.home_known = False
        self.last_tick = 0.0
        self.boot = time.monotonic()
        self.bad_commands = 0
        self.seen_version = self.params.version
        self._after_ack = []

    # ---- parameters owned here
    def _register_params(self):
        g = GuidanceConfig()
        reg = self.params.register
        reg("MIS_TIMED", 0, 0, 1, "", "mission as a timed reference from its first item (paper scenarios)", INT32)
        reg("MIS_SPEED", 2.0, 0.1, 20.0, "m/s", "default mission speed")
        reg("MIS_TAKEOFF_ALT", 2.5, 0.5, 100.0, "m", "takeoff altitude when none is given")
        reg("GUID_ENABLE", 1, 0, 1, "", "potential-field guidance around exclusion fences", INT32)
        reg("GUID_CS", g.c_s_mps, 0.01, 50.0, "m/s", "attractive gradient C_s")
        reg("GUID_LS", g.l_s_m2, 1e-4, 100.0, "m^2", "attractive smoothing L_s")
        reg("GUID_CR", g.c_r_m2ps, 0.0, 1000.0, "m^2/s", "repulsive magnitude C_r")
        reg("GUID_LR", g.l_r_m2, 1e-3, 100.0, "m^2", "repulsive width L_r")
        reg("GUID_AT_VEH", int(g.gradient_at == "vehicle"), 0, 1, "", "potential gradients at the vehicle's position "
            "(1, the paper's words) or at the guide point (0)", INT32)
        cfg = self.failsafes.cfg if self.failsafes is not None else FailsafeConfig()
        for name, (fname, is_int) in FAILSAFE_PARAMS.items():
            md = {f.name: f.metadata for f in dataclasses.fields(FailsafeConfig)}[fname]
            reg(name, getattr(cfg, fname), md["lo"], md["hi"], md["unit"], md["doc"], INT32 if is_int else REAL32)
        self._sync_commander()

    def _sync_commander(self):
        p = self.params.get
        c = self.commander
        c.timed = bool(p("MIS_TIMED"))
        c.speed_mps = float(p("MIS_SPEED"))
        c.takeoff_alt_m = float(p("MIS_TAKEOFF_ALT"))
        c.guidance_enabled = bool(p("GUID_ENABLE"))
        c.guidance_cfg = GuidanceConfig(float(p("GUID_CS")), float(p("GUID_LS")), float(p("GUID_CR")),
                                        float(p("GUID_LR")), "vehicle" if p("GUID_AT_VEH") else "guide")

    def _param_changed(self, name, value):
        if name.startswith(("MIS_", "GUID_")):
            self._sync_commander()
        if name in FAILSAFE_PARAMS and self.failsafes is not None:
            fname, is_int = FAILSAFE_PARAMS[name]
            self.failsafes.cfg = dataclasses.replace(self.failsafes.cfg, **{fname: int(value) if is_int
                                                                            else float(value)})

    def gcs_silence_s(self):
        """Wall seconds since a ground station's last HEARTBEAT, or None if none was ever heard."""
        t = self.last_gcs_heartbeat
        return None if t is None else time.monotonic() - t

    def _plan_changed(self, mission_type, items):
        self.commander.set_plan(mission_type, items)
        what = {MISSION: "mission", FENCE: "fence"}.get(mission_type, "rally")
        self.commander.say(MAV.MAV_SEVERITY_INFO, f"{what} of {len(items)} items stored")

    # ---- loop hooks
    def sockets(self):
        return [link.sock for link in self.links]

    def poll(self, sim_sock, timeout_s=0.02):
        """Wait for the simulator or a GCS (at most timeout_s), serve the GCS links; returns the ready sockets."""
        socks = [sim_sock] + self.sockets() if sim_sock is not None else self.sockets()
        ready, _, _ = select.select(socks, [], [], timeout_s)
        for link in self.links:
            if link.sock in ready:
                for msg, addr in link.receive():
                    self.handle(link, msg, addr)
                if link.refusal is not None:
                    self._report_refusal(link)
        self.periodic()
        return ready

    def _report_refusal(self, link):
        """Tell the sender of a refused frame why (STATUSTEXT, rate-limited per link) and log it."""
        name, addr = link.refusal
        link.refusal = None
        now = time.monotonic()
        if now - link.last_refusal_text < REFUSAL_TEXT_PERIOD_S:
            return
        link.last_refusal_text = now
        text = REFUSAL_TEXTS[name]
        self.log(f"autopilot: {text} (from udp {addr[0]}:{addr[1]})")
        for m in status_text(MAV.MAV_SEVERITY_WARNING, text):
            link.send(link.endpoint.pack(m), addr)

    def link_counters(self) -> list:
        """Each link's `GcsLink.counters()`."""
        return [link.counters() for link in self.links]

    def refused(self) -> dict:
        """Frames refused by the signing check on all links, by reason (counts only; zeros without signing)."""
        total = {name: 0 for name in REFUSAL_TEXTS}
        for link in self.links:
            for name, n in link.refused().items():
                total[name] += n
        return total

    def periodic(self):
        for link in self.links:  # link faults: queued datagrams that became due (l1quad.netem)
            if link.netem is not None:
                for msg, addr in link.flush():
                    self.handle(link, msg, addr)
        now = time.monotonic()
        if now - self.last_tick >= 0.05:
            self.last_tick = now
            for sender, msg in self.missions.tick(now):
                link, addr = sender
                link.send(link.endpoint.pack(msg), addr)
            self._flush_messages()
        for name, rate in self.rates.items():
            if rate > 0 and now >= self.next_due[name]:
                nxt = self.next_due[name] + 1.0 / rate  # keep the cadence (a late send does not slow the stream)
                self.next_due[name] = nxt if nxt > now else now + 1.0 / rate
                msg = self.build(name)
                if msg is not None:
                    self.broadcast(msg)

    def observe(self, time_usec, meas):
        """The vehicle state without a control step (while the start gate holds the loop)."""
        self.time_usec = time_usec
        self.meas = meas
        pos, vel, _, _ = meas
        self.commander.update(time_usec * 1e-6, pos, vel)

    def before_step(self, time_usec, meas):
        """Called by the control loop before each control step: state to the commander, params to the core."""
        self.time_usec = time_usec
        self.meas = meas
        pos, vel, _, _ = meas
        c = self.commander
        was_armed = c.armed
        c.update(time_usec * 1e-6, pos, vel)
        if self.params.version != self.seen_version:
            self.seen_version = self.params.version
            self.core.set_params(self.params.params)
        if c.armed and not self.core.armed:
            self.core.reset()
        self.core.armed = c.armed
        if was_armed and not c.armed:
            self.core.armed = False
        if c.reached_events:
            for seq in c.reached_events:
                self.broadcast(MAV.MAVLink_mission_item_reached_message(seq))
            c.reached_events.clear()
            self.broadcast(self.build("MISSION_CURRENT"))

    # ---- sending
    def broadcast(self, msg):
        for link in self.links:
            link.send(link.endpoint.pack(msg))

    def _flush_messages(self):
        c = self.commander
        while c.messages:
            sev, text = c.messages.pop(0)
            self.log(f"autopilot: {text}")
            for m in status_text(sev, text):
                self.broadcast(m)

    def build(self, name):
        """The current value of a streamed message, or None when it has nothing to say yet."""
        c = self.commander
        t_ms = int(self.time_usec / 1000) & 0xFFFFFFFF
        if name == "HEARTBEAT":
            base = MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MAV.MAV_MODE_FLAG_AUTO_ENABLED | \
                (MAV.MAV_MODE_FLAG_SAFETY_ARMED if c.armed else 0)
            state = MAV.MAV_STATE_ACTIVE if c.armed else MAV.MAV_STATE_STANDBY
            return MAV.MAVLink_heartbeat_message(MAV.MAV_TYPE_QUADROTOR, MAV.MAV_AUTOPILOT_PX4, base,
                                                 px4_custom_mode(c.mode), state, 3)
        if name == "AUTOPILOT_VERSION":
            return MAV.MAVLink_autopilot_version_message(CAPABILITIES, (1 << 24) | (1 << 16), 0, 0, 0,
                                                         [0] * 8, [0] * 8, [0] * 8, 0, 0, 1, [0] * 18)
        if name == "MISSION_CURRENT":
            seq, total, finished = c.mission_state()
            state = (MAV.MISSION_STATE_COMPLETE if finished else MAV.MISSION_STATE_ACTIVE) if c.mode == "mission" \
                else (MAV.MISSION_STATE_NOT_STARTED if total else MAV.MISSION_STATE_NO_MISSION)
            return MAV.MAVLink_mission_current_message(seq, total if total else 65535, state, 0)
        if name == "SYS_STATUS":
            sensors = (MAV.MAV_SYS_STATUS_SENSOR_3D_GYRO | MAV.MAV_SYS_STATUS_SENSOR_3D_ACCEL |
                       MAV.MAV_SYS_STATUS_SENSOR_3D_MAG | MAV.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE |
                       MAV.MAV_SYS_STATUS_SENSOR_GPS)
            healthy = sensors if self.meas is not None else 0
            # pre-arm checks as PX4 reports them (MAVSDK's health.is_armable, QGC's "Ready To Fly")
            sensors |= MAV.MAV_SYS_STATUS_PREARM_CHECK
            if c.armed or self.ready_reason() is None:  # "always healthy when armed" (the spec)
                healthy |= MAV.MAV_SYS_STATUS_PREARM_CHECK
            drops = sum(link.dropped for link in self.links)
            return MAV.MAVLink_sys_status_message(sensors, sensors, healthy, 0, 16000, -1, -1, 0,
                                                  min(drops, 65535), 0, 0, 0, 0)
        if name == "HOME_POSITION":
            lat, lon, alt = c.home
            return MAV.MAVLink_home_position_message(int(lat * 1e7), int(lon * 1e7), int(alt * 1000), 0.0, 0.0,
                                                     0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0)
        if name == "EXTENDED_SYS_STATE":
            if c.landed:
                ls = MAV.MAV_LANDED_STATE_ON_GROUND
            elif c.mode == "takeoff":
                ls = MAV.MAV_LANDED_STATE_TAKEOFF
            elif c.mode in ("land", "rtl") and c.trajectory is not None and c.trajectory.landed is False and \
                    self.meas is not None and self.meas[0][2] < 1.0:
                ls = MAV.MAV_LANDED_STATE_LANDING
            else:
                ls = MAV.MAV_LANDED_STATE_IN_AIR
            return MAV.MAVLink_extended_sys_state_message(MAV.MAV_VTOL_STATE_UNDEFINED, ls)
        if self.meas is None:
            return None
        pos, vel, eta, eta_dot = self.meas
        n, e, d = frames.zup_to_ned(pos)
        vn, ve, vd = frames.zup_to_ned(vel)
        if name == "ATTITUDE":
            phi, th, psi = frames.euler_zup_to_ned(*eta)
            rates = frames.zup_to_ned(frames.body_rates_from_euler_rates(eta, eta_dot))
            return MAV.MAVLink_attitude_message(t_ms, phi, th, psi, rates[0], rates[1], rates[2])
        if name == "LOCAL_POSITION_NED":
            return MAV.MAVLink_local_position_ned_message(t_ms, n, e, d, vn, ve, vd)
        if name == "GLOBAL_POSITION_INT":
            lat, lon, alt = geo.ned_to_geodetic(n, e, d, c.home)
            hdg = int(math.degrees(-eta[2]) % 360 * 100)
            return MAV.MAVLink_global_position_int_message(t_ms, int(lat * 1e7), int(lon * 1e7), int(alt * 1000),
                                                           int(-d * 1000), clamp_i16(vn * 100), clamp_i16(ve * 100),
                                                           clamp_i16(vd * 100), hdg)
        if name == "VFR_HUD":
            speed = math.hypot(vn, ve)
            return MAV.MAVLink_vfr_hud_message(speed, speed, int(math.degrees(-eta[2]) % 360),
                                               int(min(100, self.core.D[0, 36] / (4 * 5e-5 * 800 ** 2) * 100)),
                                               -d + c.home[2], -vd)
        return None

    # ---- receiving
    def handle(self, link, msg, addr):
        """One message from a GCS."""
        t = msg.get_type()
        try:
            if t in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
                for reply in self.params.handle(msg, addr):
                    link.send(link.endpoint.pack(reply), addr)
                return
            if t.startswith("MISSION_"):
                for reply in self.missions.handle(msg, time.monotonic(), (link, addr)):
                    link.send(link.endpoint.pack(reply), addr)
                return
            if t == "HEARTBEAT":
                if msg.type == MAV.MAV_TYPE_GCS:
                    self.last_gcs_heartbeat = time.monotonic()
                return
            if t == "PING":  # a ping request (target 0/0) is answered to its sender (MAVSDK, QGC measure latency)
                if msg.target_system == 0 and msg.target_component == 0:
                    link.send(link.endpoint.pack(MAV.MAVLink_ping_message(
                        msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent())), addr)
                return
            if t in ("COMMAND_LONG", "COMMAND_INT"):
                if msg.target_system not in (0, SYSTEM_ID) or msg.target_component not in (0, AUTOPILOT_COMPONENT):
                    return
                self._after_ack = []
                result, reason = self.command(msg, t == "COMMAND_INT", link, addr)
                ack = MAV.MAVLink_command_ack_message(msg.command, result, 0, 0, msg.get_srcSystem(),
                                                      msg.get_srcComponent())
                link.send(link.endpoint.pack(ack), addr)
                for m in self._after_ack:  # a requested message follows its command's ACK
                    link.send(link.endpoint.pack(m), addr)
                if result not in (MAV.MAV_RESULT_ACCEPTED, MAV.MAV_RESULT_IN_PROGRESS) and reason:
                    for m in status_text(MAV.MAV_SEVERITY_WARNING, f"command {msg.command}: {reason}"):
                        link.send(link.endpoint.pack(m), addr)
                self._flush_messages()
        except Exception as exc:  # noqa: BLE001 - a handler bug must not stop the vehicle: counted, logged
            self.bad_commands += 1
            self.log(f"autopilot: error handling {t} from {addr}: {type(exc).__name__}: {exc}")

    def ready_reason(self):
        """Why arming is refused now, or None."""
        if self.meas is None:
            return "no vehicle state from the simulator yet"
        if self.missions.busy:
            return "a mission upload is in progress"
        return None

    def command(self, msg, is_int, link, addr):
        """(MAV_RESULT, reason) of one COMMAND_LONG/COMMAND_INT."""
        cmd = msg.command
        p = [msg.param1, msg.param2, msg.param3, msg.param4]
        p += [msg.x, msg.y, msg.z] if is_int else [msg.param5, msg.param6, msg.param7]
        c = self.commander
        C = MAV
        i0 = _as_int(p[0])  # integer params (message ids, mode flags, sequence numbers); None if not finite
        if cmd in INT_PARAM1_COMMANDS and i0 is None:
            return C.MAV_RESULT_DENIED, f"param1 must be a finite number, got {p[0]}"
        if cmd == C.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] == 1:
                return c.arm(self.ready_reason())
            if p[0] == 0:
                return c.disarm(force=_as_int(p[1]) == FORCE_DISARM)
            return C.MAV_RESULT_DENIED, "param1 must be 0 (disarm) or 1 (arm)"
        if cmd == C.MAV_CMD_NAV_TAKEOFF:
            if not math.isfinite(p[6]):
                return c.takeoff(None)
            if not is_int or msg.frame in (C.MAV_FRAME_GLOBAL, C.MAV_FRAME_GLOBAL_INT):
                alt = p[6] - c.home[2]  # COMMAND_LONG: param7 is AMSL (as PX4)
            elif msg.frame in (C.MAV_FRAME_GLOBAL_RELATIVE_ALT, C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
                alt = p[6]
            elif msg.frame == C.MAV_FRAME_LOCAL_NED:
                alt = -p[6]
            else:
                return C.MAV_RESULT_DENIED, f"takeoff: frame {msg.frame} not supported (use a global or LOCAL_NED)"
            return c.takeoff(alt)
        if cmd == C.MAV_CMD_NAV_LAND:
            return c.land()
        if cmd == C.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return c.rtl()
        if cmd == C.MAV_CMD_MISSION_START:
            return c.start_mission()
        if cmd == C.MAV_CMD_DO_SET_MODE:
            if not i0 & C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return C.MAV_RESULT_UNSUPPORTED, "only PX4 custom modes are supported"
            return c.set_mode(p[1], p[2])
        if cmd == C.MAV_CMD_DO_CHANGE_SPEED:
            if not (math.isfinite(p[1]) and 0 < p[1] <= 20):
                return C.MAV_RESULT_DENIED, "speed must be in (0, 20] m/s"
            c.speed_mps = float(p[1])
            return C.MAV_RESULT_ACCEPTED, ""
        if cmd == C.MAV_CMD_DO_SET_MISSION_CURRENT:
            ok = self.missions.set_current(i0)
            return (C.MAV_RESULT_ACCEPTED, "") if ok else (C.MAV_RESULT_DENIED, "no such mission item")
        if cmd in (C.MAV_CMD_REQUEST_MESSAGE, C.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            mid = i0 if cmd == C.MAV_CMD_REQUEST_MESSAGE else MSG_IDS["AUTOPILOT_VERSION"]
            name = NAMES_BY_ID.get(mid)
            msg_out = self.build(name) if name else None
            if msg_out is None:
                return C.MAV_RESULT_UNSUPPORTED if name is None else C.MAV_RESULT_TEMPORARILY_REJECTED, \
                    f"message {mid} is not available"
            self._after_ack.append(msg_out)
            return C.MAV_RESULT_ACCEPTED, ""
        if cmd == C.MAV_CMD_SET_MESSAGE_INTERVAL:
            name = NAMES_BY_ID.get(i0)
            if name is None or name not in self.rates:
                return C.MAV_RESULT_UNSUPPORTED, f"message {i0} cannot be streamed"
            us = p[1]
            if not math.isfinite(us):
                return C.MAV_RESULT_DENIED, "interval must be finite"
            self.rates[name] = DEFAULT_RATES_HZ[name] if us == 0 else 0.0 if us < 0 else min(1e6 / us, 200.0)
            self.next_due[name] = 0.0
            return C.MAV_RESULT_ACCEPTED, ""
        return C.MAV_RESULT_UNSUPPORTED, f"command {cmd} is not supported"

    def close(self):
        for link in self.links:
            link.sock.close()


INT_PARAM1_COMMANDS = frozenset({MAV.MAV_CMD_DO_SET_MODE, MAV.MAV_CMD_DO_SET_MISSION_CURRENT,
                                 MAV.MAV_CMD_REQUEST_MESSAGE, MAV.MAV_CMD_SET_MESSAGE_INTERVAL})


def _as_int(v):
    """A float command parameter as an int, or None when it is NaN, infinite or beyond int32."""
    return int(v) if math.isfinite(v) and abs(v) < 2**31 else None

