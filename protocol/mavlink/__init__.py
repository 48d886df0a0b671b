"""The MAVLink 2 transport: the vehicle as QGroundControl, MAVSDK and MAVProxy expect an autopilot to be.

Sans-IO modules, each testable with bytes or messages alone:

* :mod:`~protocol.mavlink.endpoints` -- ``udp:HOST:PORT``, ``udpin:``, ``tcpin:``, ``tcp:``, serial;
* :mod:`~protocol.mavlink.flavour` -- px4, ardupilot, generic: autopilot, modes, parameter names;
* :mod:`~protocol.mavlink.codec` -- pymavlink parsing (each datagram on its own) and packing;
* :mod:`~protocol.mavlink.streams` -- the telemetry scheduler of one peer (wall time);
* :mod:`~protocol.mavlink.telemetry` -- the vehicle's state as MAVLink messages;
* :mod:`~protocol.mavlink.mission` -- the mission transfer protocol;
* :mod:`~protocol.mavlink.executor` -- a stored mission flown through the vehicle's buffer;
* :mod:`~protocol.mavlink.commands` -- COMMAND_LONG/COMMAND_INT, retries executed once;
* :mod:`~protocol.mavlink.params` -- the parameter protocol;
* :mod:`~protocol.mavlink.vehicle_link` -- the glue: microservices <-> vehicle calls and events.

:mod:`~protocol.mavlink.transport` is the thin IO loop around them
(``make_transport(settings)`` for ``sitl --transport mavlink``).
"""

from . import dialect  # noqa: F401  (sets MAVLINK20 before anything loads pymavlink)
