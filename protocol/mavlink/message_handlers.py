"""What the vehicle does with each message a ground station sends: one handler per message type.

Each handler takes the link, the peer (and its :class:`~protocol.mavlink.peers.PeerState`), the message and
the wall time, and answers through the link (``link.send``, ``link.text``). Commands go on to
:mod:`~protocol.mavlink.command_table`; a write from a peer without authority is refused here, the way its
protocol refuses (:func:`refuse`).
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from sitl.core.errors import DspError

from . import commands as cmds
from . import ftp
from .commands import ACCEPTED, DENIED, FAILED, UNSUPPORTED, Refused
from .dialect import mavlink as mav
from .dialect import param_id_text
from .handler_context import CommandContext, LinkServices
from .peers import PeerState

__all__ = ["MESSAGE_HANDLERS", "MISSION_PROTOCOL", "refuse", "Handler"]

log = logging.getLogger("sitl.mavlink")

MISSION_PROTOCOL = frozenset({"MISSION_COUNT", "MISSION_ITEM", "MISSION_ITEM_INT", "MISSION_REQUEST",
                              "MISSION_REQUEST_INT", "MISSION_REQUEST_LIST", "MISSION_ACK", "MISSION_CLEAR_ALL"})

Handler = Callable[[LinkServices, object, PeerState, object, float], None]


def refuse(link: LinkServices, peer, msg) -> None:
    """A write from a peer without authority: refused as its protocol refuses, told once per peer."""
    link.refused += 1
    kind = msg.get_type()
    sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
    if kind in ("COMMAND_LONG", "COMMAND_INT"):
        link.send(peer, cmds.ack(cmds.Command.from_message(msg), DENIED))
    elif kind == "SET_MODE" and link.flavour.ack_set_mode_message:
        link.send(peer, mav.MAVLink_command_ack_message(mav.MAVLINK_MSG_ID_SET_MODE, DENIED, 0, 0, sysid, compid))
    elif kind == "PARAM_SET":
        name = param_id_text(msg.param_id)
        link.send(peer, mav.MAVLink_param_error_message(sysid, compid, name.encode("ascii", "replace"),
                                                         link.params.index.get(name, -1),
                                                         mav.MAV_PARAM_ERROR_PERMISSION_DENIED))
    elif kind in ("MISSION_COUNT", "MISSION_CLEAR_ALL", "MISSION_WRITE_PARTIAL_LIST"):
        link.send(peer, mav.MAVLink_mission_ack_message(sysid, compid, mav.MAV_MISSION_DENIED,
                                                         getattr(msg, "mission_type", 0)))
    if peer not in link.refused_peers:
        link.refused_peers.add(peer)
        reason = link.authority.why_not()
        log.warning("MAVLink peer %s: %s (%s; logged once per peer)", peer, reason, kind)
        link.text(mav.MAV_SEVERITY_WARNING, reason, peer)

def _on_setup_signing(link: LinkServices, peer, state: PeerState, msg, now: float) -> None:
    if not link.authority.trusted(peer):
        refuse(link, peer, msg)
        return
    link.set_signing_key(bytes(msg.secret_key), msg.initial_timestamp)
    on = link.authority.signing.enabled
    log.warning("MAVLink signing %s by SETUP_SIGNING from %s (a trusted link)", "key set" if on else "off", peer)
    link.text(mav.MAV_SEVERITY_NOTICE, "Signing key set" if on else "Signing off", peer)

def _on_command(link: LinkServices, peer, state: PeerState, msg, now: float) -> None:
    cmd = cmds.Command.from_message(msg)
    result = link.dedup.retry_result(peer, cmd, now)
    if result is not None:
        link.send(peer, cmds.ack(cmd, result))
        return
    ctx = CommandContext(peer, state, cmd, now)
    handler = link.commands.get(cmd.command)
    try:
        result = UNSUPPORTED if handler is None else handler(link, ctx)
    except (Refused, DspError) as exc:
        result = exc.result if isinstance(exc, Refused) else DENIED
        link.text(mav.MAV_SEVERITY_WARNING, exc.reason, peer)
        ctx.replies.clear()
    except Exception:
        link.errors += 1
        log.exception("MAVLink command %d failed", cmd.command)
        result = FAILED
        ctx.replies.clear()
    link.send(peer, cmds.ack(cmd, result))
    for out_peer, out in ctx.replies:
        link.send(out_peer, out)
    if result == ACCEPTED:
        link.dedup.remember(peer, cmd, result, now)

def _on_mission(link: LinkServices, peer, state: PeerState, msg, now: float) -> None:
    link.forward(link.missions.handle(peer, msg, now))

def _on_mission_set_current(link: LinkServices, peer, state: PeerState, msg, now: float) -> None:
    link.set_current(msg.seq, False)

def _on_param_request_list(link: LinkServices, peer, state: PeerState, msg, now: float) -> None:
    for value in link.params.all_values(link.vehicle):
        link.send(peer, value)

def _on_param_request_read(link: LinkServices, peer, state: PeerState, msg, now: float) -> None:
    i = link.params.lookup(msg.param_id, msg.param_index)
    if i is not None:
        link.send(peer, link.params.value_message(link.vehicle, i))

def _on_param_set(link: LinkServices, peer, state: PeerState, msg, now: float) -> None:
    i, reason = link.params.set(link.vehicle, msg.param_id, msg.param_value)
    if reason is None:
        d = link.params.defs[i]
        link.params_set.pop(d.name, None)
        link.params_set[d.name] = float(d.get(link.vehicle))
        link.changed()
        link.send(None, link.params.value_message(link.vehicle, i))
        return
    # refused: PARAM_ERROR (what clients report), the whole reason, and the value still in force
    error = mav.MAV_PARAM_ERROR_DOES_NOT_EXIST if i is None else mav.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE
    name = param_id_text(msg.param_id)
    link.send(peer, mav.MAVLink_param_error_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                                     name.encode("ascii", "replace"),
                                                     -1 if i is None else i, error))
    link.text(mav.MAV_SEVERITY_WARNING, reason, peer)
    if i is not None:
        link.send(peer, link.params.value_message(link.vehicle, i))

def _on_set_mode(link: LinkServices, peer, state: PeerState, msg, now: float) -> None:
    if msg.target_system not in (0, link.system_id):
        return
    mode = link.flavour.decode_custom_mode(msg.base_mode, msg.custom_mode)
    try:
        if mode is None:
            raise Refused(DENIED, "Mode not available")
        result = link.flight.enter(mode)
    except (Refused, DspError) as exc:
        result = exc.result if isinstance(exc, Refused) else DENIED
        link.text(mav.MAV_SEVERITY_WARNING, exc.reason, peer)
    if link.flavour.ack_set_mode_message:
        link.send(peer, mav.MAVLink_command_ack_message(mav.MAVLINK_MSG_ID_SET_MODE, result, 0, 0,
                                                         msg.get_srcSystem(), msg.get_srcComponent()))

def _on_request_data_stream(link: LinkServices, peer, state: PeerState, msg, now: float) -> None:
    state.streams.request_data_stream(msg.req_stream_id, msg.req_message_rate, bool(msg.start_stop), now)

def _on_timesync(link: LinkServices, peer, state: PeerState, msg, now: float) -> None:
    if msg.tc1 == 0:
        link.send(peer, mav.MAVLink_timesync_message(max(1, int(now * 1e9)), msg.ts1))

def _on_ping(link: LinkServices, peer, state: PeerState, msg, now: float) -> None:
    if msg.target_system == 0:
        link.send(peer, mav.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(),
                                                  msg.get_srcComponent()))

def _on_ftp(link: LinkServices, peer, state: PeerState, msg, now: float) -> None:
    reply = ftp.nak(msg)
    if reply is not None:
        link.send(peer, reply)

MESSAGE_HANDLERS: dict[str, Handler] = {
    "COMMAND_LONG": _on_command, "COMMAND_INT": _on_command,
    **dict.fromkeys(MISSION_PROTOCOL, _on_mission),
    "MISSION_SET_CURRENT": _on_mission_set_current,
    "PARAM_REQUEST_LIST": _on_param_request_list, "PARAM_REQUEST_READ": _on_param_request_read,
    "PARAM_SET": _on_param_set, "SET_MODE": _on_set_mode, "REQUEST_DATA_STREAM": _on_request_data_stream,
    "TIMESYNC": _on_timesync, "PING": _on_ping, "FILE_TRANSFER_PROTOCOL": _on_ftp,
    "SETUP_SIGNING": _on_setup_signing,
}
"""Message type -> handler; any other type only counts as being heard. To handle another message, add it here."""
