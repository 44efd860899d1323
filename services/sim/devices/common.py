"""What both simulated devices share: the world interfaces, their tiny stand-ins, the pty port and
the device plumbing (baud check, mute, unplug/replug, periodic task). See the package's docstring."""

from __future__ import annotations

import asyncio
import errno
import logging
import math
import os
import termios
import tty
from collections import deque
from pathlib import Path
from typing import Callable, Protocol

import numpy as np

log = logging.getLogger("navd.sim.devices")

Clock = Callable[[], float]
_LOG_LEN = 20000  # commands remembered for tests and inspection; bounded for long runs


# --------------------------------------------------------------------------------------------
# world interfaces and tiny stand-ins


class BaseBody(Protocol):
    """What the simulated Pioneer needs from the world."""

    def set_wheel_command(self, v: float, w: float) -> None:
        """Commanded forward speed (m/s) and turn rate (rad/s, CCW positive)."""

    def odometry(self) -> tuple[float, float, float, float, float]:
        """x, y, theta, v, w of the robot in its odometric frame (m, rad, m/s, rad/s)."""


class LaserBody(Protocol):
    """What the simulated LMS200 needs from the world."""

    def scan(self, n_readings: int) -> np.ndarray:
        """Ranges in metres over 180 degrees, index 0 at the right (-90 deg), CCW order.
        ``inf`` (or anything beyond the laser's range) means no return."""


class KinematicBody:
    """A unicycle that integrates the commanded (v, w) exactly along arcs, on a given clock."""

    def __init__(self, clock: Clock, x: float = 0.0, y: float = 0.0, theta: float = 0.0) -> None:
        self._clock = clock
        self._t = clock()
        self.x, self.y, self.theta = x, y, theta
        self.v = 0.0
        self.w = 0.0
        self.commands: deque[tuple[float, float, float]] = deque(maxlen=_LOG_LEN)  # (t, v, w)

    def _advance(self) -> None:
        t = self._clock()
        dt = t - self._t
        self._t = t
        if dt <= 0.0:
            return
        v, w, th = self.v, self.w, self.theta
        if abs(w) < 1e-9:
            self.x += v * dt * math.cos(th)
            self.y += v * dt * math.sin(th)
        else:
            r = v / w
            self.x += r * (math.sin(th + w * dt) - math.sin(th))
            self.y -= r * (math.cos(th + w * dt) - math.cos(th))
        self.theta = math.atan2(math.sin(th + w * dt), math.cos(th + w * dt))

    def set_wheel_command(self, v: float, w: float) -> None:
        self._advance()
        self.v, self.w = float(v), float(w)
        self.commands.append((self._t, self.v, self.w))

    def odometry(self) -> tuple[float, float, float, float, float]:
        self._advance()
        return self.x, self.y, self.theta, self.v, self.w


class FunctionLaser:
    """A LaserBody whose ranges are a function of the beam angle (rad, 0 ahead, CCW)."""

    def __init__(self, fn: Callable[[np.ndarray], np.ndarray]) -> None:
        self._fn = fn

    def scan(self, n_readings: int) -> np.ndarray:
        angles = np.linspace(-math.pi / 2, math.pi / 2, n_readings)
        return np.asarray(self._fn(angles), dtype=np.float64)


# --------------------------------------------------------------------------------------------
# the pseudo-terminal


_SPEEDS: dict[int, int] = {}
for _b in (1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000):
    _code = getattr(termios, f"B{_b}", None)
    if _code is not None:
        _SPEEDS[_code] = _b


class PtyPort:
    """One pseudo-terminal: the device side reads and writes the master."""

    def __init__(self, on_data: Callable[[bytes], None], link: str | os.PathLike | None = None
                 ) -> None:
        self._on_data = on_data
        self.link = Path(link) if link is not None else None
        self._master: int | None = None
        self._slave: int | None = None
        self._slave_name = ""
        self._loop: asyncio.AbstractEventLoop | None = None
        self.dropped_tx = 0

    @property
    def is_open(self) -> bool:
        return self._master is not None

    @property
    def path(self) -> str:
        """What a host opens: the symlink if there is one, else the slave device."""
        return str(self.link) if self.link is not None else self._slave_name

    def open(self) -> None:
        if self._master is not None:
            return
        self._loop = asyncio.get_running_loop()
        master, slave = os.openpty()
        # The device keeps a slave fd so the master never reads EIO between host sessions,
        # and so it can see the host's termios speed.
        tty.setraw(slave)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self._slave_name = os.ttyname(slave)
        self._loop.add_reader(master, self._readable)
        if self.link is not None:
            tmp = self.link.with_name(self.link.name + ".tmp")
            try:
                tmp.unlink()
            except FileNotFoundError:
                pass
            os.symlink(self._slave_name, tmp)
            os.replace(tmp, self.link)

    def close(self) -> None:
        if self._master is None:
            return
        if self._loop is not None:
            self._loop.remove_reader(self._master)
        if self.link is not None:
            try:
                if os.readlink(self.link) == self._slave_name:
                    self.link.unlink()
            except OSError:
                pass
        for fd in (self._master, self._slave):
            if fd is None:
                continue
            try:
                os.close(fd)
            except OSError:
                pass
        self._master = self._slave = None

    def host_baud(self) -> int | None:
        """The line speed the host configured, or None when it cannot be read."""
        if self._slave is None:
            return None
        try:
            attrs = termios.tcgetattr(self._slave)
        except termios.error:
            return None
        return _SPEEDS.get(attrs[5])

    def write(self, data: bytes) -> int:
        """Write what the line takes now; the rest is lost, as on a wire nobody listens to."""
        if self._master is None or not data:
            return 0
        try:
            n = os.write(self._master, data)
        except BlockingIOError:
            n = 0
        except OSError as exc:
            if exc.errno not in (errno.EIO, errno.EAGAIN):
                raise
            n = 0
        self.dropped_tx += len(data) - n
        return n

    def _readable(self) -> None:
        if self._master is None:
            return
        try:
            data = os.read(self._master, 65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            return
        if data:
            self._on_data(data)


def _garble(data: bytes) -> bytes:
    # What a receiver at the wrong speed makes of a byte stream: a different byte stream.
    return bytes(b ^ 0x5A for b in data)


class _Device:
    """Plumbing shared by both devices: pty, baud check, mute, periodic task."""

    def __init__(self, link: str | os.PathLike | None, baud: int, clock: Clock) -> None:
        self.port = PtyPort(self._on_bytes, link)
        self.clock = clock
        self.baud = baud
        self.muted = False
        self.garbled_rx = 0
        self.garbled_tx = 0
        self._task: asyncio.Task | None = None
        self._closed = False

    @property
    def path(self) -> str:
        return self.port.path

    @property
    def plugged(self) -> bool:
        return self.port.is_open

    def _baud_ok(self) -> bool:
        host = self.port.host_baud()
        return host is None or host == self.baud

    def _on_bytes(self, data: bytes) -> None:
        if self.muted:
            return
        if not self._baud_ok():
            self.garbled_rx += len(data)
            return
        self._receive(data)

    def _receive(self, data: bytes) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def _send(self, data: bytes) -> None:
        if self.muted or not self.port.is_open:
            return
        if not self._baud_ok():
            self.garbled_tx += len(data)
            data = _garble(data)
        self.port.write(data)

    def inject(self, data: bytes) -> None:
        """Write raw bytes to the host, bypassing the protocol (noise, half packets)."""
        self.port.write(data)

    def set_muted(self, muted: bool) -> None:
        """Keep the port but stop answering and sending (a hung device)."""
        self.muted = muted

    def unplug(self) -> None:
        """Pull the cable: the host's port errors out and the symlink goes away."""
        self.port.close()

    async def start(self) -> None:
        self.port.open()
        self._power_on()
        if self._task is None:
            self._task = asyncio.get_running_loop().create_task(self._periodic_loop())

    def replug(self, power_cycle: bool = True) -> None:
        """A fresh pty behind the same symlink; ``power_cycle`` also resets the device."""
        self.port.close()
        self.port.open()
        if power_cycle:
            self._power_on()

    async def close(self) -> None:
        self._closed = True
        if self._task is not None:
            self._task.cancel()
            try:
                await self._task
            except asyncio.CancelledError:
                pass
            self._task = None
        self.port.close()

    async def __aenter__(self):
        await self.start()
        return self

    async def __aexit__(self, *exc) -> None:
        await self.close()

    def _power_on(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    async def _periodic_loop(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError


