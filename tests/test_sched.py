"""Process placement and waiting: CPU pairs, pinning, the adaptive spin-then-block wait."""
import os
import select
import socket
import subprocess
import sys
import time

import pytest

from l1quad import sched


def test_cpu_pair_is_two_allowed_cpus_or_none():
    cpus = sorted(os.sched_getaffinity(0))
    for seed in range(5):
        pair = sched.cpu_pair(seed)
        if len(cpus) < 2:
            assert pair is None
        else:
            assert pair[0] != pair[1] and set(pair) <= set(cpus)
    assert sched.child_args(1, True, ()) == ["--realtime"]
    assert sched.child_args(0, False, (3, 5)) == ["--cpu", "3"]


def test_pin_self_and_realtime_in_a_child():
    cpu = sorted(os.sched_getaffinity(0))[0]
    code = ("import os; from l1quad import sched; ok = sched.pin_self(%d); got = sched.realtime(); "
            "print(ok, os.sched_getaffinity(0) == {%d}, got)" % (cpu, cpu))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60).stdout.split()
    assert out[:2] == ["True", "True"]
    assert out[2] in ("SCHED_FIFO", "nice", "normal")
    assert sched.pin_self(10 ** 6) is False  # no such CPU: nothing changes, nothing raised


def test_spin_wait_spins_for_fast_answers_and_backs_off_after_misses():
    a, b = socket.socketpair()
    try:
        p = select.poll()
        p.register(a, select.POLLIN)
        w = sched.SpinWait(0.005)
        b.send(b"x")
        assert w.wait(p, None) is True and (w.spins, w.misses) == (1, 0)  # answered while spinning
        a.recv(10)
        t0 = time.perf_counter()
        assert w.wait(p, 0.03) is False and w.misses == 1   # 5 ms of spinning, then blocking until the timeout
        assert time.perf_counter() - t0 >= 0.03             # a lower bound: load can only lengthen the wait
        for _ in range(1):                                  # the next wait blocks (penalty 1) ...
            b.send(b"y")
            assert w.wait(p, 1.0) is True and w.spins == 1
            a.recv(10)
        assert w.wait(p, 0.0) is False and w.misses == 2    # ... then it spins again: another miss, 2 to block
        for _ in range(2):
            b.send(b"z")
            assert w.wait(p, 1.0) is True and w.spins == 1
            a.recv(10)
        b.send(b"w")
        assert w.wait(p, 1.0) is True and w.spins == 2      # spinning again, answered
    finally:
        a.close()
        b.close()


@pytest.mark.parametrize("timeout", [0.02, None])
def test_spin_wait_returns_data_that_comes_after_the_spin(timeout):
    a, b = socket.socketpair()
    try:
        p = select.poll()
        p.register(a, select.POLLIN)
        w = sched.SpinWait(0.001)

        class ArrivesWhenItBlocks:  # the data comes once the spin is over, however the machine schedules the test
            def poll(self, *ms):
                if not (ms and type(ms[0]) is int):  # the spin polls with an int 0; blocking: a float or nothing
                    b.send(b"z")
                return p.poll(*ms)

        assert w.wait(ArrivesWhenItBlocks(), timeout) is True and a.recv(10) == b"z"
        assert w.misses == 1  # it came after the spin
    finally:
        a.close()
        b.close()


def test_spin_wait_unpins_and_stops_spinning_when_another_task_shares_its_cpu(monkeypatch):
    """Contended at two looks in a row, not at one (a burst): unpinned, and it blocks from then on."""
    waited = iter([0, 10 ** 6, 10 ** 9, 10 ** 6, 10 ** 9, 10 ** 9])  # ns waited for the CPU between two looks
    total = [0]

    def run_delay():
        total[0] += next(waited)
        return total[0]

    monkeypatch.setattr(sched, "run_delay_ns", run_delay)
    calls = []
    monkeypatch.setattr(sched, "unpin_self", lambda: calls.append("unpin") or True)
    said = []
    w = sched.SpinWait(0.001, log=said.append)
    w._check_contention()                    # first mark
    time.sleep(0.01)
    w._check_contention()                    # 1 ms of 10 ms waiting: 10 %, not contended
    w._check_contention()                    # 1 s waited within a few microseconds: contended, once (a burst)
    time.sleep(0.01)
    w._check_contention()                    # 1 ms of 10 ms again: the burst is over
    assert not w.unpinned and calls == []
    w._check_contention()                    # contended
    w._check_contention()                    # and again: another task shares the CPU
    assert w.unpinned and calls == ["unpin"] and "unpinned" in said[0]
    a, b = socket.socketpair()
    try:
        p = select.poll()
        p.register(a, select.POLLIN)
        b.send(b"x")
        assert w.wait(p, 1.0) is True and w.spins == 0  # blocks, never spins again
    finally:
        a.close()
        b.close()


def test_a_process_at_a_real_time_priority_never_spins():
    # the vehicle processes' wait on a CPU of their own: a spin wait, unless the process runs in a real-time class
    # (a spinning SCHED_FIFO thread keeps its CPU from every other vehicle's processes and from its own Zenoh
    # threads); asked in a child, whose class is its own: FIFO where this machine permits it, else the class stays
    # normal and only the normal half is shown
    code = ("import argparse; from l1quad import procs, sched; "
            "vp = procs.VehicleProcess('t', argparse.Namespace(cpu=%d, realtime=True)); before = vp.spin_wait(); "
            "got = sched.realtime(); print(type(before).__name__, sched.real_time_class(), got.split()[0], "
            "vp.spin_wait())" % sorted(os.sched_getaffinity(0))[0])
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    before, rt, got, after = out.stdout.split()
    assert before == "SpinWait"  # normal class, a CPU of its own: it spins
    assert rt == str(got == "SCHED_FIFO")
    assert after == ("None" if got == "SCHED_FIFO" else "SpinWait")
