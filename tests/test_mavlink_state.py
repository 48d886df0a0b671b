"""``--state FILE``: parameters set over MAVLink and the mission survive a restart; the file is replaced
atomically, so a SIGKILL at any moment of a write leaves the old state or the new one; a corrupt or foreign
file is refused in one line; ``--wipe`` starts clean. The real ``sitl`` process, pymavlink on 127.0.0.1."""

from __future__ import annotations

import hashlib
import json
import os
import random
import signal
import subprocess
import sys
import time

import pytest

from mavlink_support import HOME, Gcs, waypoint

from protocol.mavlink.dialect import mavlink as mav
from protocol.mavlink.state_store import StateError, StateFile, StoredState, decode_state, encode_state

A = mav.MAV_RESULT_ACCEPTED


def _sitl(gcs_port: int, state, *extra):
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", MAVLINK20="1")
    return subprocess.Popen([sys.executable, "-m", "sitl", "--transport", "mavlink",
                             f"udp:127.0.0.1:{gcs_port}", "--speedup", "5", "--model", "primitive",
                             "--state", str(state), *extra],
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            env=env)


def _mission(n: int):
    return [waypoint(i, HOME, 3 * (i + 1), 0, 4) for i in range(n)]


def _set_climb(gcs: Gcs, value: float) -> bool:
    """PARAM_SET as ground stations do it: sent again until the value comes back (at most 3 times)."""
    for _ in range(3):
        gcs.mav.param_set_send(1, 1, b"HERO_CLIMB", value, mav.MAV_PARAM_TYPE_REAL32)
        echo = gcs.recv("PARAM_VALUE", timeout=2,
                        cond=lambda m: m.param_id == "HERO_CLIMB" and abs(m.param_value - value) < 1e-6)
        if echo is not None:
            return True
    return False


def _climb(k: int) -> float:
    """The HERO_CLIMB of write ``k``: a new in-range value each time (0.5 .. 2.49 m/s)."""
    return round(0.5 + 0.01 * (k % 200), 4)


def _observed(path) -> tuple:
    state = StateFile(str(path)).load()
    if state is None:
        return (None, 0)
    return (round(dict(state.params).get("HERO_CLIMB", -1), 4), len(state.mission))


def test_sigkill_during_writes_leaves_the_old_state_or_the_new_one(tmp_path):
    path = tmp_path / "vehicle.json"
    rng = random.Random(7)
    states = [(None, 0)]
    for kill in range(3):
        gcs = Gcs.listening()
        proc = _sitl(gcs.port, path)
        try:
            assert gcs.recv("HEARTBEAT", timeout=20) is not None
            deadline = time.monotonic() + rng.uniform(0.3, 1.2)
            k = len(states)
            while time.monotonic() < deadline:
                climb, items = states[-1]
                if k % 2:
                    climb = _climb(k)
                    pending = (climb, items)
                    ok = _set_climb(gcs, climb)
                else:
                    items = k % 5 + 1
                    pending = (climb, items)
                    ack = gcs.upload(_mission(items), timeout=5)
                    ok = ack is not None and ack.type == mav.MAV_MISSION_ACCEPTED
                assert ok, f"write {k} not acknowledged"
                states.append(pending)
                k += 1
            # one more write in flight, and the kill lands somewhere in it
            gcs.mav.param_set_send(1, 1, b"HERO_CLIMB", _climb(k), mav.MAV_PARAM_TYPE_REAL32)
            time.sleep(rng.uniform(0.0, 0.01))  # the random moment of the kill, not a wait for a condition
        finally:
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=10)
            gcs.close()
        found = _observed(path)
        in_flight = (_climb(k), states[-1][1])
        assert found in (states[-1], in_flight), (kill, found, states[-3:])
        if found == in_flight:
            states.append(in_flight)
    assert len(states) > 6  # parameter sets and mission uploads were acknowledged between the kills
    # a clean restart: the state is loaded, the mission downloads, the parameter reads back
    gcs = Gcs.listening()
    proc = _sitl(gcs.port, path)
    try:
        assert gcs.recv("HEARTBEAT", timeout=20) is not None
        down = gcs.download(timeout=10)
        assert down is not None and len(down) == states[-1][1]
        gcs.mav.param_request_read_send(1, 1, b"HERO_CLIMB", -1)
        value = gcs.recv("PARAM_VALUE", timeout=3, cond=lambda m: m.param_id == "HERO_CLIMB")
        assert value is not None and round(value.param_value, 4) == states[-1][0]
    finally:
        proc.terminate()
        proc.wait(timeout=10)
        gcs.close()


def test_the_store_is_atomic_under_sigkill(tmp_path):
    """A writer process saving states as fast as it can, killed at random moments: every file is whole."""
    path = tmp_path / "s.json"
    code = ("import sys; from protocol.mavlink.state_store import StateFile, StoredState;"
            "from protocol.mavlink.mission import MissionItem; f = StateFile(sys.argv[1]); i = int(sys.argv[2])\n"
            "while True:\n"
            "    f.save(StoredState('px4', 1, (('HERO_CLIMB', float(i)),), tuple(MissionItem(s, 6, 16, 0, 1, 0.0, 0.0,"
            " 0.0, float('nan'), 1, 2, 3.0) for s in range(i % 50))))\n"
            "    i += 1\n")
    rng = random.Random(3)
    last = -1
    for _ in range(8):
        proc = subprocess.Popen([sys.executable, "-c", code, str(path), str(last + 1)], env=dict(os.environ))
        time.sleep(rng.uniform(0.3, 0.6))  # the random moment of the kill
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        state = StateFile(str(path)).load()
        if state is None:
            continue
        i = int(dict(state.params)["HERO_CLIMB"])
        assert len(state.mission) == i % 50 and i >= last  # whole, and never older than before
        last = i
    assert last > 0


def test_corrupt_or_foreign_files_are_refused_in_one_line(tmp_path):
    good = encode_state(StoredState("px4", 1, (("HERO_CLIMB", 0.9),)))
    assert decode_state(good, "x").params == (("HERO_CLIMB", 0.9),)
    for data in (good[:-7], good.replace(b"0.9", b"0.8"), b'{"format": "other"}', b"\x00\xff", b"[]"):
        with pytest.raises(StateError):
            decode_state(data, "x")
    cases = {"corrupt": good[:-7], "foreign": b'{"format": "something else"}',
             "other flavour": encode_state(StoredState("ardupilot", 1)),
             "out of range": encode_state(StoredState("px4", 1, (("HERO_CLIMB", 99.0),)))}
    for name, data in cases.items():
        path = tmp_path / f"{name}.json"
        path.write_bytes(data)
        out = subprocess.run([sys.executable, "-m", "sitl", "--transport", "mavlink", "udp:127.0.0.1:9",
                              "--state", str(path), "--duration", "1", "--speedup", "0", "--model", "primitive"],
                             capture_output=True, text=True, timeout=60,
                             env=dict(os.environ, OPENBLAS_NUM_THREADS="1"))
        assert out.returncode == 2, (name, out.stderr)
        errors = [line for line in out.stderr.splitlines() if line.startswith("sitl:")]
        assert len(errors) == 1 and str(path) in errors[0] and "Traceback" not in out.stderr, (name, out.stderr)
        assert path.read_bytes() == data  # refused, and left as it was
    wiped = tmp_path / "corrupt.json"
    out = subprocess.run([sys.executable, "-m", "sitl", "--transport", "mavlink", "udp:127.0.0.1:9",
                          "--state", str(wiped), "--wipe", "--duration", "1", "--speedup", "0", "--model", "primitive"],
                         capture_output=True, text=True, timeout=60, env=dict(os.environ, OPENBLAS_NUM_THREADS="1"))
    assert out.returncode == 0, out.stderr
    assert not wiped.exists()  # nothing was set: the wiped file is not recreated


def test_a_signing_key_round_trips_and_a_version_1_file_still_loads():
    key = bytes(range(32))
    state = StoredState("px4", 1, (("HERO_CLIMB", 0.9),), signing_key=key, signing_timestamp=123)
    back = decode_state(encode_state(state), "x")
    assert (back.signing_key, back.signing_timestamp) == (key, 123)
    off = decode_state(encode_state(StoredState("px4", 1, signing_key=b"")), "x")
    assert off.signing_key == b""  # turned off by SETUP_SIGNING: remembered as off
    v1 = {"format": "hero-sitl-mavlink-state", "version": 1, "flavour": "px4", "system_id": 1,
          "params": {"HERO_CLIMB": 0.9}, "mission": []}
    v1["sha256"] = hashlib.sha256(json.dumps(v1, sort_keys=True).encode()).hexdigest()
    old = decode_state(json.dumps(v1).encode(), "x")
    assert old.params == (("HERO_CLIMB", 0.9),) and old.signing_key is None
    body = json.loads(encode_state(state))
    body["signing"]["key"] = "ab" * 5  # not a 32-byte key
    body.pop("sha256")
    body["sha256"] = hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()
    with pytest.raises(StateError, match="32 bytes"):
        decode_state(json.dumps(body).encode(), "x")


def test_a_key_set_by_setup_signing_survives_a_restart(tmp_path):
    """As ArduPilot keeps SETUP_SIGNING's key in its storage: after a restart, with no key on the
    command line, unsigned commands are refused and signed ones obeyed; the file is private."""
    key = hashlib.sha256(b"a key sent over the link").digest()
    path = tmp_path / "vehicle.json"
    gcs = Gcs.listening()
    proc = _sitl(gcs.port, path, "--signing-trusted", f"udp:127.0.0.1:{gcs.port}")
    try:
        assert gcs.recv("HEARTBEAT", timeout=20) is not None
        gcs.mav.setup_signing_send(1, 1, list(key), int((time.time() - 1420070400) * 1e5))
        assert gcs.recv("STATUSTEXT", timeout=5, cond=lambda m: "Signing key set" in m.text) is not None
        stored = StateFile(str(path)).load()
        assert stored is not None and stored.signing_key == key
        assert path.stat().st_mode & 0o077 == 0  # the key is nobody else's to read
    finally:
        proc.terminate()
        proc.wait(timeout=10)
        gcs.close()
    gcs = Gcs.listening()
    proc = _sitl(gcs.port, path)
    try:
        assert gcs.recv("HEARTBEAT", timeout=20) is not None
        ack = gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack is not None and ack.result == mav.MAV_RESULT_DENIED  # unsigned: no authority
        gcs.conn.setup_signing(key, sign_outgoing=True, link_id=1)
        ack = gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack is not None and ack.result == A
    finally:
        proc.terminate()
        _, err = proc.communicate(timeout=10)
        gcs.close()
    assert "signing key set by SETUP_SIGNING" in err


@pytest.mark.parametrize("signed, gcs, sysids, said", [
    (True, (), (), "MAVLink authority: signed frames only"),
    (False, ("127.0.0.1",), (), "MAVLink authority: ground stations 127.0.0.1"),
    (True, (), (255,), "MAVLink authority: signed frames only; system ids [255]"),
])
def test_the_authority_in_force_is_said_in_one_clean_line(tmp_path, caplog, signed, gcs, sysids, said):
    from protocol.mavlink.transport import make_transport
    from sitl.runtime.config import MavlinkSettings

    key = tmp_path / "key.txt"
    key.write_text("my passphrase\n")
    settings = MavlinkSettings(endpoints=("udpin:127.0.0.1:0",), signing_key=str(key) if signed else "",
                               gcs=gcs, gcs_sysids=sysids)
    with caplog.at_level("INFO", logger="sitl.mavlink"):
        make_transport(settings).io.stop()  # never started: only its IO loop's pipe to release
    assert [r.getMessage() for r in caplog.records if "authority" in r.getMessage()] == [said]
