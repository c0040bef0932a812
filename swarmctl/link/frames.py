"""Frames: the swarm frame is ENU (x east, y north, z up); MAVLink local frames are NED.

Global positions are mapped to the swarm frame with the flat-earth (equirectangular) formula the
emulator uses (sim/geo.py), around the swarm origin (lat0, lon0, alt0):

    north = (lat - lat0) * R,   east = (lon - lon0) * R * cos(lat0),   up = alt - alt0

with R = 6378137 m and angles in radians.
"""

from __future__ import annotations

import math

from swarmctl.schema import setting, settings

EARTH_RADIUS = 6378137.0


@settings
class Origin:
    """The swarm frame's origin (ENU): WGS-84 latitude, longitude (deg) and altitude AMSL (m)."""

    lat: float = setting(47.397742, ge=-90, le=90, units="deg", doc="WGS-84 latitude")
    lon: float = setting(8.545594, ge=-180, le=180, units="deg", doc="WGS-84 longitude")
    alt: float = setting(488.0, ge=-500, le=9000, units="m", doc="altitude above mean sea level")


def ned_to_enu(n: float, e: float, d: float) -> tuple[float, float, float]:
    return (e, n, -d)


def enu_to_ned(x: float, y: float, z: float) -> tuple[float, float, float]:
    return (y, x, -z)


def global_to_enu(
    lat: float, lon: float, alt: float, lat0: float, lon0: float, alt0: float
) -> tuple[float, float, float]:
    """WGS-84 degrees / metres AMSL -> swarm-frame ENU metres around the origin."""
    north = math.radians(lat - lat0) * EARTH_RADIUS
    east = math.radians(lon - lon0) * EARTH_RADIUS * math.cos(math.radians(lat0))
    return (east, north, alt - alt0)


def enu_to_global(
    x: float, y: float, z: float, lat0: float, lon0: float, alt0: float
) -> tuple[float, float, float]:
    """Inverse of :func:`global_to_enu`."""
    lat = lat0 + math.degrees(y / EARTH_RADIUS)
    lon = lon0 + math.degrees(x / (EARTH_RADIUS * math.cos(math.radians(lat0))))
    return (lat, lon, alt0 + z)
