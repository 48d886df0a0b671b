"""The DSP side of a PCComm link, sans-IO: decoded frames in, vehicle calls, messages out.

:class:`DspSession` is what the on-board DSP does with the frames the
receiver decodes and what it sends back, with no port and no thread:

* a command is executed on the :class:`~sitl.core.vehicle.Vehicle` and answered
  by exactly one ack, or -- if the vehicle refuses it -- by exactly one
  error frame and no ack;
* a waypoint (``G`` or ``X``) is converted by the vehicle and queued in its
  buffer; waypoints are never acknowledged, a refused one (buffer full,
  coordinates not finite or out of range) gets an error frame;
* a :class:`~protocol.dsp.FrameError` of the receiver (checksum, unknown
  type, bad length, unknown command) is answered by its error frame;
* flow control is sent at start-up, as soon as its value changes (right
  after the waypoint that filled the buffer, before anything else is
  answered, so a Bridge that sends a PING after a waypoint knows, when the
  ack arrives, whether the buffer filled) and repeated once a second of
  simulated time;
* while state transmission is on (``STATE_TX_ON``; off at start-up) one
  state message per control period, carrying the groups of the state mask
  (virtual port 10000);
* an error injected into the vehicle (the console's ``e CODE``) is sent as an
  error frame;
* the vehicle's health is reported as ``dsp-protocol.md`` specifies: the
  health state group (bit 7), error 20 once when a fault appears and 21
  once when it clears (detail: its bit), 22 once when a failsafe engages
  (detail: its stage), 23 once at a crash (detail: vertical speed at impact
  in cm/s, 0 for a tilt); after a crash every command but PING, PV_READ and
  STATE_TX_ON/OFF, and every waypoint, is refused with error 24 (detail: the
  port written, the command code or the frame type);
* while the ground link is failed (an injected loss) everything is dropped,
  both ways: frames received are not executed, nothing is sent;
* with ``[failsafe] dsp_link_timeout_s`` > 0 (opt-in), no frame from the PC
  for that long engages the vehicle's ground-link failsafe (hover, then
  ``dsp_link_action``); the watch starts with the first frame.

Feed it with :meth:`DspSession.receive` (any time between steps) and
:meth:`DspSession.after_step` (after each ``vehicle.step()``, with that
step's events); take what to send with :meth:`DspSession.take_outgoing`.
Everything runs in the caller's thread -- the simulation thread in the
transport -- so the vehicle is touched from one thread only.

Every refusal is logged on the ``sitl.dsp`` logger. Refused commands and
waypoints are logged each time; framing errors (line noise can produce
thousands a second) are logged at most :data:`FRAME_ERROR_LOG_LIMIT` times
per second of wall time, with a count of the rest.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Callable

from sitl.core import events as ev
from sitl.core.errors import DspError, describe
from sitl.core.vehicle import Vehicle

from sitl.core.errors import ErrorCode

from . import messages as m
from .frames import ALL_STATE_GROUPS, CommandCode, FrameType
from .receiver import FrameError
from .virtual_ports import VirtualPorts

__all__ = ["DspSession", "SessionStats", "state_report", "FLOW_REPEAT_MS", "FRAME_ERROR_LOG_LIMIT", "LINK_NAME",
           "ALLOWED_AFTER_CRASH"]

log = logging.getLogger("sitl.dsp")

FLOW_REPEAT_MS = 1000
"""Flow control is repeated this often, in ms of simulated (DSP) time."""

FRAME_ERROR_LOG_LIMIT = 20
"""At most this many framing errors are logged one by one per second of wall time."""

LINK_NAME = "dsp"
"""The name this link is watched under by the vehicle's ground-link failsafe."""

ALLOWED_AFTER_CRASH = (m.Ping, m.ReadPort, m.StateTxOn, m.StateTxOff)
"""The only commands a crashed DSP still executes."""


def state_report(state, mask: int) -> m.StateReport:
    """The ``S`` message carrying the groups of ``mask`` from a :class:`~sitl.core.vehicle.DspState`.

    Parameters
    ----------
    state
        ``vehicle.dsp_state()``: the state in the protocol's units.
    mask
        The state mask (virtual port 10000); bits outside ``ALL_STATE_GROUPS`` are ignored.
    """
    return m.StateReport(
        mask & ALL_STATE_GROUPS,
        state.dsp_time_ms & 0xFFFFFFFF,
        m.Position(state.lat_e7, state.lon_e7, state.alt_mm) if mask & 0x01 else None,
        m.Velocity(state.v_north_mm_s, state.v_east_mm_s, state.v_up_mm_s) if mask & 0x02 else None,
        m.Attitude(state.roll_rad, state.pitch_rad, state.yaw_rad) if mask & 0x04 else None,
        m.AngularRates(state.wx_rad_s, state.wy_rad_s, state.wz_rad_s) if mask & 0x08 else None,
        m.Rotor(state.rotor_rpm) if mask & 0x10 else None,
        m.Servos(*state.servos) if mask & 0x20 else None,
        m.Status(int(state.flying), int(state.waypoint_reached), int(state.hover),
                 min(state.queued, 255), min(state.capacity, 255)) if mask & 0x40 else None,
        m.Health(state.faults & 0xFFFF, state.failsafe) if mask & 0x80 else None,
    )


@dataclass
class SessionStats:
    """Counters of a session, for logs and tests."""

    commands: int = 0
    """Commands received (accepted or refused)."""
    acks: int = 0
    waypoints_accepted: int = 0
    waypoints_refused: int = 0
    refusals: int = 0
    """Commands and waypoints refused by the vehicle."""
    frame_errors: int = 0
    """Frames refused by the receiver (error 1..4)."""
    errors_injected: int = 0
    states: int = 0
    flow_controls: int = 0
    health_reports: int = 0
    """Errors 20..23 sent (faults, failsafes, the crash)."""
    dropped: int = 0
    """Frames received and messages not sent while the ground link was failed."""


class DspSession:
    """The DSP's protocol logic around one :class:`~sitl.core.vehicle.Vehicle`.

    Parameters
    ----------
    vehicle
        The simulated DSP; only ever called from the thread that calls this
        session's methods.
    flow_repeat_ms
        Period of the flow-control repeat, in ms of DSP time.
    wall
        Wall clock (seconds) used only to rate-limit the logging of framing
        errors.

    Examples
    --------
    In lockstep, with a vehicle from :func:`sitl.runtime.simulation.build_vehicle`::

        session = DspSession(vehicle)
        session.start()
        session.take_outgoing()         # [FlowControl(may_send=True)]
        session.receive(Ping(7))
        session.take_outgoing()         # [PingAck(token=7, dsp_time_ms=0)]
        vehicle.step()
        session.after_step(vehicle.take_events())
    """

    def __init__(self, vehicle: Vehicle, *, flow_repeat_ms: int = FLOW_REPEAT_MS,
                 wall: Callable[[], float] = time.monotonic) -> None:
        if flow_repeat_ms <= 0:
            raise ValueError(f"flow_repeat_ms must be > 0, got {flow_repeat_ms!r}")
        self.vehicle = vehicle
        self.flow_repeat_ms = flow_repeat_ms
        self.state_tx = False
        """State transmission on (``STATE_TX_ON``) or off (the start-up value)."""
        self.ports = VirtualPorts(vehicle)
        """The virtual ports; ``ports.state_mask`` is port 10000."""
        self.stats = SessionStats()
        self._out: list[m.DspMessage] = []
        self._flow_sent: bool | None = None
        self._next_flow_ms = 0
        self._wall = wall
        self._log_window = -1.0
        self._logged_in_window = 0
        self._suppressed = 0
        self._handlers = {
            m.WritePort16: self._write16,
            m.WritePort32: self._write32,
            m.ReadPort: self._read,
            m.StateTxOn: self._state_on,
            m.StateTxOff: self._state_off,
            m.Hover: self._hover,
            m.Resume: self._resume,
            m.ClearWaypoints: self._clear,
            m.Ping: self._ping,
        }

    # -- output -------------------------------------------------------------------------
    def take_outgoing(self) -> list[m.DspMessage]:
        """The messages to send since the last call, in the order they must go on the wire.

        Nothing while the ground link is failed: what would have been sent is dropped.
        """
        out, self._out = self._out, []
        if out and self.vehicle.link_down:
            self.stats.dropped += len(out)
            return []
        return out

    def _send_flow(self, may_send: bool) -> None:
        self._flow_sent = may_send
        self._out.append(m.FlowControl(may_send))
        self.stats.flow_controls += 1

    def _check_flow(self) -> None:
        may_send = self.vehicle.may_send
        if may_send != self._flow_sent:
            self._send_flow(may_send)

    # -- life cycle ---------------------------------------------------------------------
    def start(self) -> None:
        """Start-up: the first flow control, and the repeat scheduled a second later."""
        self._send_flow(self.vehicle.may_send)
        timeout_s = self.vehicle.failsafe_params.dsp_link_timeout_s
        if timeout_s > 0:
            self.vehicle.watch_ground_link(LINK_NAME, timeout_s, self.vehicle.failsafe_params.dsp_link_action)
        now = self.vehicle.dsp_time_ms
        self._next_flow_ms = now - now % self.flow_repeat_ms + self.flow_repeat_ms

    def after_step(self, events: list[ev.Event]) -> None:
        """After one ``vehicle.step()`` with the events since the previous step.

        Sends the injected errors, flow control if the buffer's room changed
        since the last flow control sent (or the repeat is due), then the
        state message if transmission is on. Flow control is compared with
        the buffer itself, here and after every frame executed, rather than
        replayed from ``FlowControlChanged`` events: the session has already
        answered the changes its own frames caused, and a change undone
        within one step is not news to the Bridge.
        """
        vehicle = self.vehicle
        for event in events:
            if isinstance(event, ev.ErrorInjected):
                self.stats.errors_injected += 1
                log.info("sending injected DSP error %d (detail %d): %s",
                         event.code, event.detail, describe(event.code))
                self._out.append(m.ErrorReport(event.code, event.detail))
            elif isinstance(event, (ev.FaultChanged, ev.FailsafeEngaged, ev.Crashed)):
                self._report_health(event)
        now = vehicle.dsp_time_ms
        if now >= self._next_flow_ms:
            self._send_flow(vehicle.may_send)
            self._next_flow_ms = now - now % self.flow_repeat_ms + self.flow_repeat_ms
        else:
            self._check_flow()
        if self.state_tx:
            self._out.append(state_report(vehicle.dsp_state(), self.ports.state_mask))
            self.stats.states += 1

    # -- input --------------------------------------------------------------------------
    def _report_health(self, event: ev.Event) -> None:
        if isinstance(event, ev.FaultChanged):
            code = ErrorCode.FAULT_DETECTED if event.active else ErrorCode.FAULT_CLEARED
            report = m.ErrorReport(code, event.bit)
            log.warning("fault %s %s: error %d (detail %d)", event.name,
                        "detected" if event.active else "cleared", code, event.bit)
        elif isinstance(event, ev.FailsafeEngaged):
            report = m.ErrorReport(ErrorCode.FAILSAFE_ENGAGED, event.action)
            log.warning("failsafe engaged: %s (%s): error 22 (detail %d)", event.name, event.cause, event.action)
        else:
            cm_s = min(int(round(event.impact_mm_s / 10.0)), 0xFFFF)
            report = m.ErrorReport(ErrorCode.CRASHED, cm_s)
            log.error("crashed (%s): error 23 (detail %d)", event.cause, cm_s)
        self.stats.health_reports += 1
        self._out.append(report)

    def receive(self, message: m.PcMessage | FrameError) -> None:
        """Execute one decoded frame (or answer one framing error) now."""
        vehicle = self.vehicle
        if vehicle.link_down:  # the injected ground-link loss: the frame never arrived
            self.stats.dropped += 1
            return
        if not isinstance(message, FrameError):
            vehicle.ground_link_heard(LINK_NAME)
            if vehicle.crashed and not isinstance(message, ALLOWED_AFTER_CRASH):
                self._refuse_after_crash(message)
                return
        handler = self._handlers.get(type(message))
        if handler is not None:
            self.stats.commands += 1
            try:
                ack = handler(message)
            except DspError as exc:
                self._refuse(exc, f"command {CommandCode(message.code).name}")
            else:
                self._out.append(ack)
                self.stats.acks += 1
            self._check_flow()
        elif isinstance(message, (m.GeoWaypoint, m.CartesianWaypoint)):
            self._waypoint(message)
        elif isinstance(message, FrameError):
            self._frame_error(message)
        else:
            raise TypeError(f"not a PC->DSP message or FrameError: {message!r}")

    def receive_all(self, messages) -> None:
        """:meth:`receive` each of ``messages`` in order."""
        for message in messages:
            self.receive(message)

    def _refuse_after_crash(self, message: m.PcMessage) -> None:
        if isinstance(message, (m.WritePort16, m.WritePort32)):
            detail, what = message.port, f"write of port {message.port}"
        elif isinstance(message, m.Command):
            detail, what = int(message.code), f"command {CommandCode(message.code).name}"
        else:
            frame = FrameType.GEO_WAYPOINT if isinstance(message, m.GeoWaypoint) else FrameType.CARTESIAN_WAYPOINT
            detail, what = int(frame), f"waypoint {message}"
        if isinstance(message, m.Command):
            self.stats.commands += 1
        else:
            self.stats.waypoints_refused += 1
        self._refuse(DspError(ErrorCode.REFUSED_CRASHED, detail), what)

    def _refuse(self, exc: DspError, what: str) -> None:
        self.stats.refusals += 1
        log.warning("%s refused with error %d (detail %d): %s", what, exc.code, exc.detail, exc.reason)
        self._out.append(m.ErrorReport(exc.code & 0xFFFF, exc.detail & 0xFFFF))

    def _frame_error(self, error: FrameError) -> None:
        self.stats.frame_errors += 1
        self._out.append(error.to_error_report())
        now = self._wall()
        if now - self._log_window >= 1.0:
            if self._suppressed:
                log.warning("... and %d more framing errors not logged one by one", self._suppressed)
            self._log_window, self._logged_in_window, self._suppressed = now, 0, 0
        if self._logged_in_window < FRAME_ERROR_LOG_LIMIT:
            self._logged_in_window += 1
            detail = error.detail
            shown = f"detail {detail}" + (f" {chr(detail)!r}" if 0x20 < detail < 0x7F else "")
            log.warning("frame refused with error %d (%s): %s", int(error.code), shown, error.reason)
        else:
            self._suppressed += 1

    def _waypoint(self, message: m.GeoWaypoint | m.CartesianWaypoint) -> None:
        vehicle = self.vehicle
        try:
            if isinstance(message, m.GeoWaypoint):
                waypoint = vehicle.geo_waypoint(message.lat_e7, message.lon_e7, message.alt_mm,
                                                message.heading_rad)
            else:
                waypoint = vehicle.enu_waypoint(message.east_m, message.north_m, message.up_m,
                                                message.heading_rad)
            accepted = vehicle.push_waypoint(waypoint)
        except DspError as exc:
            self.stats.waypoints_refused += 1
            self._refuse(exc, f"waypoint {message}")
        else:
            self.stats.waypoints_accepted += 1
            log.debug("waypoint %d queued (%d waiting): %s", accepted.seq, vehicle.queued, message)
        self._check_flow()

    # -- commands: each returns its ack or raises DspError --------------------------------
    def _write16(self, c: m.WritePort16) -> m.Ack:
        return m.WritePort16Ack(c.port, self.ports.write(c.port, c.value, 16) & 0xFFFF)

    def _write32(self, c: m.WritePort32) -> m.Ack:
        return m.WritePort32Ack(c.port, self.ports.write(c.port, c.value, 32))

    def _read(self, c: m.ReadPort) -> m.Ack:
        return m.ReadPortAck(c.port, self.ports.read(c.port))

    def _state_on(self, c: m.StateTxOn) -> m.Ack:
        self.state_tx = True
        return m.StateTxOnAck()

    def _state_off(self, c: m.StateTxOff) -> m.Ack:
        self.state_tx = False
        return m.StateTxOffAck()

    def _hover(self, c: m.Hover) -> m.Ack:
        self.vehicle.set_hover(True)
        return m.HoverAck()

    def _resume(self, c: m.Resume) -> m.Ack:
        self.vehicle.set_hover(False)
        return m.ResumeAck()

    def _clear(self, c: m.ClearWaypoints) -> m.Ack:
        return m.ClearWaypointsAck(min(self.vehicle.clear_waypoints(), 0xFFFF))

    def _ping(self, c: m.Ping) -> m.Ack:
        return m.PingAck(c.token, self.vehicle.dsp_time_ms & 0xFFFFFFFF)
