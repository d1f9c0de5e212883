"""Link impairment (a seeded netem): packet loss, latency, jitter and outage windows, as a pure model.

`Impairment` decides, for each packet offered at time t (seconds, on whatever clock the caller runs: the vehicle
clock on the simulator link, the wall clock on the ground-station links), whether it is lost and when it is
delivered:

* lost with probability `loss`, independently per packet (Bernoulli), and always inside an `outage_s` window
  (t0 <= t < t1, the time the packet is offered);
* otherwise delivered at max(previous delivery, t + latency + jitter), jitter uniform on [0, jitter_ms]: the delay
  is at least `latency_ms` and at most `latency_ms + jitter_ms` (mean latency + jitter / 2), and packets are never
  reordered (FIFO: a packet waits behind a slower one, as on one queue).

Every packet consumes exactly two uniforms of its Generator, whatever the configuration, so the loss pattern does
not move when the latency changes and vice versa. The Generator comes from `stream(seed, name)`: a
`numpy.random.SeedSequence` of the scenario seed with a spawn key of its own per named stream, independent of
`default_rng(seed)` (the wind's), so that switching faults on does not change the wind.

`DatagramLink` puts one Impairment on each direction of a datagram socket on the wall clock (the autopilot's
ground-station links, `autopilot.gcs.GcsLink`). `VehicleTimeLink` is the simulator link on the vehicle clock, one
control period a step, whatever its packets carry: the simulator process moves MAVLink bytes through it
(`sitl.faults.SimLinkShaper`), the in-process path and the sweep move the same measurements and commands as
arrays (`ground.batch`), so a seed loses and delays the same packets at the same steps in all three.
"""
from __future__ import annotations

import math
import time
import zlib
from collections import deque
from dataclasses import dataclass

import numpy as np

from .config import ConfigError, param

_NAMESPACE = zlib.crc32(b"l1quad.faults")


@dataclass(frozen=True)
class LinkFaults:
    """Impairment of one link, applied to each direction on its own (latency is one-way)."""
    loss: float = param(0.0, 0.0, 1.0, "", "probability that a packet is lost (independent per packet)")
    latency_ms: float = param(0.0, 0.0, 10_000.0, "ms", "one-way delay of every packet")
    jitter_ms: float = param(0.0, 0.0, 10_000.0, "ms", "extra delay per packet, uniform on [0, jitter_ms]")
    outage_s: tuple = param((), 0.0, 1e7, "s", "windows [[t0, t1], ...] in which every packet is lost")

    def validate(self) -> None:
        for w in self.outage_s:
            if not isinstance(w, tuple) or len(w) != 2:
                raise ConfigError(f"outage_s must be a list of [t0, t1] windows, e.g. [[10.0, 12.0]]; got "
                                  f"{list(self.outage_s)}")
            t0, t1 = w
            if not (math.isfinite(t0) and math.isfinite(t1) and 0.0 <= t0 < t1):
                raise ConfigError(f"outage_s window {list(w)}: expected 0 <= t0 < t1 (seconds)")

    @property
    def active(self) -> bool:
        """True when the link is impaired at all."""
        return self.loss > 0 or self.latency_ms > 0 or self.jitter_ms > 0 or bool(self.outage_s)


def stream(seed: int, name: str) -> np.random.Generator:
    """The Generator of the named random stream of a scenario seed (independent of `default_rng(seed)`)."""
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(_NAMESPACE,
                                                                              zlib.crc32(name.encode()))))


class Impairment:
    """One direction of an impaired link: `offer(t_s)` -> delivery time (s) or None (lost). Counters: offered,
    dropped, delayed (delivered later than offered)."""

    def __init__(self, cfg: LinkFaults, rng: np.random.Generator, block: int = 1024):
        self.cfg = cfg
        self.rng = rng
        self.block = block
        self.latency_s = cfg.latency_ms * 1e-3
        self.jitter_s = cfg.jitter_ms * 1e-3
        self.outages = tuple(cfg.outage_s)
        self.last_s = -math.inf
        self.offered = self.dropped = self.delayed = 0
        self._u: list = []
        self._i = 0

    def _uniforms(self):
        """The next packet's (loss draw, jitter draw), drawn `block` packets at a time (the same numbers)."""
        i = self._i
        if i >= len(self._u):
            self._u = self.rng.random((self.block, 2)).tolist()
            i = 0
        self._i = i + 1
        return self._u[i]

    def lost(self, t_s: float, u_loss: float) -> bool:
        """Whether a packet offered at t_s with loss draw u_loss is lost."""
        if u_loss < self.cfg.loss:
            return True
        for t0, t1 in self.outages:
            if t0 <= t_s < t1:
                return True
        return False

    def offer(self, t_s: float):
        """Delivery time (s, same clock as t_s) of a packet offered at t_s, or None when it is lost."""
        u_loss, u_jit = self._uniforms()
        self.offered += 1
        if self.lost(t_s, u_loss):
            self.dropped += 1
            return None
        d = t_s + self.latency_s + self.jitter_s * u_jit
        if d < self.last_s:
            d = self.last_s
        self.last_s = d
        if d > t_s:
            self.delayed += 1
        return d

    def counters(self) -> dict:
        return {"offered": self.offered, "dropped": self.dropped, "delayed": self.delayed}


class DatagramLink:
    """Both directions of a datagram link through Impairments on a clock (`time.monotonic` by default).

    `send(data, addr)` passes a datagram to `transmit(data, addr)` now, later (queued until `flush()` finds it
    due) or never; `arrive(data, addr)` queues a received datagram, and `due_in()` returns the received ones whose
    delivery time has come. Queued datagrams go out only from `send` or `flush`, so delays are quantized to how
    often the owner calls them."""

    def __init__(self, cfg: LinkFaults, seed: int, name: str, transmit, clock=time.monotonic):
        self.out = Impairment(cfg, stream(seed, name + ".out"))
        self.inn = Impairment(cfg, stream(seed, name + ".in"))
        self.transmit = transmit
        self.clock = clock
        self.t0 = clock()  # outage windows are seconds since the link was made
        self._out: deque = deque()
        self._in: deque = deque()

    def send(self, data: bytes, addr) -> None:
        """Offer an outgoing datagram."""
        now = self.clock()
        d = self.out.offer(now - self.t0)
        if d is not None:
            self._out.append((d + self.t0, data, addr))
        self.flush(now)

    def flush(self, now: float | None = None) -> None:
        """Transmit the queued outgoing datagrams that are due."""
        q = self._out
        if not q:
            return
        now = self.clock() if now is None else now
        while q and q[0][0] <= now:
            _, data, addr = q.popleft()
            self.transmit(data, addr)

    def arrive(self, data: bytes, addr) -> None:
        """Offer a received datagram."""
        now = self.clock()
        d = self.inn.offer(now - self.t0)
        if d is not None:
            self._in.append((d + self.t0, data, addr))

    def due_in(self) -> list:
        """[(data, addr)] of the received datagrams due now, in order."""
        q = self._in
        out = []
        if q:
            now = self.clock()
            while q and q[0][0] <= now:
                _, data, addr = q.popleft()
                out.append((data, addr))
        return out

    def counters(self) -> dict:
        return {"out": self.out.counters(), "in": self.inn.counters()}


class VehicleTimeLink:
    """Both directions of the simulator link on the vehicle clock, for payloads of any kind (module docstring).

    Step k is the control period that starts at vehicle time k T_s. Up (simulator -> autopilot): `up(k, t_us,
    payload)` offers step k's packet (the sensor bundle of time t_us) and returns the packets delivered at step k,
    [(t_us, payload)] oldest first (none when it was lost or is delayed; several when delayed ones catch up). Down
    (autopilot -> simulator): `due_down(k)` returns the answers held back that act at step k (call it first, they
    are older); `down(k, payload)` offers an answer at step k and returns it when it acts at once, None when it is
    lost or held back. A delivery time becomes the first step that reaches it (`due_step`): delays are quantized
    up to whole periods. The Generators: `stream(seed, "sim_link.up")` and `"sim_link.down"`."""

    def __init__(self, cfg: LinkFaults, seed: int, ts_s: float):
        self.up_link = Impairment(cfg, stream(seed, "sim_link.up"))
        self.down_link = Impairment(cfg, stream(seed, "sim_link.down"))
        self.ts_s = ts_s
        self._up: deque = deque()    # (due step, t_us, payload)
        self._down: deque = deque()  # (due step, payload)
        self.sent = self.up_late = self.down_late = 0

    def due_step(self, t_s: float) -> int:
        """The first step whose time reaches t_s."""
        return math.ceil(t_s / self.ts_s - 1e-6)

    def up(self, k: int, t_us: int, payload) -> list:
        """Offer step k's packet; the packets delivered at step k (class docstring)."""
        d = self.up_link.offer(t_us * 1e-6)
        if d is not None:
            due = self.due_step(d)
            if due > k:
                self.up_late += 1
            self._up.append((due, t_us, payload))
        q = self._up
        out = []
        while q and q[0][0] <= k:
            _, t, p = q.popleft()
            out.append((t, p))
        self.sent += len(out)
        return out

    def due_down(self, k: int) -> list:
        """The held-back answers that act at step k, oldest first."""
        q = self._down
        out = []
        while q and q[0][0] <= k:
            out.append(q.popleft()[1])
        return out

    def down(self, k: int, payload):
        """Offer an answer at step k: the payload when it acts now, None when lost or held back (FIFO: nothing
        held back is due before it, so acting now never overtakes)."""
        d = self.down_link.offer(k * self.ts_s)
        if d is None:
            return None
        due = self.due_step(d)
        if due > k:
            self.down_late += 1
            self._down.append((due, payload))
            return None
        return payload

    def counters(self) -> dict:
        """Counters of both directions (for the run summary and the simulator's `done` status event)."""
        up, down = self.up_link, self.down_link
        return {"up": {"offered": up.offered, "dropped": up.dropped, "delayed": self.up_late, "sent": self.sent,
                       "in_flight_at_end": len(self._up)},
                "down": {"offered": down.offered, "dropped": down.dropped, "delayed": self.down_late,
                         "in_flight_at_end": len(self._down)}}
