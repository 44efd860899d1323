"""LMS200 host protocol as a sans-I/O state machine: discovery, configuration, streaming.

Theory of operation
-------------------
Same calling pattern as the P2OS core (both are :class:`drivers.sansio.SansIOProtocol`):
:meth:`LMS200Protocol.receive_data` with the arrival time, :meth:`LMS200Protocol.next_event`
until :data:`NEED_DATA`, write :meth:`LMS200Protocol.data_to_send`, call
:meth:`LMS200Protocol.tick` every few tens of ms, and keep the host port at
:attr:`LMS200Protocol.baud` (the object changes it during discovery and after the baud switch;
the caller applies it before writing the next bytes).

Start-up is a chain of request/reply steps; each step has a reply command, a timeout and a
retry budget, and a NAK counts as a failed attempt:

1. discovery: at each candidate baud (9600 first, the laser's power-up rate) send "change to
   request-only mode" (0x20 0x25). Any CRC-valid telegram from the laser proves the baud; the
   mode change also stops a stream left running by an earlier session. No answer: next baud.
   The laser says nothing during its power-up self test, so discovery simply cycles until it
   answers (:class:`NoResponse` is emitted after each full unanswered cycle). A power-on
   telegram (0x90) means the laser just booted at 9600: start again there.
2. switch to the configured baud (0x20 0x40 / 0x48 ...): the reply comes at the old rate,
   then both ends change; the mode change is repeated at the new rate to prove it.
3. variant (0x3B): angular range and resolution; the reply must echo them as accepted.
4. units: read the configuration (0x74). Only if the unit is not the configured one, enter
   installation mode (0x20 0x00 "SICK_LMS") and write the block back with the unit changed
   (0x77) -- never rewrite the laser's EEPROM needlessly.
5. continuous output of all values (0x20 0x24). Every 0xB0 then becomes a :class:`Scan`, if it
   agrees with that configuration: a telegram in the other unit, or with another number of
   values than the variant gives, is a :class:`BadTelegram` (counted, never published: its
   ranges or its angles would be wrong), as is one that does not parse.

While streaming, no scan for ``stale_s`` (bad telegrams are no scans) emits :class:`Stale` and
restarts discovery at the current baud first, so a laser that comes back (re-plugged, or
power-cycled to 9600) is found and re-initialised without the caller doing anything.

Parking (:meth:`LMS200Protocol.stop`, on exit): as sicktoolbox's Uninitialize does, stop the
stream (request-only mode) and, when the laser's rate is known and is not 9600, set it back to
9600, so that the next program (or this one after a restart) finds a quiet laser at its power-up
rate without a power cycle. Each step waits for its reply for at most ``park_step_s``; parking
is best effort, so a refusal or a timeout moves on to the next step, and
:meth:`LMS200Protocol.park_now` sends whatever is left at once when the caller's time is up.
During discovery the laser's rate is not known and only the stream stop is sent.

Angles: value i of a 180-degree scan lies at -90 deg + i * resolution, counter-clockwise from
straight ahead (the laser sweeps right to left), so index 0 is the robot's right.
"""

from __future__ import annotations

import enum
import math
import struct
from collections import deque
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..sansio import NEED_DATA as NEED_DATA  # re-exported
from ..sansio import SansIOProtocol
from . import telegrams as tg
from .telegrams import Mode, Reply, Telegram, TelegramDecoder, TelegramError
from navd.errors import NavdValueError


PARK_BAUD = 9600  # the laser's power-up rate, where every host tool looks first


class ProtocolError(NavdValueError):
    """Bad parameters for the LMS protocol."""


# --------------------------------------------------------------------------------------------
# events


@dataclass(frozen=True, slots=True)
class BaudFound:
    baud: int
    stamp: float


@dataclass(frozen=True, slots=True)
class Configured:
    """Configuration finished; the stream is starting."""

    baud: int
    angle_range_deg: int
    resolution_cdeg: int
    units_rewritten: bool
    stamp: float


@dataclass(frozen=True, slots=True)
class Scan:
    ranges: np.ndarray  # metres, index 0 = angle_min
    angle_min: float  # rad
    angle_increment: float  # rad
    range_max: float  # m
    status: int | None
    stamp: float


@dataclass(frozen=True, slots=True)
class Stale:
    """No scan for longer than the stale timeout while streaming. ``refused``: measured-value
    telegrams refused (:class:`BadTelegram`) since the last scan, so 0 when the stream itself
    stopped."""

    silent_for: float
    stamp: float
    refused: int = 0


@dataclass(frozen=True, slots=True)
class NoResponse:
    """A full discovery cycle went unanswered (laser off, booting, or unplugged)."""

    cycles: int
    stamp: float


@dataclass(frozen=True, slots=True)
class Rejected:
    """The laser refused a configuration step (NAK or negative reply) beyond its retries."""

    step: str
    detail: str
    stamp: float


@dataclass(frozen=True, slots=True)
class PowerOn:
    """The laser announced a fresh power-up."""

    stamp: float


@dataclass(frozen=True, slots=True)
class BadTelegram:
    """A CRC-valid measured-value telegram that is not published as a scan: its content does
    not parse, or its unit or number of values is not what the laser was configured for.
    ``consecutive``: bad telegrams in a row since the last scan, this one included."""

    detail: str
    stamp: float
    consecutive: int = 1


Event = BaudFound | Configured | Scan | Stale | NoResponse | Rejected | PowerOn | BadTelegram


class State(enum.Enum):
    DISCOVER = "discover"
    CONFIGURE = "configure"
    STREAMING = "streaming"
    PARKING = "parking"
    STOPPED = "stopped"


@dataclass(slots=True)
class _Step:
    name: str
    payload: bytes
    reply: int
    timeout: float
    retries: int
    check: Callable[[Telegram], str | None]  # None = accepted, else why not
    attempts: int = 0
    deadline: float = -math.inf
    extended: bool = False


def _mode_ok(t: Telegram) -> str | None:
    if t.data[:1] == bytes((tg.MODE_OK,)):
        return None
    code = t.data[0] if t.data else -1
    why = {1: "wrong password", 2: "laser fault"}.get(code, f"code {code}")
    return f"mode change refused ({why})"


# --------------------------------------------------------------------------------------------
# the state machine


class LMS200Protocol(SansIOProtocol[Event]):
    """Host side of the LMS200 telegram protocol."""

    def __init__(
        self,
        *,
        baud: int = 38400,
        angle_range_deg: int = 180,
        resolution_deg: float = 0.5,
        units_mm: bool = True,
        stale_s: float = 0.6,
        probe_timeout_s: float = 0.6,
        reply_timeout_s: float = 1.0,
        mode_timeout_s: float = 3.0,
        config_timeout_s: float = 15.0,
        retries: int = 3,
        idle_gap_s: float = 0.05,
        no_return: float = float("inf"),
        initial_bauds: tuple[int, ...] | None = None,
        park_step_s: float = 0.4,
    ) -> None:
        if baud not in tg.BAUD_CODES:
            raise ProtocolError(f"LMS baud rate {baud} is not one of {sorted(tg.BAUD_CODES)}")
        res_cdeg = (round(resolution_deg * 100)
                    if math.isfinite(resolution_deg) and 0 < resolution_deg <= 180 else -1)
        if (angle_range_deg, res_cdeg) not in tg.VARIANTS:
            raise ProtocolError(
                f"LMS variant {angle_range_deg} deg at {resolution_deg} deg is not supported; "
                "use 180 deg at 0.5 or 1.0 deg, or 100 deg at 0.25, 0.5 or 1.0 deg"
            )
        for name, v in (("stale_s", stale_s), ("probe_timeout_s", probe_timeout_s),
                        ("reply_timeout_s", reply_timeout_s), ("idle_gap_s", idle_gap_s),
                        ("park_step_s", park_step_s)):
            if not v > 0:
                raise ProtocolError(f"{name} must be positive, got {v!r}")
        self.target_baud = baud
        self.angle_range_deg = angle_range_deg
        self.resolution_cdeg = res_cdeg
        self.units = tg.UNITS_MM if units_mm else tg.UNITS_CM
        self.stale_s = stale_s
        self.probe_timeout_s = probe_timeout_s
        self.reply_timeout_s = reply_timeout_s
        self.mode_timeout_s = mode_timeout_s
        self.config_timeout_s = config_timeout_s
        self.retries = retries
        self.no_return = no_return
        self.park_step_s = park_step_s
        self.expected_count = tg.VARIANTS[(angle_range_deg, res_cdeg)]
        self.angle_min = -math.radians(angle_range_deg / 2.0)
        self.angle_increment = math.radians(res_cdeg / 100.0)
        self.range_max = 8.183 if units_mm else 81.83

        super().__init__(
            TelegramDecoder(addresses=frozenset({tg.HOST_ADDRESS}), with_status=True), idle_gap_s)
        self.state = State.STOPPED
        self.baud = 9600
        self.scans = 0
        self.bad_telegrams = 0
        self.count_mismatches = 0
        self.unit_mismatches = 0
        self._bad_streak = 0  # bad measured-value telegrams since the last scan
        self.naks = 0
        self._steps: deque[_Step] = deque()
        self._step: _Step | None = None
        self._candidates: list[int] = []
        self._cand_i = 0
        self._cycles = 0
        self._last_scan = -math.inf
        self._stream_since = -math.inf
        self._units_rewritten = False
        self._rate_known = False  # a telegram proved self.baud since the last discovery began
        self._initial = initial_bauds or self._default_order(first=9600)

    # ---- lifecycle ---------------------------------------------------------------------

    def _default_order(self, first: int) -> tuple[int, ...]:
        order = [first, self.target_baud, 9600, 38400, 19200, 500000]
        seen: list[int] = []
        for b in order:
            if b not in seen:
                seen.append(b)
        return tuple(seen)

    def start(self, now: float) -> None:
        """Begin discovery (9600 first, as after power-up)."""
        self._out.clear()
        self._discover(self._initial, now)

    def restart(self, now: float) -> None:
        """Begin discovery at the current rate first (the laser kept power, the link broke)."""
        self._out.clear()
        self._discover(self._default_order(first=self.baud), now)

    def stop(self, now: float) -> None:
        """Park the laser (see the module docstring): request-only mode is queued now, the baud
        change back to 9600 after its reply; keep feeding bytes and ticks until :attr:`parked`
        (or call :meth:`park_now`)."""
        steps = [_Step("park-stop", tg.change_mode(Mode.REQUEST_ONLY), Reply.CHANGE_MODE,
                       self.park_step_s, 0, _mode_ok)]
        if self._rate_known and self.baud != PARK_BAUD:
            steps.append(_Step("park-baud", tg.change_baud(PARK_BAUD), Reply.CHANGE_MODE,
                               self.park_step_s, 0, _mode_ok))
        self.state = State.PARKING
        self._steps = deque(steps[1:])
        self._start_step(steps[0], now)

    def park_now(self, now: float) -> None:
        """Queue the rest of the parking sequence at once (the caller's time ran out)."""
        if self.state is not State.PARKING:
            return
        rest = list(self._steps)
        for step in rest:
            self._out += step.payload
        cur = self._step
        if any(st.name == "park-baud" for st in rest) or (cur and cur.name == "park-baud"):
            self.baud = PARK_BAUD
        self._finish_parking()

    @property
    def parked(self) -> bool:
        return self.state is State.STOPPED

    def _finish_parking(self) -> None:
        self._steps.clear()
        self._step = None
        self._rate_known = False
        self.state = State.STOPPED

    def _park_next(self, now: float) -> None:
        step = self._step
        if step is not None and step.name == "park-baud":
            self.baud = PARK_BAUD  # the reply came at the old rate; the laser is at 9600 now
        if self._steps:
            self._start_step(self._steps.popleft(), now)
        else:
            self._finish_parking()

    def _handle_parking(self, item: Telegram | int, now: float) -> None:
        step = self._step
        if isinstance(item, int) or step is None:
            return  # ACK/NAK bytes: wait for the reply telegram or the step's deadline
        if item.command == Reply.POWER_ON:
            self.baud = PARK_BAUD  # rebooted: request-only mode at 9600 already
            self._finish_parking()
        elif item.command == step.reply:
            self._park_next(now)

    @property
    def streaming(self) -> bool:
        return self.state is State.STREAMING

    @property
    def last_scan(self) -> float:
        return self._last_scan

    # ---- I/O boundary (receive_data, next_event, data_to_send: SansIOProtocol) --------

    def tick(self, now: float) -> None:
        self._flush_idle(now)
        if self.state is State.STREAMING:
            since = max(self._last_scan, self._stream_since)
            if now - since > self.stale_s:
                self._events.append(Stale(now - since, now, self._bad_streak))
                self._discover(self._default_order(first=self.baud), now)
            return
        step = self._step
        if step is not None and now >= step.deadline:
            if self.state is State.PARKING:
                self._park_next(now)  # best effort: go on without the reply
            else:
                self._retry(step, now, "no reply")

    # ---- internals: discovery and steps ------------------------------------------------

    def _discover(self, order: tuple[int, ...], now: float) -> None:
        self.state = State.DISCOVER
        self._rate_known = False
        self._steps.clear()
        self._candidates = list(order)
        self._cand_i = 0
        self._cycles = 0
        self._probe(now)

    def _probe(self, now: float) -> None:
        self.baud = self._candidates[self._cand_i]
        self.decoder.flush()  # bytes from the previous rate are noise now
        self._step = None
        self._start_step(
            _Step("probe", tg.change_mode(Mode.REQUEST_ONLY), Reply.CHANGE_MODE,
                  self.probe_timeout_s, 0, _mode_ok),
            now,
        )

    def _start_step(self, step: _Step, now: float) -> None:
        self._step = step
        step.attempts += 1
        step.deadline = now + step.timeout
        step.extended = False
        self._out += step.payload

    def _retry(self, step: _Step, now: float, why: str) -> None:
        if self.state is State.DISCOVER:
            self._next_candidate(now)
            return
        if step.attempts <= step.retries:
            self._start_step(step, now)
            return
        self._events.append(Rejected(step.name, why, now))
        # Start over: the laser may have been power-cycled or unplugged mid-configuration.
        self._discover(self._default_order(first=self.baud), now)

    def _next_candidate(self, now: float) -> None:
        self._cand_i += 1
        if self._cand_i >= len(self._candidates):
            self._cand_i = 0
            self._cycles += 1
            self._events.append(NoResponse(self._cycles, now))
        self._probe(now)

    def _plan_configuration(self, now: float) -> None:
        self.state = State.CONFIGURE
        self._units_rewritten = False
        steps: list[_Step] = []
        if self.baud != self.target_baud:
            target = self.target_baud
            steps.append(_Step("baud", tg.change_baud(target), Reply.CHANGE_MODE,
                               self.mode_timeout_s, self.retries, _mode_ok))
            steps.append(_Step("verify-baud", tg.change_mode(Mode.REQUEST_ONLY),
                               Reply.CHANGE_MODE, self.mode_timeout_s, self.retries, _mode_ok))
        steps.append(_Step("variant", tg.set_variant(self.angle_range_deg, self.resolution_cdeg),
                           Reply.VARIANT, self.reply_timeout_s, self.retries, self._variant_ok))
        steps.append(_Step("get-config", tg.request_config(), Reply.CONFIG_GET,
                           self.config_timeout_s, self.retries, self._config_read))
        steps.append(_Step("stream", tg.change_mode(Mode.CONTINUOUS_ALL), Reply.CHANGE_MODE,
                           self.mode_timeout_s, self.retries, _mode_ok))
        self._steps = deque(steps)
        self._advance(now)

    def _advance(self, now: float) -> None:
        if not self._steps:
            self._step = None
            self.state = State.STREAMING
            self._stream_since = now
            self._events.append(Configured(self.baud, self.angle_range_deg,
                                           self.resolution_cdeg, self._units_rewritten, now))
            return
        self._start_step(self._steps.popleft(), now)

    def _variant_ok(self, t: Telegram) -> str | None:
        if len(t.data) < 5:
            return "variant reply too short"
        ok, angle, res = struct.unpack_from("<BHH", t.data, 0)
        if ok != 1:
            return "variant not accepted"
        if (angle, res) != (self.angle_range_deg, self.resolution_cdeg):
            return f"variant echo {angle} deg / {res / 100} deg does not match the request"
        return None

    def _config_read(self, t: Telegram) -> str | None:
        if len(t.data) < tg.CONFIG_LEN:
            return f"configuration block too short ({len(t.data)} bytes)"
        if t.data[tg.CONFIG_UNITS] != self.units:
            block = tg.with_units(t.data, self.units)
            # Insert before the stream step: installation mode, then write the block.
            self._steps.appendleft(_Step("set-config", tg.set_config(block), Reply.CONFIG_SET,
                                         self.config_timeout_s, self.retries, self._config_set))
            self._steps.appendleft(_Step("installation", tg.change_mode(Mode.INSTALLATION),
                                         Reply.CHANGE_MODE, self.mode_timeout_s, self.retries,
                                         _mode_ok))
        return None

    def _config_set(self, t: Telegram) -> str | None:
        if t.data[:1] != b"\x01":
            return "configuration not accepted"
        self._units_rewritten = True
        return None

    # ---- internals: incoming -----------------------------------------------------------

    def _handle(self, item: Telegram | int, now: float) -> None:
        if self.state is State.PARKING:
            self._handle_parking(item, now)
            return
        step = self._step
        if isinstance(item, int):
            # A lone ACK/NAK byte proves nothing at an unconfirmed rate: noise from a laser
            # talking at another speed is full of them. Only telegrams count in discovery.
            if step is None or self.state is State.DISCOVER:
                return
            if item == tg.NAK:
                self.naks += 1
                self._retry(step, now, "NAK")
            elif not step.extended and step.reply == Reply.CHANGE_MODE:
                # ACK: the laser understood; mode changes may then take seconds to complete.
                step.extended = True
                step.deadline = max(step.deadline, now + self.mode_timeout_s)
            return
        if item.command == Reply.POWER_ON:
            self._events.append(PowerOn(now))
            self._discover(self._default_order(first=9600), now)
            return
        if self.state is State.DISCOVER:
            self._rate_known = True
            self._events.append(BaudFound(self.baud, now))
            if step is not None and item.command == step.reply and _mode_ok(item) is None:
                self._plan_configuration(now)
            else:
                # The baud is right but the stream may still be flowing: stop it for real.
                self.state = State.CONFIGURE
                self._steps = deque()
                self._start_step(
                    _Step("stop-stream", tg.change_mode(Mode.REQUEST_ONLY), Reply.CHANGE_MODE,
                          self.mode_timeout_s, self.retries, _mode_ok),
                    now,
                )
            return
        if item.command == Reply.MEASUREMENTS:
            if self.state is State.STREAMING:
                self._scan(item, now)
            return
        if step is None or item.command != step.reply:
            return
        why = step.check(item)
        if why is not None:
            self._retry(step, now, why)
            return
        if step.name == "stop-stream":
            self._plan_configuration(now)
            return
        if step.name == "baud":
            self.baud = self.target_baud
            self.decoder.flush()
        self._advance(now)

    def _refuse(self, detail: str, now: float) -> None:
        self.bad_telegrams += 1
        self._bad_streak += 1
        self._events.append(BadTelegram(detail, now, self._bad_streak))

    def _scan(self, t: Telegram, now: float) -> None:
        # The laser was configured (variant, unit) before the stream started: a telegram that
        # disagrees with that configuration is not a scan of ours, however valid its CRC. Its
        # ranges would be off by ten (cm read as mm) or its angles wrong (a 100-degree scan
        # spread over 180), so it is refused, never reinterpreted.
        try:
            mv = tg.decode_measurements(t.data)
        except TelegramError as exc:
            self._refuse(str(exc), now)
            return
        if mv.units != self.units:
            self.unit_mismatches += 1
            self._refuse(f"measured values in {tg.UNIT_NAMES[mv.units]}, but the laser is "
                         f"configured for {tg.UNIT_NAMES[self.units]}", now)
            return
        n = mv.raw.size
        if n != self.expected_count:
            self.count_mismatches += 1
            self._refuse(f"{n} measured values, but {self.angle_range_deg} deg at "
                         f"{self.resolution_cdeg / 100:g} deg gives {self.expected_count}", now)
            return
        self._bad_streak = 0
        self.scans += 1
        self._last_scan = now
        self._events.append(Scan(mv.metres(self.no_return), self.angle_min, self.angle_increment,
                                 self.range_max, t.status, now))
