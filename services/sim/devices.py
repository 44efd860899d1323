"""Byte-level simulated devices: a Pioneer (P2OS) and a SICK LMS200 on pseudo-terminals.

Theory of operation
-------------------
Each device owns a pseudo-terminal (``os.openpty``, slave in raw mode) and, optionally, a
stable symlink to the slave, like a udev rule would give real hardware. The real drivers open
that path with pyserial and cannot tell the difference. The device reads the master through
``loop.add_reader`` and answers byte for byte in the device's own protocol, reusing the codecs of
:mod:`drivers.p2os.packets` and :mod:`drivers.lms200.telegrams` (those are tested separately
against the manuals' byte vectors, so sharing them does not hide codec bugs).

The world is plugged in through two small interfaces, :class:`BaseBody` (what the Pioneer
needs: take a wheel command, report odometry) and :class:`LaserBody` (a 180-degree range scan).
:class:`KinematicBody` and :class:`FunctionLaser` are tiny stand-ins for tests.

Baud rate: a pty has no line speed, but the host's termios speed is visible from the master
side. A device compares it with its own rate and, when they differ, garbles what it sends and
ignores what it receives, as a real mismatched UART would -- which is what makes the LMS
driver's baud-rate discovery testable.

Fault injection: :meth:`unplug` closes the master (the host sees EIO/hang-up and the symlink
disappears), :meth:`replug` opens a fresh pty behind the same symlink (``power_cycle`` resets the
device as after power-on), :meth:`set_muted` keeps the port but stops answering, :meth:`inject`
writes raw bytes.

Timing: with ``autostream`` the devices stream on their own (SIP every 100 ms; LMS scans paced
by the baud rate, at most 75 Hz). A lock-step simulator sets ``autostream=False`` and calls
:meth:`SimulatedPioneer.send_sip` / :meth:`SimulatedLMS200.send_scan` when its clock says so.
"""

from __future__ import annotations

import asyncio
import errno
import logging
import math
import os
import termios
import time
import tty
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Protocol

import numpy as np

from drivers.lms200 import telegrams as tg
from drivers.lms200.telegrams import Mode, Request
from drivers.p2os import packets as pk
from drivers.p2os.packets import Cmd
from drivers.p2os.protocol import robot_params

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


# --------------------------------------------------------------------------------------------
# simulated Pioneer


@dataclass(slots=True)
class PioneerStats:
    commands: deque[tuple[float, pk.Command]] = field(
        default_factory=lambda: deque(maxlen=_LOG_LEN))
    bad_packets: int = 0
    sips_sent: int = 0
    syncs: int = 0
    watchdog_stops: int = 0


class SimulatedPioneer(_Device):
    """A P2OS robot server on a pty, moved by a :class:`BaseBody`."""

    def __init__(
        self,
        body: BaseBody,
        *,
        model: str = "p2dx",
        name: str = "navd-sim",
        robot_class: str = "Pioneer",
        subclass: str | None = None,
        stale_sips_after_seto: int = 0,
        link: str | os.PathLike | None = None,
        baud: int = 9600,
        sip_period_s: float = 0.1,
        watchdog_s: float = 2.0,
        autostream: bool = True,
        battery_v: float = 12.5,
        clock: Clock = time.monotonic,
    ) -> None:
        super().__init__(link, baud, clock)
        self.body = body
        self.params = robot_params(model)
        # What SYNC2 reports (e.g. "P3DX-SH"); the SIPs always use `model`'s factors.
        self.ident = (name, robot_class, model if subclass is None else subclass)
        # A real robot may have a SIP on the wire, at the old counters, when SETO arrives.
        self.stale_sips_after_seto = stale_sips_after_seto
        self.sip_period_s = sip_period_s
        self.watchdog_s = watchdog_s
        self.autostream = autostream
        self.battery_dv = int(round(battery_v * 10))
        self.stats = PioneerStats()
        self.decoder = pk.FrameDecoder()
        self.state = "wait_sync0"
        self.opened = False
        self.motors_enabled = False
        self.setpoint = (0.0, 0.0)
        self.applied = (0.0, 0.0)
        self.origin = (0.0, 0.0, 0.0)
        self.last_client = -math.inf
        self._watchdog_stopped = False
        self._commanded = False

    # ---- state -------------------------------------------------------------------------

    def _power_on(self) -> None:
        self.decoder = pk.FrameDecoder()
        self.state = "wait_sync0"
        self.opened = False
        self.motors_enabled = False
        self.setpoint = (0.0, 0.0)
        self._apply()
        x, y, th, _, _ = self.body.odometry()
        self.origin = (x, y, th)

    @property
    def connected(self) -> bool:
        return self.state == "connected"

    def _apply(self) -> None:
        v, w = self.setpoint
        if not self.motors_enabled or self._watchdog_stopped:
            v, w = 0.0, 0.0
        if (v, w) != self.applied or not self._commanded:
            self.body.set_wheel_command(v, w)
            self.applied = (v, w)
            self._commanded = True

    # ---- receiving ---------------------------------------------------------------------

    def _receive(self, data: bytes) -> None:
        self.decoder.feed(data)
        for payload in self.decoder.frames():
            try:
                cmd = pk.decode_command(payload)
            except pk.PacketError:
                self.stats.bad_packets += 1
                continue
            self._command(cmd)

    def _command(self, cmd: pk.Command) -> None:
        now = self.clock()
        self.stats.commands.append((now, cmd))
        self.last_client = now
        if self._watchdog_stopped:
            self._watchdog_stopped = False
        c = cmd.cmd
        if self.state != "connected":
            self._sync(cmd)
            return
        arg = cmd.arg if isinstance(cmd.arg, int) else 0
        if c == Cmd.PULSE:
            pass
        elif c == Cmd.OPEN:
            self.opened = True
        elif c == Cmd.CLOSE:
            self.state = "wait_sync0"
            self.opened = False
            self.motors_enabled = False
            self.setpoint = (0.0, 0.0)
        elif c == Cmd.ENABLE:
            self.motors_enabled = arg != 0
            if not self.motors_enabled:
                self.setpoint = (0.0, 0.0)
        elif c == Cmd.SETO:
            for _ in range(self.stale_sips_after_seto):
                self.send_sip()
            x, y, th, _, _ = self.body.odometry()
            self.origin = (x, y, th)
        elif c == Cmd.VEL:
            self.setpoint = (arg / 1000.0, self.setpoint[1])
        elif c == Cmd.RVEL:
            self.setpoint = (self.setpoint[0], math.radians(arg))
        elif c == Cmd.VEL2:
            left, right = pk.split_vel2_argument(arg & 0xFFFF)
            p = self.params
            lm, rm = left * p.vel2_divisor, right * p.vel2_divisor
            self.setpoint = ((lm + rm) / 2000.0, (rm - lm) / 2.0 * p.diff_conv)
        elif c in (Cmd.E_STOP, Cmd.STOP):
            self.setpoint = (0.0, 0.0)
        self._apply()

    def _sync(self, cmd: pk.Command) -> None:
        c = cmd.cmd
        if cmd.arg is not None or c > Cmd.SYNC2:
            self.state = "wait_sync0"
            return
        if c == Cmd.SYNC0:
            self.state = "wait_sync1"
            self._send(pk.encode_frame(b"\x00"))
        elif c == Cmd.SYNC1 and self.state == "wait_sync1":
            self.state = "wait_sync2"
            self._send(pk.encode_frame(b"\x01"))
        elif c == Cmd.SYNC2 and self.state == "wait_sync2":
            self.state = "connected"
            self.stats.syncs += 1
            self._send(pk.encode_frame(pk.sync2_reply_payload(*self.ident)))
        else:
            self.state = "wait_sync0"

    # ---- sending -----------------------------------------------------------------------

    def make_sip(self) -> pk.StandardSIP:
        p = self.params
        x, y, th, v, w = self.body.odometry()
        ox, oy, oth = self.origin
        c, s = math.cos(oth), math.sin(oth)
        dx, dy = x - ox, y - oy
        xr, yr = c * dx + s * dy, -s * dx + c * dy
        thr = math.atan2(math.sin(th - oth), math.cos(th - oth))
        half = p.half_wheelbase_mm
        vl = (v * 1000.0 - w * half) / p.vel_conv
        vr = (v * 1000.0 + w * half) / p.vel_conv
        clamp = lambda q: max(-32768, min(32767, int(round(q))))  # noqa: E731
        return pk.StandardSIP(
            moving=abs(v) > 1e-6 or abs(w) > 1e-6,
            x_raw=int(round(xr * 1000.0 / p.dist_conv)) & 0x7FFF,
            y_raw=int(round(yr * 1000.0 / p.dist_conv)) & 0x7FFF,
            th_raw=int(round(thr / p.angle_conv)) % 4096,
            lvel_raw=clamp(vl),
            rvel_raw=clamp(vr),
            battery_dv=self.battery_dv,
            stall_bumpers=0,
            control=0,
            flags=0x01 if self.motors_enabled else 0x00,
            compass=0,
            sonar=(),
            user_io=b"\x00\x05\x00\x00\x00",
        )

    def send_sip(self) -> None:
        """Send one standard SIP now (what the autostream loop does every SIP cycle)."""
        if not (self.connected and self.opened):
            return
        self._send(pk.encode_frame(pk.encode_standard_sip(self.make_sip())))
        self.stats.sips_sent += 1

    async def _periodic_loop(self) -> None:
        while True:
            await asyncio.sleep(self.sip_period_s)
            now = self.clock()
            # The robot's own watchdog runs whether or not the cable is in.
            if (self.connected and not self._watchdog_stopped
                    and now - self.last_client > self.watchdog_s and self.applied != (0.0, 0.0)):
                self._watchdog_stopped = True
                self.stats.watchdog_stops += 1
                self._apply()
            if self.autostream and self.plugged:
                self.send_sip()

    # ---- test helpers ------------------------------------------------------------------

    def commands_since(self, t: float) -> list[pk.Command]:
        return [c for (ct, c) in self.stats.commands if ct >= t]


# --------------------------------------------------------------------------------------------
# simulated LMS200


@dataclass(slots=True)
class LaserStats:
    requests: deque[tuple[float, int, bytes]] = field(
        default_factory=lambda: deque(maxlen=_LOG_LEN))
    scans_sent: int = 0
    naks_sent: int = 0
    config_writes: int = 0
    baud_changes: int = 0


_STATUS = 0x10  # status byte the laser appends to replies in normal operation


def _default_config(units: int) -> bytearray:
    block = bytearray(tg.CONFIG_LEN)
    block[0:2] = (70).to_bytes(2, "little")  # blanking (cm): factory-ish values, opaque here
    block[tg.CONFIG_MEASURING_MODE] = 0x00  # 8 m / 80 m range, fields A, B and dazzle
    block[tg.CONFIG_UNITS] = units
    return block


class SimulatedLMS200(_Device):
    """A SICK LMS200 on a pty, its ranges from a :class:`LaserBody`."""

    def __init__(
        self,
        body: LaserBody,
        *,
        link: str | os.PathLike | None = None,
        units: int = tg.UNITS_CM,
        variant: tuple[int, int] = (180, 100),
        power_up_delay_s: float = 0.0,
        max_scan_hz: float = 75.0,
        autostream: bool = True,
        type_string: str = "LMS200;30106",
        clock: Clock = time.monotonic,
    ) -> None:
        super().__init__(link, 9600, clock)
        if variant not in tg.VARIANTS:
            raise ValueError(f"LMS variant {variant} is not one of {sorted(tg.VARIANTS)}")
        self.body = body
        self.config = _default_config(units)
        self.variant = variant
        self.power_up_delay_s = power_up_delay_s
        self.max_scan_hz = max_scan_hz
        self.autostream = autostream
        self.type_string = type_string.encode("latin-1")
        self.stats = LaserStats()
        self.decoder = tg.TelegramDecoder(addresses=frozenset({tg.LMS_ADDRESS}),
                                          with_status=False)
        self.mode = Mode.REQUEST_ONLY
        self.booted = False
        self._boot_at = math.inf
        self._next_scan = 0.0

    def _power_on(self) -> None:
        self.baud = 9600
        self.mode = Mode.REQUEST_ONLY
        self.booted = False
        self._boot_at = self.clock() + self.power_up_delay_s
        self.decoder = tg.TelegramDecoder(addresses=frozenset({tg.LMS_ADDRESS}),
                                          with_status=False)
        if self.power_up_delay_s <= 0.0:
            self._finish_boot()

    def _finish_boot(self) -> None:
        self.booted = True
        self._boot_at = math.inf
        self._reply(tg.Reply.POWER_ON, self.type_string.ljust(20), ack=False)

    @property
    def units(self) -> int:
        return self.config[tg.CONFIG_UNITS]

    @property
    def streaming(self) -> bool:
        return self.mode == Mode.CONTINUOUS_ALL

    # ---- receiving ---------------------------------------------------------------------

    def _receive(self, data: bytes) -> None:
        if not self.booted:
            return
        before = self.decoder.stats.crc_errors
        self.decoder.feed(data)
        for item in self.decoder.frames():
            if isinstance(item, tg.Telegram):
                self._request(item)
        if self.decoder.stats.crc_errors > before:
            self._send(bytes((tg.NAK,)))
            self.stats.naks_sent += 1

    def _reply(self, command: int, data: bytes, *, ack: bool = True) -> None:
        telegram = tg.encode_telegram(bytes((command,)) + data + bytes((_STATUS,)),
                                      tg.HOST_ADDRESS)
        self._send((bytes((tg.ACK,)) if ack else b"") + telegram)

    def _nak(self) -> None:
        self._send(bytes((tg.NAK,)))
        self.stats.naks_sent += 1

    def _request(self, t: tg.Telegram) -> None:
        self.stats.requests.append((self.clock(), t.command, t.data))
        c, d = t.command, t.data
        if c == Request.CHANGE_MODE and d:
            self._change_mode(d[0], d[1:])
        elif c == Request.MEASUREMENTS and d[:1] == b"\x01":
            self._send(b"\x06")
            self.send_scan(force=True)
        elif c == Request.STATUS:
            body = bytearray(152)
            body[0:7] = self.type_string[:7].ljust(7)
            body[7] = self.mode
            self._reply(tg.Reply.STATUS, bytes(body))
        elif c == Request.TYPE:
            self._reply(tg.Reply.TYPE, self.type_string)
        elif c == Request.VARIANT and len(d) == 4:
            angle = int.from_bytes(d[0:2], "little")
            res = int.from_bytes(d[2:4], "little")
            ok = (angle, res) in tg.VARIANTS and self.mode != Mode.CONTINUOUS_ALL
            if ok:
                self.variant = (angle, res)
            a, r = self.variant
            self._reply(tg.Reply.VARIANT, bytes((1 if ok else 0,)) + a.to_bytes(2, "little")
                        + r.to_bytes(2, "little"))
        elif c == Request.CONFIG_GET:
            self._reply(tg.Reply.CONFIG_GET, bytes(self.config))
        elif c == Request.CONFIG_SET and len(d) == tg.CONFIG_LEN:
            if self.mode == Mode.INSTALLATION and d[tg.CONFIG_UNITS] in tg.UNIT_SCALE_M:
                self.config = bytearray(d)
                self.stats.config_writes += 1
                self.mode = Mode.REQUEST_ONLY
                self._reply(tg.Reply.CONFIG_SET, b"\x01" + bytes(self.config))
            else:
                self._reply(tg.Reply.CONFIG_SET, b"\x00" + bytes(self.config))
        else:
            self._nak()

    def _change_mode(self, mode: int, rest: bytes) -> None:
        if mode in tg.BAUD_FROM_CODE:
            self._reply(tg.Reply.CHANGE_MODE, b"\x00")
            # The reply goes out at the old rate; the new one applies from the next byte.
            self.baud = tg.BAUD_FROM_CODE[mode]
            self.stats.baud_changes += 1
        elif mode == Mode.INSTALLATION:
            if rest == tg.PASSWORD:
                self.mode = Mode.INSTALLATION
                self._reply(tg.Reply.CHANGE_MODE, b"\x00")
            else:
                self._reply(tg.Reply.CHANGE_MODE, b"\x01")
        elif mode in (Mode.CONTINUOUS_ALL, Mode.REQUEST_ONLY):
            self.mode = mode
            self._reply(tg.Reply.CHANGE_MODE, b"\x00")
            self._next_scan = self.clock()
        else:
            self._nak()

    # ---- sending -----------------------------------------------------------------------

    def measured_values(self) -> np.ndarray:
        """The raw values the laser would send now, in its configured unit."""
        angle, res = self.variant
        n = tg.VARIANTS[(angle, res)]
        if angle == 180:
            ranges = np.asarray(self.body.scan(n), dtype=np.float64)
        else:
            # The body only does 180 degrees: take the middle at the same resolution.
            full = int(round(18000 / res)) + 1
            start = int(round((180 - angle) / 2 * 100 / res))
            ranges = np.asarray(self.body.scan(full), dtype=np.float64)[start:start + n]
        scale = tg.UNIT_SCALE_M[self.units]
        counts = np.where(np.isfinite(ranges), ranges / scale, np.inf)
        return np.where((counts >= 0) & (counts < tg.FIRST_ERROR_CODE),
                        np.round(np.nan_to_num(counts, posinf=0.0)), tg.VALUE_MASK
                        ).astype(np.uint16)

    def send_scan(self, force: bool = False) -> None:
        """Send one measured-value telegram now (continuous mode, or ``force``)."""
        if not self.booted or not (force or self.streaming):
            return
        data = tg.encode_measurements(self.measured_values(), self.units)
        self._reply(tg.Reply.MEASUREMENTS, data, ack=False)
        self.stats.scans_sent += 1

    def scan_period(self) -> float:
        n = tg.VARIANTS[self.variant]
        telegram_bytes = 4 + 1 + 2 + 2 * n + 1 + 2
        return max(1.0 / self.max_scan_hz, telegram_bytes * 10.0 / self.baud)

    async def _periodic_loop(self) -> None:
        while True:
            await asyncio.sleep(0.005)
            now = self.clock()
            if now >= self._boot_at and self.plugged:
                self._finish_boot()
            if self.autostream and self.streaming and self.plugged and now >= self._next_scan:
                self._next_scan = max(self._next_scan + self.scan_period(), now)
                if not self.muted:
                    self.send_scan()
