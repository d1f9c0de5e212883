"""The loop delay of the simulator link, measured: the compensated delay the robust profile needs (`C_DELAY`).

The robust profile predicts the state to the time its command will act, D_up + D_down control periods after the
measurement it answers (`autopilot.laws.control`). That delay is measured on the link with MAVLink's time
synchronization (TIMESYNC, as PX4 does): the autopilot sends a request with `tc1 = 0` and its own time in `ts1`;
the simulator answers with its time in `tc1` and `ts1` echoed; the round trip is the autopilot's time when the
answer arrives minus the echoed `ts1`. On the autopilot's vehicle clock (the time of the latest sensor message it
handled), a request sent while answering the measurement of step k reaches the simulator D_down periods later and
its answer comes back with the sensor message of that step, which the autopilot sees D_up periods later still: in
lockstep the round trip is exactly (D_up + D_down) T_s, whatever the simulator's speed.

`LoopDelayBank` keeps each vehicle's last `window` round trips and reports their median in whole periods (jitter makes
single round trips longer or shorter by a period; losses only make samples fewer), less `reply_lag_periods`: on
our simulator link the answer rides in the sensor bundle after the step at which the request arrived (a request
that arrives with the command of step k, which acts over period k, is answered in bundle k + 1: one period of round
trip with no delay at all; `autopilot.flight` says 1). Pure, no clocks or sockets.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from autopilot.laws.layout import NBUF


@njit(cache=True)
def _median(q, m):
    """statistics.median of q[:m] (m >= 1): the middle value, or the mean of the two middle ones."""
    d = np.sort(q[:m])
    h = m // 2
    return d[h] if m % 2 == 1 else (d[h - 1] + d[h]) / 2


@njit(cache=True)
def _on_timesync(who, tc1, ts1, now_us, rtts, count, head, answers, ignored, periods, ts_us, lag, max_periods):
    """The TIMESYNC messages j, in order, each of estimator who[j] (the bank's arrays, `LoopDelayBank`): an answer
    (tc1 != 0) not from the future adds its round trip to the estimator's window and sets its periods. out[j]:
    True when message j added a sample."""
    out = np.zeros(who.shape[0], dtype=np.bool_)
    w = rtts.shape[1]
    for j in range(who.shape[0]):
        if tc1[j] == 0:
            continue
        i = who[j]
        rtt_us = now_us[j] - ts1[j] / 1000.0
        if rtt_us < 0.0:
            ignored[i] += 1
            continue
        rtts[i, (head[i] + count[i]) % w] = rtt_us  # a ring of the last w round trips, oldest at head
        if count[i] < w:
            count[i] += 1
        else:
            head[i] = (head[i] + 1) % w
        answers[i] += 1
        n = int(_median(rtts[i], count[i]) / ts_us + 0.5) - lag  # (the median does not depend on the ring's order)
        periods[i] = min(max(n, 0), max_periods)
        out[j] = True
    return out


class LoopDelayBank:
    """D_up + D_down in control periods, from TIMESYNC round trips timed on the autopilot's clock (us), for n
    vehicles: each one's last `window` round trips (its window) and their median in whole periods less
    `reply_lag_periods`, within [0, max_periods]. `periods[i]` is -1 before vehicle i's first answer."""

    def __init__(self, ts_s: float, n: int = 1, window: int = 15, max_periods: int = NBUF - 1,
                 reply_lag_periods: int = 0):
        if not ts_s > 0.0:
            raise ValueError(f"ts_s = {ts_s}: the control period must be positive")
        if window < 1:
            raise ValueError(f"window = {window}: keep at least one round trip")
        self.ts_us = ts_s * 1e6
        self.max_periods = max_periods
        self.reply_lag = reply_lag_periods
        self.rtts_us = np.zeros((n, window))
        self.count = np.zeros(n, dtype=np.int64)
        self.head = np.zeros(n, dtype=np.int64)
        self.answers = np.zeros(n, dtype=np.int64)
        self.ignored = np.zeros(n, dtype=np.int64)
        self.periods = np.full(n, -1, dtype=np.int64)

    @staticmethod
    def request(now_us: int) -> tuple[int, int]:
        """(tc1, ts1) of a TIMESYNC request sent at now_us: tc1 = 0, ts1 the time in nanoseconds."""
        return 0, int(now_us) * 1000

    def on_timesync(self, who, tc1, ts1, now_us) -> np.ndarray:
        """TIMESYNC messages received, in order: message j (tc1[j], ts1[j] in ns) by vehicle who[j] at its time
        now_us[j] (int64 arrays). Answers to our requests add round trips; requests from the other side and answers
        from the future are ignored. True for each message that added a sample."""
        return _on_timesync(who, tc1, ts1, now_us, self.rtts_us, self.count, self.head, self.answers, self.ignored,
                            self.periods, self.ts_us, self.reply_lag, self.max_periods)


class LoopDelayEstimator:
    """One vehicle's `LoopDelayBank`, a message at a time."""

    def __init__(self, ts_s: float, window: int = 15, max_periods: int = NBUF - 1, reply_lag_periods: int = 0):
        self.bank = LoopDelayBank(ts_s, 1, window, max_periods, reply_lag_periods)
        self._who, self._msg = np.zeros(1, dtype=np.int64), np.zeros((3, 1), dtype=np.int64)

    request = staticmethod(LoopDelayBank.request)

    def on_timesync(self, tc1: int, ts1: int, now_us: int) -> bool:
        """A TIMESYNC received at now_us (autopilot clock): True when it added a round trip (`LoopDelayBank`)."""
        msg = self._msg
        msg[0, 0], msg[1, 0], msg[2, 0] = tc1, ts1, now_us
        return bool(self.bank.on_timesync(self._who, msg[0], msg[1], msg[2])[0])

    @property
    def periods(self) -> int | None:
        """The median round trip in whole control periods less the reply's lag, within [0, max_periods]; None before
        the first answer."""
        p = int(self.bank.periods[0])
        return None if p < 0 else p

    @property
    def answers(self) -> int:
        return int(self.bank.answers[0])

    @property
    def ignored(self) -> int:
        return int(self.bank.ignored[0])
