"""The vehicle's flight log as ULog topics: the autopilot's per-step rows mapped to PX4's topics and fields, and to
l1quad_* topics of the laws' own quantities (pure: arrays in, arrays out; the file is `l1quad.ulogfile`'s).

What the autopilot records each control step (`ROW_FIELDS`, one float64 row): the `l1quad.telemetry.CONTROL_FIELDS`
sample of the step (what Zenoh's `autopilot/control` carries), then the estimate the law flew on (`ESTIMATE_FIELDS`,
the paper's Z-up frames) and whether it had a position; beside it, in int64, the step's vehicle time and the time of
the ODOMETRY the estimate came from. Status samples (`StatusSample`) come on every change and once a second; truth
rows (`l1quad.telemetry.TRUTH_FIELDS`, the simulator's Zenoh samples) when the autopilot heard them.

`topics(flight)` turns a `Flight` into `Topic`s: PX4's names, fields and units (NED/FRD frames, `timestamp` the
vehicle clock in µs), a subset of PX4's fields where the autopilot has the quantity; conversions through
`l1quad.frames` only. Rates: every topic at the control rate except `vehicle_global_position` (every
`GLOBAL_POSITION_EVERY`-th step), `vehicle_status` and `vehicle_land_detected` (each status sample),
`battery_status` (each battery sample) and the truth topics (each truth sample: one per control step).
docs/logs.md lists every field.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from l1quad import frames, geo
from l1quad.telemetry import CONTROL_FIELDS, CONTROL_INDEX, TRUTH_FIELDS, TRUTH_INDEX, _vec

ESTIMATE_FIELDS = (_vec("est_pos_m", 3) + _vec("est_vel_mps", 3) + _vec("est_eta_rad", 3, ("phi", "theta", "psi"))
                   + _vec("est_eta_rate_radps", 3, ("phi", "theta", "psi")))
ROW_FIELDS = CONTROL_FIELDS + ESTIMATE_FIELDS + ("position_valid",)
ROW_INDEX = {name: i for i, name in enumerate(ROW_FIELDS)}
EST0 = len(CONTROL_FIELDS)  # first estimate column of a row
GLOBAL_POSITION_EVERY = 10  # vehicle_global_position at 10 Hz (PX4 logs it at 5 Hz by default)
BATTERY_FIELDS = ("time_us", "voltage_v", "remaining", "warning")  # a battery sample (`Flight.battery` columns)
NUM_MOTOR_CONTROLS = 12     # ActuatorMotors.NUM_CONTROLS

# PX4's VehicleStatus.nav_state of a PX4 custom mode (main, sub): commander/px4_custom_mode.h's mapping
NAV_STATE = {(1, 0): 0, (2, 0): 1, (3, 0): 2, (4, 2): 17, (4, 3): 4, (4, 4): 3, (4, 5): 5, (4, 6): 18, (5, 0): 10,
             (6, 0): 14, (7, 0): 15}
NAV_STATE_AUTO_LOITER = 4
ARMING_STATE_DISARMED, ARMING_STATE_ARMED = 1, 2
VEHICLE_TYPE_ROTARY_WING = 1
MAV_TYPE_QUADROTOR = 2

# l1quad_* topics: CONTROL_FIELDS by group (every field but time_usec in exactly one), then the truth
_GROUPS = {
    "l1quad_sliding": ("err_pos_m", "err_vel_mps", "err_eta_rad", "sigma_p", "sigma_eta"),
    "l1quad_l1": ("dhat_p", "dhat_eta", "ul1_p", "ul1_eta"),
    "l1quad_control": ("ref_pos_m", "ref_vel_mps", "ref_acc_mps2", "ueq_p", "ust_p", "ueq_eta", "ust_eta", "wrench",
                       "eta_cmd_rad", "eta_cmd_rate_radps", "rotor_force_n", "saturated_rotors", "rotor_cmd_radps",
                       "controller", "armed"),
}


def _group_fields(prefixes) -> tuple:
    """The CONTROL_FIELDS named `prefix` or `prefix_SUFFIX` (one component: x, y, z, 1..4), in their order."""
    return tuple(f for f in CONTROL_FIELDS[1:] if any(f == p or (f.startswith(p + "_") and "_" not in f[len(p) + 1:])
                                                      for p in prefixes))


L1QUAD_TOPICS = {name: _group_fields(prefixes) for name, prefixes in _GROUPS.items()}
L1QUAD_TOPICS["l1quad_truth"] = TRUTH_FIELDS[1:]


@dataclass(frozen=True)
class StatusSample:
    """The vehicle's state at `time_us` as vehicle_status and vehicle_land_detected log it: armed, the PX4 custom
    mode (HEARTBEAT.custom_mode), and the land detector's three stages with the ground phase's on-ground."""
    time_us: int
    armed: bool
    custom_mode: int
    landed: bool
    ground_contact: bool
    maybe_landed: bool


@dataclass
class Flight:
    """One log's recorded data (module docstring): `time_us` and `sample_us` (k,) int64, `rows` (k, len(ROW_FIELDS)),
    `status` [StatusSample], `truth` (m, len(TRUTH_FIELDS)) or None, `battery` (b, len(BATTERY_FIELDS)) or None (a
    vehicle without a battery); the local frame's `origin` (lat, lon, alt) and
    the nominal vehicle's `thrust_max_n` (4 b omega_max^2) and `omega_max_radps`; `system_id`."""
    time_us: np.ndarray
    sample_us: np.ndarray
    rows: np.ndarray
    status: list = field(default_factory=list)
    truth: np.ndarray | None = None
    battery: np.ndarray | None = None
    origin: tuple = geo.DEFAULT_HOME
    thrust_max_n: float = 1.0
    omega_max_radps: float = 1.0
    system_id: int = 1


@dataclass(frozen=True)
class Topic:
    """One ULog topic: `fields` [(ULog type, name, array length or 0)] in order (`timestamp` first), `columns`
    {flattened name ('q[0]' for arrays): (n,) array}."""
    name: str
    fields: tuple
    columns: dict

    @property
    def size(self) -> int:
        """Samples in the topic."""
        return len(self.columns["timestamp"])

    def format(self) -> str:
        """The ULog format line ('name:uint64_t timestamp;float x;...')."""
        return self.name + ":" + "".join(f"{t}[{n}] {f};" if n else f"{t} {f};" for t, f, n in self.fields)


def _topic(name: str, spec, cols: dict) -> Topic:
    """A Topic from a spec ['type name' or 'type[n] name', ...] and columns ({name: (k,) or (k, n) array})."""
    fields, columns = [], {}
    for item in spec:
        typ, fname = item.split()
        n = int(typ[typ.index("[") + 1:-1]) if "[" in typ else 0
        base = typ.split("[")[0]
        fields.append((base, fname, n))
        value = np.asarray(cols[fname])
        if n:
            for j in range(n):
                columns[f"{fname}[{j}]"] = value[:, j]
        else:
            columns[fname] = value
    return Topic(name, tuple(fields), columns)


def _ned(a: np.ndarray) -> np.ndarray:
    """(k, 3) Z-up vectors -> (k, 3) NED/FRD (`l1quad.frames.zup_to_ned` on the columns)."""
    return np.column_stack(frames.zup_to_ned(a.T))


def _quat_ned(eta: np.ndarray) -> np.ndarray:
    """(k, 4) NED quaternions (w, x, y, z) of (k, 3) Z-up Euler angles."""
    q = np.empty((len(eta), 4))
    frames.quat_from_euler_rows(np.ascontiguousarray(eta, dtype=np.float64), q)
    return np.column_stack(frames.quat_zup_to_ned(q.T))


def _rates_frd(eta: np.ndarray, eta_dot: np.ndarray) -> np.ndarray:
    """(k, 3) body rates FRD of Z-up Euler angles and their rates."""
    w = np.empty((len(eta), 3))
    frames.body_rates_rows(np.ascontiguousarray(eta, dtype=np.float64),
                           np.ascontiguousarray(eta_dot, dtype=np.float64), w)
    return _ned(w)


def _yaw_ned(psi_zup: np.ndarray) -> np.ndarray:
    """Heading (rad, NED, -pi..pi) of Z-up yaw angles."""
    psi = np.ascontiguousarray(frames.euler_zup_to_ned(0.0, 0.0, psi_zup)[2], dtype=np.float64).reshape(-1)
    out = np.empty(len(psi))
    frames.wrap_pi_rows(psi, out)
    return out


def _cols(rows: np.ndarray, index: dict, names) -> np.ndarray:
    return rows[:, [index[n] for n in names]]


LOCAL_POSITION = ("uint64_t timestamp", "uint64_t timestamp_sample", "bool xy_valid", "bool z_valid",
                  "bool v_xy_valid", "bool v_z_valid", "float x", "float y", "float z", "float vx", "float vy",
                  "float vz", "float z_deriv", "float heading", "bool xy_global", "bool z_global",
                  "uint64_t ref_timestamp", "double ref_lat", "double ref_lon", "float ref_alt",
                  "bool dead_reckoning")


def _local_position(name, t, t_sample, pos, vel, psi, valid, dead, origin) -> Topic:
    k = len(t)
    ones = np.ones(k, dtype=bool)
    p, v = _ned(pos), _ned(vel)
    return _topic(name, LOCAL_POSITION, dict(
        timestamp=t, timestamp_sample=t_sample, xy_valid=valid, z_valid=valid, v_xy_valid=ones, v_z_valid=ones,
        x=p[:, 0], y=p[:, 1], z=p[:, 2], vx=v[:, 0], vy=v[:, 1], vz=v[:, 2], z_deriv=v[:, 2], heading=_yaw_ned(psi),
        xy_global=ones, z_global=ones, ref_timestamp=np.zeros(k, dtype=np.uint64), ref_lat=np.full(k, origin[0]),
        ref_lon=np.full(k, origin[1]), ref_alt=np.full(k, origin[2]), dead_reckoning=dead))


def _estimate_topics(f: Flight) -> list:
    R, ix = f.rows, ROW_INDEX
    t, ts = f.time_us, f.sample_us
    pos = R[:, EST0:EST0 + 3]
    vel = R[:, EST0 + 3:EST0 + 6]
    eta = R[:, EST0 + 6:EST0 + 9]
    eta_dot = R[:, EST0 + 9:EST0 + 12]
    valid = R[:, ix["position_valid"]] > 0.5
    dead = ~valid | (ts < t)  # without a position, or propagated from the IMU past the last ODOMETRY
    out = [_local_position("vehicle_local_position", t, ts, pos, vel, eta[:, 2], valid, dead, f.origin)]
    g = slice(None, None, GLOBAL_POSITION_EVERY)
    ned = _ned(pos[g])
    geod = np.array([geo.ned_to_geodetic(n, e, d, f.origin) for n, e, d in ned.tolist()]).reshape(-1, 3)
    out.append(_topic("vehicle_global_position", (
        "uint64_t timestamp", "uint64_t timestamp_sample", "double lat", "double lon", "float alt",
        "bool lat_lon_valid", "bool alt_valid", "bool dead_reckoning"), dict(
        timestamp=t[g], timestamp_sample=ts[g], lat=geod[:, 0], lon=geod[:, 1], alt=geod[:, 2],
        lat_lon_valid=valid[g], alt_valid=valid[g], dead_reckoning=dead[g])))
    out.append(_topic("vehicle_attitude", ("uint64_t timestamp", "uint64_t timestamp_sample", "float[4] q"),
                      dict(timestamp=t, timestamp_sample=ts, q=_quat_ned(eta))))
    out.append(_topic("vehicle_angular_velocity", ("uint64_t timestamp", "uint64_t timestamp_sample",
                                                   "float[3] xyz"),
                      dict(timestamp=t, timestamp_sample=ts, xyz=_rates_frd(eta, eta_dot))))
    return out


def _setpoint_topics(f: Flight) -> list:
    R, ix, t = f.rows, CONTROL_INDEX, f.time_us
    ref_p = _ned(_cols(R, ix, _vec("ref_pos_m", 3)))
    ref_v = _ned(_cols(R, ix, _vec("ref_vel_mps", 3)))
    ref_a = _ned(_cols(R, ix, _vec("ref_acc_mps2", 3)))
    eta_cmd = _cols(R, ix, _vec("eta_cmd_rad", 3))
    rate_cmd = _cols(R, ix, _vec("eta_cmd_rate_radps", 3))
    roll, pitch, yaw = frames.euler_zup_to_ned(eta_cmd[:, 0], eta_cmd[:, 1], eta_cmd[:, 2])
    yawspeed = frames.euler_zup_to_ned(0.0, 0.0, rate_cmd[:, 2])[2]
    k = len(t)
    thrust = np.zeros((k, 3))
    thrust[:, 2] = -R[:, ix["wrench_1"]] / f.thrust_max_n  # multicopters: -throttle along body z (PX4's convention)
    motors = np.full((k, NUM_MOTOR_CONTROLS), math.nan)  # NaN: no motor there (PX4)
    motors[:, :4] = _cols(R, ix, _vec("rotor_cmd_radps", 4)) / f.omega_max_radps
    return [
        _topic("vehicle_local_position_setpoint", (
            "uint64_t timestamp", "float x", "float y", "float z", "float yaw", "float yawspeed", "float vx",
            "float vy", "float vz", "float[3] acceleration"), dict(
            timestamp=t, x=ref_p[:, 0], y=ref_p[:, 1], z=ref_p[:, 2], yaw=_yaw_ned(eta_cmd[:, 2]),
            yawspeed=yawspeed, vx=ref_v[:, 0], vy=ref_v[:, 1], vz=ref_v[:, 2], acceleration=ref_a)),
        _topic("vehicle_attitude_setpoint", (
            "uint64_t timestamp", "float roll_body", "float pitch_body", "float yaw_body", "float yaw_sp_move_rate",
            "float[4] q_d", "float[3] thrust_body"), dict(
            timestamp=t, roll_body=roll, pitch_body=pitch, yaw_body=_yaw_ned(eta_cmd[:, 2]),
            yaw_sp_move_rate=yawspeed, q_d=_quat_ned(eta_cmd), thrust_body=thrust)),
        _topic("actuator_motors", ("uint64_t timestamp", "uint64_t timestamp_sample", "uint16_t reversible_flags",
                                   f"float[{NUM_MOTOR_CONTROLS}] control"),
               dict(timestamp=t, timestamp_sample=f.sample_us, reversible_flags=np.zeros(k, dtype=np.uint16),
                    control=motors)),
    ]


def nav_state(custom_mode: int) -> int:
    """PX4's nav_state of a HEARTBEAT custom_mode (main << 16 | sub << 24); AUTO_LOITER when unknown."""
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    return NAV_STATE.get((main, sub if main == 4 else 0), NAV_STATE_AUTO_LOITER)


def _status_topics(f: Flight) -> list:
    s = f.status
    if not s:
        return []
    t = np.array([x.time_us for x in s], dtype=np.uint64)
    armed = np.array([x.armed for x in s])
    nav = np.array([nav_state(x.custom_mode) for x in s], dtype=np.uint8)
    landed = np.array([x.landed for x in s])
    armed_at = takeoff_at = nav_at = 0
    armed_time, takeoff_time, nav_time = [], [], []
    for i, x in enumerate(s):  # the times of the last arming, takeoff and mode change, as PX4's commander keeps
        if x.armed and (i == 0 or not s[i - 1].armed):
            armed_at = x.time_us
        if x.armed and not x.landed and (i == 0 or s[i - 1].landed or not s[i - 1].armed):
            takeoff_at = x.time_us
        if i == 0 or nav[i] != nav[i - 1]:
            nav_at = x.time_us
        armed_time.append(armed_at)
        takeoff_time.append(takeoff_at)
        nav_time.append(nav_at)
    k = len(s)
    u8 = lambda v: np.full(k, v, dtype=np.uint8)  # noqa: E731 - a constant column
    status = _topic("vehicle_status", (
        "uint64_t timestamp", "uint64_t armed_time", "uint64_t takeoff_time", "uint8_t arming_state",
        "uint64_t nav_state_timestamp", "uint8_t nav_state_user_intention", "uint8_t nav_state", "uint8_t hil_state",
        "uint8_t vehicle_type", "bool failsafe", "bool is_vtol", "uint8_t system_type", "uint8_t system_id",
        "uint8_t component_id", "bool pre_flight_checks_pass"), dict(
        timestamp=t, armed_time=np.array(armed_time, dtype=np.uint64),
        takeoff_time=np.array(takeoff_time, dtype=np.uint64),
        arming_state=np.where(armed, ARMING_STATE_ARMED, ARMING_STATE_DISARMED).astype(np.uint8),
        nav_state_timestamp=np.array(nav_time, dtype=np.uint64), nav_state_user_intention=nav, nav_state=nav,
        hil_state=u8(0), vehicle_type=u8(VEHICLE_TYPE_ROTARY_WING), failsafe=np.zeros(k, dtype=bool),
        is_vtol=np.zeros(k, dtype=bool), system_type=u8(MAV_TYPE_QUADROTOR), system_id=u8(f.system_id),
        component_id=u8(1), pre_flight_checks_pass=np.ones(k, dtype=bool)))
    land = _topic("vehicle_land_detected", (
        "uint64_t timestamp", "bool freefall", "bool ground_contact", "bool maybe_landed", "bool landed"), dict(
        timestamp=t, freefall=np.zeros(k, dtype=bool), ground_contact=np.array([x.ground_contact for x in s]),
        maybe_landed=np.array([x.maybe_landed for x in s]), landed=landed))
    return [status, land]


def _battery_topics(f: Flight) -> list:
    B = f.battery
    if B is None or len(B) == 0:
        return []
    k = len(B)
    unknown = np.full(k, -1.0)  # PX4: -1 where the battery reports no current or consumption
    return [_topic("battery_status", (
        "uint64_t timestamp", "bool connected", "float voltage_v", "float voltage_filtered_v", "float current_a",
        "float current_filtered_a", "float discharged_mah", "float remaining", "uint8_t id", "uint8_t warning"),
        dict(timestamp=B[:, 0].astype(np.uint64), connected=np.ones(k, dtype=bool), voltage_v=B[:, 1],
             voltage_filtered_v=B[:, 1], current_a=unknown, current_filtered_a=unknown, discharged_mah=unknown,
             remaining=B[:, 2], id=np.ones(k, dtype=np.uint8), warning=B[:, 3].astype(np.uint8)))]


def _l1quad_topics(f: Flight) -> list:
    out = []
    for name, names in L1QUAD_TOPICS.items():
        if name == "l1quad_truth":
            continue
        cols = {n: f.rows[:, CONTROL_INDEX[n]] for n in names}
        out.append(_topic(name, ("uint64_t timestamp",) + tuple(f"float {n}" for n in names),
                          dict(timestamp=f.time_us, **cols)))
    return out


def _truth_topics(f: Flight) -> list:
    T = f.truth
    if T is None or len(T) == 0:
        return []
    ix = TRUTH_INDEX
    t = T[:, 0].astype(np.uint64)
    pos, vel = _cols(T, ix, _vec("pos_m", 3)), _cols(T, ix, _vec("vel_mps", 3))
    quat = _cols(T, ix, _vec("quat", 4, ("w", "x", "y", "z")))
    k = len(t)
    ones, zeros = np.ones(k, dtype=bool), np.zeros(k, dtype=bool)
    names = L1QUAD_TOPICS["l1quad_truth"]
    return [
        _local_position("vehicle_local_position_groundtruth", t, t, pos, vel, T[:, ix["eta_rad_psi"]], ones, zeros,
                        f.origin),
        _topic("vehicle_attitude_groundtruth", ("uint64_t timestamp", "uint64_t timestamp_sample", "float[4] q"),
               dict(timestamp=t, timestamp_sample=t, q=np.column_stack(frames.quat_zup_to_ned(quat.T)))),
        _topic("vehicle_angular_velocity_groundtruth", ("uint64_t timestamp", "uint64_t timestamp_sample",
                                                       "float[3] xyz"),
               dict(timestamp=t, timestamp_sample=t, xyz=_ned(_cols(T, ix, _vec("rates_radps", 3))))),
        _topic("l1quad_truth", ("uint64_t timestamp",) + tuple(f"float {n}" for n in names),
               dict(timestamp=t, **{n: T[:, ix[n]] for n in names})),
    ]


def topics(flight: Flight) -> list:
    """Every topic of `flight` (module docstring), the empty ones left out."""
    out = (_estimate_topics(flight) + _setpoint_topics(flight) + _status_topics(flight) + _battery_topics(flight)
           + _l1quad_topics(flight) + _truth_topics(flight))
    return [tp for tp in out if tp.size]
