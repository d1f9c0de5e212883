"""The autopilot's fast path (`autopilot.steady`): a batch's vehicles in a steady flight stepped together fly, bit for
bit, what each flies alone on the per-vehicle path; a vehicle leaves it with its commander's state as that path
would have written it. Oracle: the per-vehicle path itself (a batch of one never takes the fast path)."""
from __future__ import annotations

import numpy as np

from ground.campaign import batch
from ground import scenario as scen


def _flights(sc, seeds):
    rec, end, _ = batch.fly(sc, "l1-nftstc", seeds, full=True)
    return [rec.arrays(i, int(end[i])) for i in range(len(seeds))]


def test_a_batch_on_the_fast_path_flies_each_vehicle_as_alone():
    # the wind scenario: every vehicle its own turbulence, so the vehicles' states differ while they share the
    # reference; the tilt and estimate checks of the kernel see different values per vehicle
    sc = scen.load("wind", [], duration_s=3.0)
    seeds = [1, 2, 3]
    together = _flights(sc, seeds)
    for seed, (truth, control) in zip(seeds, together):
        alone_truth, alone_control = _flights(sc, [seed])[0]
        np.testing.assert_array_equal(truth, alone_truth)  # the plant's every state, to the last bit
        np.testing.assert_array_equal(control, alone_control)


def test_the_fast_path_takes_the_steady_vehicles_and_gives_back_their_state():
    sc = scen.load("circle", [], duration_s=1.0)
    seen = {}

    def script(k, sim, ap):
        if k == 0:
            for v in ap.vehicles:
                v.commander.arm(None)
                v.commander.start_mission()
        if k == sc.sim.steps - 1:
            seen["fast"] = ap.fast.fast.copy()
            c = ap.vehicles[1].commander
            seen["pos"], seen["estimate"] = c.pos, ap.estimate[1, 0:3].tolist()  # the read brings it back
            seen["after"] = ap.fast.fast[1]

    batch.fly(sc, "stc", [1, 2], script=script)
    assert seen["fast"].all()  # both flying the shared circle: on the fast path
    # the commander's position is the measurement of its last step, which the estimate still is (the script runs
    # before this period's ODOMETRY)
    assert seen["pos"] == tuple(seen["estimate"])
    assert not seen["after"]
