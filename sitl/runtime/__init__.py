"""The runtime around the vehicle core: loop, participants, clock, configuration, CLI, recording.

:mod:`~sitl.runtime.participant` is the interface the protocols implement;
:mod:`~sitl.runtime.simulation` the loop; :mod:`~sitl.runtime.clock` lockstep
or paced time; :mod:`~sitl.runtime.config` the TOML configuration;
:mod:`~sitl.runtime.cli` the ``sitl`` command; :mod:`~sitl.runtime.recording`
the Rerun recorder and reader.
"""
