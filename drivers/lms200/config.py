"""The SICK LMS200's configuration ([drivers.lms200]): a pure module (no serial, no asyncio), so
navd.config can read and check it without importing the driver's I/O."""

from __future__ import annotations

import math
from typing import Literal

import msgspec

from ..bounds import check_times
from . import telegrams as tg


# the most each time may be, and why (a stale timeout of 1e6 s would let a stopped laser go unnoticed)
_TIMES = {
    "stale_timeout_s": (10.0, "a laser that stopped streaming would go unnoticed that long"),
    "probe_timeout_s": (10.0, "finding the laser's rate would take that long per rate"),
    "reply_timeout_s": (10.0, "a laser that stopped answering would go unnoticed that long"),
    "mode_timeout_s": (30.0, "a laser stuck changing mode would go unnoticed that long"),
    "config_timeout_s": (60.0, "the laser's EEPROM write takes seconds, not more"),
    "reconnect_s": (60.0, "a replugged laser would wait that long"),
    "shutdown_timeout_s": (5.0, "the daemon's exit waits on it"),
    "tick_s": (0.2, "the driver's timers run once per tick"),
}


class LMS200Config(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """SICK LMS200 laser. Times in seconds."""

    port: str = "/dev/ttyUSB0"  # serial device (or a stable udev symlink)
    baud: int = 38400  # rate to switch to: 9600, 19200, 38400 (RS-232) or 500000 (RS-422)
    angle_range_deg: int = 180  # 180 or 100
    resolution_deg: float = 0.5  # 1.0 or 0.5 (0.25 only with the 100-degree range)
    units: Literal["mm", "cm"] = "mm"  # mm: 8 m range, 1 mm steps; cm: 80 m, 1 cm steps
    stale_timeout_s: float = 0.6  # no scan for this long while streaming -> fault "stale"
    probe_timeout_s: float = 0.6  # wait per baud rate during discovery
    reply_timeout_s: float = 1.0  # wait for an ordinary reply
    mode_timeout_s: float = 3.0  # the laser may take seconds to change mode or baud
    config_timeout_s: float = 15.0  # writing the configuration EEPROM is slow
    retries: int = 3  # attempts per configuration step before starting over
    reconnect_s: float = 0.5  # wait between attempts to reopen the port
    shutdown_timeout_s: float = 0.8  # on exit: stream stop + back to 9600 Bd, each confirmed
    no_return: Literal["inf", "max"] = "inf"  # what an error code (no echo, dazzle) becomes
    tick_s: float = 0.02

    def __post_init__(self) -> None:
        if not self.port:
            raise ValueError("lms200.port must name a serial device")
        if self.baud not in tg.BAUD_CODES:
            raise ValueError(f"lms200.baud {self.baud} is not one of {sorted(tg.BAUD_CODES)}")
        res = (round(self.resolution_deg * 100)
               if math.isfinite(self.resolution_deg) and 0 < self.resolution_deg <= 180 else -1)
        if (self.angle_range_deg, res) not in tg.VARIANTS:
            raise ValueError(
                f"lms200.angle_range_deg and resolution_deg: variant {self.angle_range_deg} deg at "
                f"{self.resolution_deg} deg is not supported; use 180 deg at 0.5 or 1.0, or 100 deg "
                "at 0.25, 0.5 or 1.0")
        check_times("lms200", self, _TIMES)
        if self.retries < 0:
            raise ValueError(f"lms200.retries must be >= 0, got {self.retries}")

    @property
    def n_readings(self) -> int:
        return tg.VARIANTS[(self.angle_range_deg, round(self.resolution_deg * 100))]
