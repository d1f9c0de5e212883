"""The messages the autopilot streams to its ground stations: one builder per message, in a table.

`BUILDERS[name](server)` returns the current value of message `name` (a pymavlink message), or None when it has
nothing to say yet (no vehicle state before the simulator's first ODOMETRY). `server` is the `GcsServer`: its
`commander`, `meas` (Z-up (pos, vel, eta, eta_dot)), `time_usec`, `core` (for the thrust), `links` (for the drop
counts) and `ready_reason()`. The same builders answer MAV_CMD_REQUEST_MESSAGE (`autopilot.gcs.commands`).

Rates (`DEFAULT_RATES_HZ`) are those of PX4's default GCS stream where PX4 has one; MAV_CMD_SET_MESSAGE_INTERVAL
changes them per message (`GcsServer.rates`).
"""
from __future__ import annotations

import math

from l1quad import frames, geo
from l1quad.mavlink.mav import MAV, clamp_i16
from autopilot import battery
from autopilot.laws import control as ctl
from autopilot.commander import px4_custom_mode
from autopilot.gcs.paramserver import ENCODING_CAPABILITY
from autopilot.payload import PITCH_RANGE_DEG, YAW_RANGE_DEG, camera_quaternion

DEFAULT_RATES_HZ = {
    "HEARTBEAT": 1.0, "SYS_STATUS": 1.0, "ATTITUDE": 10.0, "LOCAL_POSITION_NED": 10.0, "GLOBAL_POSITION_INT": 5.0,
    "HOME_POSITION": 0.5, "EXTENDED_SYS_STATE": 1.0, "MISSION_CURRENT": 1.0, "VFR_HUD": 4.0,
    "GIMBAL_DEVICE_ATTITUDE_STATUS": 5.0, "GIMBAL_MANAGER_STATUS": 1.0,
    "BATTERY_STATUS": 0.5,
}
GIMBAL_DEVICE_ID = 1  # the gimbal is the autopilot's own (gimbal manager and device in one component: ids 1..6)
CAPABILITIES = (MAV.MAV_PROTOCOL_CAPABILITY_MISSION_INT | MAV.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | MAV.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE | MAV.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
                | MAV.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | ENCODING_CAPABILITY | MAV.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
SENSORS = (MAV.MAV_SYS_STATUS_SENSOR_3D_GYRO | MAV.MAV_SYS_STATUS_SENSOR_3D_ACCEL | MAV.MAV_SYS_STATUS_SENSOR_3D_MAG
           | MAV.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | MAV.MAV_SYS_STATUS_SENSOR_GPS
           | MAV.MAV_SYS_STATUS_SENSOR_BATTERY)


def _t_ms(s) -> int:
    return int(s.time_usec / 1000) & 0xFFFFFFFF


def heartbeat(s):
    c = s.commander
    base = MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MAV.MAV_MODE_FLAG_AUTO_ENABLED | \
        (MAV.MAV_MODE_FLAG_SAFETY_ARMED if c.armed else 0)
    state = MAV.MAV_STATE_ACTIVE if c.armed else MAV.MAV_STATE_STANDBY
    return MAV.MAVLink_heartbeat_message(MAV.MAV_TYPE_QUADROTOR, MAV.MAV_AUTOPILOT_PX4, base,
                                         px4_custom_mode(c.mode), state, 3)


def autopilot_version(s):
    return MAV.MAVLink_autopilot_version_message(CAPABILITIES, (1 << 24) | (1 << 16), 0, 0, 0,
                                                 [0] * 8, [0] * 8, [0] * 8, 0, 0, 1, [0] * 18)


def mission_current(s):
    c = s.commander
    seq, total, finished = c.mission_state()
    if c.mode == "mission":
        state = MAV.MISSION_STATE_COMPLETE if finished else MAV.MISSION_STATE_ACTIVE
    else:
        state = MAV.MISSION_STATE_NOT_STARTED if total else MAV.MISSION_STATE_NO_MISSION
    return MAV.MAVLink_mission_current_message(seq, total if total else 65535, state, 0)


def sys_status(s):
    c = s.commander
    healthy = SENSORS if s.meas is not None else 0
    sensors = SENSORS | MAV.MAV_SYS_STATUS_PREARM_CHECK  # pre-arm checks as PX4 reports them (MAVSDK's is_armable)
    if c.armed or s.ready_reason() is None:  # "always healthy when armed" (the spec)
        healthy |= MAV.MAV_SYS_STATUS_PREARM_CHECK
    drops = sum(link.dropped for link in s.links)
    bat = _battery(s)
    if bat is not None and bat.warning >= battery.CRITICAL:  # PX4: a critical battery is unhealthy
        healthy &= ~MAV.MAV_SYS_STATUS_SENSOR_BATTERY
    volts, amps, pct = battery.sys_status_fields(bat)
    return MAV.MAVLink_sys_status_message(sensors, sensors, healthy, 0, volts, amps, pct, 0, min(drops, 65535),
                                          0, 0, 0, 0)


def _battery(s):
    """The vehicle's `autopilot.battery.Battery` (its failsafes'), or None."""
    return getattr(s.failsafes, "battery", None)


def home_position(s):
    c = s.commander
    lat, lon, alt = c.home
    n, e, d = frames.zup_to_ned(c.home_point())
    return MAV.MAVLink_home_position_message(int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
                                             n, e, d, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0)


def extended_sys_state(s):
    c = s.commander
    ls = c.ground.landed_state(c, s.meas[0][2] if s.meas is not None else None)
    return MAV.MAVLink_extended_sys_state_message(MAV.MAV_VTOL_STATE_UNDEFINED, ls)


def attitude(s):
    if s.meas is None:
        return None
    _, _, eta, eta_dot = s.meas
    phi, th, psi = frames.euler_zup_to_ned(*eta)
    rates = frames.zup_to_ned(frames.body_rates_from_euler_rates(eta, eta_dot))
    return MAV.MAVLink_attitude_message(_t_ms(s), phi, th, psi, rates[0], rates[1], rates[2])


def _ned(s):
    """(n, e, d, vn, ve, vd) of the vehicle state."""
    pos, vel, _, _ = s.meas
    return frames.zup_to_ned(pos) + frames.zup_to_ned(vel)


def local_position_ned(s):
    if s.meas is None:
        return None
    return MAV.MAVLink_local_position_ned_message(_t_ms(s), *_ned(s))


def heading_cdeg(eta) -> int:
    """Compass heading in centidegrees [0, 36000) of Z-up Euler angles (NED yaw = -Z-up yaw)."""
    return int(math.degrees(-eta[2]) % 360 * 100) % 36000


def global_position_int(s):
    if s.meas is None:
        return None
    eta = s.meas[2]
    n, e, d, vn, ve, vd = _ned(s)
    c = s.commander
    lat, lon, alt = geo.ned_to_geodetic(n, e, d, c.origin)
    rel = alt - c.home[2]  # above home, as PX4
    return MAV.MAVLink_global_position_int_message(_t_ms(s), int(lat * 1e7), int(lon * 1e7), int(alt * 1000),
                                                   int(rel * 1000), clamp_i16(vn * 100), clamp_i16(ve * 100),
                                                   clamp_i16(vd * 100), heading_cdeg(eta))


def throttle_percent(core) -> int:
    """Collective thrust U1 of the last control step as a percentage of the configured vehicle's maximum
    (4 rotors at omega_max: 4 b omega_max^2), 0..100."""
    v = core.params.vehicle
    full = 4.0 * v.lift_coeff * v.omega_max_radps ** 2
    u1 = float(core.diagnostics[0, ctl.D_UWRENCH])
    if not (full > 0 and math.isfinite(u1)):
        return 0
    return int(round(min(100.0, max(0.0, 100.0 * u1 / full))))


def vfr_hud(s):
    if s.meas is None:
        return None
    pos, vel, eta, _ = s.meas
    speed = math.hypot(vel[0], vel[1])
    return MAV.MAVLink_vfr_hud_message(speed, speed, heading_cdeg(eta) // 100, throttle_percent(s.core),
                                       pos[2] + s.commander.origin[2], vel[2])


def _gimbal_flags(g) -> int:
    flags = MAV.GIMBAL_DEVICE_FLAGS_ROLL_LOCK | MAV.GIMBAL_DEVICE_FLAGS_PITCH_LOCK
    flags |= MAV.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME
    if g.mode == "neutral":
        flags |= MAV.GIMBAL_DEVICE_FLAGS_NEUTRAL
    return flags


def gimbal_device_attitude_status(s):
    """The mount's attitude: pitch and yaw relative to the vehicle (FRD), roll stabilised to 0."""
    g = s.commander.payload.gimbal
    nan = math.nan
    return MAV.MAVLink_gimbal_device_attitude_status_message(0, 0, _t_ms(s), _gimbal_flags(g),
                                                            camera_quaternion(0.0, (g.pitch, g.yaw)), nan, nan, nan,
                                                            0, nan, nan, GIMBAL_DEVICE_ID)


def gimbal_manager_information(s):
    caps = (MAV.GIMBAL_MANAGER_CAP_FLAGS_HAS_NEUTRAL | MAV.GIMBAL_MANAGER_CAP_FLAGS_HAS_PITCH_AXIS
            | MAV.GIMBAL_MANAGER_CAP_FLAGS_HAS_PITCH_LOCK | MAV.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_AXIS
            | MAV.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_FOLLOW | MAV.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_LOCK
            | MAV.GIMBAL_MANAGER_CAP_FLAGS_CAN_POINT_LOCATION_GLOBAL)
    r = math.radians
    return MAV.MAVLink_gimbal_manager_information_message(_t_ms(s), caps, GIMBAL_DEVICE_ID, 0.0, 0.0,
                                                         r(PITCH_RANGE_DEG[0]), r(PITCH_RANGE_DEG[1]),
                                                         r(YAW_RANGE_DEG[0]), r(YAW_RANGE_DEG[1]))


def gimbal_manager_status(s):
    g = s.commander.payload.gimbal
    return MAV.MAVLink_gimbal_manager_status_message(_t_ms(s), _gimbal_flags(g), GIMBAL_DEVICE_ID, 0, 0, 0, 0)


BUILDERS = {
    "HEARTBEAT": heartbeat, "AUTOPILOT_VERSION": autopilot_version, "MISSION_CURRENT": mission_current,
    "SYS_STATUS": sys_status, "HOME_POSITION": home_position, "EXTENDED_SYS_STATE": extended_sys_state,
    "ATTITUDE": attitude, "LOCAL_POSITION_NED": local_position_ned, "GLOBAL_POSITION_INT": global_position_int,
    "VFR_HUD": vfr_hud, "GIMBAL_DEVICE_ATTITUDE_STATUS": gimbal_device_attitude_status,
    "GIMBAL_MANAGER_INFORMATION": gimbal_manager_information, "GIMBAL_MANAGER_STATUS": gimbal_manager_status,
    "BATTERY_STATUS": lambda s: battery.battery_status(_battery(s)),
}
MSG_IDS = {name: getattr(MAV, f"MAVLINK_MSG_ID_{name}") for name in BUILDERS}
NAMES_BY_ID = {v: k for k, v in MSG_IDS.items()}


def build(server, name: str):
    """The current value of streamed message `name`, or None (unknown name, or nothing to say yet)."""
    builder = BUILDERS.get(name)
    return builder(server) if builder is not None else None
