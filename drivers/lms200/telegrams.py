"""SICK LMS200 telegram codec: framing, the manual's CRC16, requests, replies, measured values.

Theory of operation
-------------------
Every telegram (LMS 2xx telegram listing, "Telegram structure")::

    STX 0x02 | ADR | LEN (2 bytes, low first) | CMD | DATA ... | [STATUS] | CRC (2, low first)

ADR is the receiver: 0x00 addresses the laser, replies come back with 0x80 (laser address plus
0x80). LEN counts CMD, DATA and, in replies, the trailing STATUS byte. The CRC covers everything
from STX to the last byte before it. A reply's command is the request's plus 0x80 (0x20 -> 0xA0).
Before a reply the laser sends one ACK (0x06) or NAK (0x15) byte outside any telegram.

The CRC is the manual's "CreateCRC": per byte, shift the 16-bit register left once, XOR the
generator 0x8005 if a bit fell out, then XOR in the current byte with the previous byte as the
high half. That is multiplication by x modulo P(x) = x^16 + x^15 + x^2 + 1 followed by adding a
16-bit word, so it is linear over GF(2): the CRC is the XOR, over bytes, of a per-(position,
value) constant. Long telegrams use a table of those constants and one vectorised XOR reduce;
short ones use the byte loop. Both are checked against each other in the tests.

Measured values (reply 0xB0): a 16-bit word whose bits 0-9 give the number of values and bits
14-15 the unit (00 cm, 01 mm), then the values, 16-bit little-endian, whose bits 0-12 are the
range and bits 13-15 flags (field A, B, dazzle in the default measuring mode). Ranges of 0x1FF7
and above are the laser's error codes (no echo, dazzle, ...), not distances.

:class:`TelegramDecoder` resynchronises like the P2OS decoder (both build on
:class:`drivers.sansio.ResyncDecoder`): hunt for STX with an accepted address and a plausible
length, check the CRC, drop one byte on any failure, abandon incomplete candidates on
:meth:`TelegramDecoder.flush` when the line goes idle.

This module is pure: no I/O, no clock.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
import numpy as np

from ..sansio import ResyncDecoder
from navd.errors import NavdValueError

STX = 0x02
ACK = 0x06
NAK = 0x15
LMS_ADDRESS = 0x00  # telegrams to the laser
HOST_ADDRESS = 0x80  # telegrams from the laser
REPLY_BIT = 0x80
MAX_LEN = 1024  # generous: the longest LMS 2xx reply (401 values) is ~810 bytes of payload
CRC_POLY = 0x8005

PASSWORD = b"SICK_LMS"


class TelegramError(NavdValueError):
    """A malformed LMS telegram or a bad argument to a telegram builder."""


class Request:
    """Request command bytes (host -> laser)."""

    INIT_RESET = 0x10
    CHANGE_MODE = 0x20
    MEASUREMENTS = 0x30
    STATUS = 0x31
    TYPE = 0x3A
    VARIANT = 0x3B
    CONFIG_GET = 0x74
    CONFIG_SET = 0x77


class Reply:
    """Reply command bytes (laser -> host)."""

    POWER_ON = 0x90
    RESET_ACK = 0x91
    NOT_ACKNOWLEDGED = 0x92
    CHANGE_MODE = 0xA0
    MEASUREMENTS = 0xB0
    STATUS = 0xB1
    TYPE = 0xBA
    VARIANT = 0xBB
    CONFIG_GET = 0xF4
    CONFIG_SET = 0xF7


class Mode:
    """Operating-mode bytes of request 0x20."""

    INSTALLATION = 0x00
    CONTINUOUS_ALL = 0x24  # continuous output of all measured values
    REQUEST_ONLY = 0x25  # measured values only on request (stops the stream)


BAUD_CODES: dict[int, int] = {9600: 0x42, 19200: 0x41, 38400: 0x40, 500000: 0x48}
BAUD_FROM_CODE: dict[int, int] = {v: k for k, v in BAUD_CODES.items()}

# Reply 0xA0's status: 0x00 done, 0x01 refused (wrong password), 0x02 refused (laser fault)
MODE_OK = 0x00

# Configuration block (request 0x77 data / reply 0xF4 data): 34 bytes; offsets used here.
CONFIG_LEN = 34
CONFIG_MEASURING_MODE = 5
CONFIG_UNITS = 6
UNITS_CM = 0x00
UNITS_MM = 0x01

VALUE_MASK = 0x1FFF
FIRST_ERROR_CODE = 0x1FF7
UNIT_SCALE_M = {UNITS_CM: 0.01, UNITS_MM: 0.001}
UNIT_NAMES = {UNITS_CM: "cm", UNITS_MM: "mm"}

VARIANTS: dict[tuple[int, int], int] = {
    # (angular range deg, resolution 1/100 deg) -> number of values
    (180, 100): 181,
    (180, 50): 361,
    (100, 100): 101,
    (100, 50): 201,
    (100, 25): 401,
}


# --------------------------------------------------------------------------------------------
# CRC


def crc16_reference(data: bytes | bytearray | memoryview) -> int:
    """The manual's CreateCRC, byte by byte."""
    crc = 0
    prev = 0
    for b in data:
        if crc & 0x8000:
            crc = ((crc & 0x7FFF) << 1) ^ CRC_POLY
        else:
            crc <<= 1
        crc ^= b | (prev << 8)
        prev = b
    return crc


def _build_crc_table(max_len: int) -> np.ndarray:
    # pow_x[m] = x^m mod P as a 16-bit int
    pow_x = np.zeros(max_len + 24, dtype=np.uint32)
    c = 1
    for m in range(pow_x.size):
        pow_x[m] = c
        c <<= 1
        if c & 0x10000:
            c ^= 0x10000 | CRC_POLY
    # A byte at distance k from the end enters as itself (times x^k) and, one step later, as
    # the high byte of the next word (times x^8 * x^(k-1)); the last byte only as itself.
    k = np.arange(max_len)[:, None]
    j = np.arange(8)[None, :]
    contrib = pow_x[k + j].copy()
    contrib[1:] ^= pow_x[(k + j + 7)[1:]]
    values = np.arange(256)[:, None]
    bits = ((values >> np.arange(8)[None, :]) & 1).astype(bool)  # [value, bit]
    table = np.zeros((max_len, 256), dtype=np.uint32)
    for bit in range(8):
        table ^= np.where(bits[:, bit][None, :], contrib[:, bit][:, None], 0).astype(np.uint32)
    return table.astype(np.uint16)


_TABLE_LEN = MAX_LEN + 8
_CRC_TABLE = _build_crc_table(_TABLE_LEN)
_DISTANCE = np.arange(_TABLE_LEN - 1, -1, -1)
_VECTOR_MIN = 48  # below this the byte loop is faster than numpy's call overhead


def crc16(data: bytes | bytearray | memoryview) -> int:
    """CRC16 of the LMS telegram listing over ``data``."""
    n = len(data)
    if n < _VECTOR_MIN or n > _TABLE_LEN:
        return crc16_reference(data)
    arr = np.frombuffer(data, dtype=np.uint8)
    return int(np.bitwise_xor.reduce(_CRC_TABLE[_DISTANCE[_TABLE_LEN - n :], arr]))


# --------------------------------------------------------------------------------------------
# framing


def encode_telegram(payload: bytes | bytearray, address: int = LMS_ADDRESS) -> bytes:
    """Frame ``payload`` (CMD, DATA and, for replies, STATUS) with STX, address, LEN and CRC."""
    n = len(payload)
    if n < 1:
        raise TelegramError("LMS telegram payload is empty; it needs at least a command byte")
    if n > MAX_LEN:
        raise TelegramError(f"LMS telegram payload of {n} bytes exceeds {MAX_LEN}")
    if not 0 <= address <= 0xFF:
        raise TelegramError(f"LMS address {address} is outside 0..255")
    head = struct.pack("<BBH", STX, address, n) + bytes(payload)
    return head + struct.pack("<H", crc16(head))


@dataclass(frozen=True, slots=True)
class Telegram:
    address: int
    command: int
    data: bytes
    status: int | None = None  # replies only

    def encode(self) -> bytes:
        tail = b"" if self.status is None else bytes((self.status,))
        return encode_telegram(bytes((self.command,)) + self.data + tail, self.address)


@dataclass(slots=True)
class DecoderStats:
    telegrams: int = 0
    acks: int = 0
    naks: int = 0
    garbage_bytes: int = 0
    bad_header: int = 0
    crc_errors: int = 0
    abandoned: int = 0
    resyncs: int = 0

    def errors(self) -> int:
        return self.bad_header + self.crc_errors + self.abandoned


@dataclass(slots=True)
class TelegramDecoder(ResyncDecoder[Telegram | int]):
    """Byte stream in; :class:`Telegram` objects and ACK/NAK ints out.

    ``addresses`` are the ADR values accepted (0x80 for a host listening to the laser, 0x00 for
    a simulated laser listening to the host); ``with_status`` says whether the last payload
    byte is a status byte (replies) or part of the data (requests).
    """

    addresses: frozenset[int] = frozenset({HOST_ADDRESS})
    with_status: bool = True
    max_len: int = MAX_LEN
    stats: DecoderStats = field(default_factory=DecoderStats)
    _buf: bytearray = field(default_factory=bytearray)
    _max_buffer: int = 8192

    def _next(self) -> Telegram | int | None:
        buf = self._buf
        while True:
            if not buf:
                return None
            first = buf[0]
            if first == ACK or first == NAK:
                del buf[:1]
                if first == ACK:
                    self.stats.acks += 1
                else:
                    self.stats.naks += 1
                return first
            if first != STX:
                # Skip to the next byte that could start something.
                i = 1
                n = len(buf)
                while i < n and buf[i] not in (STX, ACK, NAK):
                    i += 1
                self.stats.garbage_bytes += i
                del buf[:i]
                continue
            if len(buf) < 4:
                return None
            length = buf[2] | (buf[3] << 8)
            min_len = 2 if self.with_status else 1
            if buf[1] not in self.addresses or length < min_len or length > self.max_len:
                self.stats.bad_header += 1
                self._drop(1)
                continue
            end = 4 + length + 2
            if len(buf) < end:
                return None
            body = bytes(buf[: end - 2])
            if crc16(body) != (buf[end - 2] | (buf[end - 1] << 8)):
                self.stats.crc_errors += 1
                self._drop(1)
                continue
            del buf[:end]
            self.stats.telegrams += 1
            if self.with_status:
                return Telegram(body[1], body[4], body[5:-1], body[-1])
            return Telegram(body[1], body[4], body[5:])


# --------------------------------------------------------------------------------------------
# requests (host -> laser)


def change_mode(mode: int, password: bytes = PASSWORD) -> bytes:
    """Request 0x20. Installation mode needs the password; the others take none."""
    if not 0 <= mode <= 0xFF:
        raise TelegramError(f"LMS operating mode {mode} is outside 0..255")
    data = bytes((Request.CHANGE_MODE, mode))
    if mode == Mode.INSTALLATION:
        if len(password) != 8:
            raise TelegramError("the LMS installation-mode password must be 8 bytes")
        data += password
    return encode_telegram(data)


def change_baud(baud: int) -> bytes:
    try:
        code = BAUD_CODES[baud]
    except KeyError:
        known = ", ".join(str(b) for b in BAUD_CODES)
        raise TelegramError(f"LMS baud rate {baud} is not one of {known}") from None
    return change_mode(code)


def request_status() -> bytes:
    return encode_telegram(bytes((Request.STATUS,)))


def request_measurements() -> bytes:
    """Request 0x30 0x01: one scan of all measured values."""
    return encode_telegram(bytes((Request.MEASUREMENTS, 0x01)))


def request_type() -> bytes:
    return encode_telegram(bytes((Request.TYPE,)))


def set_variant(angle_deg: int, resolution_cdeg: int) -> bytes:
    """Request 0x3B: angular range in degrees and resolution in 1/100 degree."""
    if (angle_deg, resolution_cdeg) not in VARIANTS:
        raise TelegramError(
            f"LMS variant {angle_deg} deg at {resolution_cdeg / 100} deg is not supported; "
            f"choose one of {sorted(VARIANTS)}"
        )
    return encode_telegram(struct.pack("<BHH", Request.VARIANT, angle_deg, resolution_cdeg))


def request_config() -> bytes:
    return encode_telegram(bytes((Request.CONFIG_GET,)))


def set_config(block: bytes) -> bytes:
    if len(block) != CONFIG_LEN:
        raise TelegramError(f"LMS configuration block must be {CONFIG_LEN} bytes, got {len(block)}")
    return encode_telegram(bytes((Request.CONFIG_SET,)) + bytes(block))


def with_units(block: bytes, units: int) -> bytes:
    """A copy of a configuration block with the measured-value unit replaced."""
    if len(block) < CONFIG_LEN:
        raise TelegramError(f"LMS configuration block too short: {len(block)} bytes")
    if units not in UNIT_SCALE_M:
        raise TelegramError(f"LMS unit code {units} is not cm (0) or mm (1)")
    b = bytearray(block[:CONFIG_LEN])
    b[CONFIG_UNITS] = units
    return bytes(b)


# --------------------------------------------------------------------------------------------
# measured values (reply 0xB0)


@dataclass(frozen=True, slots=True)
class MeasuredValues:
    raw: np.ndarray  # uint16, flag bits removed
    flags: np.ndarray  # uint8, bits 13-15 shifted down (bit 0 field A, 1 field B, 2 dazzle)
    units: int  # UNITS_CM or UNITS_MM
    partial: bool
    partial_index: int

    def metres(self, no_return: float = float("inf")) -> np.ndarray:
        """Ranges in metres; the laser's error codes become ``no_return``."""
        scale = UNIT_SCALE_M[self.units]
        out = self.raw.astype(np.float64) * scale
        out[self.raw >= FIRST_ERROR_CODE] = no_return
        return out


def decode_measurements(data: bytes | bytearray) -> MeasuredValues:
    """Decode the data of reply 0xB0 (after the command byte, without the status byte).

    Bytes past the values (a real-time scan index on some configurations) are ignored."""
    if len(data) < 2:
        raise TelegramError(f"LMS measured-value reply too short: {len(data)} bytes")
    (info,) = struct.unpack_from("<H", data, 0)
    count = info & 0x03FF
    units = info >> 14
    if units not in UNIT_SCALE_M:
        raise TelegramError(f"LMS measured values in unknown unit code {units}")
    need = 2 + 2 * count
    if len(data) < need:
        raise TelegramError(
            f"LMS measured-value reply announces {count} values but carries "
            f"{(len(data) - 2) // 2}"
        )
    words = np.frombuffer(data, dtype="<u2", count=count, offset=2)
    return MeasuredValues(
        raw=(words & VALUE_MASK).astype(np.uint16),
        flags=(words >> 13).astype(np.uint8),
        units=units,
        partial=bool(info & 0x2000),
        partial_index=(info >> 11) & 0x03,
    )


def encode_measurements(raw: np.ndarray, units: int = UNITS_MM, flags: np.ndarray | None = None
                        ) -> bytes:
    """The data of reply 0xB0 (the simulator's side). ``raw`` in the unit's counts."""
    raw = np.asarray(raw)
    if raw.ndim != 1 or raw.size > 0x03FF:
        raise TelegramError("LMS measured values must be 1-D with at most 1023 entries")
    if units not in UNIT_SCALE_M:
        raise TelegramError(f"LMS unit code {units} is not cm (0) or mm (1)")
    if raw.size and (raw.min() < 0 or raw.max() > VALUE_MASK):
        raise TelegramError("LMS raw measured values must lie in 0..8191")
    words = raw.astype(np.uint16)
    if flags is not None:
        f = np.asarray(flags).astype(np.uint16)
        if f.shape != raw.shape or (f.size and f.max() > 7):
            raise TelegramError("LMS flags must match the values and lie in 0..7")
        words = (words | (f << 13)).astype(np.uint16)
    info = raw.size | (units << 14)
    return struct.pack("<H", info) + words.astype("<u2").tobytes()
