"""Async P2OS driver: a serial port, the sans-I/O protocol, and the safety logic around them.

It owns one task (:meth:`P2OSDriver.run`) that opens the port, runs the handshake, feeds SIPs
to ``on_odom`` and keeps the robot under control:

- keep-alive: the protocol sends PULSE when nothing else went out for ``pulse_s``; the current
  velocity is re-asserted every ``resend_s``.
- command watchdog: no fresh :meth:`set_command` for ``watchdog_s`` -> zero velocity until the
  next command (wall clock, ``time.monotonic``; the only clock this package reads).
- estop: :meth:`set_estop(True) <set_estop>` sends E_STOP, zero velocity and ENABLE 0 at once
  and drops commands until released; release re-enables the motors at zero velocity.
- faults: a port that cannot be opened, an I/O error (unplugged), no handshake reply, or no SIP
  for ``silence_s`` -> ``on_fault(code, detail, True)``; the port is closed and retried every
  ``reconnect_s``; the next good session calls ``on_fault(code, "recovered", False)``.
  Garbage and bad checksums are resynchronised in the decoder and only counted.
- shutdown and errors: zero velocity, ENABLE 0 and CLOSE are written synchronously (so a
  cancellation cannot interrupt them) and the drain is bounded by ``shutdown_timeout_s``.
- conversion factors: from the SYNC2 reply (``robot_model = "auto"``, the default), as Player
  and ARIA do; a configured model overrides, with a warning when the robot names another one.
- odometry: the first SIP of a session is its origin and a jump over 100 mm (or 1 rad) between
  two SIPs is counted, logged and not published (see ``protocol``).

Odometry stays continuous across reconnects: each session starts at the robot's SETO origin,
and the driver composes it onto the last pose of the previous session.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from typing import Callable

import msgspec

from ..faults import FaultCallback
from ..serial_link import LinkLost, SerialLink
from ..session import SerialDriver
from .protocol import (
    NEED_DATA,
    Connected,
    MalformedPacket,
    Odometry,
    OdometryJump,
    P2OSProtocol,
    SessionReset,
    State,
    robot_params,
)
from navd.errors import NavdValueError

from .config import AUTO, P2OSConfig  # noqa: F401 - re-exported: the config lives in a pure module

log = logging.getLogger("navd.drivers.p2os")

FALLBACK_MODEL = "p2dx"  # Player's default when the SYNC2 reply names no known robot


class DriverError(NavdValueError):
    """Bad arguments to a driver call."""


@dataclass(frozen=True, slots=True)
class RobotInfo:
    name: str
    robot_class: str
    subclass: str
    model: str
    port: str
    baud: int


@dataclass(slots=True)
class DriverStats:
    sessions: int = 0
    connects: int = 0
    faults: int = 0
    odometry: int = 0
    commands: int = 0
    ignored_commands: int = 0
    watchdog_trips: int = 0
    estops: int = 0
    session_resets: int = 0
    odometry_jumps: int = 0
    malformed: int = 0
    callback_errors: int = 0


# --------------------------------------------------------------------------------------------
# the driver


def _compose(base: tuple[float, float, float], x: float, y: float, th: float
             ) -> tuple[float, float, float]:
    bx, by, bth = base
    c, s = math.cos(bth), math.sin(bth)
    t = bth + th
    return bx + c * x - s * y, by + s * x + c * y, math.atan2(math.sin(t), math.cos(t))


class P2OSDriver(SerialDriver):
    """The Pioneer base driver. Callbacks run on the event loop and must not block.

    ``run()`` drives the robot until ``close()`` or cancellation and never returns on faults;
    ``close()`` stops the robot, disables the motors, sends CLOSE and ends ``run()``.
    """

    _log = log
    _log_name = "p2os"

    def __init__(
        self,
        cfg: P2OSConfig,
        *,
        on_odom: Callable[[Odometry], None] | None = None,
        on_fault: FaultCallback | None = None,
        on_info: Callable[[RobotInfo], None] | None = None,
        on_odom_jump: Callable[[float, float], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(drain_s=cfg.shutdown_timeout_s,
                         close_bound_s=cfg.shutdown_timeout_s + 0.5)
        self.cfg = cfg
        auto = cfg.robot_model == AUTO
        self.params = robot_params(FALLBACK_MODEL if auto else cfg.robot_model)
        self.on_odom = on_odom
        self.on_fault = on_fault
        self.on_info = on_info
        self.on_odom_jump = on_odom_jump  # (distance m, heading change rad) of a rejected SIP
        self.clock = clock  # stamps only; the safety timers always use time.monotonic
        self.stats = DriverStats()
        self.proto = P2OSProtocol(
            self.params,
            use_vel2=cfg.use_vel2,
            pulse_s=cfg.pulse_s,
            max_vel=cfg.max_speed or None,
            max_rot_vel=cfg.max_turn_rate or None,
            model_from_robot=auto,
        )
        self.info: RobotInfo | None = None
        self.last_odom: Odometry | None = None
        self.commanded: tuple[float, float] = (0.0, 0.0)  # what the robot was last told
        self._cmd = (0.0, 0.0)
        self._cmd_time = -math.inf
        self._cmd_stamp: float | None = None
        self._estop = False
        self._watchdog_tripped = False
        self._last_vel_tx = -math.inf
        self._connected_at = -math.inf
        self._session_base = (0.0, 0.0, 0.0)

    # ---- public API ----------------------------------------------------------------------

    @property
    def connected(self) -> bool:
        return self._link is not None and self.proto.connected

    @property
    def estopped(self) -> bool:
        return self._estop

    @property
    def decoder_stats(self):
        """Frames, garbage bytes, checksum errors and resyncs since the driver was made."""
        return self.proto.decoder.stats

    def set_command(self, v: float, w: float, stamp: float | None = None) -> bool:
        """A fresh velocity command (m/s, rad/s). Returns False when it is ignored (estop, or
        older than the last one accepted, unless it is a stop: a stop is always taken, and orders
        what follows, so a command stamped ahead of the caller's clock cannot keep the base from
        stopping)."""
        if not (isinstance(v, (int, float)) and isinstance(w, (int, float))
                and math.isfinite(v) and math.isfinite(w)):
            raise DriverError(f"velocity command must be finite numbers, got v={v!r} w={w!r}")
        if self._estop:
            self.stats.ignored_commands += 1
            return False
        if stamp is not None and self._cmd_stamp is not None and stamp < self._cmd_stamp and (v, w) != (0, 0):
            self.stats.ignored_commands += 1
            return False
        new = (float(v), float(w))
        self._cmd = new
        self._cmd_time = time.monotonic()
        self._cmd_stamp = stamp
        self._watchdog_tripped = False
        self.stats.commands += 1
        if new != self.commanded and self._link is not None:
            self._link.wake()  # act on it now rather than at the next tick
        return True

    def set_estop(self, on: bool) -> None:
        """Engage (motors off, commands dropped) or release (motors on at zero velocity)."""
        on = bool(on)
        if on == self._estop:
            return
        self._estop = on
        self._cmd = (0.0, 0.0)
        self._cmd_stamp = None
        if on:
            self.stats.estops += 1
        if self.connected:
            now = time.monotonic()
            if on:
                self.proto.emergency_stop(now)
            else:
                self.proto.stop(now)
                self.proto.enable_motors(True, now)
            self.commanded = (0.0, 0.0)
            self._last_vel_tx = now
            self._flush_quietly()

    # ---- sessions (run, close and the loop around them: SerialDriver) ---------------------

    async def _session(self) -> None:
        cfg = self.cfg
        link = self._open_link(cfg.baud)
        if link is None:
            return
        now = time.monotonic()
        self.proto.start(now)
        start, echoes = now, self.proto.echoes
        try:
            link.write(self.proto.data_to_send())
            while not self._closing:
                now = await self._receive(link)
                self._drain_events(now)
                self._control(now)
                self.proto.tick(now)
                link.write(self.proto.data_to_send())
                if not self.proto.connected:
                    if now - start > cfg.handshake_timeout_s:
                        echo = (" (the line echoes what is sent: a loopback or another device, not a "
                                "robot)") if self.proto.echoes > echoes else ""
                        self._set_fault("no_response",
                                        f"no P2OS handshake on {cfg.port} at {cfg.baud} baud{echo}")
                        break
                elif now - max(self.proto.last_sip, self._connected_at) > cfg.silence_s:
                    self._set_fault("silent", f"no SIP for {cfg.silence_s:.2f} s")
                    break
        except LinkLost as exc:
            self._set_fault("disconnected", f"{cfg.port}: {exc}")
        except BaseException:
            # Cancelled (or a bug): stop now, before anything else runs; run()'s shutdown then
            # drains and closes the link.
            self._stop_robot(close=True)
            raise
        if not self._closing:
            self._end_session()

    def _end_session(self) -> None:
        link, self._link = self._link, None
        if link is not None:
            if link.error is None and self.proto.connected:
                self._stop_robot(close=True, link=link)
            link.close()
        if self.last_odom is not None:
            self._session_base = (self.last_odom.x, self.last_odom.y, self.last_odom.theta)
        self.proto.state = State.IDLE
        self.commanded = (0.0, 0.0)

    def _drain_events(self, now: float) -> None:
        while True:
            ev = self.proto.next_event()
            if ev is NEED_DATA:
                return
            if isinstance(ev, Odometry):
                x, y, th = _compose(self._session_base, ev.x, ev.y, ev.theta)
                odom = msgspec.structs.replace(ev, x=x, y=y, theta=th, stamp=self.clock())
                self.last_odom = odom
                self.stats.odometry += 1
                # a fault clears on the first SIP of a session, not on the handshake: a line that
                # answers the handshake and then sends nothing must not flap "recovered" / "silent"
                self._clear_fault()
                self._call(self.on_odom, odom)
            elif isinstance(ev, Connected):
                self._on_connected(ev, now)
            elif isinstance(ev, OdometryJump):
                self.stats.odometry_jumps += 1
                if self.stats.odometry_jumps <= 10:
                    log.warning("p2os: odometry jumped %.3f m / %.3f rad between two SIPs; not "
                                "published, carrying on from the last good pose (%d so far)",
                                ev.distance_m, ev.heading_rad, self.stats.odometry_jumps)
                self._call(self.on_odom_jump, ev.distance_m, ev.heading_rad)
            elif isinstance(ev, SessionReset):
                self.stats.session_resets += 1
                log.info("p2os: robot kept an old session; sent CLOSE and re-synchronising")
            elif isinstance(ev, MalformedPacket):
                self.stats.malformed += 1
                if self.stats.malformed == 1:
                    log.warning("p2os: malformed SIP: %s", ev.detail)

    def _on_connected(self, ev: Connected, now: float) -> None:
        self.stats.connects += 1
        self._connected_at = now
        self.proto.stop(now)
        self.proto.enable_motors(not self._estop, now)
        self.commanded = (0.0, 0.0)
        self._last_vel_tx = now
        self.params = self.proto.params
        self.info = RobotInfo(ev.name, ev.robot_class, ev.subclass, ev.model,
                              self.cfg.port, self.cfg.baud)
        log.info("p2os: connected to %s (%s %s) on %s; %s conversion factors", ev.name,
                 ev.robot_class, ev.subclass, self.cfg.port, ev.model)
        configured = self.cfg.robot_model
        if configured == AUTO and ev.reported_model is None:
            log.warning("p2os: the robot reports %r %r, which is not in the robot table; using %s "
                        "factors (set [drivers.p2os] robot_model)", ev.robot_class, ev.subclass,
                        ev.model)
        elif configured != AUTO and ev.reported_model not in (None, configured):
            log.warning("p2os: the robot reports %r (%s) but [drivers.p2os] robot_model = %r; "
                        "using the configured %s factors", ev.subclass, ev.reported_model,
                        configured, configured)
        self._call(self.on_info, self.info)

    def _control(self, now: float) -> None:
        if not self.proto.connected:
            return
        cfg = self.cfg
        want = self._cmd
        if self._estop:
            want = (0.0, 0.0)
        elif want != (0.0, 0.0) and now - self._cmd_time > cfg.watchdog_s:
            if not self._watchdog_tripped:
                self._watchdog_tripped = True
                self._cmd_stamp = None  # a restarted sender (stamps from 0) is accepted again
                self.stats.watchdog_trips += 1
                log.warning("p2os: no velocity command for %.2f s; stopping", cfg.watchdog_s)
            want = (0.0, 0.0)
        since = now - self._last_vel_tx
        changed = want != self.commanded
        stopping = changed and want == (0.0, 0.0)
        if stopping or (changed and since >= cfg.min_cmd_interval_s) or since >= cfg.resend_s:
            self.proto.set_velocity(want[0], want[1], now)
            self.commanded = want
            self._last_vel_tx = now

    # ---- stopping ------------------------------------------------------------------------

    def _stop_device(self) -> None:
        self._stop_robot(close=True)

    def _stop_robot(self, close: bool, link: SerialLink | None = None) -> None:
        """Zero velocity, motors off (and CLOSE): synchronous, bounded by the write timeout."""
        link = link or self._link
        if link is None or not self.proto.connected:
            return
        now = time.monotonic()
        try:
            if close:
                self.proto.close(now)
            else:
                self.proto.stop(now)
                self.proto.enable_motors(False, now)
            link.write(self.proto.data_to_send())
            self.commanded = (0.0, 0.0)
        except (LinkLost, ValueError) as exc:
            log.warning("p2os: could not command the stop: %s", exc)

    def _flush_quietly(self) -> None:
        link = self._link
        if link is None:
            return
        try:
            link.write(self.proto.data_to_send())
        except LinkLost:
            pass  # the loop notices link.error and reports the fault
