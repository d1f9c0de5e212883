"""Where and how the simulator and the autopilot run: CPU pinning and real-time priority (Linux; elsewhere, or
without the permission, each call does nothing and says so).

* `pin_self(cpu)`: the calling process (and the threads it starts afterwards, e.g. Zenoh's) on one CPU. Lockstep
  runs pin the simulator and the autopilot to two different CPUs (`cpu_pair`): each keeps its caches and
  neither is moved around by the scheduler's wake-up balancing, while the other's half of the round trip and its
  own telemetry and logging overlap on the other core (`l1quad run`, `l1quad sitl`).
* `realtime()`: SCHED_FIFO for the calling thread when permitted (root or CAP_SYS_NICE, or an RLIMIT_RTPRIO),
  else the lowest nice value permitted: what flight software does on Linux so that other load on the machine
  does not delay the 100 Hz loop. Call it after the helper threads are started (Zenoh's stay in the normal
  class). Real-time runs only: a lockstep run as fast as possible must not take the machine from everyone else.
* `SpinWait`: how a pinned process waits for its peer's message in lockstep: polling without blocking for up to
  a millisecond, then blocking, with a backoff when spinning does not pay (see the class); never at a real-time
  priority (`real_time_class`), where a spinning thread keeps its CPU from every thread of its priority and below.
Measured effects are in benchmarks/lockstep.py and benchmarks/realtime.py (--no-pin, --no-rt compare).
"""
from __future__ import annotations

import os
import time

FIFO_PRIORITY = 10  # low among real-time priorities: above every normal task, below the kernel's own threads


def cpu_pair(seed: int | None = None):
    """Two different CPUs of this process's allowed set for (simulator, autopilot), or None when there are fewer
    than two. Chosen by `seed` (default: our process id), so that parallel runs spread over a larger machine."""
    try:
        cpus = sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return None
    if len(cpus) < 2:
        return None
    i = (os.getpid() if seed is None else seed) * 2 % len(cpus)
    return cpus[i], cpus[(i + 1) % len(cpus)]


_UNPINNED: set | None = None  # the CPUs allowed before pin_self


def pin_self(cpu: int) -> bool:
    """Run this process on `cpu` from now on; False (and nothing changed) where that is not possible."""
    global _UNPINNED
    try:
        before = os.sched_getaffinity(0)
        os.sched_setaffinity(0, {int(cpu)})
    except (AttributeError, OSError, ValueError):
        return False
    _UNPINNED = _UNPINNED or before
    return True


def unpin_self() -> bool:
    """The calling thread back on the CPUs it had before pin_self; False when it was not pinned."""
    if not _UNPINNED:
        return False
    try:
        os.sched_setaffinity(0, _UNPINNED)
        return True
    except OSError:
        return False


def run_delay_ns() -> int | None:
    """Nanoseconds the calling thread has spent runnable but waiting for a CPU (Linux schedstat), or None."""
    try:
        with open("/proc/thread-self/schedstat") as fh:
            return int(fh.read().split()[1])
    except (OSError, ValueError, IndexError):
        return None


def realtime(priority: int = FIFO_PRIORITY) -> str:
    """Raise the calling thread's scheduling class as far as permitted; returns what it got ('SCHED_FIFO 10',
    'nice -10', 'normal')."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return f"SCHED_FIFO {priority}"
    except (AttributeError, OSError, ValueError):
        pass
    for nice in (-10, -5, -1):
        try:
            os.setpriority(os.PRIO_PROCESS, 0, nice)
            return f"nice {nice}"
        except (AttributeError, OSError):
            continue
    return "normal"


def real_time_class() -> bool:
    """True when the calling thread runs in a real-time scheduling class (SCHED_FIFO or SCHED_RR)."""
    try:
        return os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR)
    except (AttributeError, OSError):
        return False


def add_args(p) -> None:
    """--cpu and --realtime of the simulator and the autopilot (an argparse parser)."""
    g = p.add_argument_group("scheduling")
    g.add_argument("--cpu", type=int, metavar="N", help="run on CPU N only (l1quad run: two CPUs, one each)")
    g.add_argument("--realtime", action="store_true",
                   help="real-time priority for the loop (SCHED_FIFO where permitted, else a lower nice value)")


def child_args(process: int, realtime_: bool = False, pair=None) -> list[str]:
    """The scheduling arguments of the simulator (process 0) or the autopilot (process 1) of one run: the
    CPU of `pair` (default `cpu_pair()`; an empty pair pins nothing), and --realtime when asked."""
    pair = cpu_pair() if pair is None else pair
    out = ["--cpu", str(pair[process])] if pair else []
    return out + (["--realtime"] if realtime_ else [])


SPIN_S = 0.001  # lockstep: the peer's answer comes within ~100-300 us of work
SPIN_BACKOFF_MAX = 1024  # waits
CONTENTION_CHECK = 256   # waits between two looks at the run-queue delay (about 25 ms of lockstep)
CONTENDED_SHARE = 1 / 3  # of the wall time spent waiting for our CPU: another task shares it (one sharing it evenly
                         # takes half; a lockstep run on an otherwise idle machine sees 0-24 %, its bursts included)
CONTENDED_LOOKS = 2      # consecutive contended looks before unpinning: a burst (the ground scoring a run, a
                         # collection) is over by the next look, a task that shares the CPU is not


class SpinWait:
    """Wait for a socket by polling it without blocking for up to `limit_s` first, then blocking (adaptive).

    In lockstep each process waits a fraction of a millisecond per step for the other; blocking, the waiting vCPU
    halts and waking it costs more than the wait itself on a virtual machine (benchmarks/lockstep.py compares
    the two). Spinning only pays when the two processes have a CPU each (pinned): on a shared CPU it would
    take the time the peer needs to answer, so the processes use it only with --cpu. A spin that ends without
    data (a peer on a slower cadence: real time, the start gate; or other load taking the peer's CPU, when a
    sleeping waiter gets the CPU back sooner than a spinning one) makes the next waits block, twice as many
    after each such spin up to SPIN_BACKOFF_MAX, half as many after each spin that got its data.

    Every CONTENTION_CHECK waits it looks at how long this thread waited for its CPU: beyond CONTENDED_SHARE of
    the time at CONTENDED_LOOKS looks in a row, some other task shares the pinned CPU (with one CPU hog on a
    2-core machine, the process pinned beside it runs at half speed while both unpinned processes would take turns
    on the free core), so it unpins the process (`unpin_self`) and never spins again: from then on it waits as an
    unpinned process does. `log`, when given, is told so."""

    def __init__(self, limit_s: float = SPIN_S, log=None):
        self.limit = limit_s
        self.log = log
        self.spins = 0       # waits answered while spinning
        self.misses = 0      # spins that ended without data
        self.unpinned = False
        self._skip = 0       # waits to block before spinning again
        self._penalty = 1
        self._waits = 0
        self._mark = None    # (perf_counter_ns, run delay ns) at the last check
        self._contended = 0  # contended looks in a row

    def _check_contention(self) -> None:
        now, delay = time.perf_counter_ns(), run_delay_ns()
        if delay is None:
            return
        if self._mark is not None and delay - self._mark[1] > CONTENDED_SHARE * (now - self._mark[0]):
            self._contended += 1
        else:
            self._contended = 0
        if self._contended >= CONTENDED_LOOKS:
            self.unpinned = True
            unpin_self()
            if self.log is not None:
                self.log(f"{100 * (delay - self._mark[1]) / (now - self._mark[0]):.0f} % of the time waiting for "
                         "the CPU: another task shares it; unpinned, no more spinning")
        self._mark = (now, delay)

    def wait(self, poller, timeout_s: float | None) -> bool:
        """`poller.poll` (a select.poll of one socket) within timeout_s seconds (None: no limit): True when ready."""
        perf = time.perf_counter
        t0 = perf()
        self._waits += 1
        if self._waits % CONTENTION_CHECK == 0 and not self.unpinned:
            self._check_contention()
        if self._skip or self.unpinned:
            self._skip = max(0, self._skip - 1)
        else:
            end = t0 + (self.limit if timeout_s is None else min(self.limit, timeout_s))
            poll = poller.poll
            while True:
                if poll(0):
                    self.spins += 1
                    self._penalty = max(1, self._penalty >> 1)
                    return True
                if perf() >= end:
                    break
            self.misses += 1
            self._skip = self._penalty
            self._penalty = min(2 * self._penalty, SPIN_BACKOFF_MAX)
        if timeout_s is None:
            return bool(poller.poll())
        return bool(poller.poll(max(timeout_s - (perf() - t0), 0.0) * 1000.0))
