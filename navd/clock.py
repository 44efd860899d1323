"""Per-source clock tracking: a sender's stamps mapped onto the daemon's own monotonic timeline.

Theory of operation
-------------------
Time-based logic (goal deadlines, the navigator's fault grace, object ageing) follows the sensor
stream's stamps so that lockstep simulation stays deterministic. A stamp is data, not trust: a
restarted simulator or driver starts its clock at 0 again, a broken or hostile sender may stamp
1e12. Handing such stamps to a core would freeze it (everything "stale" until the new clock
passes the old one) or end a goal at once (a deadline far in the past).

``SourceClock`` keeps, for one source, a *reference*: the last accepted stamp, the daemon's
receive time of it (its own monotonic clock, passed in: this module reads no clock) and the time
it was mapped to. A new stamp is

- *in step* when it lies between ``back_tolerance_s`` before the reference and ``max_ahead_s``
  past the expected next stamp (reference + receive time elapsed): it maps to ``stamp + offset``,
  never below the last mapped time (a slightly late sample maps to the same instant);
- *out of step* otherwise (back: a restart; ahead: a clock jump or a poisoned stamp). It maps to
  the last mapped time, so it cannot advance time at all, and becomes a *candidate*. When
  ``confirm`` out-of-step samples in a row agree with each other, the source has a new clock:
  the reference is re-based onto it (offset = last mapped time + receive time elapsed − stamp),
  so mapped time goes on from where it was, advancing by the wall time the source was away.

So one poisoned stamp changes nothing, and a restarted source is followed after ``confirm``
samples (0.2 s at 10 Hz). Mapped time never goes back and never jumps by more than the receive
time elapsed plus ``max_ahead_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Mapped:
    time: float            # on the daemon's timeline
    accepted: bool         # the stamp was in step with the source's clock (or re-based it)
    event: str | None      # None, "first", "restart" (re-based back) or "jump" (re-based ahead)


class SourceClock:
    def __init__(self, name: str, max_ahead_s: float = 10.0, back_tolerance_s: float = 0.5,
                 confirm: int = 3) -> None:
        if not (max_ahead_s > 0 and back_tolerance_s >= 0 and confirm >= 1):
            raise ValueError("SourceClock needs max_ahead_s > 0, back_tolerance_s >= 0, confirm >= 1")
        self.name = name
        self.max_ahead_s = max_ahead_s
        self.back_tolerance_s = back_tolerance_s
        self.confirm = confirm
        self.offset = 0.0
        self.last_stamp: float | None = None     # the reference, in the source's clock
        self.last_received = 0.0
        self.last_mapped = 0.0
        self.rebases = 0
        self.rejected = 0
        self._cand: tuple[float, float] | None = None     # last out-of-step (stamp, received)
        self._cand_n = 0

    def _in_step(self, ref: float, ref_received: float, stamp: float, received: float) -> bool:
        elapsed = max(0.0, received - ref_received)
        return ref - self.back_tolerance_s <= stamp <= ref + elapsed + self.max_ahead_s

    def map(self, stamp: float, received: float) -> Mapped:
        """Map one stamp of this source, received at `received` on the daemon's monotonic clock."""
        if not math.isfinite(stamp):
            self.rejected += 1
            return Mapped(self.last_mapped, False, None)
        if self.last_stamp is None:
            self._accept(stamp, received, stamp)
            return Mapped(stamp, True, "first")
        if self._in_step(self.last_stamp, self.last_received, stamp, received):
            self._cand, self._cand_n = None, 0
            if stamp <= self.last_stamp:
                # late or repeated: same instant, and the reference keeps its newest stamp
                return Mapped(self.last_mapped, True, None)
            self._accept(stamp, received, max(self.last_mapped, stamp + self.offset))
            return Mapped(self.last_mapped, True, None)
        # out of step: a candidate for a new clock, never a step in time by itself
        if self._cand is not None and self._in_step(*self._cand, stamp, received):
            self._cand_n += 1
        else:
            self._cand_n = 1
        self._cand = (stamp, received)
        if self._cand_n < self.confirm:
            self.rejected += 1
            return Mapped(self.last_mapped, False, None)
        event = "restart" if stamp < self.last_stamp else "jump"
        mapped = self.last_mapped + max(0.0, received - self.last_received)
        self._accept(stamp, received, mapped)
        self.rebases += 1
        self._cand, self._cand_n = None, 0
        return Mapped(mapped, True, event)

    def continue_from(self, t: float) -> None:
        """The daemon's timeline went on without this source (its silence was carried on the wall
        clock up to `t`): its stamps map from now on so that the newest continues from `t`."""
        if self.last_stamp is not None and t > self.last_mapped:
            self.offset += t - self.last_mapped
            self.last_mapped = t

    def _accept(self, stamp: float, received: float, mapped: float) -> None:
        self.offset = mapped - stamp
        self.last_stamp = stamp
        self.last_received = received
        self.last_mapped = mapped
