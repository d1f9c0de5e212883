"""The ground campaign (ground.campaign.groundcampaign) in small: every law and both profiles through whole seeded
cycles on the contact ground in light wind, on the batch engine; the full campaign is benchmarks/ground.py."""
from __future__ import annotations

import pytest

from autopilot.laws.params import CONTROLLERS
from ground.campaign import groundcampaign as gc

TS = 0.01
SEEDS = (2, 4)  # seed 2 lands where its leg ends; seed 4 waits past COM_DISARM_PRFLT first, then returns (RTL)


def test_the_seeds_cover_both_endings_and_the_preflight_disarm():
    cycles = [gc.draw_cycle(s) for s in SEEDS]
    assert cycles[0].wait_s < 10.0 < cycles[1].wait_s
    assert (cycles[0].rtl, cycles[1].rtl) == (False, True)


@pytest.mark.parametrize("profile", ["paper", "robust"])
@pytest.mark.parametrize("law", CONTROLLERS)
def test_every_cycle_lands_level_where_it_stopped_and_disarms_on_time(law, profile):
    cycles = gc.run(law, profile, SEEDS)
    for c in cycles:
        assert c.finished, (c.seed, c.phase)
        assert not c.flipped
        assert c.max_ground_tilt_deg < 5.0
        assert c.max_ground_drift_m < 0.1
        kinds = [k for k, _ in c.disarm_late_s]
        assert kinds.count("land") == 1 and kinds.count("preflight") == (2 if c.wait_s > 10.0 else 1)
        for _, late in c.disarm_late_s:  # at the first control step at or after the parameter's time
            assert -1e-9 <= late < TS  # (vehicle times are sums of whole microseconds: a rounding at most)
    s = gc.summary(cycles)
    assert s["flips"] == 0 and s["finished"] == len(SEEDS)
