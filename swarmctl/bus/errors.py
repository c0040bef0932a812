"""Errors of the bus layer (Zenoh sessions, key expressions, codecs)."""

from swarmctl.errors import SwarmctlError


class BusError(SwarmctlError):
    """A bus problem the user can fix: bad endpoint, unreachable router, bad swarm name."""


class DecodeError(BusError):
    """A payload that is not one of our messages (foreign, truncated, wrong version or type).

    Receivers catch it, count it and drop the payload; it never stops an agent.
    """


class SecurityError(BusError):
    """Credentials, certificates or access control of a session: a missing, unreadable or
    world-readable file, a malformed one, an expired certificate, a refused authentication.
    The message names the identity, the file and the fix."""
