"""``sitl-tools bridge``: a small Bridge Module client for the DSP serial link (PCComm).

    sitl-tools bridge --port /dev/pts/5                      # interactive: type commands
    sitl-tools bridge --port /dev/pts/5 -c "state on; takeoff; wait flying; land; wait landed"
    sitl-tools bridge --port /dev/ttyUSB0 --baud 115200 --script mission.txt --json

Reads one command per line (from ``-c`` -- commands separated by ``;`` --,
from ``--script FILE``, or from standard input) and prints every frame the
DSP sends as one line on standard output (``--json``: one JSON object per
line). The client's own notes and mistakes go to standard error.

Commands (numbers may be decimal or 0x hex):

    mask VALUE              state mask (port 10000), e.g. mask 0x7f
    state on|off            state transmission
    speed MM_S              waypoint speed (port 10119)
    takeoff | land          write 1 to port 10121 / 10122
    hover | resume | clear  HOVER, RESUME, CLEAR_WAYPOINTS
    ping [TOKEN]            PING (default token: 1, 2, 3, ...)
    read PORT               PV_READ
    write16 PORT VALUE      PV_WRITE16
    write32 PORT VALUE      PV_WRITE32
    geo LAT LON ALT_M [HEADING_RAD]   waypoint, degrees and metres above home
    xyz EAST NORTH UP [HEADING_RAD]   waypoint, metres from home
    raw HEX...              bytes as they are, e.g. raw 24 43 01 10 AC
    frame TYPE [HEX...]     a frame with its checksum computed, e.g. frame C 10
    wait ack [COMMAND] | wait error [CODE] | wait flow [0|1] | wait state
    wait flying | wait landed | wait reached | wait hover | wait queued N
    sleep SECONDS           wait (wall time)
    timeout SECONDS         how long commands and waits wait (default 10)
    help | quit

A command waits for its ack or refusal before the next line is read. A
waypoint waits until flow control allows it (unless ``--no-flow``), then a
PING barrier tells whether the DSP queued it. ``wait ...`` conditions on the
status (flying, reached, ...) need the status group in the state mask and
the state stream on.

Exit status (so a script can tell what happened): 0 when every command was
acknowledged and every wait met; 3 when the DSP refused a command or a waypoint
(an error frame; the rest ran); 1 when a command or wait timed out or the
link closed (the simulator stopped), which wins over 3; 2 for a port that
cannot be opened or (in a script) a malformed command; 130 (143) when Ctrl+C
(SIGTERM) stopped it, whatever had run.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
from dataclasses import asdict, dataclass
from typing import Callable

from sitl.runtime.participant import UserError, read_user_text

__all__ = ["add_arguments", "run", "parse_command", "Action", "format_message", "message_json", "help_text",
           "EXIT_OK", "EXIT_FAILED", "EXIT_USAGE", "EXIT_REFUSED"]

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_REFUSED = 0, 1, 2, 3
"""Exit statuses (see the module docstring)."""

_HELP = """\
commands (numbers decimal or 0x hex; with -c, several separated by ';'):
  state on|off              start / stop the state stream
  mask VALUE                which groups the state carries (port 10000); add the bits:
{mask_bits}
  takeoff | land            take off to the take-off height / land (ports 10121, 10122)
  geo LAT LON ALT_M [HDG]   waypoint: degrees, metres above home, heading in rad
  xyz EAST NORTH UP [HDG]   waypoint: metres from home
  speed MM_S                waypoint speed (port 10119), mm/s
  hover | resume | clear    hold position / fly on / drop the queued waypoints
  ping [TOKEN]              PING (answered in order: a barrier)
  read PORT | write16 PORT VALUE | write32 PORT VALUE     virtual ports
  raw HEX...                bytes as they are, e.g. raw 24 43 01 10 AC
  frame TYPE [HEX...]       a frame with its checksum computed, e.g. frame C 10
  wait ack [COMMAND] | wait error [CODE] | wait flow [0|1] | wait state
  wait flying | wait landed | wait reached | wait hover | wait queued N
                            (the status waits need the status bit 0x40 in the mask and state on)
  sleep SECONDS | timeout SECONDS (how long commands and waits wait; default 10)
  help | quit"""


def help_text() -> str:
    """The interactive ``help``: every command on its own line, the state-mask bits spelled out."""
    from protocol.dsp.frames import DEFAULT_STATE_MASK, StateGroup

    bits = [f"0x{int(g):02x} {g.name.lower()}" for g in StateGroup]
    rows = ["  ".join(f"{b:<13}" for b in bits[i:i + 4]).rstrip() for i in range(0, len(bits), 4)]
    rows.append(f"e.g. mask 0x41 = position + status; default 0x{DEFAULT_STATE_MASK:02x}")
    return _HELP.format(mask_bits="\n".join(" " * 30 + r for r in rows))

_WAITS = ("ack", "error", "flow", "state", "flying", "landed", "reached", "hover", "queued")


@dataclass(frozen=True)
class Action:
    """A parsed command line: ``kind`` and its arguments."""

    kind: str
    """send (a command: wait for its answer), waypoint, raw, wait, sleep, timeout, help, quit, empty."""
    message: object = None
    data: bytes = b""
    arg: object = None
    text: str = ""


def _int(word: str, what: str, lo: int, hi: int) -> int:
    try:
        value = int(word, 0)
    except ValueError:
        raise ValueError(f"{what} must be an integer, got {word!r}") from None
    if not lo <= value <= hi:
        raise ValueError(f"{what} must be in {lo}..{hi}, got {value}")
    return value


def _float(word: str, what: str) -> float:
    try:
        return float(word)
    except ValueError:
        raise ValueError(f"{what} must be a number, got {word!r}") from None


def _hex_bytes(words: list[str]) -> bytes:
    text = "".join(words).replace(",", "")
    if text.lower().startswith("0x"):
        text = text[2:]
    try:
        return bytes.fromhex(text)
    except ValueError:
        raise ValueError(f"not hex bytes: {' '.join(words)!r}") from None


def parse_command(line: str) -> Action:
    """Parse one command line (see the module docstring); ``ValueError`` if malformed."""
    from protocol.dsp import messages as m
    from protocol.dsp.frames import encode_frame
    from protocol.dsp.virtual_ports import PORT_LANDING, PORT_STATE_MASK, PORT_TAKEOFF, PORT_WAYPOINT_SPEED

    text = line.split("#", 1)[0].strip()
    words = text.split()
    if not words:
        return Action("empty")
    verb, rest = words[0].lower(), words[1:]

    def arity(lo: int, hi: int | None = None) -> None:
        hi = lo if hi is None else hi
        if not lo <= len(rest) <= hi:
            n = f"{lo}" if lo == hi else f"{lo} to {hi}"
            raise ValueError(f"{verb} takes {n} argument{'s' if hi != 1 else ''}, got {len(rest)}")

    def send(message) -> Action:
        return Action("send", message=message, text=text)

    if verb in ("quit", "q", "exit"):
        arity(0)
        return Action("quit")
    if verb == "help":
        return Action("help")
    if verb == "mask":
        arity(1)
        return send(m.WritePort16(PORT_STATE_MASK, _int(rest[0], "mask", 0, 0xFFFF)))
    if verb == "state":
        arity(1)
        if rest[0].lower() not in ("on", "off"):
            raise ValueError(f"state takes on or off, got {rest[0]!r}")
        return send(m.StateTxOn() if rest[0].lower() == "on" else m.StateTxOff())
    if verb == "speed":
        arity(1)
        return send(m.WritePort32(PORT_WAYPOINT_SPEED, _int(rest[0], "speed (mm/s)", -2**31, 2**31 - 1)))
    if verb in ("takeoff", "land"):
        arity(0)
        return send(m.WritePort16(PORT_TAKEOFF if verb == "takeoff" else PORT_LANDING, 1))
    if verb in ("hover", "resume", "clear"):
        arity(0)
        return send({"hover": m.Hover, "resume": m.Resume, "clear": m.ClearWaypoints}[verb]())
    if verb == "ping":
        arity(0, 1)
        return send(m.Ping(_int(rest[0], "token", 0, 0xFFFFFFFF)) if rest else None)
    if verb == "read":
        arity(1)
        return send(m.ReadPort(_int(rest[0], "port", 0, 0xFFFF)))
    if verb == "write16":
        arity(2)
        return send(m.WritePort16(_int(rest[0], "port", 0, 0xFFFF), _int(rest[1], "value", 0, 0xFFFF)))
    if verb == "write32":
        arity(2)
        return send(m.WritePort32(_int(rest[0], "port", 0, 0xFFFF), _int(rest[1], "value", -2**31, 2**31 - 1)))
    if verb == "geo":
        arity(3, 4)
        lat, lon, alt = (_float(w, n) for w, n in zip(rest, ("latitude", "longitude", "altitude")))
        heading = _float(rest[3], "heading") if len(rest) > 3 else 0.0
        values = []
        for value, scale, name in ((lat, 1e7, "latitude"), (lon, 1e7, "longitude"), (alt, 1e3, "altitude")):
            scaled = value * scale
            # NaN/inf and out-of-range values are the DSP's to refuse (error 10); the i32 field is not.
            if not math.isfinite(scaled) or not -2**31 <= round(scaled) <= 2**31 - 1:
                raise ValueError(f"{name} {value!r} does not fit the i32 field")
            values.append(int(round(scaled)))
        return Action("waypoint", message=m.GeoWaypoint(*values, heading), text=text)
    if verb == "xyz":
        arity(3, 4)
        east, north, up = (_float(w, n) for w, n in zip(rest, ("east", "north", "up")))
        heading = _float(rest[3], "heading") if len(rest) > 3 else 0.0
        return Action("waypoint", message=m.CartesianWaypoint(east, north, up, heading), text=text)
    if verb == "raw":
        if not rest:
            raise ValueError("raw takes hex bytes, e.g. raw 24 43 01 10 AC")
        return Action("raw", data=_hex_bytes(rest), text=text)
    if verb == "frame":
        if not rest:
            raise ValueError("frame takes a type (a letter or 0xNN) and hex payload bytes")
        kind = rest[0]
        frame_type = ord(kind) if len(kind) == 1 else _int(kind, "frame type", 0, 255)
        payload = _hex_bytes(rest[1:]) if rest[1:] else b""
        if len(payload) > 255:
            raise ValueError(f"a payload is at most 255 bytes, got {len(payload)}")
        return Action("raw", data=encode_frame(frame_type, payload), text=text)
    if verb == "wait":
        if not rest or rest[0].lower() not in _WAITS:
            raise ValueError("wait takes one of: " + ", ".join(_WAITS))
        what, args = rest[0].lower(), rest[1:]
        if what == "ack":
            if len(args) > 1:
                raise ValueError("wait ack takes at most a command name or code")
            arg = None
            if args:
                arg = _command_code(args[0])
        elif what in ("error", "flow", "queued"):
            if len(args) > 1 or (what == "queued" and not args):
                raise ValueError(f"wait {what} takes {'one' if what == 'queued' else 'at most one'} number")
            hi = {"error": 0xFFFF, "flow": 1, "queued": 255}[what]
            arg = _int(args[0], what, 0, hi) if args else None
        else:
            if args:
                raise ValueError(f"wait {what} takes no argument")
            arg = None
        return Action("wait", arg=(what, arg), text=text)
    if verb in ("sleep", "timeout"):
        arity(1)
        seconds = _float(rest[0], "seconds")
        if not (math.isfinite(seconds) and seconds >= 0):
            raise ValueError(f"{verb} takes seconds >= 0, got {rest[0]!r}")
        return Action(verb, arg=seconds, text=text)
    raise ValueError(f"unknown command {words[0]!r}")


_COMMAND_ALIASES = {"mask": 0x01, "write16": 0x01, "takeoff": 0x01, "land": 0x01, "write32": 0x02,
                    "speed": 0x02, "read": 0x03, "hover": 0x20, "resume": 0x21, "clear": 0x22, "ping": 0x30}


def _command_code(word: str) -> int:
    """A command code from its protocol name (PV_WRITE16, PING...), a tool verb (write16, ping...) or a number."""
    from protocol.dsp.frames import CommandCode

    if word.upper() in CommandCode.__members__:
        return int(CommandCode[word.upper()])
    if word.lower() in _COMMAND_ALIASES:
        return _COMMAND_ALIASES[word.lower()]
    return _int(word, "command code", 0, 255)


# -- printing ------------------------------------------------------------------------------


def _num(value) -> object:
    if isinstance(value, float):
        return value if math.isfinite(value) else str(value)
    return value


def message_json(message) -> dict:
    """A JSON-ready dict of one message from the DSP (or a FrameError)."""
    from protocol.dsp import messages as m
    from protocol.dsp.receiver import FrameError

    if isinstance(message, m.Ack):
        body = {k: _num(v) for k, v in asdict(message).items()}
        return {"kind": "ack", "command": message.code.name, **body}
    if isinstance(message, m.FlowControl):
        return {"kind": "flow", "may_send": bool(message.may_send)}
    if isinstance(message, m.ErrorReport):
        return {"kind": "error", "code": message.code, "detail": message.detail, "reason": message.reason}
    if isinstance(message, m.StateReport):
        out: dict = {"kind": "state", "mask": message.mask, "dsp_time_ms": message.dsp_time_ms}
        for name in ("position", "velocity", "attitude", "rates", "rotor", "servos", "status"):
            group = getattr(message, name)
            if group is not None:
                out[name] = {k: _num(v) for k, v in asdict(group).items()}
        return out
    if isinstance(message, FrameError):
        return {"kind": "bad_frame", "code": int(message.code), "detail": message.detail, "reason": message.reason}
    return {"kind": "unknown", "repr": repr(message)}  # pragma: no cover


def format_message(message) -> str:
    """One readable line for one message from the DSP (or a FrameError)."""
    from protocol.dsp import messages as m
    from protocol.dsp.receiver import FrameError

    if isinstance(message, m.Ack):
        fields = " ".join(f"{k}={v}" for k, v in asdict(message).items())
        return f"ack {message.code.name}" + (f" {fields}" if fields else "")
    if isinstance(message, m.FlowControl):
        return f"flow may_send={int(message.may_send)}"
    if isinstance(message, m.ErrorReport):
        return f"error {message.code} detail={message.detail}: {message.reason}"
    if isinstance(message, m.StateReport):
        parts = [f"state t={message.dsp_time_ms / 1000:.3f}s"]
        if message.position:
            p = message.position
            parts.append(f"lat={p.lat_e7 / 1e7:.7f} lon={p.lon_e7 / 1e7:.7f} alt={p.alt_mm / 1e3:.3f}m")
        if message.velocity:
            v = message.velocity
            parts.append(f"v_ne_u={v.v_north_mm_s / 1e3:.3f},{v.v_east_mm_s / 1e3:.3f},{v.v_up_mm_s / 1e3:.3f}m/s")
        if message.attitude:
            a = message.attitude
            parts.append(f"rpy={a.roll_rad:.4f},{a.pitch_rad:.4f},{a.yaw_rad:.4f}rad")
        if message.rates:
            w = message.rates
            parts.append(f"w={w.wx_rad_s:.4f},{w.wy_rad_s:.4f},{w.wz_rad_s:.4f}rad/s")
        if message.rotor:
            parts.append(f"rpm={message.rotor.rotor_rpm}")
        if message.servos:
            s = message.servos
            parts.append(f"servos={s.spc},{s.spx},{s.spy},{s.sph},{s.sth}")
        if message.status:
            s = message.status
            parts.append(f"flying={s.flying} reached={s.waypoint_reached} hover={s.hover} "
                         f"queued={s.queued}/{s.capacity}")
        return " ".join(parts)
    if isinstance(message, FrameError):
        return f"bad frame from the DSP: error {int(message.code)} detail={message.detail}: {message.reason}"
    return repr(message)  # pragma: no cover


# -- the client loop ---------------------------------------------------------------------------


class _Printer:
    """Prints each received frame (reader thread) and the tool's notes, one line each, never interleaved."""

    def __init__(self, client_ref: Callable, as_json: bool, state_every: int, out=None, err=None) -> None:
        self.client_ref = client_ref
        self.as_json = as_json
        self.state_every = state_every
        self.out = out or sys.stdout
        self.err = err or sys.stderr
        self.lock = threading.Lock()
        self.states = 0

    def frame(self, received) -> None:
        from protocol.dsp import messages as m

        message = received.message
        client = self.client_ref()
        if client is not None and client.is_barrier(message):
            return
        if isinstance(message, m.StateReport):
            self.states += 1
            if self.state_every <= 0 or (self.states - 1) % self.state_every:
                return
        line = json.dumps(message_json(message)) if self.as_json else format_message(message)
        with self.lock:
            print(line, file=self.out, flush=True)

    def note(self, text: str) -> None:
        with self.lock:
            print(f"bridge: {text}", file=self.err, flush=True)


class BridgeSession:
    """Executes parsed command lines against a :class:`~protocol.dsp.bridge.BridgeClient`."""

    def __init__(self, client, printer: _Printer, *, timeout: float = 10.0, respect_flow: bool = True) -> None:
        self.client = client
        self.printer = printer
        self.timeout = timeout
        self.respect_flow = respect_flow
        self.failures = 0
        """Commands or waits that timed out, and a link that closed."""
        self.refusals = 0
        """Commands and waypoints the DSP refused (an error frame)."""

    def execute(self, action: Action) -> bool:
        """Run one action; False when it asks to quit."""
        from protocol.dsp import messages as m
        from protocol.dsp.bridge import LinkClosed

        client = self.client
        try:
            if action.kind == "quit":
                return False
            if action.kind == "help":
                self.printer.note(help_text())
            elif action.kind == "send":
                message = action.message if action.message is not None else m.Ping(client.next_token())
                answer = client.request(message, self.timeout)
                if isinstance(answer, m.ErrorReport):
                    self.refusals += 1
                    self.printer.note(f"{action.text!r} refused: error {answer.code} ({answer.reason})")
            elif action.kind == "waypoint":
                refusal = client.send_waypoint(action.message, self.timeout, self.respect_flow)
                self.refusals += refusal is not None
                self.printer.note(f"{action.text!r}: " + ("queued" if refusal is None else
                                                          f"refused, error {refusal.code} ({refusal.reason})"))
            elif action.kind == "raw":
                client.send_raw(action.data)
            elif action.kind == "wait":
                self._wait(*action.arg)
            elif action.kind == "sleep":
                time.sleep(action.arg)
            elif action.kind == "timeout":
                self.timeout = action.arg
        except TimeoutError as exc:
            self.failures += 1
            self.printer.note(f"{action.text!r}: timed out ({exc})")
        except LinkClosed as exc:
            self.failures += 1
            self.printer.note(f"{action.text!r}: {exc}")
            return False
        except OSError as exc:  # the port went away under a write (the simulator stopped)
            self.failures += 1
            self.printer.note(f"{action.text!r}: the link closed ({exc}); has the simulator stopped?")
            return False
        return True

    @property
    def exit_status(self) -> int:
        return EXIT_FAILED if self.failures else EXIT_REFUSED if self.refusals else EXIT_OK

    def _wait(self, what: str, arg) -> None:
        from protocol.dsp import messages as m

        client, timeout = self.client, self.timeout

        def status(pred) -> Callable:
            return lambda msg: isinstance(msg, m.StateReport) and msg.status is not None and pred(msg.status)

        if what == "ack":
            pred = lambda msg: isinstance(msg, m.Ack) and not client.is_barrier(msg) and (  # noqa: E731
                arg is None or msg.code == arg)
        elif what == "error":
            pred = lambda msg: isinstance(msg, m.ErrorReport) and (arg is None or msg.code == arg)  # noqa: E731
        elif what == "flow":
            if arg is not None and client.may_send is not None and int(client.may_send) == arg:
                return
            pred = lambda msg: isinstance(msg, m.FlowControl) and (arg is None or int(msg.may_send) == arg)  # noqa: E731
        elif what == "state":
            pred = lambda msg: isinstance(msg, m.StateReport)  # noqa: E731
        elif what == "flying":
            pred = status(lambda s: s.flying == 1)
        elif what == "landed":
            pred = status(lambda s: s.flying == 0)
        elif what == "reached":
            pred = status(lambda s: s.waypoint_reached == 1)
        elif what == "hover":
            pred = status(lambda s: s.hover == 1)
        else:  # queued
            pred = status(lambda s: s.queued <= arg)
        client.wait_for(pred, timeout, what=f"'wait {what}{'' if arg is None else f' {arg}'}'")


def _lines(args) -> tuple[list[str] | None, bool]:
    """The script lines (None: read standard input) and whether they come from a script."""
    if args.commands is not None:
        return [part for chunk in args.commands for line in chunk.splitlines() for part in line.split(";")], True
    if args.script is not None:
        return read_user_text(args.script, "script", "bridge commands").splitlines(), True
    return None, False


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.description = __doc__
    parser.add_argument("--port", required=True, metavar="PATH",
                        help="the DSP's serial device or pseudo-terminal (as printed by sitl --port pty)")
    parser.add_argument("--baud", type=int, default=115200, metavar="N", help="baud rate (default 115200)")
    src = parser.add_mutually_exclusive_group()
    src.add_argument("-c", dest="commands", action="append", metavar="COMMANDS",
                     help="run these commands (separated by ';') and exit")
    src.add_argument("--script", metavar="FILE", help="run the commands in FILE and exit")
    parser.add_argument("--json", action="store_true", help="print one JSON object per frame")
    parser.add_argument("--state-every", type=int, default=1, metavar="N",
                        help="print every Nth state message (0: none; default 1)")
    parser.add_argument("--timeout", type=float, default=10.0, metavar="S",
                        help="how long a command or wait waits, in wall seconds (default 10)")
    parser.add_argument("--no-flow", action="store_true",
                        help="send waypoints without waiting for flow control (to provoke error 7)")


def run(args: argparse.Namespace) -> int:
    from protocol.dsp.bridge import BridgeClient
    from sitl.runtime.config import SerialSettings

    if not (math.isfinite(args.timeout) and args.timeout > 0):
        raise UserError(f"--timeout {args.timeout}: must be a number of seconds > 0")
    if args.state_every < 0:
        raise UserError(f"--state-every {args.state_every}: must be >= 0 (0: no state messages)")
    try:  # the baud rates the simulator's own serial settings take
        SerialSettings(port=args.port, baud=args.baud)
    except ValueError as exc:
        raise UserError(f"--baud {args.baud}: {exc}") from None
    lines, scripted = _lines(args)
    actions = []
    if scripted:
        for number, line in enumerate(lines, 1):
            try:
                actions.append(parse_command(line))
            except ValueError as exc:
                raise UserError(f"command {number} {line.strip()!r}: {exc}") from None
    holder: list = []
    printer = _Printer(lambda: holder[0] if holder else None, args.json, args.state_every)
    client = BridgeClient.open(args.port, args.baud, on_message=printer.frame)
    holder.append(client)
    session = BridgeSession(client, printer, timeout=args.timeout, respect_flow=not args.no_flow)
    try:
        if scripted:
            for action in actions:
                if not session.execute(action):
                    break
        else:
            for line in sys.stdin:
                try:
                    action = parse_command(line)
                except ValueError as exc:
                    printer.note(f"{exc}; type 'help' for the commands")
                    continue
                if not session.execute(action):
                    break
    finally:  # Ctrl+C or SIGTERM unwinds from here: sitl-tools says so and exits 130 or 143
        client.close()
    if client.error is not None:
        printer.note(f"link closed: {client.error}")
        session.failures += 1
    return session.exit_status


if __name__ == "__main__":  # pragma: no cover
    from tools.cli import main

    sys.exit(main(["bridge", *sys.argv[1:]]))
