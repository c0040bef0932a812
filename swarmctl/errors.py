"""The root of every error a user can act on.

Each layer raises its own subclass (FormationError, ConfigError, BusError, LinkError, ...);
the CLI prints them as one clear message with no traceback.
"""


class SwarmctlError(Exception):
    """An error with a message that tells the user what was wrong, where, and how to fix it."""
