"""The transports ``sitl --transport NAME`` can put in front of the vehicle.

Each entry names the module whose ``make_transport(settings) -> Participant``
builds the transport, and the configuration section whose dataclass it takes
(``[serial]`` for dsp, ``[mavlink]`` for mavlink). A module is imported only
when chosen, so starting one transport never loads another's dependencies.
"""

from __future__ import annotations

import importlib

__all__ = ["TRANSPORTS", "make_transport"]

TRANSPORTS = {
    "none": None,
    "dsp": ("protocol.dsp.transport", "serial"),
    "mavlink": ("protocol.mavlink.transport", "mavlink"),
}
"""Transport name -> (module with its ``make_transport``, its configuration section); None: no transport."""


def make_transport(name: str, config, **options):
    """The participant for transport ``name`` built from its section of ``config`` (None for ``none``);
    ``options`` go to the transport's own ``make_transport`` (e.g. the DSP's ``announce``)."""
    entry = TRANSPORTS[name]
    if entry is None:
        return None
    module, section = entry
    return importlib.import_module(module).make_transport(getattr(config, section), **options)
