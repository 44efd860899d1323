"""The simulated Pioneer: a P2OS robot server on a pty, moved by a BaseBody."""

from __future__ import annotations

import asyncio
import math
import os
import time
from collections import deque
from dataclasses import dataclass, field

from drivers.p2os import packets as pk
from drivers.p2os.packets import Cmd
from drivers.p2os.protocol import robot_params
from services.sim.devices.common import _LOG_LEN, BaseBody, Clock, _Device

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


