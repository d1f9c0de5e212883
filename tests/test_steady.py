"""The autopilot's fast path (`autopilot.fastpath.steady`): the vehicles in a steady flight stepped together fly,
bit for bit, what each flies alone on the per-vehicle path; a vehicle leaves it with its commander's state as that path
would have written it, and on a change of its configuration. Oracle: the per-vehicle path itself
(`batch.fly(..., steady=False)`)."""
from __future__ import annotations

import functools

import numpy as np
import pytest

from autopilot.flight import Autopilot
from autopilot.gcs.server import GcsServer
from autopilot.laws.params import ControllerParams
from autopilot.fastpath import steady
from autopilot.fastpath.steady import L_TILT
from ground.campaign import batch
from ground.missions import scenario_plans
from ground import scenario as scen


def _flights(sc, seeds, controller="l1-nftstc", steady=True, script=None):
    rec, end, _ = batch.fly(sc, controller, seeds, full=True, steady=steady, script=script)
    return [rec.arrays(i, int(end[i])) for i in range(len(seeds))]


def test_a_batch_on_the_fast_path_flies_each_vehicle_as_alone():
    # the wind scenario: every vehicle its own turbulence, so the vehicles' states differ while they share the
    # reference; the tilt and estimate checks of the kernel see different values per vehicle
    sc = scen.load("wind", [], duration_s=3.0)
    seeds = [1, 2, 3]
    together = _flights(sc, seeds)
    for seed, (truth, control) in zip(seeds, together):
        alone_truth, alone_control = _flights(sc, [seed], steady=False)[0]
        np.testing.assert_array_equal(truth, alone_truth)  # the plant's every state, to the last bit
        np.testing.assert_array_equal(control, alone_control)


def _ground(fast_steps):
    """A script playing the ground: arm and start the mission at step 1 (after the first ODOMETRY); notes at every
    step whether the vehicle was on the fast path."""
    def script(k, sim, ap):
        if k == 1:
            c = ap.vehicles[0].commander
            c.arm(None)
            c.start_mission()
        fast_steps.append(bool(ap.fast.fast[0]))
    return script


@pytest.mark.parametrize("name, controller, sets, shared", [
    ("circle", "l1-nftstc", [], True), ("wind", "l1-stc", ["autopilot.profile=robust"], True),
    ("damage", "nftstc", [], True),
    # the guided reference of the avoidance looks at the vehicle: its own, never on the fast path
    ("avoidance", "l1-nftstc", ["autopilot.profile=robust"], False)])
def test_one_vehicle_on_the_fast_path_flies_as_on_the_per_vehicle_path(name, controller, sets, shared):
    # the in-process run is a batch of one no ground station watches: it takes the fast path
    sc = scen.load(name, sets, duration_s=4.0)
    (truth, control), = _flights(sc, [sc.seed], controller)
    (ref_truth, ref_control), = _flights(sc, [sc.seed], controller, steady=False)
    np.testing.assert_array_equal(truth, ref_truth)
    np.testing.assert_array_equal(control, ref_control)
    fast, slow = [], []
    (truth, control), = _flights(sc, [sc.seed], controller, script=_ground(fast))
    (ref_truth, ref_control), = _flights(sc, [sc.seed], controller, steady=False, script=_ground(slow))
    np.testing.assert_array_equal(truth, ref_truth)
    np.testing.assert_array_equal(control, ref_control)
    assert not any(slow)
    # a timed mission's reference is shared and never looks at the vehicle: the flight is steady most of the time
    assert (sum(fast) > len(fast) // 2) if shared else not any(fast)


def test_a_parameter_change_takes_the_vehicle_off_the_fast_path():
    assert not Autopilot(ControllerParams()).fast.on  # one vehicle: off unless asked for (the process asks, watched)
    sc = scen.load("circle", [], duration_s=3.0)

    def ground(seen):
        server = []

        def script(k, sim, ap):
            if k == 0:  # PARAM_SET's handler, with the scenario's parameters as a ground station sets them
                server.append(GcsServer([("127.0.0.1", 9)], ap, log=lambda s: None))
                for name, value in scenario_plans(sc)[2].items():
                    assert server[0].params.set(name, value)[0]
            if k == 1:
                c = ap.vehicles[0].commander
                c.arm(None)
                c.start_mission()
            s = server[0]
            if k == 150:
                seen["before"] = bool(ap.fast.fast[0])
                ok, _ = s.params.set("FD_FAIL_TILT", 30.0)
                seen["after"] = (ok, bool(ap.fast.fast[0]))
            if k == 152:
                seen["again"] = (bool(ap.fast.fast[0]), float(ap.fast.limits[0, L_TILT]))
                ok, _ = s.params.set("TR_K1", 1.1 * s.params.get("TR_K1"))  # the law's: at the next step
                s.before_step(sim.time_usec)
                seen["law"] = (ok, bool(ap.fast.fast[0]))
            if k == sc.sim.steps - 1:
                s.close()
        return script

    seen = {}
    (truth, control), = _flights(sc, [sc.seed], "l1-nftstc", script=ground(seen))
    assert seen["before"] and seen["after"] == (True, False)
    assert seen["again"] == (True, 30.0)  # back on it after one per-vehicle step, with the new limit
    assert seen["law"] == (True, False)
    (ref_truth, ref_control), = _flights(sc, [sc.seed], "l1-nftstc", steady=False, script=ground({}))
    np.testing.assert_array_equal(truth, ref_truth)
    np.testing.assert_array_equal(control, ref_control)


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


def test_vehicles_tilted_beyond_the_tilt_limit_stay_on_the_fast_path_and_fly_as_alone(monkeypatch):
    # the paper profile's L1-NFTSTC flies every seed only up to 1 sigma1 of ODOMETRY noise: at 3 sigma1 its
    # vehicles tilt past FD_FAIL_TILT (60 deg) again and again, the tilt detector counting, tripping (a warning)
    # and resetting; the kernel steps its counting, and only the steps that trip it go per vehicle
    from autopilot.failsafe import Failsafes
    from ground.research.robustness import case_sets
    sc = scen.load("wind", case_sets(noise_k=3), duration_s=12.0)
    seeds = [1, 2, 3]
    said, per_vehicle = [], []
    act, reference = Failsafes._act, Autopilot._vehicle_reference
    monkeypatch.setattr(Failsafes, "_act", lambda self, t, what, *a: (said.append((t, what)), act(self, t, what, *a)))
    monkeypatch.setattr(Autopilot, "_vehicle_reference", lambda self, *a: (per_vehicle.append(1), reference(self, *a)))
    together = _flights(sc, seeds)
    fast_said, fast_steps = sorted(said), len(per_vehicle)
    said.clear()
    alone = _flights(sc, seeds, steady=False)
    for (truth, control), (ref_truth, ref_control) in zip(together, alone):
        np.testing.assert_array_equal(truth, ref_truth)  # to the last bit
        np.testing.assert_array_equal(control, ref_control)
    assert fast_said == sorted(said) and any(what == "tilt" for _, what in said)  # the same trips, at the same steps
    assert fast_steps < 0.05 * sum(len(t) for t, _ in together)  # off the fast path only around a trip


@pytest.mark.parametrize("kept", [steady.HISTORY_KEPT, 1])
def test_vehicles_whose_bundles_are_lost_stay_on_the_fast_path_and_fly_as_alone(monkeypatch, kept):
    # 5 % of the bundles lost, 20 ms each way: a vehicle whose bundle is lost does not step in that period; it
    # stays on the fast path with its own last reference sample while its group samples on. kept=1: the group
    # keeps one sample back, so such a vehicle leaves the fast path when the group cuts its history (its state
    # written back from what the fast path held) and is admitted again after a per-vehicle step
    from ground.research.robustness import case_sets
    monkeypatch.setattr(steady, "HISTORY_KEPT", kept)
    sc = scen.load("wind", case_sets(latency_ms=20, loss=0.05), duration_s=6.0)
    seeds = [1, 2, 3, 4, 5, 6]
    per_vehicle = []
    reference = Autopilot._vehicle_reference
    monkeypatch.setattr(Autopilot, "_vehicle_reference", lambda self, *a: (per_vehicle.append(1), reference(self, *a)))
    together = _flights(sc, seeds)
    fast_steps = len(per_vehicle)
    alone = _flights(sc, seeds, steady=False)
    for (truth, control), (ref_truth, ref_control) in zip(together, alone):
        np.testing.assert_array_equal(truth, ref_truth)  # to the last bit
        np.testing.assert_array_equal(control, ref_control)
    steps = sum(len(t) for t, _ in together)
    if kept == 1:  # each loss costs a per-vehicle step, as it did before the vehicles stayed
        assert fast_steps > 0.02 * steps  # (120 of 3600 here)
    else:  # the ground phase before the flight and the takeoff's end, per vehicle; nothing for the losses
        assert fast_steps < 0.01 * steps  # (22 of 3600 here, 193 before they stayed)


def _watch(monkeypatch):
    """The batch's autopilot built as the process builds its own: watched (`autopilot.fastpath.steady`)."""
    monkeypatch.setattr(batch, "Autopilot", functools.partial(Autopilot, watched=True))


def _watched_ground(seen, every):
    """A script playing the ground station of a watched vehicle: arms and starts at step 1; every `every` periods
    reads what the streams and the flight log read (the commander's measurement and reference, the battery), and
    notes whether the vehicle is on the fast path before and after the read."""
    def script(k, sim, ap):
        v = ap.vehicles[0]
        c = v.commander
        if k == 1:
            c.arm(None)
            c.start_mission()
        if k % every == 0:
            before = bool(ap.fast.fast[0])
            bat = v.failsafes.battery
            seen.append((k, c.t, c.pos, c.vel, c.last_ref, c.last_yaw, bat.charge, bat.warning,
                         before, bool(ap.fast.fast[0])))
    return script


@pytest.mark.parametrize("every", [1, 7])
def test_a_watched_vehicle_stays_on_the_fast_path_when_read_and_reads_as_on_the_per_vehicle_path(monkeypatch,
                                                                                                  every):
    # the autopilot process's vehicle: its ground stations read its objects between steps (every step, or now and
    # then); each read writes back what the fast path holds and the vehicle stays on it
    sc = scen.load("circle", [], duration_s=4.0)
    fast_seen, slow_seen = [], []
    _watch(monkeypatch)
    (truth, control), = _flights(sc, [sc.seed], script=_watched_ground(fast_seen, every))
    monkeypatch.undo()
    (ref_truth, ref_control), = _flights(sc, [sc.seed], steady=False, script=_watched_ground(slow_seen, every))
    np.testing.assert_array_equal(truth, ref_truth)  # the flight, to the last bit
    np.testing.assert_array_equal(control, ref_control)
    assert [s[:8] for s in fast_seen] == [s[:8] for s in slow_seen]  # what the ground station read, the same
    on = [before and after for *_, before, after in fast_seen]
    assert sum(on) > 0.7 * len(on)  # steady most of the flight, and a read did not take it off
    assert not any(before for *_, before, _ in slow_seen)


def test_a_ground_station_message_but_a_heartbeat_takes_a_watched_vehicle_off_the_fast_path(monkeypatch):
    from l1quad.mavlink.mav import MAV
    sc = scen.load("circle", [], duration_s=2.0)
    seen = {}

    def script(k, sim, ap):
        if k == 0:  # with the scenario's parameters, as a ground station sets them
            seen["server"] = GcsServer([("127.0.0.1", 9)], ap, log=lambda s: None)
            for name, value in scenario_plans(sc)[2].items():
                assert seen["server"].params.set(name, value)[0]
        if k == 1:
            c = ap.vehicles[0].commander
            c.arm(None)
            c.start_mission()
        s = seen["server"]
        if k == 150:
            link = s.links[0]
            s.handle(link, MAV.MAVLink_heartbeat_message(MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3),
                     ("127.0.0.1", 9))
            seen["heartbeat"] = (bool(ap.fast.fast[0]), ap.fast.watched)
            s.handle(link, MAV.MAVLink_param_request_read_message(1, 1, b"MPC_XY_CRUISE", -1), ("127.0.0.1", 9))
            seen["param"] = bool(ap.fast.fast[0])
        if k == 152:
            seen["again"] = bool(ap.fast.fast[0])
        if k == sc.sim.steps - 1:
            s.close()

    _watch(monkeypatch)
    batch.fly(sc, "l1-nftstc", [sc.seed], script=script)
    assert seen["heartbeat"] == (True, True)  # a HEARTBEAT changes nothing the fast path assumed
    assert not seen["param"]  # any other message: off first, then handled
    assert seen["again"]  # back on after one per-vehicle step
