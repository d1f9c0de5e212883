"""The ground side of our MAVLink link: a small, blocking GCS client over UDP (loopback by default).

`MavClient()` listens on udp 127.0.0.1:14550 like QGroundControl and talks to the first vehicle that heartbeats
there, or to system `target_system` where several do (PX4 SITL's instances, `l1quad sitl --instance N`, all send
to 14550): `wait_heartbeat` learns its address from the datagram source, `vehicles()` lists the system ids heard;
`MavClient(local=None, remote=(host, port))` sends to a vehicle that listens, like MAVSDK's udpout (heartbeats go out
while waiting, so the vehicle learns us).
It speaks MAVLink 2 through `l1quad.mavlink.mav.Endpoint(GCS_SYSTEM_ID, 190)` and, once a vehicle is known, sends a GCS
HEARTBEAT every second from inside every wait, so a vehicle's GCS-loss failsafe never fires because we block.

Mission upload/download/clear are `ground.station.mavmission.MissionTransfers` (inherited). `param_set` raises
`ParamRefused` with the vehicle's STATUSTEXT when it answers with the old value.
INT32 parameters travel bytewise in `param_value` (PX4 convention, as `autopilot.gcs.paramserver`).

Bad input never raises: undecodable datagrams are counted (`bad_packets`), messages from other systems are ignored;
an exception in our own handling of a decoded frame is counted apart (`internal_errors`: a bug, never bad input).

`MavClient(..., signing_key=KEY)` (32 bytes, `l1quad.mavlink.signing.load_key`) signs everything it sends and accepts
only the vehicle's validly signed, fresh frames (RADIO_STATUS excepted, as the vehicle does); without a key it accepts
signed and unsigned frames alike (the spec). A vehicle that cannot be heard because of signing says so in the
NoVehicle error.
"""
from __future__ import annotations

import collections
import math
import select
import socket
import time
from typing import Callable, Iterable

from l1quad.mavlink.mav import (AUTOPILOT_COMPONENT, GCS_SYSTEM_ID, MAV, SIGNING_UNSIGNED_OK, Endpoint, decode_int32,
                        encode_int32, to_float32)
from l1quad.mavlink.mission import StatusTextAssembler, command_name
from l1quad.mavlink.signing import Signing
from ground.station.maverrors import (MavError, MavTimeout, MissionError,
    NoVehicle, ParamError, ParamRefused, ParamUnknown)
from ground.station.mavmission import ACK_TIMEOUT_S, ITEM_TIMEOUT_S, MAX_RETRIES, MissionTransfers

__all__ = ["MavClient", "MavError", "MavTimeout", "MissionError", "NoVehicle", "ParamError", "ParamRefused",
           "ParamUnknown", "ACK_TIMEOUT_S", "ITEM_TIMEOUT_S", "decode_int32", "encode_int32"]

GCS_COMPONENT = MAV.MAV_COMP_ID_MISSIONPLANNER  # 190, as QGroundControl
API_PORT = 14540  # the second ground-station port of `l1quad sitl` (PX4 SITL's API/offboard port)
PARAM_RETRY_S = 1.0
REASON_WAIT_S = 1.0  # after a refusing COMMAND_ACK, the longest wait for the whole STATUSTEXT of its reason
# Listening this long (from the socket's opening) hears every vehicle on the port: each streams its attitude and
# position at 10 Hz or more (ours: ATTITUDE, LOCAL_POSITION_NED; PX4's GCS link: 50 Hz), so 5 periods at least.
DISCOVERY_S = 0.5
REAL32, INT32 = MAV.MAV_PARAM_TYPE_REAL32, MAV.MAV_PARAM_TYPE_INT32

_f32 = to_float32


def _pname(raw) -> str:
    if isinstance(raw, (bytes, bytearray)):
        raw = bytes(raw).decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0]


def _fmt(addr) -> str:
    return f"udp {addr[0]}:{addr[1]}"


class MavClient(MissionTransfers):
    """A blocking MAVLink GCS over UDP (see the module docstring). Use as a context manager or call `close()`."""

    def __init__(self, local: tuple | None = ("127.0.0.1", 14550), remote: tuple | None = None, *,
                 system_id: int = GCS_SYSTEM_ID, component_id: int = GCS_COMPONENT,
                 target_component: int = AUTOPILOT_COMPONENT, heartbeat_period_s: float = 1.0,
                 signing_key: bytes | None = None, link_id: int = 0, keepalive: bool = True,
                 target_system: int | None = None):
        """`keepalive`: send a GCS HEARTBEAT every `heartbeat_period_s` (a ground station whose loss the vehicle's
        data-link failsafe watches); False for a one-shot command, which is no link to lose: it then sends PING
        requests (not HEARTBEATs) while it waits for a listening vehicle to learn its address. `target_system`: the
        vehicle to talk to (default: the first one heard)."""
        if local is None and remote is None:
            raise ValueError("give local=(host, port) to listen or remote=(host, port) to send to")
        self.ep = Endpoint(system_id, component_id)
        if signing_key is not None:
            self.ep.attach_signing(Signing(signing_key, allow_unsigned=SIGNING_UNSIGNED_OK), link_id)
        self.system_id, self.component_id = system_id, component_id
        self.target_system: int | None = target_system
        self.wanted_system = target_system
        self.systems: dict[int, tuple] = {}  # system id -> address of every vehicle heard (its autopilot's messages)
        self.target_component = target_component
        self.last_heartbeat = None
        self.heartbeat_period_s = heartbeat_period_s
        self.keepalive = keepalive
        self.remote = tuple(remote) if remote is not None else None
        self.vehicle_address: tuple | None = self.remote
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        except OSError:
            pass
        if local is None:
            local = ("127.0.0.1", 0)  # loopback only, as every socket of the project by default
        self.local = tuple(local)
        try:
            self.sock.bind(self.local)
        except OSError as exc:
            self.sock.close()
            hint = (f"; another ground station (QGroundControl, `l1quad-ground watch`) is listening there: use "
                    f"--listen {API_PORT} (the vehicle streams there too) or stop it") if self.local[1] else ""
            raise MavError(f"cannot listen on {_fmt(self.local)}: {exc.strerror or exc}{hint}") from None
        self.sock.setblocking(False)
        self.opened = time.monotonic()
        self._inbox: collections.deque = collections.deque(maxlen=20000)
        self.statustexts: collections.deque = collections.deque(maxlen=200)  # (monotonic time, severity, text)
        self._assembler = StatusTextAssembler()
        self._last_hb = -math.inf
        self.param_types: dict[str, int] = {}
        self.last_texts: list[str] = []
        self.ignored = 0  # datagrams from other addresses/systems

    # -- plumbing ---------------------------------------------------------------------------------------------
    @property
    def local_address(self) -> tuple:
        """The (host, port) our socket is bound to."""
        return self.sock.getsockname()

    @property
    def bad_packets(self) -> int:
        """Undecodable frames received so far."""
        return self.ep.bad_packets

    @property
    def internal_errors(self) -> int:
        """Exceptions in our own handling of frames that decoded (bugs, never bad input; the last one is
        `ep.last_internal_error`)."""
        return self.ep.internal_errors

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def send(self, msg) -> None:
        """Send one message to the vehicle (NoVehicle if none is known yet)."""
        if self.vehicle_address is None:
            raise NoVehicle(f"no vehicle known yet on {_fmt(self.local_address)}: call wait_heartbeat() first")
        try:
            self.sock.sendto(self.ep.pack(msg), self.vehicle_address)
        except OSError as exc:
            raise MavError(f"cannot send to {_fmt(self.vehicle_address)}: {exc.strerror or exc}") from None

    def _heartbeat(self, now: float, announce: bool = False) -> None:
        """A GCS HEARTBEAT when one is due (keepalive); `announce`: without keepalive, a PING request instead, so a
        listening vehicle learns our address without counting us as a ground station."""
        if self.vehicle_address is not None and now - self._last_hb >= self.heartbeat_period_s:
            if not self.keepalive and not announce:
                return
            self._last_hb = now
            if self.keepalive:
                msg = MAV.MAVLink_heartbeat_message(MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0,
                                                    MAV.MAV_STATE_ACTIVE, 3)
            else:
                msg = MAV.MAVLink_ping_message(int(time.time() * 1e6), 0, 0, 0)
            try:
                self.send(msg)
            except MavError:
                pass

    def _accept(self, msg, addr) -> bool:
        src = msg.get_srcSystem()
        if src == self.system_id and msg.get_srcComponent() == self.component_id:
            return False
        if msg.get_srcComponent() == self.target_component and \
                not (msg.get_type() == "HEARTBEAT" and msg.type == MAV.MAV_TYPE_GCS):
            self.systems.setdefault(src, addr)  # a vehicle on this port, whichever we talk to
        if msg.get_type() == "HEARTBEAT" and msg.type != MAV.MAV_TYPE_GCS \
                and msg.get_srcComponent() == self.target_component \
                and (self.target_system is None or src == self.target_system):
            if self.remote is None or addr == self.vehicle_address or self.vehicle_address is None:
                self.vehicle_address = addr  # learn (or follow a restarted vehicle to its new port)
            self.target_system = src
            self.last_heartbeat = msg  # the vehicle's state, whoever consumes the message
            return True
        return self.target_system is not None and src == self.target_system and \
            (self.vehicle_address is None or addr == self.vehicle_address)

    def _pump(self, timeout: float) -> None:
        """Receive for up to `timeout` s (returns as soon as something was queued)."""
        end = time.monotonic() + max(timeout, 0.0)
        while True:
            now = time.monotonic()
            self._heartbeat(now)
            wait = min(end - now, max(self.heartbeat_period_s, 0.05))
            try:
                ready, _, _ = select.select([self.sock], [], [], max(wait, 0.0))
            except (OSError, ValueError):
                return
            got = False
            while ready:
                try:
                    data, addr = self.sock.recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:  # e.g. ICMP port unreachable surfaced on the socket
                    break
                for msg in self.ep.parse_datagram(data):  # a frame cut at a datagram's end is counted bad
                    try:
                        if not self._accept(msg, addr):
                            self.ignored += 1
                            continue
                        if msg.get_type() == "STATUSTEXT":
                            text = self._assembler.add(msg, addr)
                            if text is not None:
                                self.statustexts.append((time.monotonic(), msg.severity, text))
                        self._inbox.append(msg)
                        got = True
                    except Exception as exc:  # noqa: BLE001 - the frame decoded, so this is a bug of ours: it
                        # must not take the client down, nor pass for bad input (tests assert zero)
                        self.ep.internal_errors += 1
                        self.ep.last_internal_error = f"{msg.get_type()}: {type(exc).__name__}: {exc}"
            if got or time.monotonic() >= end:
                return

    def recv_match(self, type: str | Iterable[str] | None = None, timeout: float = 1.0,
                   condition: Callable | None = None):
        """The next message from the vehicle of `type` (a name or names) satisfying `condition`, or None.

        Like pymavlink's recv_match, messages that do not match are consumed and dropped (STATUSTEXTs are kept in
        `statustexts` regardless).
        """
        types = None if type is None else {type} if isinstance(type, str) else set(type)
        end = time.monotonic() + timeout
        while True:
            while self._inbox:
                msg = self._inbox.popleft()
                if types is not None and msg.get_type() not in types:
                    continue
                try:
                    if condition is not None and not condition(msg):
                        continue
                except Exception:  # noqa: BLE001 - a caller's condition that fails on a field means no match
                    continue
                return msg
            left = end - time.monotonic()
            if left <= 0:
                return None
            self._pump(left)

    def wait_heartbeat(self, timeout: float = 5.0):
        """Wait for the vehicle's HEARTBEAT; learns its address and system id. Raises NoVehicle."""
        end = time.monotonic() + timeout
        while True:
            if self.remote is not None:
                self._heartbeat(time.monotonic(), announce=True)  # a listening vehicle learns our address
            msg = self.recv_match("HEARTBEAT", timeout=min(max(end - time.monotonic(), 0), 0.5),
                                  condition=lambda m: m.get_srcComponent() == self.target_component
                                  and m.type != MAV.MAV_TYPE_GCS)
            if msg is not None:
                return msg
            if time.monotonic() >= end:
                where = (f"no vehicle answered from {_fmt(self.remote)}" if self.remote is not None
                         else f"no vehicle heard on {_fmt(self.local_address)}")
                others = sorted(set(self.systems) - {self.wanted_system})
                if self.wanted_system is not None:
                    where = where.replace("no vehicle", f"no vehicle of system id {self.wanted_system}")
                    if others:
                        raise NoVehicle(f"{where} within {timeout:g} s; heard system id"
                                        f"{'s' if len(others) > 1 else ''} {', '.join(map(str, others))}")
                raise NoVehicle(f"{where} within {timeout:g} s: {self._why_unheard()}")

    def vehicles(self, settle_s: float = DISCOVERY_S) -> list[int]:
        """The system ids of the vehicles heard on our port, sorted, after listening at least `settle_s` since the
        socket opened (`DISCOVERY_S`: long enough to hear every vehicle that streams). What the chosen vehicle sent
        meanwhile stays queued for the next `recv_match`."""
        end = self.opened + settle_s
        while (left := end - time.monotonic()) > 0:
            self._pump(left)
        return sorted(self.systems)

    def _why_unheard(self) -> str:
        """The likely reason no heartbeat got through, signing first (what was refused says it)."""
        ep = self.ep
        if ep.bad_signature:
            return f"{ep.bad_signature} messages were signed with another key (check --signing-key)"
        if ep.unsigned_refused:
            return (f"{ep.unsigned_refused} unsigned messages refused: is the vehicle started with "
                    "--signing-key?")
        if ep.replayed:
            return f"{ep.replayed} messages refused as replayed (old signing timestamps)"
        return "is `l1quad sitl` running?"

    def _need_vehicle(self) -> None:
        if self.target_system is None:
            self.wait_heartbeat()

    def texts_since(self, t0: float, wait_s: float = 0.0) -> list[str]:
        """The vehicle's STATUSTEXTs since `t0`, each text once (a retried request repeats its answer); with `wait_s`,
        waiting up to that long for one when none came (a text in chunks counts once its last chunk came)."""
        end = time.monotonic() + wait_s
        while not any(t >= t0 for t, _sev, _text in self.statustexts) and time.monotonic() < end:
            self._pump(end - time.monotonic())
        return list(dict.fromkeys(text for (t, _sev, text) in self.statustexts if t >= t0))

    def warnings_since(self, t0: float, severity: int = MAV.MAV_SEVERITY_WARNING) -> list[str]:
        """The vehicle's STATUSTEXTs since `t0` (monotonic) at `severity` or graver, each once: e.g. what it says of
        a mission it stored but finds infeasible."""
        return list(dict.fromkeys(text for (t, sev, text) in self.statustexts if t >= t0 and sev <= severity))

    def _texts_about(self, t0: float, name: str) -> list[str]:
        """STATUSTEXTs since `t0` that mention `name` (all of them if none does)."""
        texts = self.texts_since(t0)
        return [t for t in texts if name.upper() in t.upper()] or texts

    def _for_me(self, m) -> bool:
        return getattr(m, "target_system", 0) in (0, self.system_id)

    def _exchange(self, msg, types, cond, every_s: float, end: float, retries: int = MAX_RETRIES):
        """Send `msg`, wait for a reply; resend every `every_s` up to `retries` times (not past `end`)."""
        for _ in range(retries + 1):
            self.send(msg)
            left = end - time.monotonic()
            if left <= 0:
                return None
            got = self.recv_match(types, min(every_s, left), cond)
            if got is not None:
                return got
        return None

    # -- parameters -------------------------------------------------------------------------------------------
    def _decode(self, m):
        name = _pname(m.param_id)
        self.param_types[name] = m.param_type
        return name, (decode_int32(m.param_value) if m.param_type == INT32 else float(m.param_value))

    def params_list(self, timeout: float = 15.0) -> dict:
        """All parameters {name: value}; missing ones are re-requested by index (as QGroundControl does)."""
        self._need_vehicle()
        t0 = time.monotonic()
        end = t0 + timeout
        self.send(MAV.MAVLink_param_request_list_message(self.target_system, self.target_component))
        values, seen, total, quiet_since, lists = {}, set(), None, time.monotonic(), 1
        while time.monotonic() < end:
            m = self.recv_match("PARAM_VALUE", min(0.3, max(end - time.monotonic(), 0)))
            if m is not None:
                name, value = self._decode(m)
                values[name] = value
                total = m.param_count
                if m.param_index < total:
                    seen.add(m.param_index)
                quiet_since = time.monotonic()
                if len(seen) >= total:
                    return values
                continue
            if time.monotonic() - quiet_since < 0.3:
                continue
            quiet_since = time.monotonic()
            if total is None:
                if lists > MAX_RETRIES:
                    break
                self.send(MAV.MAVLink_param_request_list_message(self.target_system, self.target_component))
                lists += 1
            else:
                for idx in [i for i in range(total) if i not in seen][:20]:
                    self.send(MAV.MAVLink_param_request_read_message(self.target_system, self.target_component,
                                                                     b"", idx))
        got = f"{len(seen)} of {total}" if total is not None else "none"
        raise ParamError(f"parameter list incomplete after {timeout:g} s: got {got}")

    def param_get(self, name: str, timeout: float = 3.0):
        """The vehicle's value of `name` (int for INT32 params). Raises ParamRefused for an unknown name."""
        self._need_vehicle()
        t0 = time.monotonic()
        req = MAV.MAVLink_param_request_read_message(self.target_system, self.target_component,
                                                     name.encode("ascii", "replace"), -1)
        unknown = f"unknown parameter {name}"

        def answer(m):  # its PARAM_VALUE, or the STATUSTEXT that says there is no such parameter
            return _pname(m.param_id) == name if m.get_type() == "PARAM_VALUE" else \
                any(t == unknown for t in self.texts_since(t0))
        m = self._exchange(req, ("PARAM_VALUE", "STATUSTEXT"), answer, PARAM_RETRY_S, t0 + timeout,
                           retries=max(int(timeout / PARAM_RETRY_S) - 1, 0))
        if m is None or m.get_type() == "STATUSTEXT":
            texts = [t for t in self.texts_since(t0) if name.upper() in t.upper()]
            if any(t.startswith("unknown parameter") for t in texts):
                raise ParamUnknown(f"the vehicle has no parameter {name}", name)
            if texts:
                raise ParamRefused(f"{name}: {'; '.join(texts)}", name, None, "; ".join(texts))
            raise ParamError(f"{name}: no PARAM_VALUE from the vehicle within {timeout:g} s")
        return self._decode(m)[1]

    def param_set(self, name: str, value, timeout: float = 3.0):
        """Set `name`; returns the value the vehicle reports. Raises ParamRefused if it kept the old value."""
        self._need_vehicle()
        typ = self.param_types.get(name)
        if typ is None:
            self.param_get(name, timeout)
            typ = self.param_types[name]
        if typ == INT32:
            if isinstance(value, float) and not value.is_integer():
                raise ParamRefused(f"{name} is an integer parameter; {value} is not an integer", name, None,
                                   "not an integer")
            wire, want = encode_int32(int(value)), int(value)
        else:
            wire = float(value)
            want = _f32(wire)
        t0 = time.monotonic()
        req = MAV.MAVLink_param_set_message(self.target_system, self.target_component,
                                            name.encode("ascii", "replace"), wire, typ)
        m = self._exchange(req, "PARAM_VALUE", lambda m: _pname(m.param_id) == name, PARAM_RETRY_S,
                           t0 + timeout, retries=max(int(timeout / PARAM_RETRY_S) - 1, 0))
        if m is None:
            raise ParamError(f"{name}: no PARAM_VALUE answered PARAM_SET within {timeout:g} s")
        reported = self._decode(m)[1]
        if reported == want:
            return reported
        texts = self._texts_about(t0, name)
        if not texts:  # the reason may still be in flight
            self._pump(0.2)
            texts = self._texts_about(t0, name)
        reason = "; ".join(texts) if texts else "no reason given"
        raise ParamRefused(f"{name}={value} refused, still {reported}: {reason}", name, reported, reason)

    # -- commands ---------------------------------------------------------------------------------------------
    def command_long(self, cmd: int, *params: float, timeout: float = 3.0, retries: int = 3) -> int:
        """Send COMMAND_LONG `cmd` (up to 7 params) and return the MAV_RESULT of its COMMAND_ACK; the vehicle's
        STATUSTEXTs since it was sent (the reason of a refusal) are in `last_texts` afterwards. MavTimeout without
        an ACK names what the vehicle said meanwhile (e.g. that it refuses unsigned messages)."""
        self._need_vehicle()
        t0 = time.monotonic()
        result = None
        try:
            result = self._command_long(cmd, params, timeout, retries)
            return result
        finally:
            refused = result not in (None, MAV.MAV_RESULT_ACCEPTED, MAV.MAV_RESULT_IN_PROGRESS)
            self.last_texts = self.texts_since(t0, REASON_WAIT_S if refused else 0.0)  # a refusal's reason follows

    def _command_long(self, cmd, params, timeout, retries) -> int:
        if len(params) > 7:
            raise ValueError("COMMAND_LONG has 7 params")
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        end = time.monotonic() + timeout
        per = timeout / max(retries, 1)
        for attempt in range(max(retries, 1)):
            self.send(MAV.MAVLink_command_long_message(self.target_system, self.target_component, cmd,
                                                       min(attempt, 255), *p))
            wait_end = min(end, time.monotonic() + per)
            while time.monotonic() < wait_end:
                ack = self.recv_match("COMMAND_ACK", wait_end - time.monotonic(),
                                      lambda m: m.command == cmd and self._for_me(m))
                if ack is None:
                    break
                if ack.result == MAV.MAV_RESULT_IN_PROGRESS:
                    wait_end = end  # a long-running command: wait for its final ACK
                    continue
                return ack.result
        why = self._why_silent(end - timeout)
        raise MavTimeout(f"no COMMAND_ACK for {command_name(cmd)} within {timeout:g} s{why}")

    def _why_silent(self, t0: float) -> str:
        """What the vehicle said since `t0` when it did not answer (signing refusals get the fix)."""
        texts = self.texts_since(t0)
        if not texts:
            return ""
        hint = ""
        if any("unsigned message refused" in t for t in texts) and self.ep.signing is None:
            hint = " (the vehicle signs its links: give --signing-key FILE with its key)"
        elif any("badly signed" in t for t in texts):
            hint = " (the signing keys differ: give --signing-key FILE with the vehicle's key)"
        return f"; the vehicle said: {'; '.join(texts)}{hint}"

    def request_message(self, msg_id: int, timeout: float = 3.0):
        """Ask for one message with MAV_CMD_REQUEST_MESSAGE and return it (MavError if refused or absent)."""
        self._need_vehicle()
        cls = MAV.mavlink_map.get(msg_id)
        if cls is None:
            raise ValueError(f"unknown MAVLink message id {msg_id}")
        name = cls.msgname
        end = time.monotonic() + timeout
        attempt, result = 0, None
        while time.monotonic() < end and attempt < 3:
            self.send(MAV.MAVLink_command_long_message(self.target_system, self.target_component,
                                                       MAV.MAV_CMD_REQUEST_MESSAGE, attempt, msg_id, 0, 0, 0, 0, 0, 0))
            attempt += 1
            wait_end = min(end, time.monotonic() + timeout / 3)
            while time.monotonic() < wait_end:
                m = self.recv_match((name, "COMMAND_ACK"), wait_end - time.monotonic(),
                                    lambda m: m.get_type() == name or (m.command == MAV.MAV_CMD_REQUEST_MESSAGE
                                                                        and self._for_me(m)))
                if m is None:
                    break
                if m.get_type() == name:
                    return m
                result = m.result
                if result not in (MAV.MAV_RESULT_ACCEPTED, MAV.MAV_RESULT_IN_PROGRESS):
                    rname = MAV.enums["MAV_RESULT"][result].name if result in MAV.enums["MAV_RESULT"] else result
                    raise MavError(f"vehicle refused to send {name}: {rname}")
        raise MavTimeout(f"no {name} within {timeout:g} s" + (" (the command was accepted)" if result == 0 else ""))
