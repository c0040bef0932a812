"""How an agent reaches its vehicle: URL, autopilot flavour, bounded waits, MAVLink identity."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from swarmctl.link.errors import LinkError
from swarmctl.schema import invalid, load, setting, settings, to_dict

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


def _check_url(url: str) -> None:
    try:
        parse_url(url, where="")
    except LinkError as exc:
        problem, _, fix = str(exc).strip().partition("; ")
        raise invalid("", problem, fix) from None


def _check_peer(peer: str) -> None:
    host, sep, port = peer.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise invalid("", f"{peer!r} is not HOST:PORT",
                      "give the vehicle's own UDP endpoint, e.g. 127.0.0.1:14580")


@settings
class VehicleConfig:
    url: str = setting(check=_check_url, doc="MAVLink UDP URL: udpin:HOST:PORT or udpout:HOST:PORT")
    flavour: str = setting("ardupilot", choices=FLAVOURS, doc="autopilot firmware")
    sysid: int = setting(1, ge=1, le=255, doc="the vehicle's MAVLink system id: the agent id")
    compid: int = setting(1, ge=1, le=255, doc="the vehicle's MAVLink component id")
    source_system: int = setting(255, ge=1, le=255, doc="our system id on the link (a GCS-like "
                                                        "companion)")
    source_component: int = setting(191, ge=1, le=255,
                                    doc="our component id (191: MAV_COMP_ID_ONBOARD_COMPUTER)")
    heartbeat_timeout: float = setting(10.0, gt=0, units="s", doc="bounded wait for the first "
                                                                  "HEARTBEAT")
    command_timeout: float = setting(2.0, gt=0, units="s", doc="per attempt (a starved host can "
                                                               "delay ACKs beyond 1 s)")
    command_retries: int = setting(3, ge=1, doc="attempts per COMMAND_LONG")
    peer: str | None = setting(None, check=_check_peer,
                               doc="udpin: the vehicle's own HOST:PORT, the only sender accepted "
                                   "(null: the first valid frame's sender)")
    signing_key: str | None = setting(None, doc="MAVLink 2 signing key file (link/signing.py); "
                                                "null: unsigned")

    def __post_init__(self) -> None:
        if self.peer is not None and parse_url(self.url)[0] != "udpin":
            raise invalid("peer", "is for udpin links only",
                          "remove it: a udpout URL already names the vehicle's address")

    def to_dict(self) -> dict[str, Any]:
        return to_dict(self)

    @classmethod
    def from_dict(cls, raw: Mapping[str, Any], sysid: int, where: str = "vehicle") -> VehicleConfig:
        """Validate a ``vehicle`` mapping; ``sysid`` defaults to the agent id."""
        if isinstance(raw, Mapping) and raw.get("sysid") is None:
            raw = {**raw, "sysid": sysid}
        return load(cls, raw, path=where, error=LinkError)
