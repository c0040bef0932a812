"""Flat-earth conversion between the common ENU frame and WGS-84 lat/lon/alt around one origin.

Equirectangular approximation (what SITL-style emulators use over a few km):
  north = (lat - lat0) * R,  east = (lon - lon0) * R * cos(lat0),  up = alt - alt0,
with R = 6378137 m and angles in radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

EARTH_RADIUS = 6378137.0


@dataclass(frozen=True)
class Origin:
    """The shared local origin: latitude, longitude (degrees), altitude AMSL (metres)."""

    lat: float = 47.397742
    lon: float = 8.545594
    alt: float = 488.0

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
