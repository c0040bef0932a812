"""Eclipse Zenoh bus of the swarm: key expressions, binary codecs, session helpers, presence.

See docs/bus.md. Importing this package does not import zenoh: only ``swarmctl.bus.session`` (the
port that opens sessions) does.
"""

from swarmctl.bus.codec import (
    AgentCommand,
    AgentState,
    AgentStatus,
    Command,
    DropCounter,
    ModeCommand,
    MsgType,
    Phase,
    Reply,
    Request,
    RequestKind,
    StateFlags,
    decode,
    decode_command,
    decode_mode,
    decode_reply,
    decode_request,
    decode_state,
    decode_status,
    encode,
)
from swarmctl.bus.config import BusConfig
from swarmctl.bus.errors import BusError, DecodeError
from swarmctl.bus.keys import SwarmKeys, check_swarm_name

__all__ = [
    "AgentCommand", "AgentState", "AgentStatus", "BusConfig", "BusError", "Command", "DecodeError",
    "DropCounter", "ModeCommand", "MsgType", "Phase", "Reply", "Request", "RequestKind",
    "StateFlags", "SwarmKeys", "check_swarm_name", "decode", "decode_command", "decode_mode",
    "decode_reply", "decode_request", "decode_state", "decode_status", "encode",
]
