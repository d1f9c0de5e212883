"""A simulated battery as PX4 SITL's, and the low-battery failsafe as PX4's commander takes it.

Pure: vehicle time comes in as an argument; no sockets or clocks. `autopilot.failsafe.Failsafes` steps it once per
control step and flies the reaction; `autopilot.gcs.streams` reports it (BATTERY_STATUS, SYS_STATUS's battery fields).

* The battery (PX4's `battery_simulator` with SIM_BAT_DRAIN): while armed the state of charge falls linearly, full
  to empty in SIM_BAT_DRAIN seconds of vehicle time (lockstep: the simulated clock, as PX4 SITL's), never below
  SIM_BAT_MIN_PCT; disarmed it is full again. The pack is PX4 SITL's: BAT1_N_CELLS 4 cells between BAT1_V_EMPTY
  3.6 V and BAT1_V_CHARGED 4.05 V (PX4's defaults), the voltage interpolated linearly, no current sensor. PX4's
  battery library reads the charge back from that voltage (no load drop in simulation): the state of charge
  reported is the simulator's (PX4 low-passes the voltage over 1 s first; not modelled).
* The warning (PX4's battery library): below BAT_LOW_THR low, below BAT_CRIT_THR critical, below BAT_EMERGEN_THR
  emergency (strictly below; BATTERY_STATUS charge_state LOW, CRITICAL, EMERGENCY).
* The failsafe (PX4's `Failsafe::fromBatteryWarningActParam` and its notifications), COM_LOW_BAT_ACT: 0 warning
  only, 1 return, 2 land, 3 return at the critical level and land at the emergency level. Low is always a warning
  ("Low battery level, return advised"); each level reached in a flight adds its action, said as PX4 says it: an
  action stronger than the one already taken "critical battery level: switching to RTL" (and "Failsafe
  activated"), else the level's warning ("Critical battery level, land now", "Emergency battery level, land
  immediately"). The vehicle always arms on a full battery here (disarmed it is full), so PX4's rule for a
  battery already low at arming (warn only) never applies. The reaction flies only in the air.

With PX4's defaults (60 s, 50 %) the charge stops at 50 % after 30 s armed, far above the 15 % warning: the paper's
90 s runs never see a battery warning or failsafe (tests/test_battery.py flies one).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from l1quad.config import param
from l1quad.mavlink.mav import MAV

N_CELLS = 4              # PX4 SITL's BAT1_N_CELLS
V_EMPTY, V_CHARGED = 3.6, 4.05  # PX4's BAT1_V_EMPTY, BAT1_V_CHARGED (V per cell)
NONE, LOW, CRITICAL, EMERGENCY = range(4)  # PX4's battery_status warning
CHARGE_STATE = {NONE: MAV.MAV_BATTERY_CHARGE_STATE_OK, LOW: MAV.MAV_BATTERY_CHARGE_STATE_LOW,
                CRITICAL: MAV.MAV_BATTERY_CHARGE_STATE_CRITICAL, EMERGENCY: MAV.MAV_BATTERY_CHARGE_STATE_EMERGENCY}
LOW_BAT_ACTIONS = {0: "warning", 1: "return", 2: "land", 3: "return at critical, land at emergency"}
RANK = {"none": 0, "warning": 1, "return": 2, "land": 3}  # PX4's failsafe actions in the order they escalate
# PX4's words: the warning of each level, the cause and the action as its events name them
WARNING_TEXT = {LOW: (MAV.MAV_SEVERITY_WARNING, "Low battery level, return advised"),
                CRITICAL: (MAV.MAV_SEVERITY_CRITICAL, "Critical battery level, land now"),
                EMERGENCY: (MAV.MAV_SEVERITY_EMERGENCY, "Emergency battery level, land immediately")}
CAUSE = {LOW: "low battery level", CRITICAL: "critical battery level", EMERGENCY: "emergency battery level"}
ACTION_WORD = {"return": "RTL", "land": "land"}


@dataclass(frozen=True)
class BatteryConfig:
    """The simulated battery and its failsafe (the GCS parameter names, PX4's, are in `PARAMS`)."""
    drain_s: float = param(60.0, 1.0, 86400.0, "s", "simulated battery: full to empty in this long armed")
    min_pct: float = param(50.0, 0.0, 100.0, "%", "simulated battery: it drains no lower than this")
    low_thr: float = param(0.15, 0.12, 0.4, "norm", "battery low below this state of charge")
    crit_thr: float = param(0.07, 0.05, 0.1, "norm", "battery critical below this state of charge")
    emergen_thr: float = param(0.05, 0.03, 0.07, "norm", "battery emergency below this state of charge")
    low_bat_act: int = param(0, 0, 3, "", "battery failsafe: 0 warning, 1 return, 2 land, "
                             "3 return at critical, land at emergency")


# GCS parameter name -> (BatteryConfig field, INT32?)
PARAMS = {"SIM_BAT_DRAIN": ("drain_s", False), "SIM_BAT_MIN_PCT": ("min_pct", False),
          "BAT_LOW_THR": ("low_thr", False), "BAT_CRIT_THR": ("crit_thr", False),
          "BAT_EMERGEN_THR": ("emergen_thr", False), "COM_LOW_BAT_ACT": ("low_bat_act", True)}


def warning_of(charge: float, cfg: BatteryConfig) -> int:
    """PX4's warning level of a state of charge (0..1)."""
    if charge < cfg.emergen_thr:
        return EMERGENCY
    if charge < cfg.crit_thr:
        return CRITICAL
    if charge < cfg.low_thr:
        return LOW
    return NONE


def action_of(warning: int, act: int) -> str:
    """PX4's failsafe action for a warning level under COM_LOW_BAT_ACT `act`."""
    if warning == CRITICAL:
        return {1: "return", 2: "land", 3: "return"}.get(act, "warning")
    if warning == EMERGENCY:
        return {1: "return", 2: "land", 3: "land"}.get(act, "warning")
    return "warning" if warning == LOW else "none"


class Battery:
    """The battery of one vehicle and the failsafe's memory of this flight (module docstring)."""

    def __init__(self, cfg: BatteryConfig = BatteryConfig()):
        self.cfg = cfg
        self.charge = 1.0          # state of charge, 0..1 (PX4's battery_percentage)
        self.warning = NONE
        self._t = None             # vehicle time of the last armed step
        self._reached = NONE       # the highest level this flight has reacted to
        self._selected = "none"    # the strongest action this flight has taken

    @property
    def voltage_v(self) -> float:
        """The pack's voltage."""
        return N_CELLS * (V_EMPTY + (V_CHARGED - V_EMPTY) * self.charge)

    def update(self, t_s: float, armed: bool):
        """One step at vehicle time `t_s`: drain (armed) or recharge (disarmed), and the failsafe. Returns
        (texts, action): the STATUSTEXTs to say [(severity, text)] and the action newly taken ("return", "land")
        or None."""
        cfg = self.cfg
        if armed:
            if self._t is not None:
                self.charge -= (t_s - self._t) / cfg.drain_s
            self._t = t_s
        else:
            self.charge, self._t = 1.0, None
        self.charge = max(self.charge, cfg.min_pct / 100.0)
        self.warning = warning_of(self.charge, cfg)
        if not armed:  # PX4 clears the battery actions when the vehicle disarms (and arms full again)
            self._reached, self._selected = NONE, "none"
            return [], None
        if self.warning <= self._reached:
            return [], None
        self._reached = self.warning
        action = action_of(self.warning, cfg.low_bat_act)
        if RANK[action] <= RANK[self._selected]:  # nothing stronger: the level's warning (PX4's notification)
            return [WARNING_TEXT[self.warning]], None
        self._selected = action
        if action == "warning":
            return [WARNING_TEXT[self.warning]], None
        return [(MAV.MAV_SEVERITY_CRITICAL, f"{CAUSE[self.warning]}: switching to {ACTION_WORD[action]}"),
                (MAV.MAV_SEVERITY_CRITICAL, "Failsafe activated")], action


def sys_status_fields(bat: Battery | None) -> tuple[int, int, int]:
    """SYS_STATUS (voltage_battery mV, current_battery cA, battery_remaining %): unknown (UINT16_MAX, -1, -1)
    without a battery; PX4 rounds the remaining percentage up."""
    if bat is None:
        return 65535, -1, -1
    return int(round(bat.voltage_v * 1000.0)), -1, int(math.ceil(bat.charge * 100.0 - 1e-9))


def battery_status(bat: Battery | None):
    """BATTERY_STATUS as PX4 streams it: every cell at the pack's voltage over the cells (mV; unused cells
    UINT16_MAX), no current or consumption (-1), no temperature (INT16_MAX), the charge state of the warning."""
    if bat is None:
        return None
    mv, _, pct = sys_status_fields(bat)
    cell = int(round(bat.voltage_v * 1000.0 / N_CELLS))
    cells = [cell] * N_CELLS + [65535] * (10 - N_CELLS)
    return MAV.MAVLink_battery_status_message(0, MAV.MAV_BATTERY_FUNCTION_ALL, MAV.MAV_BATTERY_TYPE_LIPO, 32767,
                                              cells, -1, -1, -1, pct, 0, CHARGE_STATE[bat.warning])
