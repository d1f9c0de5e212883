"""Local tangent plane <-> WGS-84 latitude/longitude, flat-earth (equirectangular) about a home point.

Accurate to centimetres over the few hundred metres a SITL mission spans. Local coordinates here are NED metres,
as MAVLink's local frames; Z-up conversion stays in `l1quad.frames`.
"""
from __future__ import annotations

import math

EARTH_RADIUS_M = 6378137.0
DEFAULT_HOME = (47.397742, 8.545594, 488.0)  # lat deg, lon deg, AMSL m (PX4 SITL's default home, Zurich)


def ned_to_geodetic(north_m: float, east_m: float, down_m: float, home=DEFAULT_HOME):
    """(lat_deg, lon_deg, alt_amsl_m) of a local NED point relative to `home` = (lat, lon, alt)."""
    lat0, lon0, alt0 = home
    lat = lat0 + math.degrees(north_m / EARTH_RADIUS_M)
    lon = lon0 + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
    return lat, lon, alt0 - down_m


def geodetic_to_ned(lat_deg: float, lon_deg: float, alt_amsl_m: float, home=DEFAULT_HOME):
    """Local NED metres of a WGS-84 point relative to `home`."""
    lat0, lon0, alt0 = home
    north = math.radians(lat_deg - lat0) * EARTH_RADIUS_M
    east = math.radians(lon_deg - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
    return north, east, alt0 - alt_amsl_m


def distance_m(lat1_deg: float, lon1_deg: float, lat2_deg: float, lon2_deg: float) -> float:
    """Great-circle distance (m) between two WGS-84 points on the sphere of EARTH_RADIUS_M (haversine, as PX4's
    get_distance_to_next_waypoint; the radius of the local frame above, so it agrees with it near home)."""
    p1, p2 = math.radians(lat1_deg), math.radians(lat2_deg)
    dlon = math.radians(lon2_deg - lon1_deg)
    a = math.sin((p2 - p1) / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dlon / 2) ** 2
    return 2 * EARTH_RADIUS_M * math.atan2(math.sqrt(a), math.sqrt(max(0.0, 1 - a)))
