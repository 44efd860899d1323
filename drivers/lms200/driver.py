"""Async SICK LMS200 driver: serial port + the sans-I/O protocol.

One task (:meth:`LMS200Driver.run`) opens the port, lets the protocol discover the baud rate and
configure the laser, and hands every scan to ``on_scan(ranges, angle_min, angle_increment,
range_max, stamp)``. The port's line speed follows :attr:`LMS200Protocol.baud`.

Faults go to ``on_fault(code, detail, active)``: ``port_unavailable``, ``disconnected`` (I/O
error; the port is reopened every ``reconnect_s``), ``no_response`` (a full discovery cycle
unanswered: off, booting or wrong cable), ``stale`` (streaming stopped for ``stale_timeout_s``;
the navigator must stop the robot), ``rejected`` (the laser refused a configuration step),
``bad_telegrams`` (``BAD_TELEGRAM_FAULT_AFTER`` measured-value telegrams in a row refused: not
parsable, or in another unit or with another number of values than configured; also what a
stale stream is reported as while such telegrams keep coming). The protocol re-initialises the
laser by itself; the first scan afterwards clears the fault (``active`` False).

Exit (``close()`` or cancellation): the laser is parked as sicktoolbox leaves it, request-only
mode and 9600 Bd, each step confirmed by the laser's reply within ``shutdown_timeout_s`` in all
(see ``protocol``); what is left when that bound runs out is written at once.

Stamps: the time the telegram's last byte arrived minus its transmission time at the current
baud rate, i.e. roughly when the laser finished the scan.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..faults import FaultCallback
from ..serial_link import LinkLost
from ..session import SerialDriver
from . import telegrams as tg
from .protocol import (
    NEED_DATA,
    BadTelegram,
    BaudFound,
    Configured,
    LMS200Protocol,
    NoResponse,
    PowerOn,
    Rejected,
    Scan,
    Stale,
)

from .config import LMS200Config  # noqa: F401 - re-exported: the config lives in a pure module

log = logging.getLogger("navd.drivers.lms200")

ScanCallback = Callable[[np.ndarray, float, float, float, float], None]

# Refused measured-value telegrams in a row that make a device fault: one is a glitch, a run of
# them is a laser that does not measure what it was configured to.
BAD_TELEGRAM_FAULT_AFTER = 3


@dataclass(frozen=True, slots=True)
class LaserInfo:
    port: str
    baud: int
    angle_range_deg: int
    resolution_deg: float
    units: str
    units_rewritten: bool


@dataclass(slots=True)
class DriverStats:
    sessions: int = 0
    configured: int = 0
    scans: int = 0
    faults: int = 0
    stale: int = 0
    power_ons: int = 0
    bad_telegrams: int = 0
    callback_errors: int = 0


class LMS200Driver(SerialDriver):
    """The laser driver. Callbacks run on the event loop and must not block.

    ``run()`` streams until ``close()`` or cancellation and never returns on faults; ``close()``
    stops the stream (request-only mode) and ends ``run()``.
    """

    _log = log
    _log_name = "lms200"

    def __init__(
        self,
        cfg: LMS200Config,
        *,
        on_scan: ScanCallback | None = None,
        on_fault: FaultCallback | None = None,
        on_info: Callable[[LaserInfo], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(drain_s=cfg.shutdown_timeout_s,
                         close_bound_s=cfg.shutdown_timeout_s + 0.5)
        self.cfg = cfg
        self.on_scan = on_scan
        self.on_fault = on_fault
        self.on_info = on_info
        self.clock = clock
        self.stats = DriverStats()
        self.proto = LMS200Protocol(
            baud=cfg.baud,
            angle_range_deg=cfg.angle_range_deg,
            resolution_deg=cfg.resolution_deg,
            units_mm=cfg.units == "mm",
            stale_s=cfg.stale_timeout_s,
            probe_timeout_s=cfg.probe_timeout_s,
            reply_timeout_s=cfg.reply_timeout_s,
            mode_timeout_s=cfg.mode_timeout_s,
            config_timeout_s=cfg.config_timeout_s,
            retries=cfg.retries,
            no_return=math.inf if cfg.no_return == "inf" else (8.183 if cfg.units == "mm"
                                                                 else 81.83),
            park_step_s=cfg.shutdown_timeout_s / 2,
        )
        self.info: LaserInfo | None = None
        self._first_session = True
        self._bad_detail = ""  # why the last bad measured-value telegram was refused

    @property
    def streaming(self) -> bool:
        return self._link is not None and self.proto.streaming

    @property
    def decoder_stats(self) -> tg.DecoderStats:
        return self.proto.decoder.stats

    # ---- sessions (run, close and the loop around them: SerialDriver) ---------------------

    def _stop_device(self) -> None:
        link = self._link
        if link is None:
            return
        try:
            if link.baud != self.proto.baud:
                link.set_baud(self.proto.baud)  # cancelled between a baud step and its switch
            self.proto.stop(time.monotonic())
            link.write(self.proto.data_to_send())
        except LinkLost:
            pass

    async def _park(self, link) -> None:
        # The laser's replies come at the rate the link is at: never change it here.
        while not self.proto.parked:
            await self._receive(link)
            self.proto.tick(time.monotonic())
            link.write(self.proto.data_to_send())

    def _park_now(self, link) -> None:
        try:
            self.proto.park_now(time.monotonic())
            link.write(self.proto.data_to_send())
        except LinkLost:
            pass

    async def _session(self) -> None:
        cfg = self.cfg
        now = time.monotonic()
        if self._first_session:
            self.proto.start(now)
        else:
            # After a lost link the laser probably kept its rate: try that first.
            self.proto.restart(now)
        link = self._open_link(self.proto.baud)
        if link is None:
            return
        self._first_session = False
        try:
            link.write(self.proto.data_to_send())
            while not self._closing:
                now = await self._receive(link)
                self.proto.tick(now)
                self._drain_events()
                if self.proto.baud != link.baud:
                    await link.drain(0.2)
                    link.set_baud(self.proto.baud)
                link.write(self.proto.data_to_send())
        except LinkLost as exc:
            self._set_fault("disconnected", f"{cfg.port}: {exc}")
        # Cancelled or closing: the link stays open for run()'s shutdown to park the laser.
        if not self._closing:
            self._link = None
            link.close()

    def _drain_events(self) -> None:
        while True:
            ev = self.proto.next_event()
            if ev is NEED_DATA:
                return
            if isinstance(ev, Scan):
                self.stats.scans += 1
                self._clear_fault()
                n = ev.ranges.size
                airtime = (4 + 1 + 2 + 2 * n + 1 + 2) * 10.0 / max(self.proto.baud, 1)
                stamp = self.clock() - airtime
                self._call(self.on_scan, ev.ranges, ev.angle_min, ev.angle_increment,
                           ev.range_max, stamp)
            elif isinstance(ev, Configured):
                self.stats.configured += 1
                self.info = LaserInfo(self.cfg.port, ev.baud, ev.angle_range_deg,
                                      ev.resolution_cdeg / 100.0, self.cfg.units,
                                      ev.units_rewritten)
                log.info("lms200: streaming at %d baud, %d deg / %.2f deg%s", ev.baud,
                         ev.angle_range_deg, ev.resolution_cdeg / 100.0,
                         " (units rewritten)" if ev.units_rewritten else "")
                self._call(self.on_info, self.info)
            elif isinstance(ev, Stale):
                self.stats.stale += 1
                if ev.refused:
                    # Telegrams keep coming, but none is a scan of ours: say why.
                    self._set_fault("bad_telegrams",
                                    f"no usable scan for {ev.silent_for:.2f} s, {ev.refused} "
                                    f"measured-value telegram(s) refused: {self._bad_detail}")
                else:
                    self._set_fault("stale", f"no scan for {ev.silent_for:.2f} s")
            elif isinstance(ev, NoResponse):
                self._set_fault("no_response",
                                f"no reply at any baud rate on {self.cfg.port} "
                                f"({ev.cycles} cycle(s))")
            elif isinstance(ev, Rejected):
                self._set_fault("rejected", f"{ev.step}: {ev.detail}")
            elif isinstance(ev, PowerOn):
                self.stats.power_ons += 1
                log.info("lms200: power-on telegram; re-initialising")
            elif isinstance(ev, BadTelegram):
                self.stats.bad_telegrams += 1
                self._bad_detail = ev.detail
                if self.stats.bad_telegrams == 1:
                    log.warning("lms200: bad measured-value telegram: %s", ev.detail)
                if ev.consecutive >= BAD_TELEGRAM_FAULT_AFTER:
                    self._set_fault("bad_telegrams",
                                    f"{ev.consecutive} measured-value telegrams in a row "
                                    f"refused: {ev.detail}")
            elif isinstance(ev, BaudFound):
                log.debug("lms200: laser answers at %d baud", ev.baud)
