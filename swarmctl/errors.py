"""The root of every error a user can act on.

Each layer raises its own subclass (FormationError, ConfigError, BusError, LinkError, ...);
the CLI prints them as one clear message with no traceback. The class is defined in the bottom
layer (swarmctl/formation/errors.py, which imports nothing) so that the mathematics can subclass
it without importing anything above itself; this is the name every other layer uses.
"""

from swarmctl.formation.errors import SwarmctlError

__all__ = ["SwarmctlError"]
