"""Recording and viewing: the flight streamed to Rerun, live or to an .rrd file.

    sitl --record flight.rrd                  # a file
    sitl --rerun                              # a spawned viewer
    sitl --rerun-connect 127.0.0.1:9876       # a running viewer
    sitl-tools fly --record fig8.rrd
    sitl-tools plot fig8.rrd --animate fig8.gif
    sitl-tools import-log status.csv --out real.rrd

The layout (entity paths, units, timelines) is in :mod:`sitl.runtime.recording.layout`;
:class:`Recorder` is the participant; :func:`read_recording` reads a file back
into numpy arrays. Transports log their own commands, acks and errors with
``sim.recorder.log_event(...)`` (the recorder sets ``sim.recorder`` when it starts).
"""

from __future__ import annotations

import os

# A paced recording is written without its footer's chunk index and compacted, with the index,
# when closed (see recorder.py); Rerun warns about such a file when it is opened for writing.
# The filter keeps Rerun's other warnings (its default level) and a RUST_LOG of the user's own;
# it only takes when set before rerun is first imported, as it is from here.
os.environ.setdefault("RUST_LOG", "warn,re_log_encoding::rrd::file_sink=error")

from sitl.runtime.recording.recorder import Recorder, check_output_path, compact_rrd, viewer_url

__all__ = ["make_recorder", "Recorder", "check_output_path", "viewer_url",
           "compact_rrd", "read_recording", "Recording", "RecordingError"]


def make_recorder(settings) -> Recorder:
    """The recorder the ``[recording]`` section asks for (:class:`sitl.runtime.config.RecordingSettings`).

    Path and address problems are :class:`~sitl.runtime.participant.UserError` here, before anything
    flies; the recorder takes the vehicle from the simulation when it starts.
    """
    return Recorder(settings.path or None, spawn=settings.spawn, connect=settings.connect or None)


def __getattr__(name):  # the reader pulls in pyarrow: only when asked for
    if name in ("read_recording", "Recording", "RecordingError"):
        from sitl.runtime.recording import reader

        return getattr(reader, name)
    raise AttributeError(name)
