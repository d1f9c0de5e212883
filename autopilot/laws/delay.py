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


S_COUNT, S_HEAD, S_ANSWERS, S_IGNORED, S_PERIODS = range(5)  # a bank's state columns per vehicle (int64)


@njit(cache=True)
def _add(i, tc1, ts1, now_us, rtts, state, ts_us, lag, max_periods):
    """A TIMESYNC message (tc1, ts1 ns) of vehicle i at its time now_us: an answer (tc1 != 0) not from the future
    adds its round trip to the vehicle's window (a ring of the last w, oldest at S_HEAD) and sets its periods. True
    when it added a sample."""
    if tc1 == 0:
        return False
    rtt_us = now_us - ts1 / 1000.0
    if rtt_us < 0.0:
        state[i, S_IGNORED] += 1
        return False
    w = rtts.shape[1]
    c, h = state[i, S_COUNT], state[i, S_HEAD]
    rtts[i, (h + c) % w] = rtt_us
    if c < w:
        state[i, S_COUNT] = c + 1
    else:
        state[i, S_HEAD] = (h + 1) % w
    state[i, S_ANSWERS] += 1
    n = int(_median(rtts[i], state[i, S_COUNT]) / ts_us + 0.5) - lag  # (the median does not depend on the order)
    state[i, S_PERIODS] = min(max(n, 0), max_periods)
    return True


@njit(cache=True)
def _add_all(who, tc1, ts1, now_us, rtts, state, ts_us, lag, max_periods):
    """`_add` of the messages j in order, message j vehicle who[j]'s; whether each added a sample."""
    out = np.zeros(who.shape[0], dtype=np.bool_)
    for j in range(who.shape[0]):
        out[j] = _add(who[j], tc1[j], ts1[j], now_us[j], rtts, state, ts_us, lag, max_periods)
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
        self.state = np.zeros((n, 5), dtype=np.int64)
        self.state[:, S_PERIODS] = -1
        # views of the state: answers added, messages ignored (from the future), periods (-1 before an answer)
        self.answers, self.ignored, self.periods = (self.state[:, c] for c in (S_ANSWERS, S_IGNORED, S_PERIODS))

    @staticmethod
    def request(now_us: int) -> tuple[int, int]:
        """(tc1, ts1) of a TIMESYNC request sent at now_us: tc1 = 0, ts1 the time in nanoseconds."""
        return 0, int(now_us) * 1000

    def on_timesync(self, who, tc1, ts1, now_us) -> np.ndarray:
        """TIMESYNC messages received, in order: message j (tc1[j], ts1[j] in ns) by vehicle who[j] at its time
        now_us[j] (int64 arrays). Answers to our requests add round trips; requests from the other side and answers
        from the future are ignored. True for each message that added a sample."""
        return _add_all(who, tc1, ts1, now_us, self.rtts_us, self.state, self.ts_us, self.reply_lag, self.max_periods)

    def on_one(self, i: int, tc1: int, ts1: int, now_us: int) -> bool:
        """`on_timesync` of one message (vehicle i's): True when it added a sample."""
        return _add(i, tc1, ts1, now_us, self.rtts_us, self.state, self.ts_us, self.reply_lag, self.max_periods)


class LoopDelayEstimator:
    """One vehicle's `LoopDelayBank`, a message at a time."""

    def __init__(self, ts_s: float, window: int = 15, max_periods: int = NBUF - 1, reply_lag_periods: int = 0):
        self.bank = LoopDelayBank(ts_s, 1, window, max_periods, reply_lag_periods)

    request = staticmethod(LoopDelayBank.request)

    def on_timesync(self, tc1: int, ts1: int, now_us: int) -> bool:
        """A TIMESYNC received at now_us (autopilot clock): True when it added a round trip (`LoopDelayBank`)."""
        return self.bank.on_one(0, tc1, ts1, now_us)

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
