"""Serial ports for the PCComm link: a real device through pyserial, or a pseudo-terminal.

Both kinds offer the small part of pyserial's interface the transport and
the Bridge client use -- ``read(size)``, ``write(data)``, ``in_waiting``,
``timeout``, ``cancel_read()``, ``fd``, ``name``, ``close()`` -- so the same read loop
(``port.read(max(1, port.in_waiting))`` with a short timeout) serves both.

:class:`PtyPort` is the *master* end of a new pseudo-terminal; its
:attr:`PtyPort.path` (``/dev/pts/N``) is what the other side opens, as if it
were a serial device. The port keeps the slave end open itself: otherwise
the master would read EIO whenever the other side closes, and a Bridge that
closes and reopens the device would break the link. The slave is put in raw
mode so every byte passes unchanged (no echo, no CR/LF translation, 8 bits).
"""

from __future__ import annotations

import errno
import fcntl
import os
import select
import struct
import termios
import time
import tty

from sitl.runtime.participant import UserError

__all__ = ["PtyPort", "open_serial", "read_chunk", "write_all", "DEFAULT_BAUD", "READ_TIMEOUT_S",
           "POLL_TIMEOUT_S"]

DEFAULT_BAUD = 115200
READ_TIMEOUT_S = 0.050
"""How long a read waits for the first byte while no frame is half-read (seconds; both kinds of port).

It bounds how soon a reader thread notices that it must stop.
"""
POLL_TIMEOUT_S = 0.010
"""How long a read waits while a frame is half-read (seconds; see :func:`read_chunk`).

Short, because an empty read is how a reader learns that the line is quiet:
it then polls its receiver, which abandons a frame stuck for the inter-byte
timeout (50 ms), so such a frame is let go at most about this much late.
An idle link is not woken this often.
"""


def _fionread(fd: int) -> int:
    return struct.unpack("i", fcntl.ioctl(fd, termios.FIONREAD, b"\0\0\0\0"))[0]


class PtyPort:
    """The master end of a new pseudo-terminal, with a pyserial-like interface.

    Parameters
    ----------
    timeout
        Seconds :meth:`read` waits for the first byte (None: forever).

    ``read(size)`` returns as soon as at least one byte is in (up to
    ``size``), or ``b""`` after ``timeout``; ``write(data)`` writes
    everything, waiting for room as needed.
    """

    def __init__(self, timeout: float | None = READ_TIMEOUT_S) -> None:
        master, slave = os.openpty()
        try:
            tty.setraw(slave)  # no echo, no line editing, no CR/LF mapping: bytes pass unchanged
            self.path = os.ttyname(slave)
        except OSError:
            os.close(master)
            os.close(slave)
            raise
        os.set_blocking(master, False)
        self.fd = master
        self._slave = slave
        self._cancel_r, self._cancel_w = os.pipe()  # cancel_read() wakes a waiting read
        os.set_blocking(self._cancel_r, False)
        os.set_blocking(self._cancel_w, False)
        self.timeout = timeout
        self.is_open = True

    @property
    def name(self) -> str:
        return self.path

    @property
    def in_waiting(self) -> int:
        """Bytes written by the other side and not read yet."""
        return _fionread(self.fd)

    @property
    def unread_by_peer(self) -> int:
        """Bytes written here that the other side has not read (yet)."""
        return _fionread(self._slave)

    def read(self, size: int = 1) -> bytes:
        """Up to ``size`` bytes: what is in, waiting up to ``timeout`` for the first one (or a :meth:`cancel_read`)."""
        ready, _, _ = select.select([self.fd, self._cancel_r], [], [], self.timeout)
        if self._cancel_r in ready:
            try:
                os.read(self._cancel_r, 64)
            except BlockingIOError:
                pass
            return b""
        if not ready:
            return b""
        try:
            return os.read(self.fd, size)
        except BlockingIOError:
            return b""
        except OSError as exc:
            if exc.errno == errno.EIO:  # no slave open (cannot happen while we hold ours)
                return b""
            raise

    def cancel_read(self) -> None:
        """Make a :meth:`read` waiting in another thread return ``b""`` now (as pyserial's; thread-safe)."""
        if self.is_open:
            try:
                os.write(self._cancel_w, b"x")
            except (BlockingIOError, OSError):
                pass

    def write(self, data: bytes) -> int:
        """Write all of ``data`` (waits for room while the other side is not reading)."""
        return write_all(self.fd, data, None)[0]

    def discard_unread(self) -> int:
        """Drop what the other side has not read, as a line with nobody listening loses it.

        Returns the number of bytes dropped.
        """
        n = _fionread(self._slave)
        termios.tcflush(self._slave, termios.TCIFLUSH)
        return n

    def reset_input_buffer(self) -> None:
        """Drop what the other side wrote and was not read here."""
        while True:
            try:
                if not os.read(self.fd, 65536):
                    return
            except OSError:
                return

    def close(self) -> None:
        if self.is_open:
            self.is_open = False
            for fd in (self.fd, self._slave, self._cancel_r, self._cancel_w):
                try:
                    os.close(fd)
                except OSError:
                    pass

    def __enter__(self) -> "PtyPort":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"PtyPort({self.path!r}{'' if self.is_open else ', closed'})"


def read_chunk(port, frame_pending: bool) -> tuple[bytes, float]:
    """One read of ``port`` (either kind): ``(data, when)``, ``when`` in ``time.monotonic()`` seconds.

    What a :class:`~protocol.dsp.receiver.Receiver` needs to know: for bytes,
    a time by which they had all arrived (``receiver.feed(data, when)``); for
    ``b""``, a time up to which the line was seen quiet
    (``receiver.poll(when)``). The latter is when the read's wait began plus
    its timeout, not when this thread got to run again: a reader kept from
    the CPU after its wait must not take its own lateness for a quiet line.

    ``frame_pending`` (the receiver holds a half-read frame) sets the port's
    timeout to :data:`POLL_TIMEOUT_S`, else to :data:`READ_TIMEOUT_S`; the
    reader owns the port, and a change costs no system call on a pty and
    none on a pyserial port whose settings are unchanged.
    """
    timeout = POLL_TIMEOUT_S if frame_pending else READ_TIMEOUT_S
    if port.timeout != timeout:
        port.timeout = timeout
    before = time.monotonic()
    data = port.read(max(1, port.in_waiting))
    after = time.monotonic()
    if data:
        return data, after
    return data, min(after, before + timeout)


def write_all(fd: int, data: bytes, stall_s: float | None) -> tuple[int, bool]:
    """Write ``data`` to the non-blocking ``fd``; give up if no room comes for ``stall_s`` s.

    Returns ``(bytes written, stalled)``. ``stall_s`` None waits forever.
    """
    view = memoryview(data)
    written = 0
    while written < len(view):
        try:
            n = os.write(fd, view[written:])
        except BlockingIOError:
            n = 0
        except InterruptedError:
            continue
        if n:
            written += n
            continue
        _, ready, _ = select.select([], [fd], [], stall_s)
        if not ready:
            return written, True
    return written, False


def open_serial(path: str, baud: int = DEFAULT_BAUD, timeout: float | None = READ_TIMEOUT_S):
    """A real serial device (or any tty path) opened with pyserial, 8N1 at ``baud``.

    Raises
    ------
    UserError
        The device cannot be opened (missing, busy, no permission, not a
        serial port, unsupported baud rate); the message says which and why.
    """
    import serial

    if not os.path.exists(path):
        raise UserError(f"cannot open serial port {path!r}: no such device "
                        "(give a device path such as /dev/ttyUSB0, or 'pty' to create a pseudo-terminal)")
    try:
        port = serial.Serial(path, baudrate=baud, bytesize=serial.EIGHTBITS, parity=serial.PARITY_NONE,
                             stopbits=serial.STOPBITS_ONE, timeout=timeout, write_timeout=None)
    except serial.SerialException as exc:
        reason = os.strerror(exc.errno) if exc.errno else str(exc)
        if "Inappropriate ioctl" in reason:
            reason = "not a serial port or terminal"
        hint = " (is your user in the 'dialout' group?)" if exc.errno == errno.EACCES else ""
        raise UserError(f"cannot open serial port {path!r}: {reason}{hint}") from None
    except (ValueError, OSError) as exc:
        raise UserError(f"cannot open serial port {path!r} at {baud} baud: {exc}") from None
    return port

