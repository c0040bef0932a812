"""Errors of the MAVLink link layer."""

from swarmctl.errors import SwarmctlError


class LinkError(SwarmctlError):
    """A vehicle link problem: bad URL, no heartbeat, command refused, a bounded wait timed out."""
