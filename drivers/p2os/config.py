"""The P2OS base's configuration ([drivers.p2os]): a pure module (no serial, no asyncio), so
navd.config can read and check it without importing the driver's I/O."""

from __future__ import annotations

import math

import msgspec

from ..bounds import check_times
from .protocol import robot_params

AUTO = "auto"


# the most each time may be, and why: a driver's own safety timers must stay timers (a watchdog of
# 1e6 s is none; a control tick of 1e6 s would never send the stop)
_TIMES = {
    "watchdog_s": (5.0, "the base would drive on that long without a command"),
    "pulse_s": (10.0, "the robot's own watchdog stops it after 2 s without traffic"),
    "resend_s": (2.0, "a lost velocity command would stand that long"),
    "min_cmd_interval_s": (1.0, "commands would lag the controller that much"),
    "silence_s": (10.0, "a base that stopped reporting would go unnoticed that long"),
    "handshake_timeout_s": (60.0, "a dead port would go unreported that long"),
    "reconnect_s": (60.0, "a replugged base would wait that long"),
    "shutdown_timeout_s": (5.0, "the daemon's exit waits on it"),
    "tick_s": (0.2, "the control loop (and every stop it sends) runs once per tick"),
}


class P2OSConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Pioneer base over P2OS. Times in seconds, speeds in SI units."""

    port: str = "/dev/ttyS0"  # serial device (or a stable udev symlink)
    baud: int = 9600  # P2OS host port rate; 9600 is the factory setting
    robot_model: str = "auto"  # "auto": from the SYNC2 reply; else a ROBOT_PARAMS key (override)
    use_vel2: bool = False  # VEL2 (independent wheel speeds) instead of VEL + RVEL
    watchdog_s: float = 0.5  # no fresh cmd_vel for this long -> zero velocity
    pulse_s: float = 0.5  # keep-alive when nothing else was sent (robot's own watchdog is 2 s)
    resend_s: float = 0.2  # re-assert the current velocity this often
    min_cmd_interval_s: float = 0.05  # don't flood a 9600-baud line with velocity updates
    silence_s: float = 1.0  # connected but no SIP for this long -> fault "silent"
    handshake_timeout_s: float = 2.0  # no SYNC2 reply within this -> fault "no_response"
    reconnect_s: float = 0.5  # wait between attempts to reopen the port
    shutdown_timeout_s: float = 0.5  # bound on the stop + motors-off + CLOSE drain
    max_speed: float = 0.0  # m/s cap on commands; 0 = the robot model's absolute maximum
    max_turn_rate: float = 0.0  # rad/s cap; 0 = the robot model's absolute maximum
    tick_s: float = 0.02  # control loop period

    def __post_init__(self) -> None:
        if not self.port:
            raise ValueError("p2os.port must name a serial device")
        if self.baud not in (9600, 19200, 38400, 57600, 115200):
            raise ValueError(f"p2os.baud {self.baud} is not a P2OS host rate "
                             "(9600, 19200, 38400, 57600, 115200)")
        if self.robot_model != AUTO:
            robot_params(self.robot_model)  # raises with the list of known models
        check_times("p2os", self, _TIMES)
        for name in ("max_speed", "max_turn_rate"):
            value = getattr(self, name)
            if not (value >= 0 and math.isfinite(value)):
                raise ValueError(f"p2os.{name} must be >= 0, got {value!r}")
