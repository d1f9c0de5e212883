"""One control period of the simulator link in vehicle time, as pure state: bundle, deliver, TIMESYNC, the start gate,
act; and the lockstep, paced and real-time policies. The simulator (`sitl.link`), the autopilot (`autopilot.link`) and
the batch engine (`ground.campaign.batch`) run it; their transports only move bytes. The order and its reasons:
docs/sitl-protocol.md ("One period")."""
from __future__ import annotations

import numpy as np
from numba import njit

from l1quad.netem import VehicleTimeLink

REQUESTS_PER_ANSWER = 4  # TIMESYNC requests held with one answer (ours send one); more are dropped and counted


def answer_tc1(t_us):
    """tc1 (ns) of the simulator's TIMESYNC answer carried by the bundle of vehicle time t_us (0 would be a
    request); an int, or an int64 array of them."""
    if isinstance(t_us, np.ndarray):
        return np.maximum(t_us * 1000, 1)
    return max(1, int(t_us) * 1000)


@njit(cache=True)
def _push(q, value) -> bool:
    """Append value to the queue q (q[0] values held in q[1:]); False when it is full (the value dropped)."""
    m = q[0]
    if m >= q.shape[0] - 1:
        return False
    q[1 + m] = value
    q[0] = m + 1
    return True


@njit(cache=True)
def _push_rows(rows, ts1_us, q, dropped):
    """Each of `rows`' request ts1_us[j] (us) into its next queue q[i, 0], as ns."""
    for j in range(rows.shape[0]):
        if not _push(q[rows[j], 0], ts1_us[j] * 1000):
            dropped[rows[j]] += 1


@njit(cache=True)
def _carry(rows, slot, q, up):
    """The requests arrived since each of `rows`' last bundle (q[i, 0]) become the answers of this instant's
    (q[i, 1], `carried`) and go with it in its up slot (slot[j] >= 0; an empty slot array: not offered). Returns
    how many of `rows` carry answers."""
    carrying = 0
    for j in range(rows.shape[0]):
        i = rows[j]
        m = q[i, 0, 0]
        q[i, 1, :m + 1] = q[i, 0, :m + 1]
        q[i, 0, 0] = 0
        carrying += m > 0
        if slot.shape[0] and slot[j] >= 0:
            up[i, slot[j], :m + 1] = q[i, 1, :m + 1]
    return carrying


@njit(cache=True)
def _ride(rows, slot, ts1_us, with_ts1, dn, last):
    """Each answer of `rows` offered in its down slot (-1: lost), live, its request ts1 (us) with it when
    `with_ts1`."""
    for j in range(rows.shape[0]):
        i, s = rows[j], slot[j]
        last[i] = s
        if s >= 0:
            dn[i, s, 1] = 1
            dn[i, s, 0] = 0
            if with_ts1:
                dn[i, s, 2] = ts1_us[j] * 1000
                dn[i, s, 0] = 1


@njit(cache=True)
def _arrive(rows, counts, slots, dn, q, dropped):
    """The requests riding with the answers that act now (counts[j] of them in slots[j], oldest first) arrive."""
    for j in range(rows.shape[0]):
        i = rows[j]
        for c in range(counts[j]):
            d = dn[i, slots[j, c]]
            if d[1]:
                d[1] = 0
                for r in range(d[0]):
                    if not _push(q[i, 0], d[2 + r]):
                        dropped[i] += 1


@njit(cache=True)
def _take(rows, slot, times, up, out, pop):
    """The answers in the bundles delivered from slot[j] of rows[j] at times[j], in order, into out's columns
    (vehicle, ts1, time) (with `pop`, the slots emptied); their number."""
    m = 0
    for j in range(rows.shape[0]):
        u = up[rows[j], slot[j]]
        for r in range(u[0]):
            out[0, m], out[1, m], out[2, m] = rows[j], u[1 + r], times[j]
            m += 1
        if pop:
            u[0] = 0
    return m


class VehicleTime:
    """The simulator side of the period for n vehicles over the link model (`link`, a
    `l1quad.netem.VehicleTimeLink`; None: a direct link, every bundle delivered at its instant and every answer
    acting as it comes). The caller keeps the payloads in the slots handed out here (bytes or arrays); this holds
    the slots' times and the TIMESYNC exchange, in arrays over the vehicles. A run's whole state: a new run is a
    new VehicleTime.

    Per period k: `bundle` (the instant's bundle offered; the TIMESYNC answers it carries: `carried`), `rounds` (the
    bundles delivered now), `answer` (each answer offered down, its TIMESYNC request riding
    with it, or `request` when it comes as its own message), `act` (the answers acting now; their requests are
    answered in the next bundle). `timesync_dropped[i]`: requests of vehicle i beyond what an answer or a bundle
    holds (REQUESTS_PER_ANSWER each), dropped."""

    def __init__(self, link: VehicleTimeLink | None, n: int, timesync: bool = True):
        self.link = link
        self.n = n
        self.timesync = timesync
        self.all_rows = np.arange(n, dtype=np.int64)
        depth = link.depth if link is not None else 1
        self.up_t = np.zeros((n, depth), dtype=np.int64)  # bundle times by slot
        per, q = REQUESTS_PER_ANSWER, REQUESTS_PER_ANSWER * (depth + 1)  # a bundle: the answers that act at once
        # the TIMESYNC requests (ts1 ns) by vehicle, each queue's count first: [i, 0] arrived since the last bundle,
        # [i, 1] carried by this instant's; the answers each up slot's bundle carries; the requests riding with each
        # down slot's answer, after its count and whether it is live (offered, not acted yet)
        self._q = np.zeros((n, 2, 1 + q), dtype=np.int64)
        self._up = np.zeros((n, depth, 1 + q), dtype=np.int64)
        self._dn = np.zeros((n, depth, 2 + per), dtype=np.int64)
        self._last = np.full(n, -1, dtype=np.int64)  # each vehicle's last down slot offered (-1: lost)
        self.timesync_dropped = np.zeros(n, dtype=np.int64)
        self._moved = False  # some requests arrived or answers are carried (the bundle has work to do)
        self._none = np.zeros(0, dtype=np.int64)
        self._carried_slot = np.ones(n, dtype=np.int64)  # `answers_of`'s index of the carried queue in self._q
        self._taken = np.zeros((3, n * q), dtype=np.int64)  # `answers_of`'s: every answer of every vehicle

    # ---- up: the bundle of instant k, and the bundles delivered at k
    def bundle(self, k: int, t_us: int, rows: np.ndarray, sent: bool = True):
        """Offer the bundle of instant k (vehicle time t_us) of each of `rows`: its up slot (-1: lost), or None on
        a direct link. The TIMESYNC answers due go with it (`carried`) and share its fate. `sent` False: no peer
        to send it to (the simulator between autopilots): not offered, lost with its answers."""
        offered = self.link is not None and sent
        slot = self.link.offer_up(k, t_us, rows) if offered else None
        if offered:
            kept = slot >= 0
            self.up_t[rows[kept], slot[kept]] = t_us
        if self._moved:  # (else every queue is empty: the lockstep step of a link without TIMESYNC skips this)
            carrying = _carry(rows, slot if offered and self.timesync else self._none, self._q, self._up)
            self._moved = carrying > 0 or len(rows) < self.n  # (the others' queues were not looked at)
        return slot

    def carried(self, i: int) -> list:
        """The ts1 (ns) of the TIMESYNC answers in vehicle i's bundle of this instant (tc1: `answer_tc1`)."""
        if not self._moved:  # (every queue empty: the lockstep step of a link without TIMESYNC)
            return []
        q = self._q[i, 1]
        return q[1:1 + q[0]].tolist()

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
            return self.carried(i)
        u = self._up[i, slot]
        m, u[0] = u[0], 0
        return u[1:1 + m].tolist()

    def answers_of(self, rows: np.ndarray, slots, times):
        """`answers` of a round at once: (who, ts1, now) int64 arrays, answer j of vehicle who[j] read at vehicle
        time now[j], in the order `answers` gives them vehicle by vehicle. `slots` None: this instant's bundles
        (`times` one int); else the round's up slots and their times (`rounds`)."""
        out = self._taken
        if slots is None:  # the carried queues (q[i, 1]), read and left
            m = _take(rows, self._carried_slot[:len(rows)], np.full(len(rows), times, dtype=np.int64), self._q, out,
                      False)
        else:
            m = _take(rows, slots, times, self._up, out, True)
        return out[0, :m], out[1, :m], out[2, :m]

    # ---- down: the answers and when they act
    def answer(self, k: int, rows: np.ndarray, ts1_us=None):
        """Offer at k one answer of each of `rows`: its down slot (-1: lost), or None on a direct link (it acts now).
        `ts1_us` (one per row, int64): the TIMESYNC request riding with each answer (None: none, or sent apart)."""
        link = self.link
        if link is None:
            if ts1_us is not None:
                _push_rows(rows, ts1_us, self._q, self.timesync_dropped)
                self._moved = True
            return None
        slot = link.offer_down(k, rows)
        if self.timesync:
            _ride(rows, slot, self._none if ts1_us is None else ts1_us, ts1_us is not None, self._dn, self._last)
        return slot

    def request(self, i: int, ts1_ns: int) -> None:
        """A TIMESYNC request (ts1 in ns) that came with vehicle i's last answer as its own message: it arrives when
        that answer acts (answered in the bundle after), or never when the answer was lost."""
        self._moved = True
        q, at = self._q, (i, 0)  # (numpy's item access: a compiled call's dispatch would cost more, for one)
        if self.link is not None:
            s = int(self._last[i])
            if s < 0:
                return
            if self._dn[i, s, 1]:  # the answer is still on its way: the request goes with it
                q, at = self._dn, (i, s)
        d = q[at]
        m, head = int(d[0]), 2 if q is self._dn else 1
        if head + m < len(d):
            d[head + m] = ts1_ns
            d[0] = m + 1
        else:
            self.timesync_dropped[i] += 1

    def act(self, k: int, rows: np.ndarray):
        """(counts, slots) of the answers of `rows` that act at k, oldest first (link only; views until the next
        call): the rotors take them in order, the newest holds. Their TIMESYNC requests arrive now."""
        counts, slots = self.link.deliver_down(k, rows)
        if self.timesync:
            _arrive(rows, counts, slots, self._dn, self._q, self.timesync_dropped)
            self._moved = True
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


CATCH_UP_S = 0.05  # wall seconds a paced lockstep may fall behind its schedule and make up at full speed


class Paced(Lockstep):
    """Lockstep, no faster than `speed` times the wall clock (PX4 SITL's lockstep with a speed factor).

    A vehicle that fell behind its schedule (the autopilot stalled, a ground station's burst, the machine busy)
    makes up at most CATCH_UP_S of it; beyond, the schedule moves on and the lost time stays lost, as a stalled
    simulator's does. Without that bound a 3 s stall at x6 was followed by half a second at x64: a burst that
    takes both CPUs from everything else at the processes' real-time priority (another vehicle's processes starved
    for seconds), and a vehicle that flies faster than `speed` asks."""
    paced = True

    def __init__(self, ts_s: float, speed: float = 1.0):
        super().__init__(ts_s, speed)
        self.lost_s = 0.0  # wall seconds the schedule moved on by

    def sleep_s(self, k: int, elapsed_s: float) -> float:
        wait = self.end_s(k) + self.lost_s - elapsed_s
        if wait < -CATCH_UP_S:
            self.lost_s -= wait + CATCH_UP_S
        return max(0.0, wait)


class RealTime(Lockstep):
    """The periods follow the wall clock times `speed`; the latest answers act, none is awaited."""
    awaits = False


def policy(lockstep: bool, paced: bool, ts_s: float, speed: float) -> Lockstep:
    """The policy of the command line's choice (lockstep, lockstep paced, real time)."""
    if not lockstep:
        return RealTime(ts_s, speed)
    return Paced(ts_s, speed) if paced else Lockstep(ts_s, speed)
