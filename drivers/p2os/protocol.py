"""P2OS client protocol as a sans-I/O state machine, and the robot parameter table.

Theory of operation
-------------------
The caller owns the serial port and the clock. It pushes received bytes in with
:meth:`P2OSProtocol.receive_data` (with the time they arrived), pulls parsed events out with
:meth:`P2OSProtocol.next_event` until it returns :data:`NEED_DATA`, and writes whatever
:meth:`P2OSProtocol.data_to_send` returns. :meth:`P2OSProtocol.tick` must be called every few
tens of milliseconds: it retries the handshake, sends the keep-alive PULSE and abandons half
frames when the line is idle. Nothing here sleeps, reads a clock or touches a file.

Connection (P2OS manual, "Client/server connection"): the client sends SYNC0, SYNC1, SYNC2; the
robot echoes the first two and answers SYNC2 with its name, class and subclass. Then the client
sends OPEN (start the servers), SETO (odometry origin here) and, when the caller asks, ENABLE.
If standard SIPs arrive while we are still synchronising, the robot is still attached to an
earlier session: we send CLOSE and start again from SYNC0.

Conversion factors: the SYNC2 reply names the robot (class, subclass, e.g. "Pioneer",
"P3DX-SH"). With ``model_from_robot`` the subclass picks the row of :data:`ROBOT_PARAMS`, as
Player and ARIA do; otherwise the caller's ``params`` stay (a configured override) and
:class:`Connected` still says which row the robot asked for, so the caller can warn.

Odometry: XPOS/YPOS are 15-bit counters that wrap. Each new value is unwrapped against the
previous one by taking the nearest representative of the difference modulo 2^15, so the pose
stays continuous however far the robot drives, as long as it moves less than half a wrap
(~13 m on a P2DX) between two SIPs. THPOS is an absolute heading.

The first SIP after connecting (or after :meth:`P2OSProtocol.reset_odometry`) is the origin,
whatever its counters say: a SIP the robot had already sent when SETO arrived still carries the
old counters, and trusting "SETO means 0" published that stale pose. A later SIP whose position
differs from the previous one by more than ``max_jump_mm`` (Player's 100 mm), or whose heading
differs by more than ``max_jump_rad``, is not published either (:class:`OdometryJump`): the
origin is moved so that the pose carries on from the last good SIP. Both limits are per SIP
period (``sip_period_s``, P2OS's 100 ms) and grow with the gap when SIPs were lost, so a robot
that really drove on while the line dropped two SIPs keeps its odometry. So the published pose is
``base (+) ref^-1 (+) raw``, with ``ref`` the raw pose at the last re-referencing and ``base``
the pose published then.

Wheel velocities give v = (L + R)/2 and w = (R - L)/2 * DiffConvFactor (ARIA's convention;
1/DiffConvFactor is half the effective wheelbase in mm).

Velocity commands are VEL (mm/s) + RVEL (deg/s), or VEL2 (left/right wheel in Vel2Divisor
units, one signed byte each) when configured.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import msgspec

from ..sansio import NEED_DATA as NEED_DATA  # re-exported
from ..sansio import SansIOProtocol
from . import packets as pk
from .packets import Cmd, FrameDecoder, PacketError
from navd.errors import NavdValueError


class ProtocolError(NavdValueError):
    """Bad use of the protocol object or a bad parameter."""


# --------------------------------------------------------------------------------------------
# robot parameter table


@dataclass(frozen=True, slots=True)
class RobotParams:
    """Conversion factors of one robot model (ARIA/Saphira parameter file semantics)."""

    model: str
    dist_conv: float  # DistConvFactor: mm per XPOS/YPOS unit
    angle_conv: float  # AngleConvFactor: rad per THPOS unit
    vel_conv: float  # VelConvFactor: mm/s per wheel velocity unit
    diff_conv: float  # DiffConvFactor: rad/s = (R - L)/2 [mm/s] * DiffConvFactor
    range_conv: float  # RangeConvFactor: mm per sonar unit
    vel2_divisor: float  # mm/s per VEL2 wheel unit
    max_vel: float  # mm/s, absolute maximum translational velocity
    max_rot_vel: float  # deg/s, absolute maximum rotational velocity
    radius: float  # mm, robot radius

    @property
    def half_wheelbase_mm(self) -> float:
        return 1.0 / self.diff_conv


_ANGLE = 0.001534  # 2*pi/4096 rad, ARIA's default AngleConvFactor


def _p(model: str, dist: float, rng: float, diff: float, *, vel: float = 1.0,
       maxv: float = 2200.0, maxrv: float = 500.0, radius: float = 250.0) -> RobotParams:
    return RobotParams(model, dist, _ANGLE, vel, diff, rng, 20.0, maxv, maxrv, radius)


# DistConvFactor, RangeConvFactor, DiffConvFactor per model, from ARIA's built-in robot
# parameter classes (ArRobotTypes.cpp); AngleConvFactor 0.001534, VelConvFactor 1.0 and
# Vel2Divisor 20 are ArRobotParams' defaults.
ROBOT_PARAMS: dict[str, RobotParams] = {
    p.model: p
    for p in (
        _p("p2dx", 0.84, 0.268, 0.0056),
        _p("p2de", 0.969, 0.268, 0.0056),
        _p("p2df", 0.485, 0.268, 0.0060),
        _p("p2d8", 0.485, 1.0, 0.0056),
        _p("p2ce", 0.826, 0.268, 0.0057),
        _p("p3dx", 0.485, 1.0, 0.0056),
        _p("p3dx-sh", 1.0, 1.0, 0.0056),
        _p("amigo", 0.5083, 1.0, 0.011, vel=0.6154, maxv=1000.0, maxrv=300.0, radius=180.0),
    )
}


def model_for(robot_class: str, subclass: str) -> str | None:
    """The :data:`ROBOT_PARAMS` key a SYNC2 reply names (subclass ``P3DX-SH`` -> ``p3dx-sh``),
    or None when the table has no such row."""
    key = subclass.strip().lower().replace("_", "-")
    if key in ROBOT_PARAMS:
        return key
    key = robot_class.strip().lower()  # an AmigoBot answers with its class
    return key if key in ROBOT_PARAMS else None


def robot_params(model: str) -> RobotParams:
    try:
        return ROBOT_PARAMS[model.lower()]
    except KeyError:
        known = ", ".join(sorted(ROBOT_PARAMS))
        raise ProtocolError(f"unknown robot model {model!r}; known models: {known}") from None


# --------------------------------------------------------------------------------------------
# events


@dataclass(frozen=True, slots=True)
class Connected:
    name: str
    robot_class: str
    subclass: str
    stamp: float
    model: str = ""  # the ROBOT_PARAMS row now in use
    reported_model: str | None = None  # the row the SYNC2 reply names; None if unknown


class Odometry(msgspec.Struct, frozen=True, kw_only=True):
    """One standard SIP converted to SI units in the robot's odometric frame."""

    stamp: float
    x: float  # m
    y: float  # m
    theta: float  # rad, (-pi, pi]
    v: float  # m/s
    w: float  # rad/s, CCW positive
    v_left: float  # m/s
    v_right: float  # m/s
    battery_v: float
    motors_enabled: bool
    moving: bool
    stall_left: bool
    stall_right: bool
    bumpers_front: int
    bumpers_rear: int
    sonar: tuple[tuple[int, float], ...]  # (sonar number, range m)
    raw: pk.StandardSIP


@dataclass(frozen=True, slots=True)
class OtherPacket:
    """A checked packet that is not a standard SIP (config, encoder, ...)."""

    type: int
    payload: bytes
    stamp: float


@dataclass(frozen=True, slots=True)
class MalformedPacket:
    """A frame passed the checksum but its content does not parse."""

    detail: str
    stamp: float


@dataclass(frozen=True, slots=True)
class OdometryJump:
    """A SIP whose pose jumped from the previous one; not published, the origin moved instead."""

    distance_m: float
    heading_rad: float
    stamp: float


@dataclass(frozen=True, slots=True)
class SessionReset:
    """SIPs arrived during the handshake: the robot kept an old session; CLOSE was sent."""

    stamp: float


Event = Connected | Odometry | OdometryJump | OtherPacket | MalformedPacket | SessionReset


class State(enum.Enum):
    IDLE = "idle"
    SYNC0 = "sync0"
    SYNC1 = "sync1"
    SYNC2 = "sync2"
    CONNECTED = "connected"
    CLOSED = "closed"


_SYNC_STATES = {State.SYNC0: Cmd.SYNC0, State.SYNC1: Cmd.SYNC1, State.SYNC2: Cmd.SYNC2}


def _wrap_angle(a: float) -> float:
    a = math.fmod(a + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


def unwrap15(prev: int, new: int) -> int:
    """Signed change between two 15-bit counter readings, taking the nearest representative."""
    return ((new - prev + 0x4000) & 0x7FFF) - 0x4000


# --------------------------------------------------------------------------------------------
# the state machine


class P2OSProtocol(SansIOProtocol[Event]):
    """Client side of P2OS. See the module docstring for the calling pattern."""

    def __init__(
        self,
        params: RobotParams,
        *,
        use_vel2: bool = False,
        pulse_s: float = 0.5,
        sync_retry_s: float = 0.3,
        idle_gap_s: float = 0.05,
        reset_odometry: bool = True,
        max_vel: float | None = None,
        max_rot_vel: float | None = None,
        model_from_robot: bool = False,
        max_jump_mm: float = 100.0,
        max_jump_rad: float = 1.0,
        sip_period_s: float = 0.1,
    ) -> None:
        if pulse_s <= 0 or sync_retry_s <= 0 or idle_gap_s <= 0:
            raise ProtocolError("pulse_s, sync_retry_s and idle_gap_s must be positive")
        if not (max_jump_mm > 0 and max_jump_rad > 0 and sip_period_s > 0):
            raise ProtocolError("max_jump_mm, max_jump_rad and sip_period_s must be positive")
        self.params = params
        self.default_params = params
        self.model_from_robot = model_from_robot
        self.use_vel2 = use_vel2
        self.pulse_s = pulse_s
        self.sync_retry_s = sync_retry_s
        self.echoes = 0     # SYNC2 commands that came back as sent (an echoing line, not a robot)
        self.reset_odometry_on_connect = reset_odometry
        self.max_jump_mm = max_jump_mm
        self.max_jump_rad = max_jump_rad
        self.sip_period_s = sip_period_s
        self._prev_sip_t = -math.inf
        self._max_vel_arg = max_vel
        self._max_rot_vel_arg = max_rot_vel
        self._set_params(params)
        super().__init__(FrameDecoder(), idle_gap_s)
        self.state = State.IDLE
        self.robot_id: tuple[str, str, str] | None = None
        self.sips = 0
        self.malformed = 0
        self._last_tx = -math.inf
        self._last_sip = -math.inf
        self._sync_sent = -math.inf
        self._last_close = -math.inf
        self.jumps = 0
        self._raw_xy: tuple[int, int] = (0, 0)
        self._acc_xy: tuple[int, int] = (0, 0)
        self._prev_th = 0.0
        self._need_ref = True
        self._ref = (0.0, 0.0, 0.0)  # raw pose (mm, mm, rad) at the last re-referencing
        self._base = (0.0, 0.0, 0.0)  # published pose (mm, mm, rad) then
        self._pose = (0.0, 0.0, 0.0)  # last published pose (mm, mm, rad)
        self.motors_enabled_cmd = False

    def _set_params(self, params: RobotParams) -> None:
        self.params = params
        # m/s and rad/s caps: the robot's absolute limits, or a lower cap given (a higher one is
        # the robot's limit: a cap of 1e6 m/s must not lift it)
        top_v, top_w = params.max_vel / 1000.0, math.radians(params.max_rot_vel)
        self.max_vel = min(self._max_vel_arg, top_v) if self._max_vel_arg is not None else top_v
        self.max_rot_vel = min(self._max_rot_vel_arg, top_w) if self._max_rot_vel_arg is not None else top_w

    # ---- lifecycle ---------------------------------------------------------------------

    def start(self, now: float) -> None:
        """Begin (or restart) the handshake."""
        self.decoder = FrameDecoder(stats=self.decoder.stats)
        self.robot_id = None
        self._events.clear()
        self._out.clear()
        self._begin_sync(now)

    def close(self, now: float) -> None:
        """Queue stop, motors off and CLOSE. Valid in any state; harmless when not connected."""
        if self.state is State.CONNECTED:
            self._queue_stop(now)
            self._send(now, Cmd.ENABLE, 0)
        self._send(now, Cmd.CLOSE)
        self.motors_enabled_cmd = False
        self.state = State.CLOSED

    @property
    def connected(self) -> bool:
        return self.state is State.CONNECTED

    @property
    def last_sip(self) -> float:
        """Time of the last standard SIP (``-inf`` before any)."""
        return self._last_sip

    # ---- I/O boundary (receive_data, next_event, data_to_send: SansIOProtocol) --------

    def tick(self, now: float) -> None:
        self._flush_idle(now)
        if self.state in _SYNC_STATES and now - self._sync_sent >= self.sync_retry_s:
            # A lost echo leaves the robot's sync state unknown; start over from SYNC0.
            self._begin_sync(now)
        elif self.state is State.CONNECTED and now - self._last_tx >= self.pulse_s:
            self._send(now, Cmd.PULSE)

    # ---- commands ----------------------------------------------------------------------

    def set_velocity(self, v: float, w: float, now: float) -> tuple[float, float]:
        """Queue a velocity command; returns the (v, w) actually commanded after clamping and
        quantisation. Raises ProtocolError when not connected."""
        self._require_connected("set_velocity")
        if not (math.isfinite(v) and math.isfinite(w)):
            raise ProtocolError(f"velocity command must be finite, got v={v!r} w={w!r}")
        v = max(-self.max_vel, min(self.max_vel, v))
        w = max(-self.max_rot_vel, min(self.max_rot_vel, w))
        p = self.params
        if self.use_vel2:
            half = p.half_wheelbase_mm
            left = (v * 1000.0 - w * half) / p.vel2_divisor
            right = (v * 1000.0 + w * half) / p.vel2_divisor
            li = max(-128, min(127, round(left)))
            ri = max(-128, min(127, round(right)))
            self._send(now, Cmd.VEL2, pk.vel2_argument(li, ri))
            lm, rm = li * p.vel2_divisor, ri * p.vel2_divisor
            return (lm + rm) / 2000.0, (rm - lm) / 2.0 * p.diff_conv
        vi = round(v * 1000.0)
        wi = round(math.degrees(w))
        self._send(now, Cmd.VEL, vi)
        self._send(now, Cmd.RVEL, wi)
        return vi / 1000.0, math.radians(wi)

    def stop(self, now: float) -> None:
        """Queue zero velocity."""
        self._require_connected("stop")
        self._queue_stop(now)

    def enable_motors(self, on: bool, now: float) -> None:
        self._require_connected("enable_motors")
        self._send(now, Cmd.ENABLE, 1 if on else 0)
        self.motors_enabled_cmd = on

    def emergency_stop(self, now: float) -> None:
        """E_STOP overrides the deceleration profile; follow it with zero velocity and motors
        off so the robot also stays stopped on firmware that lacks E_STOP."""
        self._require_connected("emergency_stop")
        self._send(now, Cmd.E_STOP)
        self._queue_stop(now)
        self._send(now, Cmd.ENABLE, 0)
        self.motors_enabled_cmd = False

    def reset_odometry(self, now: float) -> None:
        self._require_connected("reset_odometry")
        self._send(now, Cmd.SETO)
        self._reset_reference()

    def send_raw(self, cmd: int, arg: int | bytes | None, now: float) -> None:
        """Any other command (e.g. SONAR, SETA). Callers own its meaning."""
        self._send(now, cmd, arg)

    # ---- internals ---------------------------------------------------------------------

    def _require_connected(self, what: str) -> None:
        if self.state is not State.CONNECTED:
            raise ProtocolError(f"{what}: not connected (state {self.state.value})")

    def _send(self, now: float, cmd: int, arg: int | bytes | None = None) -> None:
        self._out += pk.encode_command(cmd, arg)
        self._last_tx = now

    def _queue_stop(self, now: float) -> None:
        if self.use_vel2:
            self._send(now, Cmd.VEL2, 0)
        else:
            self._send(now, Cmd.VEL, 0)
            self._send(now, Cmd.RVEL, 0)

    def _reset_reference(self) -> None:
        # The next SIP is the origin (see the module docstring).
        self._need_ref = True
        self._base = (0.0, 0.0, 0.0)
        self._pose = (0.0, 0.0, 0.0)

    def _begin_sync(self, now: float) -> None:
        self.state = State.SYNC0
        self._send(now, Cmd.SYNC0)
        self._sync_sent = now

    def _handle(self, payload: bytes, now: float) -> None:
        state = self.state
        if state is State.CONNECTED:
            if pk.is_standard_sip(payload):
                self._handle_sip(payload, now)
            else:
                self._events.append(OtherPacket(payload[0], payload, now))
            return
        if state not in _SYNC_STATES:
            return
        if pk.is_standard_sip(payload):
            if now - self._last_close >= self.sync_retry_s:
                self._send(now, Cmd.CLOSE)
                self._last_close = now
                self._events.append(SessionReset(now))
                self._begin_sync(now)
            return
        expected = _SYNC_STATES[state]
        if payload[0] != expected:
            return  # a late echo of an earlier attempt; the retry timer sorts it out
        if state is State.SYNC0:
            self.state = State.SYNC1
            self._send(now, Cmd.SYNC1)
            self._sync_sent = now
        elif state is State.SYNC1:
            self.state = State.SYNC2
            self._send(now, Cmd.SYNC2)
            self._sync_sent = now
        else:
            if bytes(payload) == bytes((Cmd.SYNC2,)):
                # our own SYNC2 come back: a real reply carries the name, class and subclass. A line
                # that echoes (a loopback plug, a modem, the wrong port) passes SYNC0 and SYNC1, which
                # a robot echoes too, and must not count as a robot
                self.echoes += 1
                return
            try:
                self.robot_id = pk.decode_sync2_reply(payload)
            except PacketError:
                self.robot_id = ("", "", "")
            reported = model_for(self.robot_id[1], self.robot_id[2])
            if self.model_from_robot:
                self._set_params(ROBOT_PARAMS[reported] if reported else self.default_params)
            self.state = State.CONNECTED
            self._send(now, Cmd.OPEN)
            self._reset_reference()
            if self.reset_odometry_on_connect:
                self._send(now, Cmd.SETO)
            self.motors_enabled_cmd = False
            self._events.append(Connected(*self.robot_id, stamp=now, model=self.params.model,
                                          reported_model=reported))

    def _handle_sip(self, payload: bytes, now: float) -> None:
        try:
            sip = pk.decode_standard_sip(payload)
        except PacketError as exc:
            self.malformed += 1
            self._events.append(MalformedPacket(str(exc), now))
            return
        self.sips += 1
        self._last_sip = now
        self._events.append(self.convert(sip, now))

    def convert(self, sip: pk.StandardSIP, now: float) -> Odometry | OdometryJump:
        """Accumulate a SIP into the odometry and convert it to SI units (or reject a jump)."""
        p = self.params
        th = sip.th_raw * p.angle_conv
        periods = max(1.0, (now - self._prev_sip_t) / self.sip_period_s)
        self._prev_sip_t = now
        if self._need_ref:
            self._need_ref = False
            self._raw_xy = (sip.x_raw, sip.y_raw)
            self._acc_xy = (0, 0)
            self._prev_th = th
            self._ref = (0.0, 0.0, th)
            jump = None
        else:
            px, py = self._raw_xy
            dx, dy = unwrap15(px, sip.x_raw), unwrap15(py, sip.y_raw)
            ax, ay = self._acc_xy[0] + dx, self._acc_xy[1] + dy
            self._raw_xy = (sip.x_raw, sip.y_raw)
            self._acc_xy = (ax, ay)
            dist = math.hypot(dx, dy) * p.dist_conv
            dth = _wrap_angle(th - self._prev_th)
            self._prev_th = th
            jump = None
            if dist > self.max_jump_mm * periods or abs(dth) > self.max_jump_rad * periods:
                jump = OdometryJump(dist / 1000.0, dth, now)
                self.jumps += 1
                self._ref = (ax * p.dist_conv, ay * p.dist_conv, th)
                self._base = self._pose
        if jump is not None:
            return jump
        rx, ry, rth = self._ref
        bx, by, bth = self._base
        ex = self._acc_xy[0] * p.dist_conv - rx
        ey = self._acc_xy[1] * p.dist_conv - ry
        c, s = math.cos(rth), math.sin(rth)
        lx, ly = c * ex + s * ey, -s * ex + c * ey
        c, s = math.cos(bth), math.sin(bth)
        self._pose = (bx + c * lx - s * ly, by + s * lx + c * ly, _wrap_angle(bth + th - rth))
        vl = sip.lvel_raw * p.vel_conv
        vr = sip.rvel_raw * p.vel_conv
        return Odometry(
            stamp=now,
            x=self._pose[0] / 1000.0,
            y=self._pose[1] / 1000.0,
            theta=self._pose[2],
            v=(vl + vr) / 2000.0,
            w=(vr - vl) / 2.0 * p.diff_conv,
            v_left=vl / 1000.0,
            v_right=vr / 1000.0,
            battery_v=sip.battery_dv / 10.0,
            motors_enabled=sip.motors_enabled,
            moving=sip.moving,
            stall_left=sip.stall_left,
            stall_right=sip.stall_right,
            bumpers_front=sip.bumpers_front,
            bumpers_rear=sip.bumpers_rear,
            sonar=tuple((n, r * p.range_conv / 1000.0) for n, r in sip.sonar),
            raw=sip,
        )
