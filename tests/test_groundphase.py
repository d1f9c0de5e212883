"""The ground phase (autopilot.groundphase): spool-up, idle, the takeoff ramp, PX4's land detector, auto-disarm, and
the law's memory held at rest on the ground; through the autopilot's step on the simulator's pure parts."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from autopilot.laws import control as ctl
from autopilot import groundphase as gp
from autopilot.commander import Commander
from autopilot.flight import Autopilot
from autopilot.laws.params import CONTROLLERS, ControllerParams
from l1quad.mavlink.mav import MAV, wire_float32
from sitl.config import InitialConfig, SimConfig
from sitl.sim import SimBatch

TS = 0.01
HOVER = 0.383  # hover thrust of Table 1 as a fraction of the maximum: 5 * 9.81 / (4 * 5e-5 * 800^2)
LEVEL = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)


def ref_at(z, vz=0.0):
    return (0.0, 0.0, z), (0.0, 0.0, vz), (0.0, 0.0, 0.0), 0.0


def armed_commander(cfg=None):
    c = Commander()
    c.ground.cfg = cfg if cfg is not None else gp.GroundConfig()
    c.update(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert c.arm(None)[0] == MAV.MAV_RESULT_ACCEPTED
    return c


def run_ground(c, t0, t1, ref=LEVEL, thrust=HOVER, vel=(0.0, 0.0, 0.0), pos=(0.0, 0.0, 0.0)):
    """Step the ground phase from t0 to t1 (exclusive) on the 10 ms grid; returns [(t, rotor speed or None)]."""
    out = []
    for k in range(int(round(t0 / TS)), int(round(t1 / TS))):
        t = k * TS
        out.append((t, c.ground.step(c, t, pos, vel, 0.0, thrust, HOVER, ref)[1]))
    return out


def test_hysteresis_turns_true_after_its_delay_and_false_at_once():
    h = gp.Hysteresis()
    states = [h.update(k * TS, True, 0.05) for k in range(8)]
    assert states == [False] * 5 + [True] * 3  # 0.05 s after the first true sample, on the 10 ms grid
    assert h.update(0.08, False, 0.05) is False
    assert h.update(0.09, True, 0.05) is False


def test_spool_up_ramps_the_rotors_to_idle_then_idles():
    cfg = gp.GroundConfig(spoolup_s=1.0, idle_frac=0.1)
    c = armed_commander(cfg)
    out = run_ground(c, 0.0, 3.0)
    t = np.array([o[0] for o in out])
    frac = np.array([o[1] for o in out])
    expected = np.where(t < 1.0, 0.1 * t / 1.0, 0.1)  # a linear ramp to the idle speed, then idle
    assert_allclose(frac, expected, rtol=0, atol=1e-15)  # the same arithmetic: rounding only
    assert c.ground.state == gp.READY and c.landed and c.armed


def test_preflight_auto_disarm_within_one_control_period():
    c = armed_commander(gp.GroundConfig(disarm_preflight_s=10.0))
    out = run_ground(c, 0.0, 12.0)
    assert not c.armed
    disarmed_at = next(t for t, f in out if f == 0.0 and t > 1.0)  # spool-up starts at 0 too: after it
    assert disarmed_at == pytest.approx(10.0, abs=TS / 2)  # the first step at arming + COM_DISARM_PRFLT
    assert any("COM_DISARM_PRFLT" in m for _, m in c.messages)


def test_preflight_disarm_off_keeps_the_vehicle_armed_at_idle():
    c = armed_commander(gp.GroundConfig(disarm_preflight_s=-1.0))
    out = run_ground(c, 0.0, 30.0)
    assert c.armed and out[-1][1] == pytest.approx(0.1)


def test_a_climbing_reference_takes_off_and_the_ramp_eases_the_climb_in():
    cfg = gp.GroundConfig(spoolup_s=0.0, takeoff_ramp_s=2.0)
    c = armed_commander(cfg)
    g = c.ground
    assert run_ground(c, 0.0, 0.5)[-1][1] == pytest.approx(0.1)  # a hold on the ground: idle
    # a reference 5 m up and climbing at 1 m/s with 0.5 m/s^2: the ramp starts at the takeoff height
    ref = ((0.0, 0.0, 5.0), (0.0, 0.0, 1.0), (0.0, 0.0, 0.5), 0.0)
    eased, frac = g.step(c, 0.5, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, HOVER, HOVER, ref)
    assert frac is None and g.state == gp.RAMPUP and not c.landed
    assert_allclose(eased[0][2], 0.0, atol=1e-15)  # s(0) = 0: the climb starts where the vehicle is
    assert_allclose(eased[1][2], 0.0, atol=1e-15)  # s'(0) = 0 and s(0) = 0: at rest
    # derivatives consistent: central differences of the eased height against its velocity and acceleration
    h = 1e-4
    z = [g._eased(((0.0, 0.0, 5.0 + 1.0 * x * 2.0 + 0.25 * (x * 2.0) ** 2), (0.0, 0.0, 1.0 + 0.5 * x * 2.0),
                   (0.0, 0.0, 0.5), 0.0), x)[0][2] for x in (0.5 - h / 2, 0.5, 0.5 + h / 2)]
    mid = g._eased(((0.0, 0.0, 5.0 + 1.0 + 0.25), (0.0, 0.0, 1.5), (0.0, 0.0, 0.5), 0.0), 0.5)
    dt = h * cfg.takeoff_ramp_s
    # central differences: truncation O(dt^2 z''') ~ 1e-8 dominates rounding (eps z / dt ~ 1e-11)
    assert_allclose((z[2] - z[0]) / dt, mid[1][2], rtol=1e-6)
    assert_allclose((z[2] - 2 * z[1] + z[0]) / (dt / 2) ** 2, mid[2][2], rtol=1e-4)
    # at the end of the ramp the reference is the commander's
    out = g._eased(ref, 1.0)
    assert_allclose(out[0][2], 5.0, rtol=1e-15)  # s(1) = 1, s'(1) = s''(1) = 0 exactly: a rounding at most
    assert_allclose(out[1][2], 1.0, rtol=1e-15)  # (as above)
    assert_allclose(out[2][2], 0.5, rtol=1e-15)  # (as above)
    run_ground(c, 0.51, 2.6, ref=ref)
    assert g.state == gp.FLIGHT


def test_the_paper_start_flies_the_law_from_the_first_step():
    c = Commander()
    c.ground.cfg = gp.with_params(c.ground.cfg, gp.AIRBORNE_START)
    c.arm(None)
    _, frac = c.ground.step(c, 0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0, HOVER, ref_at(5.0))
    assert frac is None and c.ground.state == gp.FLIGHT and not c.landed


def flying(cfg=None):
    c = armed_commander(cfg if cfg is not None else gp.GroundConfig(spoolup_s=0.0, takeoff_ramp_s=0.0))
    c.ground.step(c, 0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, HOVER, HOVER, ref_at(5.0))
    assert c.ground.state == gp.FLIGHT
    return c


@pytest.mark.parametrize("what, z, vel, rate, thrust, ref, held, landed", [
    ("sinking on the ground, low thrust", 0.1, (0, 0, -0.05), 0.0, 0.05, ref_at(0.0, -0.7), True, True),
    ("on the ground, the law still at hover", 0.15, (0, 0, 0.0), 0.0, HOVER, ref_at(0.0, -0.7), True, True),
    ("at 5 m, low thrust, still", 5.0, (0, 0, 0.0), 0.0, 0.05, ref_at(0.0, -0.7), True, True),
    ("no descent commanded", 0.15, (0, 0, 0.0), 0.0, 0.05, ref_at(0.0, 0.0), False, False),
    ("hovering at 5 m", 5.0, (0, 0, 0.0), 0.0, HOVER, ref_at(5.0, -0.7), False, False),
    ("descending at the landing speed", 0.5, (0, 0, -0.7), 0.0, 0.05, ref_at(0.0, -0.7), False, False),
    ("sliding at 2 m/s", 0.15, (2.0, 0, 0.0), 0.0, 0.05, ref_at(0.0, -0.7), False, False),
    ("rolling at 60 deg/s: ground contact, never maybe landed", 0.15, (0, 0, 0.0), math.radians(60), 0.05,
     ref_at(0.0, -0.7), True, False),
])
def test_land_detector_stages(what, z, vel, rate, thrust, ref, held, landed):
    """PX4's conditions; close to the ground (1 m above home, the flat ground's height) stands in for the thrust
    criteria as PX4's range finder does, so a law that keeps its thrust up on the ground still lands; the law is
    held (rotors at idle) from the ground contact on."""
    c = flying()
    trig = c.ground.cfg.trigger_s
    t, out = TS, None
    while t < 3 * trig:
        out = c.ground.step(c, t, (0.0, 0.0, z), vel, rate, thrust, HOVER, ref)[1]
        t += TS
    assert (c.ground.state == gp.READY) is landed, what
    assert c.landed is landed
    assert (out is not None) is held  # the law is held from the ground contact on


def test_land_detector_takes_its_trigger_time_through_three_stages():
    c = flying()
    steps = 0
    t = TS
    while c.ground.state == gp.FLIGHT:
        c.ground.step(c, t, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.05, HOVER, ref_at(0.0, -0.7))
        steps += 1
        t += TS
    # each stage turns true LNDMC_TRIG_TIME / 3 after the one before turned true, rounded up to the 10 ms grid
    # (34 periods for 1/3 s): 3 x 34 periods after the first sample, which is step 1
    assert steps == 3 * math.ceil(c.ground.cfg.trigger_s / 3 / TS - 1e-9) + 1
    assert any(m == "landing detected" for _, m in c.messages)


def test_landing_then_auto_disarm_after_com_disarm_land():
    c = flying(gp.GroundConfig(spoolup_s=0.0, takeoff_ramp_s=0.0, disarm_land_s=2.0))
    t = TS
    while c.ground.state == gp.FLIGHT:
        c.ground.step(c, t, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.05, HOVER, ref_at(0.0, -0.7))
        t = round(t + TS, 6)  # the vehicle clock: whole microseconds
    landed_at = c.ground.t_landed
    assert c.landed and c.armed
    while c.armed:
        c.ground.step(c, t, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.05, HOVER, ref_at(0.0, -0.7))
        t = round(t + TS, 6)  # the vehicle clock: whole microseconds
    assert (t - TS) - landed_at == pytest.approx(2.0, abs=TS / 2)  # disarmed at the first step 2 s after landing
    assert any("COM_DISARM_LAND" in m for _, m in c.messages)


def test_plain_disarm_is_accepted_once_landed():
    c = flying()
    t = TS
    while c.ground.state == gp.FLIGHT:
        c.ground.step(c, t, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.05, HOVER, ref_at(0.0, -0.7))
        t = round(t + TS, 6)  # the vehicle clock: whole microseconds
    assert c.disarm()[0] == MAV.MAV_RESULT_ACCEPTED


def test_disarm_is_refused_in_flight_and_forced_with_21196():
    c = flying()
    assert c.disarm()[0] == MAV.MAV_RESULT_DENIED
    assert c.disarm(force=True)[0] == MAV.MAV_RESULT_ACCEPTED and not c.armed


def test_landed_state_follows_the_phase():
    c = armed_commander(gp.GroundConfig(spoolup_s=0.0, takeoff_ramp_s=1.0))
    g = c.ground
    assert g.landed_state(c, 0.0) == MAV.MAV_LANDED_STATE_ON_GROUND
    g.step(c, 0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, HOVER, HOVER, ref_at(5.0))
    assert g.landed_state(c, 0.0) == MAV.MAV_LANDED_STATE_TAKEOFF
    run_ground(c, 0.01, 1.1, ref=ref_at(5.0))
    assert g.landed_state(c, 5.0) == MAV.MAV_LANDED_STATE_IN_AIR
    c.mode = "land"
    assert g.landed_state(c, 0.5) == MAV.MAV_LANDED_STATE_LANDING


# ---- through the autopilot's step, on the simulator's pure parts (the paper's ground: Z = 0 stops the vehicle)

def fly_cycle(controller, profile, yaw=0.7, on_ground_s=3.0):
    """Arm on the ground with the rotors stopped, wait, take off to 4 m, land, auto-disarm, arm again and wait for
    the preflight disarm. Returns the log: (t, truth pos, tilt deg, phase state, armed, rotor command, C row)."""
    sim = SimBatch(SimConfig(duration_s=0.0, initial=InitialConfig(rotors="stopped", yaw_rad=yaw)),
                   _vehicle(), [1])
    params = dataclasses.replace(ControllerParams(), controller=controller, profile=profile)
    ap = Autopilot(params, 1, home=sim.cfg.home)
    c = ap.commander
    odo = np.empty((1, 13))
    log = []
    plan = {round(0.1 / TS): lambda: c.arm(None), round((1.0 + on_ground_s) / TS): lambda: c.takeoff(4.0)}
    k, landed_cycles = 0, 0
    while k < round(80 / TS):
        tu = sim.time_usec
        sim.odometry(odo)
        wire_float32(odo)
        ap.odometry([tu], odo, [0])
        if k in plan:
            plan[k]()
        if c.mode == "hold" and c.ground.state == gp.FLIGHT and k * TS > 10:  # at the top, held: land
            c.land()
        ap.step([tu], [0])
        T = sim.T[0]
        tilt = math.degrees(math.acos(max(-1.0, min(1.0, math.cos(T[6]) * math.cos(T[7])))))
        log.append((k * TS, T[0:3].copy(), tilt, c.ground.state, c.armed, float(ap.out[0, 0]), ap.law_state[0].copy()))
        if not c.armed and landed_cycles == 0 and c.ground.t_landed is None and k * TS > 10 and \
                any("COM_DISARM_LAND" in m for _, m in c.messages):
            landed_cycles = 1
            plan[k + 100] = lambda: c.arm(None)  # armed again 1 s after the landing's disarm, and left alone
        sim.command_all(wire_float32(ap.out) * sim.vehicle.omega_max_radps)
        sim.advance()
        k += 1
        if landed_cycles and not c.armed and any("COM_DISARM_PRFLT" in m for _, m in c.messages):
            break
    return log, c


def _vehicle():
    from sitl.plant.vehicle import load_vehicle
    return load_vehicle()


@pytest.mark.parametrize("profile", ["paper", "robust"])
@pytest.mark.parametrize("controller", CONTROLLERS)
def test_a_whole_cycle_on_the_ground_and_in_the_air(controller, profile):
    log, c = fly_cycle(controller, profile)
    texts = [m for _, m in c.messages]
    assert "landing detected" in texts and any("COM_DISARM_LAND" in m for m in texts)
    assert any("COM_DISARM_PRFLT" in m for m in texts), texts
    ground = [r for r in log if r[3] in gp.ON_GROUND]
    air = [r for r in log if r[3] not in gp.ON_GROUND]
    assert max(r[1][2] for r in air) > 3.5  # it flew
    # on the ground the law's memory is at rest after every step and the rotors turn at most at idle
    assert all(not r[6].any() for r in ground)
    assert max(r[5] for r in ground) <= c.ground.cfg.idle_frac + 1e-15
    # the vehicle stays where it landed and level while on the ground, armed or not
    after = [r for r in log if r[0] > 10 and r[3] in gp.ON_GROUND]
    rest = after[0][1]
    drift = max(math.hypot(r[1][0] - rest[0], r[1][1] - rest[1]) for r in after)
    assert drift < 0.1 and max(r[2] for r in after) < 5.0
    # disarmed at COM_DISARM_PRFLT after the last arming, to the control period
    armed_at = max(r[0] for r, prev in zip(log[1:], log) if r[4] and not prev[4])
    disarmed_at = log[-1][0]
    assert disarmed_at - armed_at == pytest.approx(c.ground.cfg.disarm_preflight_s, abs=1.5 * TS)


def test_release_at_takeoff_is_the_fresh_start_of_arming():
    """The step that releases the law on the ground computes what a law armed at that step from a blank memory
    computes: the memory held at rest is exactly the memory of arming."""
    params = ControllerParams()
    a, b = Autopilot(params, 1), Autopilot(params, 1)
    odo = np.zeros((1, 13))
    odo[0, 3] = 1.0
    a.commander.ground.cfg = gp.GroundConfig(spoolup_s=0.0, takeoff_ramp_s=0.0)
    b.commander.ground.cfg = a.commander.ground.cfg
    a.odometry(0, odo)
    a.commander.arm(None)
    for k in range(50):  # on the ground at idle for 0.5 s
        a.step(k * 10_000)
    assert a.commander.ground.state == gp.READY and not a.law_state.any()
    t = 50 * 10_000
    a.commander.update(t * 1e-6, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    a.commander.takeoff(5.0)
    b.odometry(t, odo)
    b.commander.update(t * 1e-6, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    b.commander.arm(None)
    b.commander.takeoff(5.0)
    for k in range(300):
        tk = t + k * 10_000
        a.odometry(tk, odo)
        b.odometry(tk, odo)
        a.step(tk)
        b.step(tk)
        if a.commander.ground.state == gp.FLIGHT:
            break
    assert a.commander.ground.state == b.commander.ground.state == gp.FLIGHT
    assert_allclose(a.rotor_radps, b.rotor_radps, rtol=0, atol=0)  # bit for bit
    assert_allclose(a.law_state[:, :ctl.C_BUF], b.law_state[:, :ctl.C_BUF], rtol=0, atol=0)


def test_re_armed_right_after_an_auto_disarm_spools_up_and_times_again():
    """A ground station may arm again before the ground phase's next step: that arming is seen all the same."""
    cfg = gp.GroundConfig(spoolup_s=1.0, disarm_preflight_s=10.0)
    c = armed_commander(cfg)
    run_ground(c, 0.0, 10.01)
    assert not c.armed
    c.arm(None)  # at once, between two steps
    out = run_ground(c, 10.01, 19.0)
    assert c.armed and c.ground.state == gp.READY
    assert out[0][1] == 0.0 and out[50][1] == pytest.approx(0.05)  # a new spool-up from 0 at the new arming
    run_ground(c, 19.0, 20.02)
    assert not c.armed  # ten seconds after the new arming
