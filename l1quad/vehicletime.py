"""One control period of the simulator link in vehicle time, as pure state: bundle, deliver, TIMESYNC, the start
gate, act; and the lockstep, paced and real-time policies. The simulator (`sitl.link`), the autopilot
(`autopilot.link`) and the batch engine (`ground.batch`) run it; their transports only move bytes. The order and
its reasons: docs/sitl-protocol.md ("One period")."""
from __future__ import annotations

import numpy as np

from .netem import VehicleTimeLink


def answer_tc1(t_us: int) -> int:
    """tc1 (ns) of the simulator's TIMESYNC answer carried by the bundle of vehicle time t_us (0 would be a
    request)."""
    return max(1, int(t_us) * 1000)


class VehicleTime:
    """The simulator side of the period for n vehicles over the link model (`link`, a
    `l1quad.netem.VehicleTimeLink`; None: a direct link, every bundle delivered at its instant and every answer
    acting as it comes). The caller keeps the payloads in the slots handed out here (bytes or arrays); this holds
    the slots' times and the TIMESYNC exchange. A run's whole state: a new run is a new VehicleTime.

    Per period k: `bundle` (the instant's bundle offered; the TIMESYNC answers it carries: `carried`), `rounds` (the
    bundles delivered now), `answer` (each answer offered down, its TIMESYNC request riding
    with it, or `request` when it comes as its own message), `act` (the answers acting now; their requests are
    answered in the next bundle)."""

    def __init__(self, link: VehicleTimeLink | None, n: int, timesync: bool = True):
        self.link = link
        self.n = n
        self.timesync = timesync
        self.all_rows = np.arange(n, dtype=np.int64)
        self.up_t = np.zeros((n, link.depth if link is not None else 1), dtype=np.int64)  # bundle times by slot
        self._next = [[] for _ in range(n)]     # ts1 (ns) answered in each vehicle's next bundle
        self._carried = [[] for _ in range(n)]  # ts1 (ns) answered in each vehicle's bundle of this instant
        self._up: dict = {}                     # (vehicle, up slot) -> the answers that bundle carries
        self._down: dict = {}                   # (vehicle, down slot) -> the requests riding with that answer
        self._last = [None] * n                 # each vehicle's last down slot offered (None: lost or acted)

    # ---- up: the bundle of instant k, and the bundles delivered at k
    def bundle(self, k: int, t_us: int, rows: np.ndarray, sent: bool = True):
        """Offer the bundle of instant k (vehicle time t_us) of each of `rows`: its up slot (-1: lost), or None on
        a direct link. The TIMESYNC answers due go with it (`carried`) and share its fate. `sent` False: no peer
        to send it to (the simulator between autopilots): not offered, lost with its answers."""
        if self.timesync:
            for i in rows.tolist():
                self._carried[i], self._next[i] = self._next[i], []
        if self.link is None or not sent:
            return None
        slot = self.link.offer_up(k, t_us, rows)
        kept = slot >= 0
        self.up_t[rows[kept], slot[kept]] = t_us
        if self.timesync:
            for i, s in zip(rows.tolist(), slot.tolist()):
                if s >= 0 and self._carried[i]:
                    self._up[(i, s)] = self._carried[i]
        return slot

    def carried(self, i: int) -> list:
        """The ts1 (ns) of the TIMESYNC answers in vehicle i's bundle of this instant (tc1: `answer_tc1`)."""
        return self._carried[i]

    def rounds(self, k: int, rows: np.ndarray) -> list:
        """The bundles delivered at k as rounds [(vehicles, up slots or None, times)], round r holding every
        vehicle's r-th bundle (a direct link: one round, this instant's bundles)."""
        if self.link is None:
            return [(rows, None, None)]
        counts, slots = self.link.deliver_up(k, rows)
        counts, slots = counts.copy(), slots.copy()
        out = []
        for rnd in range(int(counts.max(initial=0))):
            sel = counts > rnd
            vr, sr = rows[sel], slots[sel, rnd]
            out.append((vr, sr, self.up_t[vr, sr]))
        return out

    def answers(self, i: int, slot) -> list:
        """The ts1 (ns) of the TIMESYNC answers in vehicle i's bundle delivered from `slot` (None: this instant's),
        read by the autopilot at that bundle's time, before its step."""
        if slot is None:
            return self._carried[i]
        return self._up.pop((i, slot), ())

    # ---- down: the answers and when they act
    def answer(self, k: int, rows: np.ndarray, ts1_us=None):
        """Offer at k one answer of each of `rows`: its down slot (-1: lost), or None on a direct link (it acts now).
        `ts1_us` (one per row): the TIMESYNC request riding with each answer (None: none, or sent apart)."""
        link = self.link
        if link is None:
            if ts1_us is not None:
                for i, t in zip(rows.tolist(), ts1_us.tolist()):
                    self._next[i].append(int(t) * 1000)
            return None
        slot = link.offer_down(k, rows)
        if self.timesync:
            for j, (i, s) in enumerate(zip(rows.tolist(), slot.tolist())):
                self._last[i] = s if s >= 0 else None
                if s >= 0:
                    self._down[(i, s)] = [] if ts1_us is None else [int(ts1_us[j]) * 1000]
        return slot

    def request(self, i: int, ts1_ns: int) -> None:
        """A TIMESYNC request (ts1 in ns) that came with vehicle i's last answer as its own message: it arrives when
        that answer acts (answered in the bundle after), or never when the answer was lost."""
        if self.link is None:
            self._next[i].append(ts1_ns)
            return
        s = self._last[i]
        if s is None:
            return
        requests = self._down.get((i, s))
        if requests is not None:
            requests.append(ts1_ns)
        else:  # the answer already acted
            self._next[i].append(ts1_ns)

    def act(self, k: int, rows: np.ndarray):
        """(counts, slots) of the answers of `rows` that act at k, oldest first (link only; views until the next
        call): the rotors take them in order, the newest holds. Their TIMESYNC requests arrive now."""
        counts, slots = self.link.deliver_down(k, rows)
        if self.timesync:
            down = self._down
            for j in np.flatnonzero(counts).tolist():
                i = int(rows[j])
                for s in slots[j, :counts[j]].tolist():
                    self._next[i] += down.pop((i, s), ())
        return counts, slots


class StartGate:
    """The start gate of n vehicles: a vehicle's first bundle waits unanswered (the simulator's lockstep with it)
    until `opens(i, t_us)` says the ground has done what it does before the start (plan, arm, start the mission).
    `opens` None: open from the start (a script plays the ground)."""

    def __init__(self, n: int, opens=None):
        self.opens = opens
        self.open = np.full(n, opens is None)
        self.pending_us = [None] * n  # the time of the bundle waiting at the gate

    def held(self, i: int, t_us: int) -> bool:
        """True when vehicle i's bundle of t_us must wait at the gate (it is then pending)."""
        if self.open[i]:
            return False
        if self.opens(i, t_us):
            self.open[i] = True
            self.pending_us[i] = None
            return False
        self.pending_us[i] = t_us
        return True


class Ticks:
    """The autopilot's control ticks on the vehicle clock: a bundle is stepped when its time reaches the next tick
    (every ts_us, aligned to the clock)."""

    def __init__(self, ts_us: int):
        self.ts_us = ts_us
        self.next_us = None

    def due(self, t_us: int) -> bool:
        """True when the bundle of t_us reaches the next tick (the first bundle always does)."""
        if self.next_us is None:
            self.next_us = t_us
        return t_us >= self.next_us

    def stepped(self, t_us: int) -> None:
        """The step of t_us ran: the next tick follows it."""
        self.next_us = t_us - (t_us % self.ts_us) + self.ts_us


class Lockstep:
    """The simulator waits for the answer to every bundle delivered before integrating the period."""
    awaits = True
    paced = False

    def __init__(self, ts_s: float, speed: float = 1.0):
        self.ts_s, self.speed = ts_s, speed

    def end_s(self, k: int) -> float:
        """Wall seconds since the run started at which period k ends at the policy's speed."""
        return (k + 1) * self.ts_s / self.speed

    def sleep_s(self, k: int, elapsed_s: float) -> float:
        """Wall seconds to sleep after period k's exchange (elapsed_s since the run started)."""
        return 0.0


class Paced(Lockstep):
    """Lockstep, no faster than `speed` times the wall clock (PX4 SITL's lockstep with a speed factor)."""
    paced = True

    def sleep_s(self, k: int, elapsed_s: float) -> float:
        return max(0.0, self.end_s(k) - elapsed_s)


class RealTime(Lockstep):
    """The periods follow the wall clock times `speed`; the latest answers act, none is awaited."""
    awaits = False


def policy(lockstep: bool, paced: bool, ts_s: float, speed: float) -> Lockstep:
    """The policy of the command line's choice (lockstep, lockstep paced, real time)."""
    if not lockstep:
        return RealTime(ts_s, speed)
    return Paced(ts_s, speed) if paced else Lockstep(ts_s, speed)
