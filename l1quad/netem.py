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
`default_rng(seed)` (the wind's), so that switching faults on does not change the wind. An Impairment serves n
independent endpoints at once (one Generator each: the vehicles of a batch), in one compiled kernel.

`DatagramLink` puts one Impairment on each direction of a datagram socket on the wall clock (the autopilot's
ground-station links, `autopilot.gcs.server.GcsLink`). `VehicleTimeLink` is the simulator link on the vehicle clock, one
control period a step, for n vehicles, whatever its packets carry: it hands out ring slots, the vehicle-time loop
(`l1quad.vehicletime`) and its runners keep the payloads in them (MAVLink bytes in the simulator process, arrays in
the batch engine), so a seed loses and delays the same packets at the same steps in both.
"""
from __future__ import annotations

import math
import time
import zlib
from collections import deque

import numpy as np
from numba import njit

from l1quad.faults import LinkFaults  # noqa: F401  (its schema lives with the [faults] table; here for netem's users)

_NAMESPACE = zlib.crc32(b"l1quad.faults")
BLOCK = 1024  # packets' uniforms drawn at a time per endpoint (the numbers do not depend on it)


def stream(seed: int, name: str) -> np.random.Generator:
    """The Generator of the named random stream of a scenario seed (independent of `default_rng(seed)`)."""
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(_NAMESPACE,
                                                                              zlib.crc32(name.encode()))))


@njit(cache=True)
def _offer(t, rows, U, used, loss, latency, jitter, outages, last, out, counts):
    """Delivery times (NaN: lost) into out of one packet offered at t[j] by each endpoint rows[j]; counts[r] +=
    (offered, dropped, delayed) of row r (module docstring)."""
    for j in range(rows.shape[0]):
        r = rows[j]
        k = used[r]
        used[r] = k + 1
        u_loss, u_jit = U[r, k, 0], U[r, k, 1]
        tj = t[j]
        counts[r, 0] += 1
        lost = u_loss < loss
        for w in range(outages.shape[0]):
            if outages[w, 0] <= tj < outages[w, 1]:
                lost = True
        if lost:
            counts[r, 1] += 1
            out[j] = math.nan
            continue
        d = tj + latency + jitter * u_jit
        if d < last[r]:
            d = last[r]
        last[r] = d
        if d > tj:
            counts[r, 2] += 1
        out[j] = d


class Impairment:
    """One direction of an impaired link for n endpoints, one Generator each (`rngs`; a single Generator: n = 1).
    `offer(t_s)` (one endpoint) -> delivery time (s, same clock) or None when lost; `offer_rows(t_s, rows)` -> the
    delivery times (NaN: lost) of one packet from each endpoint of `rows`. Counters per endpoint: `counts` (n, 3)
    offered, dropped, delayed (delivered later than offered); `offered`, `dropped`, `delayed` sum them."""

    def __init__(self, cfg: LinkFaults, rngs, block: int = BLOCK):
        self.cfg = cfg
        self.rngs = [rngs] if isinstance(rngs, np.random.Generator) else list(rngs)
        n = len(self.rngs)
        self.block = block
        self.latency_s = cfg.latency_ms * 1e-3
        self.jitter_s = cfg.jitter_ms * 1e-3
        self.outages = np.array(cfg.outage_s, dtype=float).reshape(-1, 2)
        self.last_s = np.full(n, -math.inf)
        self.counts = np.zeros((n, 3), dtype=np.int64)
        self._U = np.empty((n, block, 2))
        self._used = np.full(n, block, dtype=np.int64)
        self._one = (np.zeros(1), np.zeros(1, dtype=np.int64), np.zeros(1))

    def offer_rows(self, t_s, rows: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Delivery times (NaN: lost) of one packet offered at t_s (one time, or one per row) by each of `rows`."""
        used = self._used
        for r in rows[used[rows] >= self.block].tolist():  # the next block of uniforms, where one ran out
            self._U[r] = self.rngs[r].random((self.block, 2))
            used[r] = 0
        m = len(rows)
        t = np.broadcast_to(np.asarray(t_s, dtype=float), (m,))
        out = np.empty(m) if out is None else out
        _offer(t, rows, self._U, used, self.cfg.loss, self.latency_s, self.jitter_s, self.outages, self.last_s,
               out, self.counts)
        return out

    def offer(self, t_s: float):
        """Delivery time (s, same clock as t_s) of a packet offered at t_s by endpoint 0, or None when it is lost."""
        t, rows, out = self._one
        t[0] = t_s
        self.offer_rows(t, rows, out)
        d = float(out[0])
        return None if d != d else d

    @property
    def offered(self) -> int:
        return int(self.counts[:, 0].sum())

    @property
    def dropped(self) -> int:
        return int(self.counts[:, 1].sum())

    @property
    def delayed(self) -> int:
        return int(self.counts[:, 2].sum())

    def counters(self, i: int | None = None) -> dict:
        """offered, dropped, delayed (of endpoint i, or of all)."""
        c = self.counts[i] if i is not None else self.counts.sum(axis=0)
        return {"offered": int(c[0]), "dropped": int(c[1]), "delayed": int(c[2])}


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


@njit(cache=True)
def _push(rows, due, ring, tail):
    """Queue one packet of each of `rows` with its due step (-1: lost); the ring slot of each, or -1 when lost."""
    q = ring.shape[1]
    slots = np.empty(rows.shape[0], dtype=np.int64)
    for j in range(rows.shape[0]):
        r = rows[j]
        if due[j] < 0:
            slots[j] = -1
            continue
        s = tail[r] % q
        ring[r, s] = due[j]
        tail[r] += 1
        slots[j] = s
    return slots


@njit(cache=True)
def _pop(k, rows, ring, head, tail, slots, counts):
    """The queued packets of each of `rows` due at step k, oldest first: counts[j] of them in slots[j, :]."""
    q = ring.shape[1]
    for j in range(rows.shape[0]):
        r = rows[j]
        c = 0
        while head[r] < tail[r] and ring[r, head[r] % q] <= k:
            slots[j, c] = head[r] % q
            head[r] += 1
            c += 1
        counts[j] = c


class VehicleTimeLink:
    """Both directions of the simulator link on the vehicle clock for n vehicles (module docstring), one seed each.

    Step k is the control period that starts at vehicle time k T_s. Up (simulator -> autopilot): `offer_up(k, t_us,
    rows)` offers each vehicle's packet of step k (its sensor bundle of time t_us) and returns the ring slot the
    caller keeps its payload in (-1 when lost); `deliver_up(k, rows)` returns (counts, slots): the packets delivered
    at step k, oldest first (none when lost or still delayed, several when delayed ones catch up). Down (autopilot
    -> simulator): `offer_down(k, rows)` offers one answer of each vehicle at step k and returns its slot (-1: lost),
    `deliver_down(k, rows)` the answers that act at step k. A delivery time becomes the first step that reaches it
    (`due_step`): delays are quantized up to whole periods. A slot stays the payload's until it is delivered;
    `depth` slots per vehicle and direction hold every packet in flight (latency and jitter bound the delay). The
    Generators: `stream(seed, "sim_link.up")` and `"sim_link.down"` of each vehicle's seed."""

    def __init__(self, cfg: LinkFaults, seeds, ts_s: float):
        seeds = [int(s) for s in seeds]
        self.n = n = len(seeds)
        self.ts_s = ts_s
        self.up = Impairment(cfg, [stream(s, "sim_link.up") for s in seeds])
        self.down = Impairment(cfg, [stream(s, "sim_link.down") for s in seeds])
        # packets in flight: an up packet waits at most D = (latency + jitter) / T_s periods; answers follow the
        # deliveries, which FIFO can bunch (those of up to 2 D + 1 periods in D + 1): room for all of them
        self.depth = 2 * int(math.ceil((cfg.latency_ms + cfg.jitter_ms) * 1e-3 / ts_s)) + 4
        self._rings = {d: (np.zeros((n, self.depth), dtype=np.int64), np.zeros(n, dtype=np.int64),
                           np.zeros(n, dtype=np.int64)) for d in ("up", "down")}
        self._late = {"up": np.zeros(n, dtype=np.int64), "down": np.zeros(n, dtype=np.int64)}
        self.sent = np.zeros(n, dtype=np.int64)  # up packets delivered
        self._slots = np.zeros((n, self.depth), dtype=np.int64)
        self._counts = np.zeros(n, dtype=np.int64)
        self.all_rows = np.arange(n, dtype=np.int64)

    def due_step(self, t_s):
        """The first step whose time reaches t_s (an array: -1 where NaN, a lost packet)."""
        d = np.ceil(np.asarray(t_s) / self.ts_s - 1e-6)
        return np.where(np.isnan(d), -1, d).astype(np.int64)

    def _offer(self, direction: str, k: int, t_s, rows) -> np.ndarray:
        imp = self.up if direction == "up" else self.down
        due = self.due_step(imp.offer_rows(t_s, rows))
        late = (due > k)
        self._late[direction][rows[late]] += 1
        ring, head, tail = self._rings[direction]
        if np.any(tail[rows] - head[rows] >= self.depth):  # pragma: no cover - the depth bounds the flight
            raise RuntimeError("VehicleTimeLink: more packets in flight than its ring holds")
        return _push(rows, due, ring, tail)

    def offer_up(self, k: int, t_us: int, rows=None) -> np.ndarray:
        """Offer each vehicle's packet of step k (time t_us); its ring slot, -1 when lost (class docstring)."""
        return self._offer("up", k, t_us * 1e-6, self.all_rows if rows is None else rows)

    def offer_down(self, k: int, rows) -> np.ndarray:
        """Offer one answer of each vehicle of `rows` at step k; its ring slot, -1 when lost."""
        return self._offer("down", k, k * self.ts_s, rows)

    def _deliver(self, direction: str, k: int, rows):
        ring, head, tail = self._rings[direction]
        m = len(rows)
        counts, slots = self._counts[:m], self._slots[:m]
        _pop(k, rows, ring, head, tail, slots, counts)
        if direction == "up":
            self.sent[rows] += counts
        return counts, slots

    def deliver_up(self, k: int, rows=None):
        """(counts (m,), slots (m, depth)) of the up packets delivered at step k, oldest first."""
        return self._deliver("up", k, self.all_rows if rows is None else rows)

    def deliver_down(self, k: int, rows=None):
        """(counts (m,), slots (m, depth)) of the answers that act at step k, oldest first."""
        return self._deliver("down", k, self.all_rows if rows is None else rows)

    def counters(self, i: int = 0) -> dict:
        """Counters of both directions of vehicle i (for the run summary and the simulator's `done` event)."""
        up, down = self.up.counters(i), self.down.counters(i)
        flight = {d: int(tail[i] - head[i]) for d, (_, head, tail) in self._rings.items()}
        return {"up": {"offered": up["offered"], "dropped": up["dropped"], "delayed": int(self._late["up"][i]),
                       "sent": int(self.sent[i]), "in_flight_at_end": flight["up"]},
                "down": {"offered": down["offered"], "dropped": down["dropped"],
                         "delayed": int(self._late["down"][i]), "in_flight_at_end": flight["down"]}}
