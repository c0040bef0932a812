"""The root of every user-facing error in swarmctl, and the mathematics' own error.

The root lives here, in the bottom layer, because every layer's error type subclasses it while
formation/ imports nothing from the rest of swarmctl: defining it anywhere higher would make the
mathematics import upwards. Everyone else imports it as ``swarmctl.errors.SwarmctlError``. This
module imports nothing.
"""


class SwarmctlError(Exception):
    """An error with a message that tells the user what was wrong, where, and how to fix it."""


class FormationError(SwarmctlError):
    """A formation that cannot be designed: says what is wrong, where, and how to fix it."""


class DesignError(FormationError):
    """A design document (or one agent's row of it) that cannot be read or flown: names the
    field and the agent, and how to get a good one."""
