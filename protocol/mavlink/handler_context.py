"""What a MAVLink handler is given: the link's services and, for a command, the command in hand.

The handler tables (:mod:`~protocol.mavlink.command_table`,
:mod:`~protocol.mavlink.message_handlers`) take a :class:`LinkServices`, the
part of :class:`~protocol.mavlink.vehicle_link.VehicleLink` they may use, and
import this module instead of the link's: the link imports the tables, and
nothing imports the link back.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

if TYPE_CHECKING:  # annotations only
    from sitl.core.vehicle import Vehicle

    from .authority import Authority
    from .commands import Command, CommandDeduplicator
    from .failure_injection import FailureInjection
    from .flavour import Flavour
    from .flight import Flight
    from .mission import MissionService
    from .params import ParamTable
    from .peers import PeerState
    from .telemetry import TelemetryBuilder

__all__ = ["LinkServices", "CommandContext", "CommandHandler"]


class LinkServices(Protocol):
    """The link as its handlers see it (simulation thread only)."""

    vehicle: "Vehicle"
    system_id: int
    """This vehicle's MAVLink system id (its robot id)."""
    flavour: "Flavour"
    flight: "Flight"
    """Modes, arming, take-off and landing, and the mission executor."""
    authority: "Authority"
    telemetry: "TelemetryBuilder"
    missions: "MissionService"
    params: "ParamTable"
    params_set: dict[str, float]
    """Parameters set over MAVLink (wire units)."""
    failure_injection: "FailureInjection"
    dedup: "CommandDeduplicator"
    commands: dict[int, "CommandHandler"]
    """MAV_CMD -> handler of this link."""
    refused: int
    """Writes refused for want of authority."""
    refused_peers: set
    """Peers already told that they have no authority."""
    errors: int
    """Messages whose handling failed inside the vehicle."""

    def send(self, peer, msg) -> None:
        """Queue ``msg`` for ``peer`` (None: every peer)."""

    def text(self, severity: int, text: str, peer=None) -> None:
        """STATUSTEXT ``text`` to ``peer`` (None: every peer)."""

    def forward(self, out: list) -> None:
        """What a microservice returned: messages, and notices to turn into STATUSTEXT."""

    def requested_message(self, msg_id: int):
        """REQUEST_MESSAGE's answer for ``msg_id``, or None if the vehicle does not have it."""

    def set_current(self, seq: int, reset: bool, raise_refusal: bool = False) -> None:
        """MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT."""

    def set_signing_key(self, key: bytes, initial_timestamp: int) -> None:
        """SETUP_SIGNING's key (all zeros or empty: signing off) and the timestamp to start from."""

    def changed(self) -> None:
        """What ``--state`` keeps changed (the transport persists it)."""


@dataclass
class CommandContext:
    """One command being handled: who sent it, when (wall time, s), and the replies it produces."""

    peer: object
    state: "PeerState"
    cmd: "Command"
    now: float
    replies: list = field(default_factory=list)
    """(peer or None for every peer, message), sent after the COMMAND_ACK."""

    def p(self, index: int) -> float:
        return self.cmd.p(index)


CommandHandler = Callable[[LinkServices, CommandContext], int]
"""A MAV_CMD's handler: the MAV_RESULT, or :class:`~protocol.mavlink.commands.Refused` raised."""
