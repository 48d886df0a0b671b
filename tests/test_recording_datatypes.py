"""Every column of every recording the project makes has the Rerun SDK's own Arrow type.

The viewer matches a column by its component type and then requires the exact
physical Arrow type the SDK defines (nullability included); a column built by
hand with another type is read back fine by the project's reader but silently
not drawn (issue 14: the trail). So this test does not use the project's reader:
it walks the chunks of real .rrd files with Rerun's own ``RrdReader`` and, for
every data column of every entity (static and temporal), compares the column's
type with ``list<T>`` where ``T`` is the SDK's datatype for the component type
named in the column's metadata.

Recordings walked: a lockstep flight with transport events and an error, a
paced one compacted at close, an imported Status Module log, a flight in wind
with a GPS failure, its failsafe and a wind change (estimate, wind arrows,
health), a flight with wind, a sensor failure and a DSP fault from a scenario
(``sitl --scenario``), and a fleet of two (``sitl --count 2``), in lockstep
and paced (compacted at close). A new kind of recording joins :data:`RECORDINGS`.

"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from model.params import INPUT_NAMES, OUTPUT_NAMES
from sitl.runtime.config import load_config
from sitl.runtime.participant import Participant
from sitl.runtime.recording import Recorder, layout as L

pytestmark = pytest.mark.timeout(120)


def sdk_type_mismatches(path: Path) -> tuple[list[str], int]:
    """(one line per column whose Arrow type is not the SDK's, number of data columns checked)."""
    import rerun as rr
    import rerun.blueprint as rrb
    from rerun.chunk import RrdReader

    problems, checked = [], 0
    reader = RrdReader(path)
    for chunk in reader.stream(store=reader.recordings()[0]):
        for field in chunk.to_record_batch().schema:
            meta = {k.decode(): v.decode() for k, v in (field.metadata or {}).items()}
            if meta.get("rerun:kind") != "data":
                continue
            checked += 1
            where = f"{chunk.entity_path} {field.name}"
            ctype = meta.get("rerun:component_type", "")
            namespace, _, name = ctype.rpartition(".")
            module = {"rerun.components": rr.components, "rerun.blueprint.components": rrb.components}.get(namespace)
            batch = getattr(module, f"{name}Batch", None) if module is not None else None
            if batch is None:
                problems.append(f"{where}: component type {ctype!r} is not one of the SDK's")
                continue
            expected = batch._ARROW_DATATYPE
            if not (hasattr(field.type, "value_type") and field.type.value_type == expected):
                problems.append(f"{where} ({ctype}): {field.type}, the SDK's is list<{expected}>")
    return problems, checked


class _Chatter(Participant):
    """Logs what a transport logs (commands, acks, a DSP error) and injects a vehicle error."""

    name = "chatter"

    def before_step(self, sim):
        if sim.vehicle.steps == 3:
            sim.recorder.log_event("PV_WRITE16 port 10121 = 1 (take off)", "INFO", source="dsp")
            sim.recorder.log_error(7, 0, source="dsp", context="CartesianWaypoint")
        if sim.vehicle.steps == 5:
            sim.vehicle.inject_error(12, 3)


def _lockstep_flight(tmp: Path) -> Path:
    from tools.fly import fly_pattern

    path = tmp / "figure8.rrd"
    result = fly_pattern(load_config(None), pattern="figure8", speed_m_s=2.0, size_m=6.0,
                         participants=[_Chatter(), Recorder(path, lockstep_batch=256)])
    assert result.completed
    return path


def _paced_compacted(tmp: Path) -> Path:
    from model.units import Home
    from sitl.runtime.clock import make_clock
    from sitl.runtime.simulation import Simulation, build_vehicle

    config = load_config(None)
    path = tmp / "paced.rrd"
    recorder = Recorder(path, flush_interval_s=0.2)

    class TakeOff(Participant):
        def start(self, sim):
            sim.vehicle.take_off()

    vehicle = build_vehicle(config, home=Home(37.4, -6.0, 0.0))
    Simulation(vehicle, make_clock(config.period_s, 20.0), [TakeOff(), recorder], duration_s=20).run()
    assert recorder.batches > 1 and recorder.error is None
    return path


def _imported_log(tmp: Path) -> Path:
    from tools.import_log import import_log

    rng = np.random.default_rng(1)
    names = ["t", *OUTPUT_NAMES, *INPUT_NAMES, "battery"]
    data = np.column_stack([np.arange(200) * 0.05] + [rng.normal(size=200).cumsum() for _ in names[1:]])
    csv = tmp / "status.csv"
    csv.write_text(",".join(names) + "\n" + "\n".join(",".join(repr(float(v)) for v in row) for row in data) + "\n")
    import_log(csv, tmp / "status.rrd")
    return tmp / "status.rrd"


def _fault_flight(tmp: Path) -> Path:
    from recording_faults_support import record_fault_flight

    return record_fault_flight(tmp)



def _sitl(tmp: Path, name: str, *args: str) -> Path:
    import os
    import subprocess
    import sys

    path = tmp / name
    root = Path(__file__).resolve().parent.parent
    done = subprocess.run([sys.executable, "-m", "sitl", "--transport", "none", "--speedup", "0",
                           "--record", str(path), *args], cwd=tmp, capture_output=True, text=True, timeout=120,
                          stdin=subprocess.DEVNULL, env={**os.environ, "PYTHONPATH": str(root)})
    assert done.returncode == 0, done.stderr[-2000:]
    return path


def _wind_and_faults(tmp: Path) -> Path:
    scenario = tmp / "faults.toml"
    scenario.write_text("".join(f'[[event]]\ntime_s = {t}\ndo = "{do}"\n' for t, do in (
        (0.0, "take_off"), (3.0, "wind 5 90 moderate"), (6.0, "fail gps noisy"), (8.0, "fail servo 2 slow"),
        (10.0, "clear all"), (12.0, "e 42"))))
    return _sitl(tmp, "faults.rrd", "--duration", "20", "--scenario", str(scenario))


def _fleet(tmp: Path) -> Path:
    return _sitl(tmp, "fleet.rrd", "--count", "2", "--duration", "20")


def _fleet_paced(tmp: Path) -> Path:
    return _sitl(tmp, "fleet_paced.rrd", "--count", "2", "--duration", "20", "--speedup", "20")


RECORDINGS = {"lockstep flight": _lockstep_flight, "paced, compacted": _paced_compacted,
              "imported log": _imported_log, "faults and wind": _fault_flight,
              "scenario": _wind_and_faults, "fleet": _fleet, "fleet, paced and compacted": _fleet_paced}
"""The kinds of recording the project makes: name -> maker(tmp folder) -> .rrd path."""


@pytest.fixture(autouse=True)
def _xdg(tmp_path, monkeypatch):
    for name in ("XDG_CONFIG_HOME", "XDG_DATA_HOME", "XDG_CACHE_HOME"):
        (tmp_path / name).mkdir()
        monkeypatch.setenv(name, str(tmp_path / name))


@pytest.mark.parametrize("kind", sorted(RECORDINGS))
def test_every_column_has_the_sdk_type(tmp_path, kind):
    path = RECORDINGS[kind](tmp_path)
    problems, checked = sdk_type_mismatches(path)
    assert checked > 20, checked
    assert problems == []


def test_the_walk_catches_a_hand_built_column(tmp_path):
    """The check fails on the column the trail had (built by hand with pyarrow's default types)."""
    import pyarrow as pa
    import rerun as rr

    class _Raw:
        def __init__(self, array):
            self.array = array

        def as_arrow_array(self):
            return self.array

    path = tmp_path / "hand.rrd"
    rec = rr.RecordingStream("hero-sitl-test")
    rec.save(str(path))
    flat = pa.array(np.arange(12, dtype=np.float32))
    strips = pa.ListArray.from_arrays(pa.array(np.array([0, 2, 4], dtype=np.int32)),
                                      pa.FixedSizeListArray.from_arrays(flat, 3))
    rec.send_columns(L.TRAIL, indexes=[rr.TimeColumn("step", sequence=[1, 2])],
                     columns=[rr.ComponentColumn(rr.LineStrips3D.descriptor_strips(), _Raw(strips))])
    rec.send_columns(L.INPUTS, indexes=[rr.TimeColumn("step", sequence=[1, 2])],
                     columns=rr.Scalars.columns(scalars=[1.0, 2.0]))
    rec.flush()
    rec.disconnect()
    problems, checked = sdk_type_mismatches(path)
    assert checked >= 2  # and the recording properties
    assert len(problems) == 1 and problems[0].startswith(f"{L.TRAIL} LineStrips3D:strips")
    assert "float not null" in problems[0]
