"""The soak of issue #5 at full size: the wind scenario across the processes with the simulator link at 5 % loss
and 20 ms latency, while 100,000 hostile datagrams hit a GCS link of the vehicle.

Properties: the flight completes (every step, no process dies, not diverged); every hostile datagram is accounted
for exactly (received + dropped by the kernel = sent; each received one counted once as bad, unknown or a refused
message); and the flood changes nothing in the flight: lockstep makes the run deterministic, so its ISE equals
the same flight without the flood to the last digit (flown in-process: the processes' flight, bit for bit, as
tests/test_inprocess.py checks with the same faults).
"""
from __future__ import annotations

import pytest

from ground.campaign import inprocess
from ground import run as grun, scenario as scen
from testing.soak import run_soak

pytestmark = pytest.mark.integration
SETS = ("faults.sim_link.loss=0.05", "faults.sim_link.latency_ms=20")


def test_soak_flood_and_lossy_sim_link(tmp_path):
    fig, row = run_soak(tmp_path, datagrams=100_000, rate_hz=20_000.0, speed=10.0, sets=SETS)
    assert fig["hostile_error"] is None and fig["hostile_sent"] == 100_000
    # the flight completed, with the impaired link really impaired
    up = fig["sim_link"]["up"]
    assert fig["flight_samples"] == 9000 - up["in_flight_at_end"] and not fig["diverged"]  # the last bundles
    assert 0.03 < up["dropped"] / up["offered"] < 0.07 and up["delayed"] > 0.9 * up["sent"]
    # every hostile datagram accounted for
    assert fig["received"] + fig["kernel_dropped"] == fig["hostile_sent"]
    counted = fig["counted_bad"] + fig["counted_unknown"] + fig["counted_messages"]
    assert counted == fig["received"]
    assert fig["counted_bad"] + fig["counted_unknown"] <= fig["sent_corrupt"]
    assert fig["counted_messages"] <= fig["sent_absurd"]
    assert fig["received"] > 0  # how many the kernel drops depends on the load of the machine; all are counted
    # and none of it touched the flight
    sc = scen.load("wind", sets=list(SETS))
    truth, control, summ = inprocess.run(sc, fig["controller"])
    quiet = grun.score_run(sc, fig["controller"], truth, control, summ["status"])
    assert row["ise"] == quiet["ise"] and row["iae"] == quiet["iae"]
