"""A pyserial port read through the asyncio event loop, shared by the P2OS and LMS200 drivers.

The port is opened non-blocking and its file descriptor is watched with ``loop.add_reader``, so
reads cost no thread and a hang-up (an unplugged USB adapter, a closed pty master) is seen at
once as a readable-but-empty descriptor. Any I/O failure is latched in :attr:`SerialLink.error`
and surfaces as :class:`LinkLost` from the next :meth:`SerialLink.receive` or
:meth:`SerialLink.write`; the driver then closes the link and reopens a fresh one. Writes are
synchronous and bounded by ``write_timeout`` so a stop command cannot be cut short by a
cancellation; :meth:`SerialLink.drain` waits (bounded) for the kernel to send them.

Waits use ``asyncio.timeout()``, never ``asyncio.wait_for``: on Python 3.11 ``wait_for`` can
swallow a cancellation that meets a completing wait (CPython issue 86296), which left a
driver's loop running after the daemon had cancelled it. The drain polls the kernel's output
queue instead of calling ``tcdrain`` in a worker thread: a thread blocked on a wedged port would
hold up the interpreter's exit, which no timeout on the awaiting side can bound.
"""

from __future__ import annotations

import asyncio
import os
import time

import serial


class LinkLost(Exception):
    """The serial port failed (unplugged, hung up, I/O error)."""


class SerialLink:
    """One open pyserial port read through the event loop (add_reader on its fd)."""

    def __init__(self, port: str, baud: int, write_timeout: float = 0.2) -> None:
        self.port = port
        self.baud = baud
        self.write_timeout = write_timeout
        self._ser: serial.Serial | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._chunks: list[bytes] = []
        self._event = asyncio.Event()
        self.error: Exception | None = None

    @property
    def is_open(self) -> bool:
        return self._ser is not None

    def open(self) -> None:
        """Open and flush the port. Raises serial.SerialException / OSError."""
        self._loop = asyncio.get_running_loop()
        # exclusive: a second process on the same robot port would corrupt both sessions
        ser = serial.Serial(self.port, self.baud, timeout=0, write_timeout=self.write_timeout,
                            exclusive=True)
        try:
            ser.reset_input_buffer()
            self._loop.add_reader(ser.fileno(), self._readable)
        except BaseException:
            ser.close()
            raise
        self._ser = ser
        self.error = None

    def close(self) -> None:
        ser, self._ser = self._ser, None
        if ser is None:
            return
        try:
            if self._loop is not None:
                self._loop.remove_reader(ser.fileno())
        except (ValueError, OSError):
            pass
        try:
            ser.close()
        except (OSError, serial.SerialException):
            pass

    def set_baud(self, baud: int) -> None:
        if self._ser is None or baud == self.baud:
            self.baud = baud
            return
        try:
            self._ser.baudrate = baud
        except (OSError, serial.SerialException, ValueError) as exc:
            self._fail(exc)
            raise LinkLost(str(exc)) from exc
        self.baud = baud

    def _fail(self, exc: Exception) -> None:
        if self.error is None:
            self.error = exc
        self._event.set()

    def _readable(self) -> None:
        ser = self._ser
        if ser is None:
            return
        try:
            data = os.read(ser.fileno(), 65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            assert self._loop is not None     # a reader only runs while the link is open
            self._loop.remove_reader(ser.fileno())
            self._fail(exc)
            return
        if not data:
            # Readable but empty: the other end hung up (a pty master closed, a USB adapter gone).
            assert self._loop is not None
            self._loop.remove_reader(ser.fileno())
            self._fail(OSError("device disconnected (hang-up)"))
            return
        self._chunks.append(data)
        self._event.set()

    def wake(self) -> None:
        """Make a pending :meth:`receive` return now (something needs sending)."""
        self._event.set()

    async def receive(self, timeout: float) -> bytes:
        """Bytes received so far, waiting up to ``timeout`` for some. Raises LinkLost."""
        if not self._chunks and self.error is None:
            try:
                async with asyncio.timeout(timeout):
                    await self._event.wait()
            except TimeoutError:
                pass
        self._event.clear()
        if self.error is not None:
            raise LinkLost(str(self.error))
        data = b"".join(self._chunks)
        self._chunks.clear()
        return data

    def write(self, data: bytes) -> None:
        """Write now (bounded by write_timeout). Raises LinkLost."""
        if not data:
            return
        if self._ser is None:
            raise LinkLost("port not open")
        if self.error is not None:
            raise LinkLost(str(self.error))
        try:
            self._ser.write(data)
        except (OSError, serial.SerialException) as exc:
            self._fail(exc)
            raise LinkLost(str(exc)) from exc

    async def drain(self, timeout: float) -> None:
        """Wait (bounded) until the kernel has sent what we wrote."""
        end = time.monotonic() + max(0.0, timeout)
        while True:
            ser = self._ser
            if ser is None or self.error is not None:
                return
            try:
                if ser.out_waiting == 0:
                    return
            except (OSError, serial.SerialException, AttributeError):
                return  # no output-queue ioctl here: nothing to wait for that we can see
            if time.monotonic() >= end:
                return
            await asyncio.sleep(0.005)
