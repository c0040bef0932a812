"""Flat-earth conversion between the common ENU frame and WGS-84 lat/lon/alt around one origin.

Equirectangular approximation (what SITL-style emulators use over a few km):
  north = (lat - lat0) * R,  east = (lon - lon0) * R * cos(lat0),  up = alt - alt0,
with R = 6378137 m and angles in radians.
"""

from __future__ import annotations

import math

import numpy as np

from swarmctl.schema import setting, settings

EARTH_RADIUS = 6378137.0


@settings
class Origin:
    """The shared local origin: latitude, longitude (degrees), altitude AMSL (metres)."""

    lat: float = setting(47.397742, ge=-89, le=89, units="deg", doc="latitude")
    lon: float = setting(8.545594, ge=-180, le=180, units="deg", doc="longitude")
    alt: float = setting(488.0, ge=-500, le=9000, units="m", doc="altitude above mean sea level")

    def to_global(self, east, north, up):
        """ENU metres -> (lat deg, lon deg, alt m); works on scalars and numpy arrays."""
        lat = self.lat + np.degrees(np.asarray(north) / EARTH_RADIUS)
        lon = self.lon + np.degrees(
            np.asarray(east) / (EARTH_RADIUS * math.cos(math.radians(self.lat))))
        return lat, lon, self.alt + np.asarray(up)

    def to_local(self, lat, lon, alt):
        """(lat deg, lon deg, alt m) -> ENU metres."""
        north = np.radians(np.asarray(lat) - self.lat) * EARTH_RADIUS
        east = (np.radians(np.asarray(lon) - self.lon)
                * EARTH_RADIUS * math.cos(math.radians(self.lat)))
        return east, north, np.asarray(alt) - self.alt
