"""How an agent reaches its vehicle: URL, autopilot flavour, bounded waits, MAVLink identity."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from swarmctl.link.errors import LinkError

FLAVOURS = ("ardupilot", "px4")
SCHEMES = ("udpin", "udpout", "udp")  # udp = udpin (pymavlink's meaning)


def parse_url(url: str, where: str = "vehicle.url") -> tuple[str, str, int]:
    """``udpin:HOST:PORT`` (we bind, answer the sender) or ``udpout:HOST:PORT`` (we send first)."""
    parts = str(url).split(":")
    if len(parts) != 3 or parts[0] not in SCHEMES or not parts[2].isdigit():
        raise LinkError(
            f"{where} {url!r} is not a MAVLink UDP URL; write udpin:127.0.0.1:14541 (the vehicle "
            "sends to us) or udpout:127.0.0.1:14541 (we send to the vehicle)"
        )
    port = int(parts[2])
    if not 0 < port < 65536:
        raise LinkError(f"{where} {url!r}: port {port} is out of range 1..65535")
    scheme = "udpin" if parts[0] == "udp" else parts[0]
    return scheme, parts[1], port


@dataclass(frozen=True)
class VehicleConfig:
    url: str
    flavour: str = "ardupilot"
    sysid: int = 1  # the vehicle's MAVLink system id (= agent id)
    compid: int = 1
    source_system: int = 255  # our identity on the link (a GCS-like companion)
    source_component: int = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
    heartbeat_timeout: float = 10.0
    command_timeout: float = 2.0  # s per attempt (a starved host can delay ACKs beyond 1 s)
    command_retries: int = 3
    # udpin: the vehicle's own HOST:PORT, the only sender accepted (None: the first valid sender)
    peer: str | None = None
    # MAVLink 2 signing key file (link/signing.py); None: unsigned (then anyone on the host
    # who can reach the vehicle's port can command it)
    signing_key: str | None = None

    def __post_init__(self) -> None:
        parse_url(self.url)
        if self.flavour not in FLAVOURS:
            raise LinkError(f"vehicle.flavour {self.flavour!r} is not one of {', '.join(FLAVOURS)}")
        for name in ("sysid", "compid", "source_system", "source_component"):
            value = getattr(self, name)
            if not isinstance(value, int) or not 0 < value < 256:
                raise LinkError(f"vehicle.{name} {value!r} must be an integer in 1..255")
        for name in ("heartbeat_timeout", "command_timeout"):
            if not getattr(self, name) > 0:
                raise LinkError(f"vehicle.{name} must be > 0 s")
        if self.command_retries < 1:
            raise LinkError("vehicle.command_retries must be >= 1")
        if self.peer is not None:
            host, sep, port = str(self.peer).rpartition(":")
            if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
                raise LinkError(f"vehicle.peer {self.peer!r} is not HOST:PORT (the vehicle's own "
                                "UDP endpoint, e.g. 127.0.0.1:14580)")
            if parse_url(self.url)[0] != "udpin":
                raise LinkError("vehicle.peer is for udpin links only (udpout already names the "
                                "vehicle's address)")
        if self.signing_key is not None and not isinstance(self.signing_key, str):
            raise LinkError("vehicle.signing_key must be the path of a key file")

    def to_dict(self) -> dict[str, Any]:
        return {
            "url": self.url, "flavour": self.flavour, "sysid": self.sysid, "compid": self.compid,
            "source_system": self.source_system, "source_component": self.source_component,
            "heartbeat_timeout": self.heartbeat_timeout, "command_timeout": self.command_timeout,
            "command_retries": self.command_retries, "peer": self.peer,
            "signing_key": self.signing_key,
        }

    @classmethod
    def from_dict(cls, raw: Mapping[str, Any], sysid: int, where: str = "vehicle") -> VehicleConfig:
        if not isinstance(raw, Mapping) or "url" not in raw:
            raise LinkError(f"{where} must be an object with at least 'url'")
        allowed = set(cls.__dataclass_fields__)
        unknown = set(raw) - allowed
        if unknown:
            raise LinkError(
                f"{where}: unknown field(s) {sorted(unknown)}; allowed: {sorted(allowed)}"
            )
        values = dict(raw)
        values.setdefault("sysid", sysid)
        try:
            return cls(**values)
        except TypeError as exc:
            raise LinkError(f"{where}: {exc}") from exc
