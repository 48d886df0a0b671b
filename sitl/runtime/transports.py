"""The transports ``sitl --transport NAME`` can put in front of the vehicle.

Each entry names the factory ``make_transport(args, config) -> Participant``
of one transport; it is imported only when chosen, so starting one transport
never loads another's dependencies.
"""

from __future__ import annotations

import importlib

__all__ = ["TRANSPORTS", "make_transport"]

TRANSPORTS = {
    "none": None,
    "dsp": "protocol.dsp.transport",
    "mavlink": "protocol.mavlink.transport",
}
"""Transport name -> module with its ``make_transport`` (None: no transport)."""


def make_transport(name: str, args, config):
    """The participant for transport ``name`` (None for ``none``)."""
    module = TRANSPORTS[name]
    if module is None:
        return None
    return importlib.import_module(module).make_transport(args, config)
