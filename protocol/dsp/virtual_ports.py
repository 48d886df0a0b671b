"""The DSP's virtual ports (``dsp-protocol.md``, "Virtual ports"): numbers, widths, meaning.

A virtual port is the protocol's way of reading and changing the DSP's
settings with ``PV_WRITE16``/``PV_WRITE32``/``PV_READ``. The vehicle core
knows nothing of ports: :class:`VirtualPorts` turns each port access into the
core call it stands for (the waypoint speed, a take-off, a landing) and owns
the one port that is the link's own, the state mask.

Every refused access raises :class:`~sitl.core.errors.DspError` whose detail
is the port, as the protocol asks (error 5 unknown port, 6 value out of range
or wrong width, 8 take-off refused, 9 landing refused, 24 crashed); a refused
write leaves the port unchanged.

This module imports nothing but the standard library and the core's error
type, so the ground side (``sitl-tools bridge``) may use its constants
without loading the vehicle.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from sitl.core.errors import DspError, ErrorCode

from .frames import ALL_STATE_GROUPS, DEFAULT_STATE_MASK

if TYPE_CHECKING:
    from sitl.core.vehicle import Vehicle

__all__ = ["PORT_STATE_MASK", "PORT_WAYPOINT_SPEED", "PORT_TAKEOFF", "PORT_LANDING", "PORT_WIDTHS",
           "VirtualPorts"]

PORT_STATE_MASK = 10000
"""16-bit: which state groups a state message carries."""
PORT_WAYPOINT_SPEED = 10119
"""32-bit: the waypoint speed in mm/s (> 0), for the waypoint flown now."""
PORT_TAKEOFF = 10121
"""16-bit: write 1 to take off; reads 1 while taking off."""
PORT_LANDING = 10122
"""16-bit: write 1 to land; reads 1 while landing."""
PORT_WIDTHS = {PORT_STATE_MASK: 16, PORT_WAYPOINT_SPEED: 32, PORT_TAKEOFF: 16, PORT_LANDING: 16}
"""The virtual ports and their widths in bits."""


class VirtualPorts:
    """The ports of one DSP link in front of one vehicle.

    ``state_mask`` is the value of port 10000 (default
    :data:`~protocol.dsp.frames.DEFAULT_STATE_MASK`); the other ports read
    and write the vehicle.
    """

    def __init__(self, vehicle: "Vehicle") -> None:
        self.vehicle = vehicle
        self.state_mask = DEFAULT_STATE_MASK

    def write(self, port: int, value: int, width: int) -> int:
        """PV_WRITE16 (width 16) or PV_WRITE32 (width 32); returns the value as stored."""
        if port not in PORT_WIDTHS:
            raise DspError(ErrorCode.UNKNOWN_PORT, port, f"no virtual port {port}")
        if PORT_WIDTHS[port] != width:
            raise DspError(ErrorCode.VALUE_OUT_OF_RANGE, port,
                           f"port {port} is {PORT_WIDTHS[port]}-bit, written with a {width}-bit command")
        if port == PORT_STATE_MASK:
            if not 0 <= value <= 0xFFFF or value & ~ALL_STATE_GROUPS:
                raise DspError(ErrorCode.VALUE_OUT_OF_RANGE, port,
                               f"state mask 0x{value:04X} has bits outside 0x{ALL_STATE_GROUPS:04X}")
            self.state_mask = value
        elif port == PORT_WAYPOINT_SPEED:
            self._call(port, self.vehicle.set_waypoint_speed, value)
        else:
            if value not in (0, 1):
                raise DspError(ErrorCode.VALUE_OUT_OF_RANGE, port, f"port {port} takes 0 or 1, got {value}")
            if value == 1:
                self._call(port, self.vehicle.take_off if port == PORT_TAKEOFF else self.vehicle.land)
        return self.read(port)

    def read(self, port: int) -> int:
        """PV_READ: the value of a virtual port."""
        vehicle = self.vehicle
        if port == PORT_STATE_MASK:
            return self.state_mask
        if port == PORT_WAYPOINT_SPEED:
            return vehicle.waypoint_speed_mm_s
        if port == PORT_TAKEOFF:
            return int(vehicle.taking_off)
        if port == PORT_LANDING:
            return int(vehicle.landing)
        raise DspError(ErrorCode.UNKNOWN_PORT, port, f"no virtual port {port}")

    @staticmethod
    def _call(port: int, fn, *args) -> None:
        """Call the vehicle; a refusal is reported with the port as its detail."""
        try:
            fn(*args)
        except DspError as exc:
            raise DspError(exc.code, port, exc.reason) from None
