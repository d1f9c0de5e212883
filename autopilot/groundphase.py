"""The vehicle on the ground: spool-up and idle after arming, the takeoff ramp, PX4's multicopter land detector,
auto-disarm (docs/ground.md).

Pure: time is the vehicle clock passed in. `autopilot.flight.Autopilot.step` asks `GroundPhase.step` once per
control period, after the commander has given the reference of its mode; the answer says whether the law flies
(with the reference eased in during the takeoff ramp, or pushed down after a landing's last point, as PX4's land
mode keeps descending until the land detector fires) or whether the rotors turn at a set speed with the law's
memory held at rest (spool-up, idle on the ground). The commander's `landed` is this module's.

States (PX4's takeoff states): DISARMED, SPOOLUP (the rotors ramp to idle over COM_SPOOLUP_TIME), READY (on the
ground at idle, waiting for a reference that climbs), RAMPUP (the law flies, the climb eased in over
MPC_TKO_RAMP_T), FLIGHT (the land detector watches). A vehicle that starts with its rotors at hover and a
reference above (the paper's scenarios) has COM_SPOOLUP_TIME = MPC_TKO_RAMP_T = 0: it passes from DISARMED to
FLIGHT in its first step, which the law flies exactly as before.

The land detector has PX4's three stages, each true once its condition has held LNDMC_TRIG_TIME / 3, false at
once: ground contact (low thrust or within 1 m of the ground, a descent commanded, no vertical movement, little
horizontal movement; from here the law is held and the rotors idle), maybe landed (ground contact, minimal
thrust, no roll/pitch rotation), landed. Where and why it departs from PX4: docs/ground.md.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from l1quad.config import param
from l1quad.mavlink.mav import MAV

DISARMED, SPOOLUP, READY, RAMPUP, FLIGHT = "disarmed", "spoolup", "ready", "rampup", "flight"
ON_GROUND = (DISARMED, SPOOLUP, READY)
TAKEOFF_CLIMB_M = 0.2      # as PX4: a reference this far above the vehicle asks for a takeoff
TAKEOFF_CLIMB_MPS = 0.3    # or a reference climbing faster than this
DESCENT_MPS = 0.1          # a reference sinking faster than this is a commanded descent (ground contact needs one)
LOW_THRUST_OF_HOVER = 0.3  # PX4: ground contact below MPC_THR_MIN + 30 % of (hover - MPC_THR_MIN)
MIN_THRUST_OF_HOVER = 0.1  # maybe landed below MPC_THR_MIN + 10 % of it
WIDEN = 2.5                # PX4 widens the speed and rotation limits once maybe landed
CLOSE_TO_GROUND_M = 1.0    # PX4 (with a range finder): this close to the ground stands in for the thrust criteria
CLOCK_EPS_S = 1e-7         # vehicle times are whole microseconds: a difference this short of a delay is the delay


def elapsed(t_s: float, since_s: float, delay_s: float) -> bool:
    """True when `delay_s` has passed from `since_s` to `t_s` (vehicle seconds, float sums of whole microseconds)."""
    return t_s - since_s >= delay_s - CLOCK_EPS_S


@dataclass(frozen=True)
class GroundConfig:
    """The ground phase's parameters; their GCS names (PX4's, but MOT_SPIN_ARM's, which is ArduPilot's) in
    `PARAMS`."""
    spoolup_s: float = param(1.0, 0.0, 30.0, "s", "after arming the rotors ramp to idle over this time")
    takeoff_ramp_s: float = param(3.0, 0.0, 10.0, "s", "takeoff: the climb of the reference eases in (0: none)")
    idle_frac: float = param(0.1, 0.0, 0.5, "", "rotor speed on the ground when armed, fraction of omega_max")
    disarm_land_s: float = param(2.0, -1.0, 20.0, "s", "disarm this long after landing (-1: never)")
    disarm_preflight_s: float = param(10.0, -1.0, 20.0, "s",
                                      "disarm when armed on the ground and no takeoff in this time (-1: never)")
    trigger_s: float = param(1.0, 0.1, 10.0, "s", "land detector: time through its three stages")
    z_vel_max_mps: float = param(0.25, 0.0, 5.0, "m/s", "land detector: no vertical movement below this")
    xy_vel_max_mps: float = param(1.5, 0.0, 10.0, "m/s", "land detector: horizontal speed allowed when landed")
    rot_max_dps: float = param(20.0, 0.0, 360.0, "deg/s", "land detector: roll/pitch rate allowed when landed")
    thr_min: float = param(0.12, 0.0, 0.5, "", "minimum collective thrust in flight, fraction of the maximum")


# GCS parameter name -> GroundConfig field
PARAMS = {"COM_SPOOLUP_TIME": "spoolup_s", "MPC_TKO_RAMP_T": "takeoff_ramp_s", "MOT_SPIN_ARM": "idle_frac",
          "COM_DISARM_LAND": "disarm_land_s", "COM_DISARM_PRFLT": "disarm_preflight_s",
          "LNDMC_TRIG_TIME": "trigger_s", "LNDMC_Z_VEL_MAX": "z_vel_max_mps", "LNDMC_XY_VEL_MAX": "xy_vel_max_mps",
          "LNDMC_ROT_MAX": "rot_max_dps", "MPC_THR_MIN": "thr_min"}

# A vehicle that starts with its rotors at hover is past spool-up and needs no ramp (the paper's scenarios)
AIRBORNE_START = {"COM_SPOOLUP_TIME": 0.0, "MPC_TKO_RAMP_T": 0.0}


def with_params(cfg: GroundConfig, values: dict) -> GroundConfig:
    """`cfg` with the GCS parameters of `values` (names of `PARAMS`) applied."""
    return dataclasses.replace(cfg, **{PARAMS[k]: float(v) for k, v in values.items()})


class Hysteresis:
    """True once the input has been true for `delay_s` (vehicle time), false as soon as it is false."""

    def __init__(self):
        self.since = None
        self.state = False

    def update(self, t_s: float, value: bool, delay_s: float) -> bool:
        if not value:
            self.since, self.state = None, False
        else:
            if self.since is None:
                self.since = t_s
            self.state = elapsed(t_s, self.since, delay_s)
        return self.state


class LandDetector:
    """PX4's multicopter land detector (module docstring): `update` returns (ground contact, maybe landed,
    landed)."""

    def __init__(self):
        self.contact = Hysteresis()
        self.maybe = Hysteresis()
        self.landed = Hysteresis()

    def reset(self) -> None:
        self.__init__()

    def update(self, cfg: GroundConfig, t_s: float, vel, rates_xy_radps: float, thrust: float, hover: float,
               descending: bool, height_m: float):
        """`vel` (m/s, Z-up), `rates_xy_radps` the roll/pitch rate magnitude, `thrust` the commanded collective
        thrust and `hover` the hover thrust (fractions of the maximum), `descending` a descent commanded,
        `height_m` the height above home (the ground's height: the distance a range finder would give PX4)."""
        maybe = self.maybe.state
        if not (descending or maybe or self.landed.state):  # the common case in flight: no stage can hold
            self.contact.since = self.maybe.since = self.landed.since = None
            self.contact.state = False
            return False, False, False
        widen = WIDEN if maybe else 1.0
        close = height_m <= CLOSE_TO_GROUND_M
        low = close or thrust <= cfg.thr_min + (hover - cfg.thr_min) * LOW_THRUST_OF_HOVER
        still = abs(vel[2]) <= cfg.z_vel_max_mps * widen
        slow = math.hypot(vel[0], vel[1]) <= cfg.xy_vel_max_mps
        contact = low and still and slow and (descending or maybe or self.landed.state)
        dt = cfg.trigger_s / 3.0
        c = self.contact.update(t_s, contact, dt)
        minimal = thrust <= cfg.thr_min + (hover - cfg.thr_min) * MIN_THRUST_OF_HOVER
        no_rotation = rates_xy_radps <= math.radians(cfg.rot_max_dps) * widen
        m = self.maybe.update(t_s, c and (minimal or close or maybe) and no_rotation, dt)
        return c, m, self.landed.update(t_s, m, dt)


def _smoothstep(x: float):
    """(s, s', s'') of the quintic smooth step 10x^3 - 15x^4 + 6x^5 on [0, 1]: s' and s'' vanish at both ends, so
    the eased reference keeps a continuous acceleration (the laws feed it forward)."""
    s = x * x * x * (10.0 + x * (6.0 * x - 15.0))
    return s, 30.0 * x * x * (x - 1.0) ** 2, 60.0 * x * (2.0 * x - 1.0) * (x - 1.0)


class GroundPhase:
    """One vehicle's ground phase (module docstring)."""

    def __init__(self, cfg: GroundConfig | None = None):
        self.cfg = cfg if cfg is not None else GroundConfig()
        self.state = DISARMED
        self.detector = LandDetector()
        self.t_armed = 0.0
        self.t_takeoff = 0.0
        self.z_takeoff = 0.0
        self.t_landed = None       # vehicle time of the last landing (None: none since arming)
        self.last_landing_s = None  # and of the last landing ever
        self.flew = False          # took off since arming
        self.push = None           # (t, z) where the landing's push below its last point began
        self.rotor_frac = 0.0      # the rotor speed this phase set at the last step (None: the law's)
        self.armings = 0           # the commander's arming count at the last arming seen
        self._home, self._home_height = None, 0.0

    @property
    def on_ground(self) -> bool:
        return self.state in ON_GROUND

    def step(self, commander, t_s: float, pos, vel, rates_xy_radps: float, thrust: float, hover: float, ref):
        """One control period: (reference for the law, rotor speed or None). A rotor speed (fraction of omega_max)
        means the law's memory is held at rest and the rotors turn at that speed; None means the law flies `ref`
        (p_d, v_d, a_d, psi_d), possibly eased in or pushed down. `thrust`: the law's collective thrust at the last
        step, `hover` the hover thrust (fractions of the maximum). May disarm the commander (auto-disarm)."""
        if self.rotor_frac is not None:  # the rotors turned at a set speed: that is the thrust the detector sees
            thrust = self.rotor_frac * self.rotor_frac
        ref, self.rotor_frac = out = self._step(commander, t_s, pos, vel, rates_xy_radps, thrust, hover, ref)
        return out

    def _step(self, c, t_s, pos, vel, rates_xy_radps, thrust, hover, ref):
        cfg = self.cfg
        if not c.armed:
            if self.state != DISARMED:
                self.state, self.t_landed, self.push = DISARMED, None, None
                self.detector.reset()
            c.landed = True
            return ref, 0.0
        if self.state == DISARMED or c.armings != self.armings:  # armed (again, maybe since the last step)
            self.state, self.t_armed, self.flew, self.t_landed, self.push = SPOOLUP, t_s, False, None, None
            self.armings = c.armings
            self.detector.reset()
        if self.state == SPOOLUP:
            if not elapsed(t_s, self.t_armed, cfg.spoolup_s):
                return ref, cfg.idle_frac * (t_s - self.t_armed) / cfg.spoolup_s
            self.state = READY
        if self.state == READY:
            if not self._wants_takeoff(pos, ref):
                return ref, self._idle_or_disarm(c, t_s)
            self.state, self.t_takeoff, self.z_takeoff, self.flew = RAMPUP, t_s, pos[2], True
            self.t_landed = self.push = None
            c.landed = False
        if self.state == RAMPUP:
            tau = t_s - self.t_takeoff
            if not elapsed(t_s, self.t_takeoff, cfg.takeoff_ramp_s):
                return self._eased(ref, tau / cfg.takeoff_ramp_s), None
            self.state = FLIGHT
            self.detector.reset()
        return self._flight(c, t_s, pos, vel, rates_xy_radps, thrust, hover, ref)

    def _wants_takeoff(self, pos, ref) -> bool:
        p, v = ref[0], ref[1]
        return p[2] > pos[2] + TAKEOFF_CLIMB_M or v[2] > TAKEOFF_CLIMB_MPS

    def _idle_or_disarm(self, c, t_s: float) -> float:
        cfg = self.cfg
        if self.t_landed is not None:
            if cfg.disarm_land_s >= 0.0 and elapsed(t_s, self.t_landed, cfg.disarm_land_s):
                c.disarm(reason=f"landed, disarming (COM_DISARM_LAND {cfg.disarm_land_s:g} s)")
                return 0.0
        elif not self.flew and c.mode == "hold" and cfg.disarm_preflight_s >= 0.0 and \
                elapsed(t_s, self.t_armed, cfg.disarm_preflight_s):  # (a takeoff asked for is not "no takeoff")
            c.disarm(reason=f"no takeoff, disarming (COM_DISARM_PRFLT {cfg.disarm_preflight_s:g} s)")
            return 0.0
        return cfg.idle_frac

    def _eased(self, ref, x: float):
        """The reference with its climb from the takeoff height eased in by a smooth step of x (0..1): p_z = z0 + s dz,
        and its derivatives by the product rule (dz = p_z - z0 of the commander's reference)."""
        p, v, a, yaw = ref
        s, ds, dds = _smoothstep(x)
        T = self.cfg.takeoff_ramp_s
        dz = p[2] - self.z_takeoff
        return ((p[0], p[1], self.z_takeoff + s * dz), (v[0], v[1], s * v[2] + ds / T * dz),
                (a[0], a[1], s * a[2] + 2.0 * ds / T * v[2] + dds / (T * T) * dz), yaw)

    def _flight(self, c, t_s, pos, vel, rates_xy_radps, thrust, hover, ref):
        ref = self._pushed(c, t_s, ref)
        descending = ref[1][2] < -DESCENT_MPS
        d = self.detector
        watching = descending or d.maybe.state or d.landed.state  # else the detector needs no height
        contact, maybe, landed = d.update(self.cfg, t_s, vel, rates_xy_radps, thrust, hover, descending,
                                          pos[2] - self._home_z(c) if watching else math.inf)
        if landed:
            self.state, self.t_landed, self.push = READY, t_s, None
            self.last_landing_s = t_s
            c.landed = True
            c.say(MAV.MAV_SEVERITY_INFO, "landing detected")
            return ref, self._idle_or_disarm(c, t_s)
        # PX4 idles at maybe landed; these laws fight the ground they touch (the L1 estimates take the gear's
        # reaction for a disturbance), so they are held from the ground contact on
        return ref, (self.cfg.idle_frac if contact else None)

    def _home_z(self, c) -> float:
        """Home's height in the local frame (cached: it moves only with DO_SET_HOME)."""
        if self._home != c.home:
            self._home, self._home_height = c.home, c.home_point()[2]
        return self._home_height

    def _pushed(self, c, t_s, ref):
        """After a landing's last point (the trajectory's `landed`), the reference keeps sinking at
        MPC_LAND_SPEED until the detector fires, as PX4's land mode does."""
        tr = c.trajectory
        if tr is None or not tr.landed:
            self.push = None
            return ref
        if self.push is None:
            self.push = (t_s, ref[0][2])
        speed = c.nav.land_speed_mps
        p, v, a, yaw = ref
        return (p[0], p[1], self.push[1] - speed * (t_s - self.push[0])), (v[0], v[1], -speed), (a[0], a[1], 0.0), yaw

    def landed_state(self, commander, height_m: float | None) -> int:
        """MAV_LANDED_STATE of the vehicle (`height_m`: its estimated height, None when unknown)."""
        if self.on_ground:
            return MAV.MAV_LANDED_STATE_ON_GROUND
        if self.state == RAMPUP or commander.mode == "takeoff":
            return MAV.MAV_LANDED_STATE_TAKEOFF
        if self.push is not None or (commander.mode in ("land", "rtl") and height_m is not None and height_m < 1.0):
            return MAV.MAV_LANDED_STATE_LANDING
        return MAV.MAV_LANDED_STATE_IN_AIR
