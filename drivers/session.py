"""The session loop shared by the P2OS and LMS200 drivers.

A driver's :meth:`SerialDriver.run` is a loop of sessions: open the port (a failure is the
fault ``port_unavailable``), talk to the device until the link is lost, a watchdog ends the
session or :meth:`SerialDriver.close` is called, then wait ``reconnect_s`` and start again. It
never returns on faults. Each session is the driver's own ``_session``; this class supplies the
pieces that are the same for every device: opening the link, one receive step into the
sans-I/O protocol, the pause between attempts, and a bounded shutdown.

Shutdown, the same whether :meth:`close` ends :meth:`run` or a cancellation does: the driver's
``_stop_device`` writes its stop synchronously (so nothing that happens afterwards can keep it
off the wire), then ``_park`` may talk to the device a little longer (the laser confirms each
step of going back to request mode at 9600 Bd) and the bytes are drained, all within
``drain_s``. A timeout there, or a second cancellation, ends in ``_park_now``: the rest of the
sequence written at once, synchronously. The link is always closed. :meth:`close` waits at most
``close_bound_s`` for :meth:`run` to finish.

Every wait is an ``asyncio.timeout()`` block: Python 3.11's ``asyncio.wait_for`` can swallow a
cancellation that meets a completing wait (CPython issue 86296); a driver loop that lost its
cancellation that way kept running and held the daemon's task tree open at exit.

Safety timers use ``time.monotonic``; the drivers' ``clock`` is for stamps only.
"""

from __future__ import annotations

import asyncio
import time
from typing import Any

import serial

from .faults import FaultReporter
from .serial_link import SerialLink


class SerialDriver(FaultReporter):
    """Base of the drivers. The subclass sets ``cfg`` (with ``port``, ``reconnect_s`` and
    ``tick_s``), ``proto`` (a :class:`drivers.sansio.SansIOProtocol`), ``stats`` (with
    ``sessions``, ``faults`` and ``callback_errors``) and ``on_fault``, and implements
    ``_session`` and ``_stop_device``."""

    cfg: Any            # the driver's config struct
    proto: Any          # its sans-I/O protocol

    def __init__(self, *, drain_s: float, close_bound_s: float) -> None:
        self.fault: str | None = None
        self._drain_s = drain_s
        self._close_bound_s = close_bound_s
        self._link: SerialLink | None = None
        self._closing = False
        self._wake = asyncio.Event()
        self._running = False
        self._done = asyncio.Event()

    async def run(self) -> None:
        """Run sessions until :meth:`close` or cancellation. Never returns on faults: they are
        reported and the port is retried every ``reconnect_s``."""
        if self._running:
            raise RuntimeError(f"{type(self).__name__}.run() is already running")
        self._running = True
        self._done.clear()
        self._wake = asyncio.Event()
        try:
            while not self._closing:
                await self._session()
                if self._closing:
                    break
                await self._pause(self.cfg.reconnect_s)
        finally:
            await self._shut_down()

    async def _shut_down(self) -> None:
        link = self._link
        try:
            self._stop_device()
            if link is not None:
                try:
                    async with asyncio.timeout(self._drain_s):
                        await self._park(link)
                        await link.drain(self._drain_s)
                except TimeoutError:
                    self._park_now(link)
                except asyncio.CancelledError:
                    self._park_now(link)
                    raise
                except Exception as exc:  # noqa: BLE001 - the link is closed below regardless
                    self._log.warning("%s: shutdown: %s", self._log_name, exc)
                    self._park_now(link)
        finally:
            self._link = None
            if link is not None:
                link.close()
            self._running = False
            self._done.set()

    async def close(self) -> None:
        """Stop the device (see the driver's ``_stop_device``) and end :meth:`run`, bounded."""
        self._closing = True
        self._wake.set()
        if self._link is not None:
            self._link.wake()
        if self._running:
            try:
                async with asyncio.timeout(self._close_bound_s):
                    await asyncio.shield(self._done.wait())
            except TimeoutError:
                self._log.warning("%s: run() did not finish within the shutdown bound",
                                  self._log_name)

    # ---- for the subclass's _session -------------------------------------------------------

    def _open_link(self, baud: int) -> SerialLink | None:
        """Open the port and count a session; None (after reporting the fault) if it fails."""
        port = self.cfg.port
        link = SerialLink(port, baud)
        try:
            link.open()
        except (OSError, serial.SerialException, ValueError) as exc:
            self._set_fault("port_unavailable", f"{port}: {exc}")
            return None
        self._link = link
        self.stats.sessions += 1
        return link

    async def _receive(self, link: SerialLink) -> float:
        """Wait up to one tick for bytes and feed them to the protocol; returns the time now.
        Raises LinkLost."""
        data = await link.receive(self.cfg.tick_s)
        now = time.monotonic()
        if data:
            self.proto.receive_data(data, now)
        return now

    async def _pause(self, seconds: float) -> None:
        try:
            async with asyncio.timeout(seconds):
                await self._wake.wait()
        except TimeoutError:
            pass
        self._wake.clear()

    async def _session(self) -> None:
        raise NotImplementedError

    def _stop_device(self) -> None:
        """Write the device's stop to ``self._link`` (if open), synchronously; never raise."""
        raise NotImplementedError

    async def _park(self, link: SerialLink) -> None:
        """After the stop: whatever the device still needs to be left in a clean state; the
        caller bounds it. Default: nothing."""

    def _park_now(self, link: SerialLink) -> None:
        """The rest of ``_park`` written at once, synchronously (its time ran out); never raise."""
