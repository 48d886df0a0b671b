"""Names the command line needs before (and without) loading pymavlink.

:data:`FLAVOUR_NAMES` are the ``--flavour`` choices; :mod:`protocol.mavlink.flavour`
defines a flavour for each and checks at import that the two agree.
"""

from __future__ import annotations

__all__ = ["FLAVOUR_NAMES", "DEFAULT_FLAVOUR"]

FLAVOUR_NAMES = ("px4", "ardupilot", "generic")
"""The autopilot flavours the vehicle can speak (see :mod:`protocol.mavlink.flavour`)."""
DEFAULT_FLAVOUR = "px4"
