"""The autopilot process's steady step in one compiled call (`autopilot.fastpath.step.ProcessStep`,
`autopilot.link.ControlLoop._steady_feed`): a flight fed through it answers the simulator with the very bytes the
bundle's messages handled one by one answer (the oracle: the same loop with the steady step turned off), from
arming on the pad through the takeoff to the steady flight; it takes the steady flight's steps, and where the
kernel stops (an ODOMETRY without a position, a battery warning's step) or the bundle carries more than the step
(a TIMESYNC answer) the step is the usual one."""
from __future__ import annotations

import math

import pytest
from conftest import count_answers

from autopilot.fastpath import step as steadystep
from autopilot.battery import Battery, BatteryConfig
from autopilot.link import ControlLoop
from autopilot.navigator.trajectory import MissionTrajectory
from ground import scenario
from ground.missions import configure_commander
from l1quad.mavlink import mav
from l1quad.mavlink.mav import MAV, Endpoint
from sitl.messages import MessageBuilder
from sitl.sim import Simulation
from simside import SentToSim

SIM_IDS = (mav.SYSTEM_ID, mav.SIM_COMPONENT)


class _NoPosition:
    """The simulator's ODOMETRY without a position (NaN x, y, z, as with GPS lost) from from_us to to_us."""

    def __init__(self, from_us: int, to_us: int):
        self.from_us, self.to_us = from_us, to_us

    def apply(self, t_us, odo) -> None:
        if self.from_us <= t_us < self.to_us:
            odo[:, 0:3] = math.nan


@pytest.fixture
def answers(monkeypatch):
    """The answers of the steady step's kernel in the flights that follow, counted (NOT_STEADY, STOPPED, 0 or 1)."""
    return count_answers(monkeypatch, steadystep, "_bundle_step", part=1)


def _loop(sc, data, steady: bool, battery=None) -> ControlLoop:
    """The autopilot process's loop on the scenario's vehicle; at its start gate the ground's part (what
    `l1quad run` does over MAVLink): the scenario's mission, armed on the pad and started."""
    from autopilot.__main__ import _autopilot, _setup, parse_args

    args = parse_args([])
    ap = _autopilot(args, _setup(args, data, None))
    configure_commander(ap.commander, sc)

    def ground_starts() -> bool:
        ap.observe(loop.time_usec)
        ap.commander.arm(None)
        ap.commander.start_mission()
        return True

    loop = ControlLoop(ap, SentToSim(), log=lambda s: None, gate=ground_starts)
    if battery is not None:
        ap.failsafes.battery = battery()
    if not steady:  # the oracle: every bundle's messages handled one by one
        loop._steady_feed = lambda *a: (None, False)
    return loop


def _fly(answers, duration_s: float, sets=(), odometry_faults=None, battery=None, timesync_every=0, lost_every=0):
    """The wind scenario's flight from its start gate (armed there), fed to a loop with the steady step and to the
    oracle: their answers compared at every bundle; `answers` counts the steady step's kernel in it. Returns the
    number of bundles. `lost_every`: one bundle in so many is lost on the way (neither loop gets it)."""
    from sitl.__main__ import _configs, parse_args

    sc = scenario.load("wind", sets=list(sets), duration_s=duration_s)
    data = sc.process_config("l1-nftstc")
    cfg, vehicle, _ = _configs(parse_args([]), data, "x")
    sim = Simulation(cfg, vehicle)
    b = MessageBuilder(sim, Endpoint(*SIM_IDS, wanted=()), None)
    b.odometry_faults = odometry_faults
    fused, oracle = _loop(sc, data, True, battery), _loop(sc, data, False, battery)
    act = Endpoint(*SIM_IDS, wanted=(MAV.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS,))
    sync = MAV.MAVLink(None, srcSystem=SIM_IDS[0], srcComponent=SIM_IDS[1])
    answers.clear()  # (the loops' warm-ups call the kernel once each)
    steps = cfg.steps
    for k in range(steps):
        out = (b.heartbeat() if k % 100 == 0 else b"") + b.sensor_frames(k % 10 == 0, ())
        if timesync_every and k % timesync_every == 3:  # an answer to a request of ours, before the ODOMETRY
            out = sync.timesync_encode(sim.time_usec * 1000, (sim.time_usec - 20_000) * 1000).pack(sync) + out
        if not (lost_every and k % lost_every == lost_every - 1):
            assert fused.feed(out) == oracle.feed(out)
            assert fused.sim.sent == oracle.sim.sent, f"bundle {k}"
        for m in act.parse(fused.sim.sent[-1]) if fused.sim.sent else ():
            sim.command([x * sim.vehicle.omega_max_radps for x in m.controls[:4]])
        sim.advance()
    assert len(fused.sim.sent) == steps - (steps // lost_every if lost_every else 0)
    assert fused.autopilot.vehicles[0].saturated_steps == oracle.autopilot.vehicles[0].saturated_steps
    return steps


@pytest.fixture
def takes(monkeypatch):
    """How often a step took the reference sampled ahead for it (`MissionTrajectory.take`)."""
    return count_answers(monkeypatch, MissionTrajectory, "take")


def test_a_steady_flight_answers_as_its_messages_handled_one_by_one(answers, takes):
    steps = _fly(answers, 6.0)
    # the paper's start (at hover on its clamp): every step in one call from the first few on, none stopped, each
    # on the reference sampled ahead for it
    stepped = answers[0] + answers[1]
    assert stepped > steps - 10 and answers[steadystep.STOPPED] == 0
    assert sum(takes.values()) == stepped


def test_a_lost_bundle_is_no_steady_step_and_the_next_one_is(answers, takes):
    # the bundle after a lost one is a tick later than the one expected (and sampled ahead): read, then stepped
    # message by message, the same bits; the one after is a steady step again
    steps = _fly(answers, 6.0, lost_every=25)
    lost = steps // 25
    assert answers[steadystep.NOT_STEADY] >= lost - 1
    assert answers[0] + answers[1] > steps - 2 * lost - 10


def test_from_arming_on_the_pad_the_takeoff_is_the_usual_step_and_the_flight_the_steady_one(answers):
    # on the contact ground with the rotors stopped: the spool-up and the takeoff are the ground phase's steps
    steps = _fly(answers, 8.0, sets=("vehicle.ground=contact", "sim.initial.rotors=stopped"))
    assert 0 < answers[0] + answers[1] < steps - 50 and answers[steadystep.STOPPED] == 0


def test_an_odometry_without_a_position_stops_the_kernel_and_the_step_is_the_usual_one(answers):
    steps = _fly(answers, 6.0, odometry_faults=_NoPosition(4_000_000, 4_200_000))
    assert answers[steadystep.STOPPED] == 1  # the first such step: the vehicle then leaves the fast path
    assert answers[0] + answers[1] > steps // 2


def test_a_battery_warning_stops_the_kernel_and_the_step_is_the_usual_one(answers):
    # a battery that drains to empty in 8 s: low (15 %) after 6.8 s armed, a warning the per-vehicle step says
    steps = _fly(answers, 8.0, battery=lambda: Battery(BatteryConfig(drain_s=8.0, min_pct=0.0)))
    assert answers[steadystep.STOPPED] >= 1 and answers[0] + answers[1] > steps // 2


def test_a_bundle_with_a_timesync_answer_is_handled_message_by_message(answers):
    steps = _fly(answers, 6.0, timesync_every=7)
    # one bundle in seven carries the answer: those steps are the usual ones, the others steady
    assert steps // 2 < answers[0] + answers[1] <= steps - steps // 7
