"""Ground-station side of the autopilot: a MAVLink vehicle on UDP, as PX4 SITL is.

MAVLink 2, system 1, component 1 (autopilot), HEARTBEAT with MAV_TYPE_QUADROTOR / MAV_AUTOPILOT_PX4 and PX4 custom
modes. The pieces: `autopilot.gcs.link.GcsLink` (one UDP socket per ground station, faults, signing),
`autopilot.gcs.streams` (the streamed messages, a table of builders), `autopilot.gcs.commands` (the command dispatch
table), `ParamServer` (parameters), `MissionServer` (missions, fences, rally points), `Commander` (flight logic).
Streams are scheduled on the wall clock (they are for people and tools that run in wall time, also when the
vehicle runs in lockstep faster than real time); their rates change with MAV_CMD_SET_MESSAGE_INTERVAL and any of
them is sent once on MAV_CMD_REQUEST_MESSAGE.

The event loop is not here (`autopilot.link.ControlLoop.run` owns the one select, over the simulator's socket and
these): `sockets()` lists the GCS sockets, `serve(ready)` handles those that select found ready and does the
periodic work (mission re-requests, streams, STATUSTEXTs).

Malformed input is counted (`bad_packets`, published in SYS_STATUS drop counts), never raised; a handler that
raises is a bug, counted in `bad_commands` and logged.

Signing (`GcsServer(..., signing=l1quad.mavlink.signing.Signing)`, `l1quad-autopilot --signing-key FILE`): every frame
we send is signed (link id = the link's index) and every frame received must carry a valid signature with a fresh
timestamp; the rest is dropped in `Endpoint.parse`, before any handler (commands, PARAM_SET, MISSION_*, PING,
HEARTBEAT alike). The only exception is what the Signing allows unsigned: `l1quad-autopilot` allows RADIO_STATUS
(`mav.SIGNING_UNSIGNED_OK`, which radios inject unsigned; no handler acts on it). A sender becomes a peer (gets
the streams) only with a verified frame. Refusals count in the SYS_STATUS drop counts, and a STATUSTEXT tells
the sender why, at most once per `REFUSAL_TEXT_PERIOD_S` per link, so an operator whose GCS does not sign sees
why nothing happens.
"""
from __future__ import annotations

import dataclasses
import sys
import time

from l1quad.mavlink.mav import AUTOPILOT_COMPONENT, MAV, SYSTEM_ID
from l1quad.mavlink.mission import FENCE, MISSION, status_text
from autopilot.gcs import commands, streams
from autopilot.navigator import feasibility
from autopilot.battery import PARAMS as BATTERY_PARAMS
from autopilot.gcs.camera import CAMERA_COMPONENT, CameraComponent, capture_event
from autopilot.commander import Commander
from autopilot.failsafe import PARAMS as FAILSAFE_PARAMS, FailsafeConfig, Failsafes
from autopilot.groundphase import PARAMS as GROUND_PARAMS, with_params
from autopilot.gcs.link import REFUSAL_TEXTS, GcsLink, parse_udp
from autopilot.navigator.guidance import GuidanceConfig
from autopilot.gcs.mission import MissionServer
from autopilot.gcs.paramserver import ParamServer
# the table lives apart, so that tools build it without the server's imports (numba through the laws)
from autopilot.gcs.paramtable import parameter_table, register_vehicle_params  # noqa: F401  (API)
from autopilot.navigator.navigation import NAV_PARAMS

__all__ = ["GcsServer", "GcsLink", "parse_udp", "REFUSAL_TEXT_PERIOD_S"]

REFUSAL_TEXT_PERIOD_S = 5.0  # at most one "refused" STATUSTEXT per link in this period (never a flood back)
MISSION_TICK_S = 0.05


class GcsServer:
    """All GCS links, the protocol servers and the commander. Driven by the autopilot's event loop."""

    def __init__(self, remotes, core, commander: Commander | None = None, log=None,
                 failsafes: Failsafes | None = None, signing=None, faults=None, seed: int = 1, on_capture=None,
                 system_id: int = SYSTEM_ID, local_ports=()):
        """`core`: the `autopilot.flight.Autopilot` (vehicle 0) whose parameters, commander and failsafes the
        links serve; `faults`: an `l1quad.netem.LinkFaults` for every link (link i draws from stream gcs_link.i);
        `on_capture(event)`: called with `autopilot.gcs.camera.capture_event` of every picture (the Zenoh publisher);
        `system_id`: the vehicle's MAVLink system id (PX4's MAV_SYS_ID; `l1quad sitl --instance N` gives N + 1);
        `local_ports`: link i sends from 127.0.0.1:local_ports[i] (None or absent: a free port)."""
        self.system_id = system_id
        self.log = log or (lambda s: print(s, file=sys.stderr, flush=True))
        self.failsafes = failsafes if failsafes is not None else core.failsafes
        self.last_gcs_heartbeat = None  # monotonic time of the last HEARTBEAT heard from a ground station
        self.armed_at = None  # monotonic time of the arming of this flight
        self.signing = signing
        ports = list(local_ports) + [None] * len(remotes)
        self.links = [GcsLink(r, ("127.0.0.1", ports[i] or 0), signing=signing, link_id=i, faults=faults, seed=seed,
                              name=f"gcs_link.{i}", system_id=system_id)
                      for i, r in enumerate(remotes)]
        self.core = core
        self.commander = commander if commander is not None else core.commander
        self.params = ParamServer(core.params, system_id=system_id, on_change=self._param_changed)
        self._register_params()
        self.missions = MissionServer(system_id=system_id, on_change=self._plan_changed)
        self.camera = CameraComponent(self)
        self.on_capture = on_capture
        self.rates = dict(streams.DEFAULT_RATES_HZ)
        self.next_due = {name: 0.0 for name in self.rates}
        self.meas = None
        self.time_usec = 0
        self.last_tick = 0.0
        self.boot = time.monotonic()
        self.bad_commands = 0
        self.seen_version = self.params.version
        self._after_ack = []
        self._handlers = {"PARAM_REQUEST_LIST": self._on_param, "PARAM_REQUEST_READ": self._on_param,
                          "PARAM_SET": self._on_param, "HEARTBEAT": self._on_heartbeat, "PING": self._on_ping,
                          "COMMAND_LONG": self._on_command, "COMMAND_INT": self._on_command}
        self.on_statustext = []  # hooks (severity, text) of every STATUSTEXT the vehicle says (the flight log)
        self.logs = None  # an autopilot.gcs.logserver.LogServer once `serve_logs` is called

    def serve_logs(self, logs) -> None:
        """Serve the flight logs of `logs` (an `autopilot.gcs.logserver.LogServer`) with MAVLink's log protocol."""
        self.logs = logs
        for name in logs.MESSAGES:
            self._handlers[name] = lambda link, msg, addr: logs.handle(msg, (link, addr))

    # ---- parameters owned here
    def _register_params(self):
        cfg = self.failsafes.cfg if self.failsafes is not None else FailsafeConfig()
        battery = self.failsafes.battery.cfg if self.failsafes is not None else None
        register_vehicle_params(self.params, self.commander.nav, cfg, self.commander.ground.cfg, battery)
        self._sync_commander()

    def _sync_commander(self, changed: str | None = None):
        p = self.params.get
        c = self.commander
        c.timed = bool(p("MIS_TIMED"))
        nav = {fname: p(name) for name, fname in NAV_PARAMS.items()}
        c.nav = dataclasses.replace(c.nav, **nav)
        if changed in (None, "MPC_XY_CRUISE"):
            c.speed_mps = c.nav.speed_mps  # a new cruise speed replaces a DO_CHANGE_SPEED of before
        c.takeoff_alt_m = float(p("MIS_TAKEOFF_ALT"))
        c.guidance_enabled = bool(p("GUID_ENABLE"))
        c.guidance_cfg = GuidanceConfig(float(p("GUID_CS")), float(p("GUID_LS")), float(p("GUID_CR")),
                                        float(p("GUID_LR")), "vehicle" if p("GUID_AT_VEH") else "guide")

    def _param_changed(self, name, value):
        if name.startswith(("MIS_", "GUID_")) or name in NAV_PARAMS:
            self._sync_commander(name)
        if name in GROUND_PARAMS:
            g = self.commander.ground
            g.cfg = with_params(g.cfg, {name: value})
        if name in FAILSAFE_PARAMS and self.failsafes is not None:
            fname, is_int = FAILSAFE_PARAMS[name]
            self.failsafes.cfg = dataclasses.replace(self.failsafes.cfg, **{fname: int(value) if is_int
                                                                            else float(value)})
        if name in BATTERY_PARAMS and self.failsafes is not None:
            fname, is_int = BATTERY_PARAMS[name]
            bat = self.failsafes.battery
            bat.cfg = dataclasses.replace(bat.cfg, **{fname: int(value) if is_int else float(value)})

    def gcs_silence_s(self):
        """Wall seconds since a ground station's last HEARTBEAT, or None when none was heard in this flight (since
        arming, or up to a loss timeout before it): a link closed on the ground is no link lost in the air."""
        armed = self.commander.armed  # the flight's start, noted here: the failsafes ask every step
        if armed and self.armed_at is None:
            self.armed_at = time.monotonic()  # wall clock, as the ground stations' heartbeats
        elif not armed:
            self.armed_at = None
        t = self.last_gcs_heartbeat
        if t is None:
            return None
        armed_at = self.armed_at
        if armed_at is not None and self.failsafes is not None and t < armed_at - self.failsafes.cfg.dl_timeout_s:
            return None
        return time.monotonic() - t

    def _plan_changed(self, mission_type, items):
        c = self.commander
        c.set_plan(mission_type, items)
        what = {MISSION: "mission", FENCE: "fence"}.get(mission_type, "rally")
        c.say(MAV.MAV_SEVERITY_INFO, f"{what} of {len(items)} items stored")
        if mission_type in (MISSION, FENCE):  # stored and acknowledged as PX4 does, the infeasible said as it does
            for severity, text in feasibility.statustexts(feasibility.of_commander(c)):
                c.say(severity, text)

    # ---- event-loop hooks
    def sockets(self) -> list:
        """The GCS sockets, for the event loop's select."""
        return [link.sock for link in self.links]

    def serve(self, ready_sockets=()) -> None:
        """Handle what the GCS sockets among `ready_sockets` hold, then the periodic work (due streams,
        mission re-requests, STATUSTEXTs, faulted datagrams that became due). Call it at least every 50 ms."""
        for link in self.links:
            if link.sock in ready_sockets:
                for msg, addr in link.receive():
                    self.handle(link, msg, addr)
                if link.refusal is not None:
                    self._report_refusal(link)
        self.periodic()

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
            link.send(link.pack(m), addr)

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
        self._send_captures()  # the pictures of the steps since the last call (within GCS_PERIOD_S of the loop)
        for link in self.links:  # link faults: queued datagrams that became due (l1quad.netem)
            if link.netem is not None:
                for msg, addr in link.flush():
                    self.handle(link, msg, addr)
        now = time.monotonic()
        if self.logs is not None:  # LOG_ENTRY / LOG_DATA due (paced by the log server)
            for (link, addr), msg in self.logs.tick(now):
                link.send(link.pack(msg), addr)
        if now - self.last_tick >= MISSION_TICK_S:
            self.last_tick = now
            for (link, addr), msg in self.missions.tick(now):
                link.send(link.pack(msg), addr)
            self._flush_messages()
        for name, rate in self.rates.items():
            if rate > 0 and now >= self.next_due[name]:
                nxt = self.next_due[name] + 1.0 / rate  # keep the cadence (a late send does not slow the stream)
                self.next_due[name] = nxt if nxt > now else now + 1.0 / rate
                if name == "HEARTBEAT":  # the camera component beats with the autopilot, just before it: tools
                    # that keep the system's last HEARTBEAT (pymavlink's mavutil, MAVProxy) then see the autopilot's
                    self.broadcast(self.camera.heartbeat(), CAMERA_COMPONENT)
                msg = self.build(name)
                if msg is not None:
                    self.broadcast(msg)

    def observe(self, time_usec):
        """The vehicle state without a control step (while the start gate holds the loop)."""
        self.time_usec = time_usec
        self.meas = self.core.measurement

    def params_changed(self) -> bool:
        """Whether a parameter changed since the last step (the next `before_step` takes it)."""
        return self.params.version != self.seen_version

    def before_step(self, time_usec):
        """Called by the control loop before each control step: parameter changes act from this step."""
        self.time_usec = time_usec
        if self.params.version != self.seen_version:
            self.seen_version = self.params.version
            self.core.set_params(self.params.params)

    def after_step(self, time_usec):
        """Called by the control loop after each control step: the state for the streams, mission events."""
        self.meas = self.core.measurement
        c = self.commander
        if c.reached_events:
            for seq in c.reached_events:
                self.broadcast(MAV.MAVLink_mission_item_reached_message(seq))
            c.reached_events.clear()
            self.broadcast(self.build("MISSION_CURRENT"))

    def _send_captures(self):
        """CAMERA_IMAGE_CAPTURED (camera) and CAMERA_TRIGGER (autopilot) of each new picture, and `on_capture`."""
        c = self.commander
        pending = c.payload.camera.pending
        while pending:
            cap = pending.popleft()
            self.broadcast(self.camera.image_captured(cap), CAMERA_COMPONENT)
            self.broadcast(MAV.MAVLink_camera_trigger_message(cap.time_usec, cap.index))
            if self.on_capture is not None:
                self.on_capture(capture_event(cap, c.origin, c.home))

    def camera_summary(self) -> dict:
        """Pictures of the flight: their count and geotags (for the `done` event and the run's results)."""
        c = self.commander
        caps = c.payload.camera.captures
        return {"images": len(caps), "geotags": [capture_event(cap, c.origin, c.home) for cap in caps]}

    # ---- sending
    def broadcast(self, msg, component: int = AUTOPILOT_COMPONENT):
        """`msg` from `component` to every peer of every link."""
        for link in self.links:
            link.send(link.pack(msg, component))

    def _flush_messages(self):
        c = self.commander
        while c.messages:
            sev, text = c.messages.pop(0)
            self.log(f"autopilot: {text}")
            for hook in self.on_statustext:
                hook(sev, text)
            for m in status_text(sev, text):
                self.broadcast(m)

    def build(self, name):
        """The current value of a streamed message (`autopilot.gcs.streams`), or None when it has nothing to say yet."""
        return streams.build(self, name)

    def after_ack(self, msg) -> None:
        """Send `msg` right after the COMMAND_ACK of the command being handled (MAV_CMD_REQUEST_MESSAGE)."""
        self._after_ack.append(msg)

    # ---- receiving
    def handle(self, link, msg, addr):
        """One message from a GCS. Any but a HEARTBEAT may change what the steady fast path's checks assumed (a
        mission, a parameter, the gimbal, a mode): the vehicle leaves it first (`autopilot.fastpath.steady`,
        watched)."""
        t = msg.get_type()
        if t != "HEARTBEAT":
            self.core.fast.leave_all()
        try:
            handler = self._handlers.get(t)
            if handler is not None:
                handler(link, msg, addr)
            elif t.startswith("MISSION_"):
                replies = self.missions.handle(msg, time.monotonic(), (link, addr))
                self._flush_messages()  # what a completed upload made the vehicle say comes before its MISSION_ACK
                for reply in replies:
                    link.send(link.pack(reply), addr)
        except Exception as exc:  # noqa: BLE001 - a handler bug must not stop the vehicle: counted, logged
            self.bad_commands += 1
            self.log(f"autopilot: error handling {t} from {addr}: {type(exc).__name__}: {exc}")

    def _on_param(self, link, msg, addr):
        for reply in self.params.handle(msg, addr):
            link.send(link.pack(reply), addr)

    def _on_heartbeat(self, link, msg, addr):
        if msg.type == MAV.MAV_TYPE_GCS:
            self.last_gcs_heartbeat = time.monotonic()

    def _on_ping(self, link, msg, addr):
        if msg.target_system == 0 and msg.target_component == 0:  # a request: answered to its sender (latency)
            link.send(link.pack(MAV.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(),
                                                         msg.get_srcComponent())), addr)

    def _on_command(self, link, msg, addr):
        if msg.target_system not in (0, self.system_id):
            return
        if msg.target_component in (0, AUTOPILOT_COMPONENT):
            component = AUTOPILOT_COMPONENT
        elif msg.target_component == CAMERA_COMPONENT:
            component = CAMERA_COMPONENT
        else:
            return
        self._after_ack = []
        cmd = commands.parse(msg, msg.get_type() == "COMMAND_INT")
        if component == CAMERA_COMPONENT:
            result, reason = self.camera.command(cmd)
        else:
            result, reason = commands.dispatch(self, cmd)
        ack = MAV.MAVLink_command_ack_message(msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
        link.send(link.pack(ack, component), addr)
        for m in self._after_ack:  # a requested message follows its command's ACK
            link.send(link.pack(m, component), addr)
        if result not in (MAV.MAV_RESULT_ACCEPTED, MAV.MAV_RESULT_IN_PROGRESS) and reason:
            for m in status_text(MAV.MAV_SEVERITY_WARNING, f"command {msg.command}: {reason}"):
                link.send(link.pack(m, component), addr)
        self._send_captures()  # a picture taken by this command goes out now, not after the next step
        self._flush_messages()

    def ready_reason(self):
        """Why arming is refused now, or None."""
        if self.meas is None:
            return "no vehicle state from the simulator yet"
        if self.missions.busy:
            return "a mission upload is in progress"
        return None

    def command(self, msg, is_int, link=None, addr=None):
        """(MAV_RESULT, reason) of one COMMAND_LONG/COMMAND_INT (`autopilot.gcs.commands`)."""
        return commands.dispatch(self, commands.parse(msg, is_int))

    def close(self):
        for link in self.links:
            link.sock.close()
