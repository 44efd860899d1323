"""The simulated SICK LMS200: telegrams on a pty, its ranges from a LaserBody."""

from __future__ import annotations

import asyncio
import math
import os
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from drivers.lms200 import telegrams as tg
from drivers.lms200.telegrams import Mode, Request
from services.sim.devices.common import _LOG_LEN, Clock, LaserBody, _Device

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
