"""hero-sitl: the running simulator, in two layers.

* :mod:`sitl.core` -- the vehicle core: the DSP's logic (virtual-port
  semantics, the waypoint buffer and flow control, hover, take-off and
  landing, errors, events, in-flight tuning). Imports only :mod:`model`.
* :mod:`sitl.runtime` -- what runs around it: the simulation loop and its
  participants, the clock, configuration, the command line, recording.

Protocols (:mod:`protocol`) import the core's public API and
:mod:`sitl.runtime.participant`, nothing else of the runtime.
"""
