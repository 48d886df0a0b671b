"""What crosses a transport is in the recording: commands, acks and errors as text events."""

import threading

from model.units import Home
from protocol.dsp import Ping, ReadPort, encode_frame
from protocol.dsp.bridge import BridgeClient
from protocol.dsp.transport import DspTransport
from sitl.runtime.clock import make_clock
from sitl.runtime.config import Config
from sitl.runtime.recording import Recorder, read_recording
from sitl.runtime.simulation import Simulation, build_vehicle


def test_dsp_commands_acks_and_errors_are_recorded(tmp_path):
    path = tmp_path / "dsp.rrd"
    config = Config()
    vehicle = build_vehicle(config, home=Home(37.4106, -6.0023))
    transport = DspTransport("pty", announce=None)
    sim = Simulation(vehicle, make_clock(config.period_s, 20.0), [Recorder(path), transport])
    transport.open()
    thread = threading.Thread(target=sim.run, daemon=True)
    thread.start()
    try:
        with BridgeClient.open(transport.path) as bridge:
            assert bridge.ping(77).token == 77
            assert bridge.request(ReadPort(4242)).code == 5  # unknown port
            bridge.send_raw(encode_frame(ord("Z"), b""))  # unknown frame type
            assert bridge.ping(78).token == 78
    finally:
        sim.stop("test done")
        thread.join(10)
    assert not thread.is_alive()
    texts = [(level, text) for _, _, level, text in read_recording(path).events(source="dsp")]
    assert ("INFO", f"from Bridge: {Ping(77)}") in texts
    assert any(t.startswith("to Bridge: PingAck(token=77") for _, t in texts)
    errors = [(level, t) for level, t in texts if "error 5" in t or "error 2" in t]
    assert any("error 5" in t and "unknown virtual port" in t for _, t in errors), texts
    assert any("error 2" in t and "unknown frame type" in t for _, t in errors), texts
    assert all(level in ("WARN", "ERROR") for level, _ in errors)
