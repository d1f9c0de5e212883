"""The loop delay of the simulator link, measured: the compensated delay the robust profile needs (`C_DELAY`).

The robust profile predicts the state to the time its command will act, D_up + D_down control periods after the
measurement it answers (`autopilot.laws.control`). That delay is measured on the link with MAVLink's time
synchronization (TIMESYNC, as PX4 does): the autopilot sends a request with `tc1 = 0` and its own time in `ts1`;
the simulator answers with its time in `tc1` and `ts1` echoed; the round trip is the autopilot's time when the
answer arrives minus the echoed `ts1`. On the autopilot's vehicle clock (the time of the latest sensor message it
handled), a request sent while answering the measurement of step k reaches the simulator D_down periods later and
its answer comes back with the sensor message of that step, which the autopilot sees D_up periods later still: in
lockstep the round trip is exactly (D_up + D_down) T_s, whatever the simulator's speed.

`LoopDelayEstimator` keeps the last `window` round trips and reports their median in whole periods (jitter makes
single round trips longer or shorter by a period; losses only make samples fewer), less `reply_lag_periods`: on
our simulator link the answer rides in the sensor bundle after the step at which the request arrived (a request
that arrives with the command of step k, which acts over period k, is answered in bundle k + 1: one period of round
trip with no delay at all; `autopilot.flight` says 1). Pure, no clocks or sockets.
"""
from __future__ import annotations

import statistics
from collections import deque

from autopilot.laws.layout import NBUF


class LoopDelayEstimator:
    """D_up + D_down in control periods from TIMESYNC round trips timed on the autopilot's clock (us)."""

    def __init__(self, ts_s: float, window: int = 15, max_periods: int = NBUF - 1, reply_lag_periods: int = 0):
        if not ts_s > 0.0:
            raise ValueError(f"ts_s = {ts_s}: the control period must be positive")
        if window < 1:
            raise ValueError(f"window = {window}: keep at least one round trip")
        self.ts_us = ts_s * 1e6
        self.max_periods = max_periods
        self.reply_lag = reply_lag_periods
        self.rtts_us: deque = deque(maxlen=window)
        self.answers = self.ignored = 0
        self._periods = None  # `periods` of the round trips held (read every control period, changed per answer)

    @staticmethod
    def request(now_us: int) -> tuple[int, int]:
        """(tc1, ts1) of a TIMESYNC request sent at now_us: tc1 = 0, ts1 the time in nanoseconds."""
        return 0, int(now_us) * 1000

    def on_timesync(self, tc1: int, ts1: int, now_us: int) -> bool:
        """A TIMESYNC received at now_us (autopilot clock): an answer (tc1 != 0) to one of our requests adds a round
        trip; requests from the other side and answers from the future are ignored. True when a sample was added."""
        if tc1 == 0:
            return False
        rtt_us = now_us - ts1 / 1000.0
        if rtt_us < 0.0:
            self.ignored += 1
            return False
        q = self.rtts_us
        unchanged = len(q) == q.maxlen and q[0] == rtt_us and self._periods is not None  # the same sample replaced
        q.append(rtt_us)
        self.answers += 1
        if not unchanged:  # in lockstep every round trip is the same: the median is taken once
            n = int(statistics.median(q) / self.ts_us + 0.5) - self.reply_lag
            self._periods = min(max(n, 0), self.max_periods)
        return True

    @property
    def periods(self) -> int | None:
        """The median round trip in whole control periods less the reply's lag, within [0, max_periods]; None before
        the first answer."""
        return self._periods
