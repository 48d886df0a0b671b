"""The MAVLink 2 transport: the vehicle as QGroundControl, MAVSDK and MAVProxy expect an autopilot to be.

Sans-IO modules, each testable with bytes or messages alone:

* :mod:`~protocol.mavlink.endpoints` -- ``udp:HOST:PORT``, ``udpin:``, ``tcpin:``, ``tcp:``, serial;
* :mod:`~protocol.mavlink.flavour` -- px4, ardupilot, generic: autopilot, modes, parameter names;
* :mod:`~protocol.mavlink.codec` -- pymavlink parsing (each datagram on its own) and packing;
* :mod:`~protocol.mavlink.streams` -- the telemetry scheduler of one peer (wall time);
* :mod:`~protocol.mavlink.telemetry` -- the vehicle's state as MAVLink messages;
* :mod:`~protocol.mavlink.mission` -- the mission transfer protocol;
* :mod:`~protocol.mavlink.mission_items` -- which items the vehicle flies, and how;
* :mod:`~protocol.mavlink.executor` -- a stored mission flown through the vehicle's bounded buffer;
* :mod:`~protocol.mavlink.commands` -- COMMAND_LONG/COMMAND_INT, retries executed once;
* :mod:`~protocol.mavlink.command_table` -- one handler per MAV_CMD;
* :mod:`~protocol.mavlink.modes` -- the flight-mode machine as a transition table;
* :mod:`~protocol.mavlink.flight` -- the modes' actions on the vehicle (arming, take-off, go-to);
* :mod:`~protocol.mavlink.peers` -- the ground stations and their telemetry schedules;
* :mod:`~protocol.mavlink.params` -- the parameter protocol;
* :mod:`~protocol.mavlink.ftp` -- MAVLink FTP's NAK (the vehicle has no files);
* :mod:`~protocol.mavlink.vehicle_link` -- the front door: messages routed to the above.

:mod:`~protocol.mavlink.transport` is the participant around them
(``make_transport(settings)`` for ``sitl --transport mavlink``), with the IO
thread in :mod:`~protocol.mavlink.io_loop` and :mod:`~protocol.mavlink.io_channels`.

This package imports nothing on its own: :mod:`~protocol.mavlink.names`
(the ``--flavour`` choices) loads without pymavlink; every module that
uses pymavlink imports :mod:`~protocol.mavlink.dialect` first, which sets
``MAVLINK20`` before pymavlink loads.
"""
