"""The simulated battery and the low-battery failsafe, against PX4: its parameters and ranges (battery_simulator,
the battery library, the commander), the drain (linear in vehicle time, floored, full again when disarmed), the
warning levels (strictly below each threshold), each COM_LOW_BAT_ACT reaction with PX4's words, BATTERY_STATUS and
SYS_STATUS as pymavlink decodes our frames, and a paper run that no battery touches."""
from __future__ import annotations

import math

import pytest
from numpy.testing import assert_allclose
from pymavlink.dialects.v20 import common as PM

from autopilot import battery as B
from autopilot.failsafe import Failsafes
from autopilot.flight import Autopilot
from autopilot.gcs.server import GcsServer, parameter_table
from autopilot.laws.params import ControllerParams
from l1quad.mavlink.mav import Endpoint, encode_int32
from test_failsafe import HOME, flying_commander as flying  # noqa: F401 - the failsafes' flying vehicle

DT = 0.01


@pytest.mark.parametrize("name, default, lo, hi, unit", [
    ("SIM_BAT_DRAIN", 60.0, 1.0, 86400.0, "s"),      # battery_simulator: seconds from full to empty
    ("SIM_BAT_MIN_PCT", 50.0, 0.0, 100.0, "%"),
    ("BAT_LOW_THR", 0.15, 0.12, 0.4, "norm"),         # the battery library's thresholds
    ("BAT_CRIT_THR", 0.07, 0.05, 0.1, "norm"),
    ("BAT_EMERGEN_THR", 0.05, 0.03, 0.07, "norm"),
    ("COM_LOW_BAT_ACT", 0, 0, 3, ""),                 # commander: 0 warning (PX4's default)
])
def test_parameters_have_px4s_defaults_and_ranges(name, default, lo, hi, unit):
    t = parameter_table()
    m = t.meta(name)
    assert (t.get(name), m.lo, m.hi, m.unit) == (default, lo, hi, unit)


def drained(cfg, seconds, t0=0.0):
    """A battery armed from t0 for `seconds` of control steps: (battery, [(t, texts, action) of each event])."""
    bat = B.Battery(cfg)
    events = []
    for k in range(int(round(seconds / DT)) + 1):
        t = t0 + k * DT
        texts, action = bat.update(t, True)
        if texts or action:
            events.append((t, texts, action))
    return bat, events


def test_the_charge_falls_linearly_armed_stops_at_the_floor_and_is_full_disarmed():
    cfg = B.BatteryConfig(drain_s=100.0, min_pct=20.0)
    bat, _ = drained(cfg, 30.0, t0=7.0)
    assert_allclose(bat.charge, 1.0 - 30.0 / 100.0, rtol=0, atol=3000 * 1e-15)  # 3000 steps of float64 rounding
    assert_allclose(bat.voltage_v, 4 * (3.6 + 0.45 * bat.charge), rtol=1e-15)  # 4 cells, 3.6 V .. 4.05 V
    bat, _ = drained(cfg, 95.0)
    assert bat.charge == 0.2  # floored at SIM_BAT_MIN_PCT, exactly
    bat.update(95.01, False)
    assert bat.charge == 1.0 and bat.warning == B.NONE
    bat.update(96.0, True)  # armed again: drains from that instant, not from the last flight's
    bat.update(97.0, True)
    assert_allclose(bat.charge, 0.99, rtol=0, atol=1e-15)  # 1 - 1 s / 100 s: two roundings near 1 (2.2e-16 each)


@pytest.mark.parametrize("charge, level", [(0.15, B.NONE), (0.1499, B.LOW), (0.07, B.LOW), (0.0699, B.CRITICAL),
                                           (0.05, B.CRITICAL), (0.0499, B.EMERGENCY)])
def test_warning_levels_are_strictly_below_each_threshold(charge, level):
    assert B.warning_of(charge, B.BatteryConfig()) == level


DRAIN_S = 100.3  # so that no threshold is crossed on a step (1 - t / DRAIN_S between two steps' values)


def fly(act, seconds=DRAIN_S, landed=False):
    """A vehicle in the air (or armed on the ground) whose battery empties in DRAIN_S: (commander, failsafes,
    [(t, mode) at each change])."""
    c = flying()
    c.landed = landed
    fs = Failsafes(c, battery=B.BatteryConfig(drain_s=DRAIN_S, min_pct=0.0, low_bat_act=act))
    modes = []
    for k in range(int(round(seconds / DT)) + 1):
        t = k * DT
        c.update(t, (0.0, 0.0, 5.0), (0.0, 0.0, 0.0))
        fs.update(t, state_age_s=0.0, position_valid=True, gcs_silence_s=None, pos=(0.0, 0.0, 5.0), tilt_deg=0.0)
        if not modes or modes[-1][1] != c.mode:
            modes.append((t, c.mode))
    return c, fs, modes


CRIT_T, EMERG_T = (1 - 0.07) * DRAIN_S, (1 - 0.05) * DRAIN_S  # 1 - t / DRAIN_S below BAT_CRIT_THR, BAT_EMERGEN_THR


def said(c):
    return [(sev, text) for sev, text in c.messages]


def test_warning_only_says_each_level_as_px4_and_flies_on():
    c, fs, modes = fly(0)
    assert said(c) == [(PM.MAV_SEVERITY_WARNING, "Low battery level, return advised"),
                       (PM.MAV_SEVERITY_CRITICAL, "Critical battery level, land now"),
                       (PM.MAV_SEVERITY_EMERGENCY, "Emergency battery level, land immediately")]
    assert modes == [(0.0, "hold")] and not fs.triggered


@pytest.mark.parametrize("act, crit_mode, emerg_mode, texts", [
    (2, "land", "land", ["Low battery level, return advised", "critical battery level: switching to land",
                         "Failsafe activated", "Emergency battery level, land immediately"]),
    (3, "rtl", "land", ["Low battery level, return advised", "critical battery level: switching to RTL",
                        "Failsafe activated", "emergency battery level: switching to land", "Failsafe activated"]),
    (1, "rtl", "rtl", ["Low battery level, return advised", "critical battery level: switching to RTL",
                       "Failsafe activated", "Emergency battery level, land immediately"]),
])
def test_each_com_low_bat_act_reaction_at_its_level(act, crit_mode, emerg_mode, texts):
    c, fs, modes = fly(act)
    assert [text for _, text in said(c) if "battery" in text or "Failsafe" in text] == texts
    changes = [(t, m) for t, m in modes[1:]]
    assert changes[0][1] == crit_mode and CRIT_T < changes[0][0] <= CRIT_T + DT  # the first step below
    if emerg_mode != crit_mode:
        assert changes[1][1] == emerg_mode and EMERG_T < changes[1][0] <= EMERG_T + DT
    else:
        assert len(changes) == 1
    assert [a for _, what, a in fs.triggered if what == "battery"] == (["return", "land"] if act == 3 else
                                                                       [{1: "return", 2: "land"}[act]])


def test_on_the_ground_the_levels_are_said_and_nothing_flies():
    c, fs, modes = fly(3, landed=True)
    assert modes == [(0.0, "hold")]
    assert any("switching to RTL" in text for _, text in said(c))


def test_battery_status_and_sys_status_decode_as_the_spec_says():
    s = GcsServer([("127.0.0.1", 9)], Autopilot(ControllerParams()), log=lambda s: None)
    try:
        bat = s.failsafes.battery
        bat.cfg = B.BatteryConfig(drain_s=100.0, min_pct=0.0)
        for k in range(9001):  # 90 s armed: 10 % left, low
            bat.update(k * DT, True)
        ep, parser = Endpoint(1, 1), PM.MAVLink(None)
        m = parser.decode(bytearray(ep.pack(s.build("BATTERY_STATUS"))))
        volts = 4 * (3.6 + 0.45 * bat.charge)
        assert m.get_type() == "BATTERY_STATUS" and m.charge_state == PM.MAV_BATTERY_CHARGE_STATE_LOW
        assert m.voltages[:4] == [round(volts * 250)] * 4 and m.voltages[4:] == [65535] * 6  # mV per cell
        assert m.battery_remaining == math.ceil(bat.charge * 100 - 1e-9) == 10
        assert (m.current_battery, m.current_consumed, m.energy_consumed, m.temperature) == (-1, -1, -1, 32767)
        s.meas = ((0.0, 0.0, 0.0),) * 4
        m = parser.decode(bytearray(ep.pack(s.build("SYS_STATUS"))))
        assert m.voltage_battery == round(volts * 1000) and m.battery_remaining == 10 and m.current_battery == -1
        assert m.onboard_control_sensors_present & PM.MAV_SYS_STATUS_SENSOR_BATTERY
        assert m.onboard_control_sensors_health & PM.MAV_SYS_STATUS_SENSOR_BATTERY  # low is still healthy
        for k in range(9001, 9400):
            bat.update(k * DT, True)
        m = parser.decode(bytearray(ep.pack(s.build("SYS_STATUS"))))
        assert not m.onboard_control_sensors_health & PM.MAV_SYS_STATUS_SENSOR_BATTERY  # critical: unhealthy
    finally:
        s.close()


def test_parameters_reach_the_battery_over_mavlink():
    s = GcsServer([("127.0.0.1", 9)], Autopilot(ControllerParams()), log=lambda s: None)
    try:
        for name, value, typ in (("SIM_BAT_DRAIN", 900.0, PM.MAV_PARAM_TYPE_REAL32),
                                 ("COM_LOW_BAT_ACT", 3, PM.MAV_PARAM_TYPE_INT32)):
            wire = value if typ == PM.MAV_PARAM_TYPE_REAL32 else encode_int32(value)  # INT32 bytewise (PX4)
            s.params.handle(PM.MAVLink_param_set_message(1, 1, name.encode(), wire, typ), ("127.0.0.1", 9))
        assert s.failsafes.battery.cfg.drain_s == 900.0 and s.failsafes.battery.cfg.low_bat_act == 3
    finally:
        s.close()


def test_a_paper_run_is_untouched_by_the_battery(monkeypatch):
    """The paper's circle flies 90 s armed from the first step: with PX4's defaults the battery drains to its 50 %
    floor after 30 s and stays there, above every threshold; the flight is the paper's to the last bit."""
    from ground.campaign import batch, inprocess
    from ground import scenario as scen
    from ground.run import score_run
    made = []

    class Recorded(Autopilot):
        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            made.append(self)

    monkeypatch.setattr(batch, "Autopilot", Recorded)
    sc = scen.load("circle")
    truth, control, summ = inprocess.run(sc, "l1-nftstc")
    row = score_run(sc, "l1-nftstc", truth, control, summ["status"])
    assert (row["ise"], row["iae"]) == (61.74783925546568, 13.01979816608531)
    v = made[0].vehicles[0]
    assert v.commander.armed and v.failsafes.battery.charge == 0.5 and v.failsafes.battery.warning == B.NONE
    assert not [t for t in v.failsafes.triggered if t[1] == "battery"]
    assert not [text for _, text in v.commander.messages if "battery" in text.lower()]
