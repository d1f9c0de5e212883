"""The simulator link's byte transport, for both of its ends: a TCP stream or UDP datagrams on loopback, or a Unix
stream socket.

`Channel` is what the simulator (`sitl.link.SimLink`, the listening end) and the autopilot (`autopilot.link.SimClient`,
the connecting end) share: sending framed bytes to the peer, waiting for bytes (blocking or spinning, `l1quad.sched`;
a spinning wait reads as it looks, one syscall per look, `_ReadingPoller`) and reading them. `parse_address` reads the
`tcp:HOST:PORT` / `udp:HOST:PORT` / `unix:PATH` specs of the command lines and `free_port` finds a free loopback port
(the processes, the ground and the tests).

TCP on port 4560 is PX4's simulator link, what `l1quad sitl` offers any autopilot. The pair `l1quad run` starts
itself speaks the same MAVLink over a Unix stream socket (`LOCAL`, where the system has them) in a folder only its
user can enter: a stream as TCP is, without the loopback's TCP stack on each of the lockstep's two hops a period
(benchmarks/transport.py), and reachable by nobody else on the machine.
"""
from __future__ import annotations

import select
import shutil
import socket
import tempfile
from pathlib import Path

_DONTWAIT = getattr(socket, "MSG_DONTWAIT", 0)
LOCAL = "unix" if hasattr(socket, "AF_UNIX") else "tcp"  # the transport of a pair the ground starts itself
SOCKET_NAME = "sim.sock"


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A free port on 127.0.0.1 (bound and released), TCP by default."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def parse_address(spec: str, default_port: int = 4560):
    """'tcp:127.0.0.1:4560' / 'udp:127.0.0.1:4560' / '127.0.0.1:4560' -> (transport, host, port);
    'unix:PATH' -> ("unix", PATH, 0)."""
    if spec.startswith("unix:"):
        if not spec[5:]:
            raise ValueError(f"bad simulator address {spec!r}; expected unix:PATH")
        return "unix", spec[5:], 0
    parts = spec.split(":")
    transport = "tcp"
    if parts[0] in ("tcp", "udp"):
        transport, parts = parts[0], parts[1:]
    host = parts[0] if parts and parts[0] else "127.0.0.1"
    try:
        port = int(parts[1]) if len(parts) > 1 else default_port
    except ValueError:
        raise ValueError(f"bad simulator address {spec!r}; expected tcp:HOST:PORT, udp:HOST:PORT or "
                         "unix:PATH") from None
    if not 0 < port < 65536:
        raise ValueError(f"bad simulator address {spec!r}: port {port} is not in 1..65535")
    return transport, host, port


def private_socket_path() -> Path:
    """A Unix socket path in a new folder only this user can enter (mode 0700, in the system's temporary folder, so
    that the path stays within AF_UNIX's ~100 bytes); remove the folder (`path.parent`) when done."""
    return Path(tempfile.mkdtemp(prefix="l1quad-")) / SOCKET_NAME


def remove_socket_folder(path: Path | None) -> None:
    """Remove the folder of a `private_socket_path` (nothing for None, or when it is gone already)."""
    if path is not None:
        shutil.rmtree(path.parent, ignore_errors=True)


class Channel:
    """One end of the link: `sock` (a connected stream, TCP or Unix, or UDP with the peer's address in `peer`),
    `transport` ("tcp", "unix" or "udp"), `spin` (an `l1quad.sched.SpinWait` when the process has a CPU of its own,
    else None)."""

    transport = "tcp"
    sock = None
    peer = None
    spin = None
    _poller = None
    _reader = None  # a _ReadingPoller, for the spinning waits
    _stash = None   # what a spinning wait read (bytes, or the OSError it met), for recv_bytes

    @property
    def stream(self) -> bool:
        """A byte stream (TCP, Unix): frames may be cut between reads, an empty read is the peer's end."""
        return self.transport != "udp"

    def no_delay(self) -> None:
        """TCP: every message leaves at once (no Nagle wait for the peer's acknowledgement); other links have none."""
        if self.transport == "tcp":
            self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def send_bytes(self, data: bytes) -> None:
        """Send to the peer; OSError when it went away."""
        if self.transport != "udp":
            self.sock.sendall(data)
        else:
            self.sock.sendto(data, self.peer)

    def readable(self, timeout_s) -> bool:
        """True once bytes wait to be read, within timeout_s (0: poll now; None: block)."""
        if self._stash is not None:
            return True
        spin = self.spin
        if spin is not None and _DONTWAIT and (timeout_s is None or timeout_s > 0):
            poller = self._reader
            if poller is None:
                poller = self._reader = _ReadingPoller(self)
            return bool(spin.wait(poller, timeout_s))
        poller = self._poller
        if poller is None:
            poller = self._poller = select.poll()
            poller.register(self.sock, select.POLLIN)
        return bool(poller.poll(None if timeout_s is None else max(timeout_s, 0.0) * 1000.0))

    def recv_bytes(self) -> bytes:
        """What waits (b"" when a stream's peer closed); OSError when the socket failed."""
        stash = self._stash
        if stash is not None:
            self._stash = None
            if isinstance(stash, OSError):
                raise stash
            return stash
        return self.sock.recv(65536) if self.transport != "udp" else self.sock.recvfrom(65536)[0]

    def forget_poller(self) -> None:
        """The socket changed (a reconnect): the next wait registers the new one."""
        self._poller = self._reader = None
        self._stash = None


class _ReadingPoller:
    """What `l1quad.sched.SpinWait` polls while it spins: a look without blocking is a non-blocking read
    (MSG_DONTWAIT) whose bytes, end of stream or error wait in the channel's stash for `recv_bytes`, so a spinning
    wait costs one syscall per look and none after it (poll, then recv, cost two); a blocking wait polls."""

    def __init__(self, channel: Channel):
        self.channel = channel
        self.sock = channel.sock
        self.poller = select.poll()
        self.poller.register(self.sock, select.POLLIN)

    def poll(self, timeout_ms=None):
        """True when bytes (or the end of the stream, or an error) came; `timeout_ms` 0: a non-blocking read,
        else poll's wait."""
        if timeout_ms != 0:
            return self.poller.poll(timeout_ms)
        try:
            data = self.sock.recv(65536, _DONTWAIT)
        except (BlockingIOError, InterruptedError):
            return False
        except OSError as exc:
            data = exc
        self.channel._stash = data
        return True
