"""The emulator's user-facing error (the swarmctl CLI prints it with no traceback)."""


class SimError(Exception):
    """Bad config, port collision or unusable run directory: says what, where and how to fix."""
