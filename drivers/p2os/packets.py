"""P2OS packet codec: frames, checksum, argument types, client commands, standard SIPs.

Theory of operation
-------------------
Every P2OS packet, in both directions, is framed the same way (Pioneer 2 Operating System
manual, "Client/server communication packet protocol")::

    0xFA 0xFB | count | data[count-2] | checksum (2 bytes, high byte first)

``count`` counts the data bytes plus the two checksum bytes, never the header or itself, and
is at most 200. The checksum is the 16-bit sum of successive big-endian byte pairs of the data,
with a trailing odd byte XORed into the low byte. Integers *inside* the data are little-endian;
only the checksum is big-endian.

A client command is ``cmd [argtype value]``: argtype 0x3B is a positive 2-byte integer, 0x1B a
negative one (the magnitude is sent), 0x2B a length-prefixed string. Server information packets
(SIPs) start with a type byte; the standard SIP (0x3S: 0x32 stopped, 0x33 moving) carries the
integrated position in 15-bit wrapping counters, heading, wheel velocities, battery, stall and
bumper bits, flags and new sonar readings, all in raw robot units (see ``protocol`` for the
conversion factors).

:class:`FrameDecoder` turns an arbitrary byte stream into checked payloads. It hunts for the
header, checks the count and the checksum, and on any failure drops exactly one byte and hunts
again, so a valid frame hidden behind garbage or inside a broken frame is still found. A
candidate frame whose length runs past the bytes received is held until more arrive; when the
line goes idle the caller calls :meth:`FrameDecoder.flush` to abandon it, so a garbage prefix
that looks like a long header cannot hide the packet after it. Everything is counted. (The
buffering and the idle flush are :class:`drivers.sansio.ResyncDecoder`'s, shared with the LMS200
telegram decoder; only the framing in ``_next`` is P2OS's.)

This module is pure: no I/O, no clock.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
import msgspec

from ..sansio import ResyncDecoder
from navd.errors import NavdValueError

HEADER = b"\xfa\xfb"
MAX_COUNT = 200  # the manual's limit on the byte-count field
MIN_COUNT = 3  # one data byte plus the checksum
MAX_PAYLOAD = MAX_COUNT - 2


class PacketError(NavdValueError):
    """A P2OS packet or argument is malformed."""


class ArgType:
    """Argument type bytes that follow a command number."""

    INT = 0x3B  # positive integer, little-endian 2 bytes
    NINT = 0x1B  # negative integer, magnitude sent as little-endian 2 bytes
    STR = 0x2B  # length byte followed by the characters


class Cmd:
    """Client command numbers (P2OS manual, command set table)."""

    SYNC0 = 0
    SYNC1 = 1
    SYNC2 = 2
    PULSE = 0
    OPEN = 1
    CLOSE = 2
    POLLING = 3
    ENABLE = 4
    SETA = 5
    SETV = 6
    SETO = 7
    MOVE = 8
    ROTATE = 9
    SETRV = 10
    VEL = 11
    HEAD = 12
    DHEAD = 13
    SAY = 15
    CONFIG = 18
    ENCODER = 19
    RVEL = 21
    DCHEAD = 22
    SETRA = 23
    SONAR = 28
    STOP = 29
    VEL2 = 32
    E_STOP = 55


class SipType:
    """Server information packet type bytes."""

    STANDARD_MASK = 0xF0
    STANDARD = 0x30  # 0x3S
    STOPPED = 0x32
    MOVING = 0x33
    CONFIG = 0x20
    ENCODER = 0x90
    SERAUX = 0xB0


MAX_STRING = MAX_PAYLOAD - 3  # cmd, argtype and length byte share the payload


def checksum(data: bytes | bytearray | memoryview) -> int:
    """The P2OS checksum of a packet's data bytes (no header, count or checksum)."""
    n = len(data)
    even = n & ~1
    total = sum(struct.unpack_from(f">{even // 2}H", data, 0)) if even else 0
    c = total & 0xFFFF
    if n & 1:
        c ^= data[n - 1]
    return c


def encode_frame(payload: bytes | bytearray) -> bytes:
    """Frame a payload: header, count, payload, big-endian checksum."""
    n = len(payload)
    if n < 1:
        raise PacketError("P2OS payload is empty; a packet needs at least a command/type byte")
    if n > MAX_PAYLOAD:
        raise PacketError(f"P2OS payload of {n} bytes exceeds the maximum of {MAX_PAYLOAD}")
    c = checksum(payload)
    return HEADER + bytes((n + 2,)) + bytes(payload) + bytes((c >> 8, c & 0xFF))


# --------------------------------------------------------------------------------------------
# client commands


@dataclass(frozen=True, slots=True)
class Command:
    """A decoded client command. ``arg`` is None, an int (sign from the argtype) or bytes."""

    cmd: int
    arg: int | bytes | None = None


def command_payload(cmd: int, arg: int | bytes | str | None = None) -> bytes:
    """The data bytes of a client command (unframed)."""
    if not 0 <= cmd <= 255:
        raise PacketError(f"P2OS command number {cmd} is outside 0..255")
    if arg is None:
        return bytes((cmd,))
    if isinstance(arg, bool):
        arg = int(arg)
    if isinstance(arg, int):
        if not -0xFFFF <= arg <= 0xFFFF:
            raise PacketError(f"P2OS integer argument {arg} does not fit in 2 bytes")
        if arg >= 0:
            return struct.pack("<BBH", cmd, ArgType.INT, arg)
        return struct.pack("<BBH", cmd, ArgType.NINT, -arg)
    if isinstance(arg, str):
        arg = arg.encode("latin-1")
    if isinstance(arg, (bytes, bytearray)):
        if len(arg) > MAX_STRING:
            raise PacketError(f"P2OS string argument of {len(arg)} bytes exceeds {MAX_STRING}")
        return bytes((cmd, ArgType.STR, len(arg))) + bytes(arg)
    raise PacketError(f"P2OS argument of type {type(arg).__name__} is not int, bytes or str")


def encode_command(cmd: int, arg: int | bytes | str | None = None) -> bytes:
    """A framed client command ready for the wire."""
    return encode_frame(command_payload(cmd, arg))


def vel2_argument(left: int, right: int) -> int:
    """VEL2's argument: right wheel in the low byte, left in the high byte, signed units."""
    for name, value in (("left", left), ("right", right)):
        if not -128 <= value <= 127:
            raise PacketError(f"VEL2 {name} wheel value {value} is outside -128..127")
    return ((left & 0xFF) << 8) | (right & 0xFF)


def split_vel2_argument(arg: int) -> tuple[int, int]:
    """Inverse of :func:`vel2_argument`: (left, right) signed wheel units."""
    if not 0 <= arg <= 0xFFFF:
        raise PacketError(f"VEL2 argument {arg} is not a 2-byte unsigned value")
    left = (arg >> 8) & 0xFF
    right = arg & 0xFF
    return (left - 256 if left > 127 else left, right - 256 if right > 127 else right)


def decode_command(payload: bytes | bytearray) -> Command:
    """Parse a client command's data bytes (what a robot or the simulator receives)."""
    if not payload:
        raise PacketError("empty P2OS command")
    cmd = payload[0]
    if len(payload) == 1:
        return Command(cmd)
    argtype = payload[1]
    if argtype in (ArgType.INT, ArgType.NINT):
        if len(payload) != 4:
            raise PacketError(
                f"P2OS command {cmd}: integer argument needs 2 bytes, got {len(payload) - 2}"
            )
        (value,) = struct.unpack_from("<H", payload, 2)
        return Command(cmd, value if argtype == ArgType.INT else -value)
    if argtype == ArgType.STR:
        if len(payload) < 3 or payload[2] != len(payload) - 3:
            raise PacketError(f"P2OS command {cmd}: string length byte does not match the packet")
        return Command(cmd, bytes(payload[3:]))
    raise PacketError(f"P2OS command {cmd}: unknown argument type 0x{argtype:02X}")


# --------------------------------------------------------------------------------------------
# server information packets


def sync2_reply_payload(name: str, robot_class: str, subclass: str) -> bytes:
    """The robot's reply to SYNC2: 0x02, then name, class and subclass NUL-terminated."""
    parts = [s.encode("latin-1") for s in (name, robot_class, subclass)]
    if any(b"\x00" in p for p in parts):
        raise PacketError("SYNC2 identification strings must not contain NUL")
    return b"\x02" + b"".join(p + b"\x00" for p in parts)


def decode_sync2_reply(payload: bytes | bytearray) -> tuple[str, str, str]:
    """(name, class, subclass) from the SYNC2 reply; missing strings come back empty."""
    if not payload or payload[0] != Cmd.SYNC2:
        raise PacketError("not a SYNC2 reply")
    fields = bytes(payload[1:]).split(b"\x00")
    fields += [b""] * 3
    name, cls, sub = (f.decode("latin-1", "replace") for f in fields[:3])
    return name, cls, sub


_SIP_FIXED = struct.Struct("<HHhhhBHhHBB")  # XPOS .. SONAR COUNT, right after the type byte
_SONAR = struct.Struct("<BH")


class StandardSIP(msgspec.Struct, frozen=True):
    """A standard SIP in raw robot units (before the conversion factors)."""

    moving: bool
    x_raw: int  # 15-bit wrapping, times DistConvFactor = mm
    y_raw: int
    th_raw: int  # times AngleConvFactor = rad
    lvel_raw: int  # times VelConvFactor = mm/s
    rvel_raw: int
    battery_dv: int  # tenths of a volt
    stall_bumpers: int  # bit 0 left stall, bits 1-7 rear bumpers; bit 8 right stall, 9-15 front
    control: int
    flags: int  # bit 0 motors enabled, bits 1-4 sonar arrays, 5 STOP button, 6 E-stall
    compass: int
    sonar: tuple[tuple[int, int], ...] = ()  # (sonar number, raw range)
    user_io: bytes = b""  # GRIP_STATE, ANPORT, ANALOG, DIGIN, DIGOUT when present
    extra: bytes = b""  # later firmware fields, kept raw

    @property
    def motors_enabled(self) -> bool:
        return bool(self.flags & 0x01)

    @property
    def stall_left(self) -> bool:
        return bool(self.stall_bumpers & 0x0001)

    @property
    def stall_right(self) -> bool:
        return bool(self.stall_bumpers & 0x0100)

    @property
    def bumpers_rear(self) -> int:
        return (self.stall_bumpers >> 1) & 0x7F

    @property
    def bumpers_front(self) -> int:
        return (self.stall_bumpers >> 9) & 0x7F


def is_standard_sip(payload: bytes | bytearray) -> bool:
    return bool(payload) and (payload[0] & SipType.STANDARD_MASK) == SipType.STANDARD


def decode_standard_sip(payload: bytes | bytearray) -> StandardSIP:
    """Parse a standard SIP's data bytes (type byte first)."""
    if not is_standard_sip(payload):
        kind = f"0x{payload[0]:02X}" if payload else "empty"
        raise PacketError(f"not a standard SIP (type {kind})")
    end_fixed = 1 + _SIP_FIXED.size
    if len(payload) < end_fixed:
        raise PacketError(f"standard SIP truncated: {len(payload)} bytes, need {end_fixed}")
    (x, y, th, lv, rv, batt, stall, control, flags, compass, nsonar) = _SIP_FIXED.unpack_from(
        payload, 1
    )
    end_sonar = end_fixed + nsonar * _SONAR.size
    if len(payload) < end_sonar:
        raise PacketError(
            f"standard SIP announces {nsonar} sonar readings but is only {len(payload)} bytes"
        )
    sonar = tuple(_SONAR.iter_unpack(payload[end_fixed:end_sonar])) if nsonar else ()
    rest = bytes(payload[end_sonar:])
    return StandardSIP(
        moving=(payload[0] & 0x0F) == (SipType.MOVING & 0x0F),
        x_raw=x & 0x7FFF,
        y_raw=y & 0x7FFF,
        th_raw=th,
        lvel_raw=lv,
        rvel_raw=rv,
        battery_dv=batt,
        stall_bumpers=stall,
        control=control,
        flags=flags,
        compass=compass,
        sonar=sonar,
        user_io=rest[:5],
        extra=rest[5:],
    )


def encode_standard_sip(sip: StandardSIP) -> bytes:
    """The data bytes of a standard SIP (the simulator's side)."""
    try:
        body = _SIP_FIXED.pack(
            sip.x_raw & 0x7FFF,
            sip.y_raw & 0x7FFF,
            sip.th_raw,
            sip.lvel_raw,
            sip.rvel_raw,
            sip.battery_dv,
            sip.stall_bumpers,
            sip.control,
            sip.flags,
            sip.compass,
            len(sip.sonar),
        )
        sonar = b"".join(_SONAR.pack(n, r) for n, r in sip.sonar)
    except struct.error as exc:
        raise PacketError(f"standard SIP field out of range: {exc}") from None
    type_byte = SipType.MOVING if sip.moving else SipType.STOPPED
    payload = bytes((type_byte,)) + body + sonar + sip.user_io + sip.extra
    if len(payload) > MAX_PAYLOAD:
        raise PacketError(f"standard SIP of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
    return payload


# --------------------------------------------------------------------------------------------
# stream deframing


@dataclass(slots=True)
class DecoderStats:
    frames: int = 0
    garbage_bytes: int = 0  # bytes skipped while hunting for a header
    bad_count: int = 0  # headers with an impossible byte count
    checksum_errors: int = 0
    abandoned: int = 0  # incomplete candidates given up on when the line went idle
    resyncs: int = 0  # times the decoder had to hunt again after a failure

    def errors(self) -> int:
        return self.bad_count + self.checksum_errors + self.abandoned


@dataclass(slots=True)
class FrameDecoder(ResyncDecoder[bytes]):
    """Byte stream in, checked payloads out. See the module docstring."""

    stats: DecoderStats = field(default_factory=DecoderStats)
    _buf: bytearray = field(default_factory=bytearray)
    _max_buffer: int = 4096

    def _next(self) -> bytes | None:
        buf = self._buf
        while True:
            start = buf.find(HEADER)
            if start < 0:
                # Keep a trailing 0xFA: it may be the first half of the next header.
                keep = 1 if buf and buf[-1] == 0xFA else 0
                skipped = len(buf) - keep
                if skipped:
                    self.stats.garbage_bytes += skipped
                    del buf[:skipped]
                return None
            if start:
                self.stats.garbage_bytes += start
                del buf[:start]
            if len(buf) < 3:
                return None
            count = buf[2]
            if count < MIN_COUNT or count > MAX_COUNT:
                self.stats.bad_count += 1
                self._drop(1)
                continue
            end = 3 + count
            if len(buf) < end:
                return None
            body = bytes(buf[3 : end - 2])
            if checksum(body) != (buf[end - 2] << 8 | buf[end - 1]):
                self.stats.checksum_errors += 1
                self._drop(1)
                continue
            del buf[:end]
            self.stats.frames += 1
            return body
