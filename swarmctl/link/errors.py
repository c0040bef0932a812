"""Errors of the MAVLink link layer."""

from swarmctl.errors import SwarmctlError


class LinkError(SwarmctlError):
    """A vehicle link problem: bad URL, no heartbeat, command refused, a bounded wait timed out."""


class SigningError(LinkError):
    """A MAVLink signing key that is missing, malformed or readable by others (names the file)."""
