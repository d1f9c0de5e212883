"""One ground-station link of the autopilot: a UDP socket on 127.0.0.1 that streams to a configured remote
(QGroundControl's 14550, an API client's 14540) and answers every peer heard from. Its local port is free unless
given (`parse_gcs`: PX4 SITL sends from 18570 + N to 14550 and from 14580 + N to 14540 + N).

MAVLink 2 through `l1quad.mavlink.mav.Endpoint` (one per link and component: the autopilot's and the camera's share the
socket). Optional link faults (`l1quad.netem.DatagramLink`, on the wall clock) and signing (`l1quad.mavlink.signing`,
verified at delivery, after the impairment). Malformed input is counted, never raised; the kernel's count of
datagrams it dropped for a full receive buffer (SO_RXQ_OVFL) is read with each datagram.
"""
from __future__ import annotations

import math
import socket

from l1quad import netem
from l1quad.mavlink.mav import AUTOPILOT_COMPONENT, SYSTEM_ID, Endpoint

SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40)  # Linux's value; Python exposes it only on some builds
_ANC_SIZE = socket.CMSG_SPACE(4)
REFUSAL_TEXTS = {"unsigned_refused": "unsigned message refused: signing is enabled",
                 "bad_signature": "badly signed message refused: wrong signing key?",
                 "replayed": "replayed message refused: old signing timestamp"}


def parse_gcs(spec: str, default_port: int = 14550):
    """A ground-station link: 'udp:HOST:PORT' (from a free local port) or 'udp:LOCAL@HOST:PORT' (from local port
    LOCAL, as PX4's `mavlink start -u LOCAL -o PORT` and MAVROS's `udp://:LOCAL@HOST:PORT`) -> ((host, port), local
    port or None); ValueError naming what to fix."""
    body = spec[4:] if spec.startswith("udp:") else spec
    local = None
    if "@" in body:
        head, body = body.split("@", 1)
        head = head.rsplit(":", 1)[-1]  # 'udp::18570@...' (MAVROS's empty bind host) reads the same
        if not head.isdigit() or not 0 < int(head) < 65536:
            raise ValueError(f"bad ground-station address {spec!r}: the local port before '@' must be 1..65535, "
                             "e.g. udp:18570@127.0.0.1:14550")
        local = int(head)
    return parse_udp(body, default_port), local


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
    outgoing ones and returns the incoming ones that became due. `signing` (an `l1quad.mavlink.signing.Signing`): frames
    are signed and verified with link id `link_id` (verification happens at delivery, after the impairment)."""

    def __init__(self, remote, bind=("127.0.0.1", 0), signing=None, link_id: int = 0, faults=None, seed: int = 1,
                 name: str = "gcs_link", system_id: int = SYSTEM_ID):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(bind)
        except OSError as exc:
            self.sock.close()
            raise OSError(f"udp {bind[0]}:{bind[1]}: {exc.strerror or exc} (another vehicle with the same "
                          "--instance, or PX4 SITL?)") from None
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
        self.endpoint = Endpoint(system_id, AUTOPILOT_COMPONENT)  # parses everything received on this link
        self.system_id = system_id
        self._senders = {AUTOPILOT_COMPONENT: self.endpoint}  # component id -> the Endpoint that frames its messages
        self.signing = signing
        self.link_id = link_id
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

    def pack(self, msg, component: int = AUTOPILOT_COMPONENT) -> bytes:
        """`msg` framed as sent by `component` of this system (the autopilot, or the camera on the same link)."""
        ep = self._senders.get(component)
        if ep is None:
            ep = self._senders[component] = Endpoint(self.system_id, component)
            if self.signing is not None:
                ep.attach_signing(self.signing, self.link_id)
        return ep.pack(msg)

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
