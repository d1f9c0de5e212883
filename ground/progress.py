"""Progress bars of long runs and campaigns (tqdm), on stderr.

A bar is drawn only when stderr is a terminal (tqdm's `disable=None`), so logs and pipes get no carriage-return
updates; `close(done)` moves it to the count finally reached before it closes (100 % when the run completed).
"""
from __future__ import annotations

import sys

from tqdm import tqdm


class Progress:
    """A bar over `total` units (`unit`: "step", "vehicle-step", ...); call it with an increment, or `update_to`
    with the count reached."""

    def __init__(self, total: int, label: str, unit: str = "step", file=None):
        self.bar = tqdm(total=max(1, int(total)), desc=label, unit=unit, unit_scale=True, file=file or sys.stderr,
                        disable=None, leave=True, dynamic_ncols=True, mininterval=0.2)

    def __call__(self, inc: int) -> None:
        self.bar.update(int(inc))

    def update_to(self, done: int, total: int | None = None) -> None:
        """Move the bar to `done` of `total` (the total may change, e.g. a run that ends early)."""
        if total is not None and total > 0 and total != self.bar.total:
            self.bar.total = total
        self.bar.update(max(0, int(done) - self.bar.n))

    def close(self, done: int | None = None, total: int | None = None) -> None:
        """Close the bar, first moved to `done` of `total` when given (the last update of a run comes before its
        end: a run that completed ends at 100 %, one that diverged where it stopped)."""
        if done is not None:
            self.update_to(done, total)
        self.bar.close()
