"""Bridge side, over a real pty against ``sitl --transport dsp``: failures from the console, the opt-in link timeout."""

from protocol.dsp import ErrorReport, Health, PingAck, StateTxOn, StateTxOnAck, WritePort16, WritePort16Ack
from protocol.dsp.bridge import BridgeClient
from sitl.core.failsafe import FailsafeAction
from sitl.core.faults import HealthBit
from conftest import WAIT_S as T
from test_dsp_transport import sitl


def take_off_with_health(bridge):
    assert bridge.request(WritePort16(10000, 0x00FF)) == WritePort16Ack(10000, 0x00FF)
    assert bridge.request(StateTxOn()) == StateTxOnAck()
    assert bridge.request(WritePort16(10121, 1)) == WritePort16Ack(10121, 1)
    bridge.wait_for_state(lambda s: s.status.flying == 1, T, what="flying")


def test_a_servo_stuck_from_the_console_is_error_20_and_the_health_group():
    with sitl("--speedup", "20") as proc, BridgeClient.open(proc.path) as bridge:
        take_off_with_health(bridge)
        healthy = bridge.wait_for_state(lambda s: s.health is not None, T, what="a state with health")
        assert healthy.health == Health(0, 0)
        mark = bridge.cursor
        proc.send("fail servo 2 stuck\n")
        assert bridge.wait_for_type(ErrorReport, T, mark) == ErrorReport(20, HealthBit.SERVO_CYCLIC_X)
        stuck = bridge.wait_for_state(lambda s: s.health.faults, T, since=mark, what="the fault in the health group")
        assert stuck.health == Health(1 << HealthBit.SERVO_CYCLIC_X, 0)
        mark = bridge.cursor
        proc.send("clear servo 2\n")
        assert bridge.wait_for_type(ErrorReport, T, mark) == ErrorReport(21, HealthBit.SERVO_CYCLIC_X)
        bridge.wait_for_state(lambda s: s.health.faults == 0, T, since=mark, what="the fault cleared")
        assert [m for m in bridge.messages(ErrorReport)] == [ErrorReport(20, 4), ErrorReport(21, 4)]
        assert isinstance(bridge.ping(), PingAck)


def test_the_opt_in_link_timeout_is_error_22_hover_then_landing(tmp_path):
    config = tmp_path / "link.toml"
    config.write_text("[failsafe]\ndsp_link_timeout_s = 10.0\nlink_hover_s = 2.0\n")  # the climb takes ~6 s
    with sitl("--speedup", "20", "--config", str(config)) as proc, BridgeClient.open(proc.path) as bridge:
        take_off_with_health(bridge)
        assert isinstance(bridge.ping(), PingAck)
        mark = bridge.cursor  # from here the Bridge only listens
        hover = bridge.wait_for(lambda m: m == ErrorReport(22, FailsafeAction.HOVER), 2 * T, mark)
        assert hover is not None
        bridge.wait_for(lambda m: m == ErrorReport(22, FailsafeAction.LANDING), 2 * T, mark)
        landed = bridge.wait_for_state(lambda s: s.status.flying == 0, 3 * T, since=mark, what="landed")
        assert landed.health.faults == 1 << HealthBit.GROUND_LINK and landed.health.failsafe == 0
        errors = bridge.messages(ErrorReport, since=mark)
        assert errors == [ErrorReport(20, HealthBit.GROUND_LINK), ErrorReport(22, 1), ErrorReport(22, 2)]
        mark = bridge.cursor
        assert isinstance(bridge.ping(), PingAck)  # the PC speaks again: the link is back
        assert bridge.wait_for_type(ErrorReport, T, mark) == ErrorReport(21, HealthBit.GROUND_LINK)
