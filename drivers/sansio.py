"""The sans-I/O boundary shared by the P2OS and LMS200 protocol cores.

Theory of operation
-------------------
A protocol core owns no port and reads no clock. The caller pushes received bytes in with
``receive_data(data, now)``; they go into a :class:`ResyncDecoder`, and every complete, checked
frame it yields is passed to the core's ``_handle(frame, now)``, which updates the state
machine, queues events and queues outgoing bytes. The caller then pulls events with
``next_event()`` until it returns :data:`NEED_DATA` and writes whatever ``data_to_send()``
returns. Both queues are drained, never peeked, so nothing is delivered twice.

A decoder may hold a candidate frame whose announced length runs past the bytes received so
far. Only silence tells that candidate apart from a frame still in flight, so each core's
``tick(now)`` first calls :meth:`SansIOProtocol._flush_idle`: once nothing has arrived for
``idle_gap_s`` the decoder abandons what it holds, and any frame that uncovers is handled.

:class:`ResyncDecoder` is the byte-stream half. Subclasses say what a frame looks like in
``_next()`` (return one frame, or None when more bytes are needed, dropping exactly one byte
with :meth:`ResyncDecoder._drop` on any failed candidate); the buffering, the bound on
look-behind, iteration and the idle flush are the same for every framing.

This module is pure: no I/O, no clock.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any, Generic, Iterator, TypeVar

F = TypeVar("F")  # what a decoder yields: a payload, a telegram, an ACK byte ...
E = TypeVar("E")  # the events a protocol core emits


class NeedData:
    """The type of :data:`NEED_DATA`."""

    __slots__ = ()

    def __repr__(self) -> str:
        return "NEED_DATA"


NEED_DATA = NeedData()  # next_event(): no event until more bytes (or time) arrive


class ResyncDecoder(Generic[F]):
    """Resynchronising stream decoder base; see the module docstring.

    A mixin for slotted dataclasses: the subclass provides ``_buf`` (a bytearray),
    ``_max_buffer`` (int) and ``stats`` (with ``garbage_bytes``, ``abandoned`` and ``resyncs``
    counters), and implements ``_next``.
    """

    __slots__ = ()

    _buf: bytearray
    _max_buffer: int
    stats: Any      # the subclass's counters (garbage_bytes, abandoned, resyncs and its own)

    def feed(self, data: bytes | bytearray | memoryview) -> None:
        self._buf += data
        if len(self._buf) > self._max_buffer:
            # Nothing legitimate needs this much look-behind; keep the newest bytes.
            drop = len(self._buf) - self._max_buffer
            del self._buf[:drop]
            self.stats.garbage_bytes += drop

    @property
    def pending(self) -> int:
        """Bytes held that have not yet been resolved into frames or garbage."""
        return len(self._buf)

    def frames(self) -> Iterator[F]:
        """Yield every complete, checked frame currently decodable."""
        while True:
            item = self._next()
            if item is None:
                return
            yield item

    def flush(self) -> list[F]:
        """The line went idle: abandon incomplete candidates and return what that uncovers."""
        out: list[F] = list(self.frames())
        while self._buf:
            # _next() left an incomplete candidate (or a partial header) at the front.
            self.stats.abandoned += 1
            self._drop(1)
            out.extend(self.frames())
        return out

    def _drop(self, n: int) -> None:
        del self._buf[:n]
        self.stats.resyncs += 1

    def _next(self) -> F | None:
        raise NotImplementedError


class SansIOProtocol(Generic[E]):
    """The I/O boundary of a protocol core; see the module docstring.

    Subclasses call ``super().__init__(decoder, idle_gap_s)``, implement ``_handle`` and call
    ``_flush_idle(now)`` at the start of their ``tick``.
    """

    def __init__(self, decoder: ResyncDecoder[Any], idle_gap_s: float) -> None:
        self.decoder = decoder
        self.idle_gap_s = idle_gap_s
        self._events: deque[E] = deque()
        self._out = bytearray()
        self._last_rx = -math.inf

    @property
    def last_rx(self) -> float:
        """Time of the last byte received (``-inf`` before any)."""
        return self._last_rx

    def receive_data(self, data: bytes, now: float) -> None:
        if not data:
            return
        self._last_rx = now
        self.decoder.feed(data)
        for item in self.decoder.frames():
            self._handle(item, now)

    def next_event(self) -> E | NeedData:
        return self._events.popleft() if self._events else NEED_DATA

    def data_to_send(self) -> bytes:
        out = bytes(self._out)
        self._out.clear()
        return out

    def _flush_idle(self, now: float) -> None:
        if self.decoder.pending and now - self._last_rx >= self.idle_gap_s:
            for item in self.decoder.flush():
                self._handle(item, now)

    def _handle(self, item: Any, now: float) -> None:
        raise NotImplementedError
