"""How missions are flown: the navigation settings, PX4's parameters and defaults (`NAV_PARAMS` names them), and
the vocabulary of the reference's segments (`Seg`, the heading wanted in each: `Yaw`)."""
from __future__ import annotations

import dataclasses
from typing import NamedTuple

from l1quad.config import param

DEFAULT_SPEED_MPS = 5.0   # PX4 MPC_XY_CRUISE
RAMP_S = 2.0              # speed ramps of loiter circles and detour arcs
YAW_TOWARDS_WAYPOINT, YAW_TOWARDS_HOME, YAW_AWAY_FROM_HOME, YAW_ALONG_PATH, YAW_FIXED = range(5)  # MPC_YAW_MODE


@dataclasses.dataclass(frozen=True)
class NavConfig:
    """How missions are flown; the GCS parameter of each field, PX4's name, is in `NAV_PARAMS`."""
    speed_mps: float = param(DEFAULT_SPEED_MPS, 0.1, 20.0, "m/s", "mission cruise speed")
    accel_mps2: float = param(3.0, 0.5, 15.0, "m/s^2", "horizontal acceleration of the mission legs")
    takeoff_speed_mps: float = param(1.5, 0.1, 5.0, "m/s", "takeoff climb speed")
    climb_mps: float = param(3.0, 0.1, 8.0, "m/s", "climb speed of automatic legs (return)")
    descent_mps: float = param(1.5, 0.1, 4.0, "m/s", "descent speed of automatic legs, landing above LAND_ALT2")
    land_speed_mps: float = param(0.7, 0.1, 3.0, "m/s", "landing speed below MPC_LAND_ALT2")
    land_alt2_m: float = param(5.0, 0.0, 100.0, "m", "height above ground below which the landing speed is used")
    yaw_mode: int = param(YAW_TOWARDS_WAYPOINT, 0, 4, "",
                          "heading where an item gives none: 0 towards waypoint, 1 towards home, "
                          "2 away from home, 3 along the path, 4 keep")
    yaw_rate_dps: float = param(45.0, 5.0, 360.0, "deg/s", "heading rate limit in missions")
    rtl_return_alt_m: float = param(60.0, 0.0, 1000.0, "m", "return climbs to this height above home first")
    rtl_descend_alt_m: float = param(30.0, 0.0, 1000.0, "m", "return descends to this height above home, then lands")
    accept_radius_m: float = param(10.0, 0.05, 200.0, "m", "acceptance radius of a waypoint without its own "
                                   "(param2 0): reached within this of it (timed missions never wait)")
    dist_1wp_m: float = param(900.0, -1.0, 10000.0, "m", "a mission whose first waypoint is this far from the "
                              "vehicle or farther is refused (autopilot.navigator.feasibility); <= 0 disables "
                              "the check")


# GCS parameter name (PX4's) -> NavConfig field
NAV_PARAMS = {"MPC_XY_CRUISE": "speed_mps", "MPC_ACC_HOR": "accel_mps2", "MPC_TKO_SPEED": "takeoff_speed_mps",
              "MPC_Z_V_AUTO_UP": "climb_mps", "MPC_Z_V_AUTO_DN": "descent_mps", "MPC_LAND_SPEED": "land_speed_mps",
              "MPC_LAND_ALT2": "land_alt2_m", "MPC_YAW_MODE": "yaw_mode", "MPC_YAWRAUTO_MAX": "yaw_rate_dps",
              "RTL_RETURN_ALT": "rtl_return_alt_m", "RTL_DESCEND_ALT": "rtl_descend_alt_m",
              "MIS_DIST_1WP": "dist_1wp_m", "NAV_ACC_RAD": "accept_radius_m"}


class Yaw(NamedTuple):
    """Heading wanted during a segment: `kind` 'keep', 'fixed' (value: psi Z-up rad, reached the shortest way),
    'turn' (value: an unwrapped psi, reached as given), 'toward' (value: a Z-up point), 'away' (from the point),
    'along' (the path); `gate` true when the segment must end on that heading;
    `rate` a rate limit (rad/s) of its own or None; `roi` false where a region of interest must not steer."""
    kind: str = "keep"
    value: object = None
    gate: bool = False
    rate: float | None = None
    roi: bool = True


KEEP = Yaw()


class Seg(NamedTuple):
    seg: object
    item: int      # index into items; -1 auto-takeoff, -2 a hold after an item without autocontinue
    accept: float  # acceptance radius (m), inf: runs on time
    yaw: Yaw = KEEP
