"""The vehicle-time loop's order (l1quad.vehicletime) against docs/sitl-protocol.md: a TIMESYNC request arrives when
its command acts and is answered in the next bundle, which the link loses or delays like any bundle; the start gate
holds the first bundle; the policies' pacing."""
from __future__ import annotations

import numpy as np
import pytest

from l1quad.netem import LinkFaults, VehicleTimeLink
from l1quad.vehicletime import (CATCH_UP_S, REQUESTS_PER_ANSWER, Lockstep, Paced, RealTime, StartGate, Ticks,
                                VehicleTime, answer_tc1, policy)

TS_S = 0.01
TS_US = 10_000
ONE = np.zeros(1, dtype=np.int64)


def _exchange(vt: VehicleTime, steps: int) -> list:
    """Vehicle 0 answers every delivered bundle at once with a request ts1 = the bundle's time; returns
    [(step, bundle time, [answers read with it])] in delivery order."""
    seen = []
    for k in range(steps):
        vt.bundle(k, k * TS_US, ONE)
        for vr, sr, tv in vt.rounds(k, ONE):
            t = k * TS_US if sr is None else int(tv[0])
            seen.append((k, t, list(vt.answers(0, None if sr is None else int(sr[0])))))
            vt.answer(k, vr, np.array([t]))
        if vt.link is not None:
            vt.act(k, ONE)
    return seen


def test_a_direct_link_answers_each_request_in_the_next_bundle():
    seen = _exchange(VehicleTime(None, 1), 4)
    # the command answering bundle k acts at k; its request is answered (ts1 in ns) in bundle k + 1
    assert seen == [(0, 0, []), (1, TS_US, [0]), (2, 2 * TS_US, [TS_US * 1000]), (3, 3 * TS_US, [2 * TS_US * 1000])]


def test_a_delayed_link_delays_bundles_answers_and_requests_alike():
    """10 ms each way, one period at T_s = 10 ms: bundle k arrives at k + 1, its answer acts at k + 2, and the
    request riding with it is answered in bundle k + 2, read at k + 3."""
    vt = VehicleTime(VehicleTimeLink(LinkFaults(latency_ms=10.0), [1], TS_S), 1)
    seen = _exchange(vt, 6)
    assert [(k, t) for k, t, _ in seen] == [(k, (k - 1) * TS_US) for k in range(1, 6)]
    assert [a for _, _, a in seen] == [[], [], [], [0], [TS_US * 1000]]


def test_a_lost_bundle_loses_the_answers_it_carries():
    vt = VehicleTime(VehicleTimeLink(LinkFaults(outage_s=((0.015, 0.025),)), [1], TS_S), 1)
    seen = _exchange(vt, 5)
    assert [t for _, t, _ in seen] == [0, TS_US, 3 * TS_US, 4 * TS_US]  # bundle 2 (t = 20 ms) lost
    assert [a for _, _, a in seen] == [[], [0], [], [3 * TS_US * 1000]]  # with it the answer to bundle 1's request


def test_a_request_sent_apart_follows_its_answer():
    """The simulator process receives the request as its own message after the answer (`request`): it waits with
    the held-back answer, or goes straight to the next bundle when the answer already acted."""
    vt = VehicleTime(VehicleTimeLink(LinkFaults(latency_ms=10.0), [1], TS_S), 1)
    vt.bundle(0, 0, ONE)
    vt.answer(0, ONE)
    vt.request(0, 7)
    assert vt.act(0, ONE)[0][0] == 0
    vt.bundle(1, TS_US, ONE)
    assert vt.carried(0) == []
    assert vt.act(1, ONE)[0][0] == 1
    vt.bundle(2, 2 * TS_US, ONE)
    assert vt.carried(0) == [7]
    lost = VehicleTime(VehicleTimeLink(LinkFaults(loss=1.0), [1], TS_S), 1)
    lost.answer(0, ONE)
    lost.request(0, 7)
    lost.act(0, ONE)
    lost.bundle(1, TS_US, ONE)
    assert lost.carried(0) == []


@pytest.mark.parametrize("faults", [LinkFaults(), LinkFaults(latency_ms=30.0, jitter_ms=15.0, loss=0.1)])
def test_a_rounds_answers_at_once_are_each_vehicles_answers_in_turn(faults):
    """`answers_of` (the batch's read of a round) against `answers` vehicle by vehicle (the oracle: the order
    above): two VehicleTimes of the same seeds, one read each way, through delays, bunching and losses."""
    n, rows = 6, np.arange(6, dtype=np.int64)
    seeds = list(range(1, n + 1))
    link = (lambda: VehicleTimeLink(faults, seeds, TS_S)) if faults.active else (lambda: None)
    one, many = VehicleTime(link(), n), VehicleTime(link(), n)
    seen_one, seen_many = [], []
    for k in range(300):
        t = k * TS_US
        for vt in (one, many):
            vt.bundle(k, t, rows)
        for (vr, sr, tv), (vr2, sr2, tv2) in zip(one.rounds(k, rows), many.rounds(k, rows)):
            assert np.array_equal(vr, vr2)
            times = np.full(len(vr), t, dtype=np.int64) if sr is None else tv
            for j, i in enumerate(vr.tolist()):
                for ts1 in one.answers(i, None if sr is None else int(sr[j])):
                    seen_one.append((i, ts1, int(times[j])))
            who, ts1, now = many.answers_of(vr2, sr2, t if sr2 is None else tv2)
            seen_many += list(zip(who.tolist(), ts1.tolist(), now.tolist()))
            for vt, v in ((one, vr), (many, vr2)):
                vt.answer(k, v, times)
        if faults.active:
            for vt in (one, many):
                vt.act(k, rows)
    assert seen_one == seen_many and len(seen_one) > 100 * n
    assert not one.timesync_dropped.any() and not many.timesync_dropped.any()


def test_requests_beyond_what_an_answer_holds_are_dropped_and_counted():
    vt = VehicleTime(VehicleTimeLink(LinkFaults(latency_ms=10.0), [1], TS_S), 1)
    vt.bundle(0, 0, ONE)
    vt.answer(0, ONE)
    for r in range(REQUESTS_PER_ANSWER + 3):
        vt.request(0, 1000 + r)
    assert vt.timesync_dropped.tolist() == [3]
    vt.act(0, ONE)
    vt.bundle(1, TS_US, ONE)
    vt.act(1, ONE)
    vt.bundle(2, 2 * TS_US, ONE)
    assert vt.carried(0) == [1000 + r for r in range(REQUESTS_PER_ANSWER)]  # the first ones, in order


def test_answer_tc1_is_never_a_request():
    assert answer_tc1(0) == 1 and answer_tc1(TS_US) == TS_US * 1000
    assert answer_tc1(np.array([0, TS_US])).tolist() == [1, TS_US * 1000]


def test_the_start_gate_holds_the_first_bundle_until_the_ground_has_started():
    ready = []
    gate = StartGate(2, lambda i, t: i in ready)
    assert gate.held(0, 0) and gate.pending_us == [0, None]
    ready.append(0)
    assert not gate.held(0, 0) and gate.pending_us == [None, None]
    assert gate.held(1, TS_US) and not gate.held(0, TS_US)
    assert not StartGate(1).held(0, 0)


def test_the_ticks_step_once_per_period_on_the_vehicle_clock():
    ticks = Ticks(TS_US)
    steps = []
    for t in (5_000, 10_000, 12_000, 20_000, 20_000, 31_000):
        if ticks.due(t):
            ticks.stepped(t)
            steps.append(t)
    assert steps == [5_000, 10_000, 20_000, 31_000]


@pytest.mark.parametrize("lockstep, paced, kind", [(True, False, Lockstep), (True, True, Paced),
                                                   (False, False, RealTime)])
def test_the_policies(lockstep, paced, kind):
    pol = policy(lockstep, paced, TS_S, 2.0)
    assert type(pol) is kind and pol.awaits == lockstep
    assert pol.end_s(9) == pytest.approx(0.05, rel=1e-15)  # 10 periods of 10 ms at x2 (rounding of the division)
    assert pol.sleep_s(9, 0.03) == pytest.approx(0.02 if paced else 0.0, rel=1e-14)  # from end_s's rounding
    assert pol.sleep_s(9, 0.06) == 0.0


def test_a_paced_lockstep_behind_its_schedule_makes_up_at_most_the_catch_up():
    # x2, periods of 10 ms: period k ends 5 ms x (k + 1) after the start. A stall of 1 s before period 10 leaves it
    # 0.95 s behind; it runs unpaced for CATCH_UP_S of wall time, then the schedule has moved on and paces again
    pol = Paced(TS_S, 2.0)
    per = TS_S / 2.0
    # (sums of a few terms of at most ~1 s: a few roundings of 2.2e-16 s each, so 1e-12 s is a wide bound)
    assert pol.sleep_s(9, 0.04) == pytest.approx(0.01, abs=1e-12)  # on schedule: the period's rest
    t, k, unpaced = 1.05, 10, 0
    while True:  # each period takes 1 ms of wall time at full speed
        pause = pol.sleep_s(k, t)
        if pause > 0.0:
            break
        unpaced += 1
        t, k = t + 0.001, k + 1
    # the periods flown at full speed: those that make up CATCH_UP_S (4 ms gained a period), one more to land on it
    made_up = CATCH_UP_S / (per - 0.001)
    assert made_up <= unpaced <= made_up + 2
    assert pause <= per  # and the next waits are the period's rest again
    assert pol.sleep_s(k + 1, t + pause + 0.001) == pytest.approx(per - 0.001, abs=1e-12)  # (the same bound)
