"""MAVLink link to one vehicle (the only swarmctl package importing pymavlink, in vehicle.py).

Importing this package does not import pymavlink; importing ``swarmctl.link.vehicle`` does.
"""

from swarmctl.link.config import FLAVOURS, VehicleConfig, parse_url
from swarmctl.link.errors import LinkError

__all__ = ["FLAVOURS", "LinkError", "VehicleConfig", "parse_url"]
