"""Fault reporting and guarded callbacks, shared by the P2OS and LMS200 drivers.

A driver holds at most one active fault code (``self.fault``). :meth:`FaultReporter._set_fault`
reports a fault once when it starts or changes, never again while it persists (a port retried
every half second must not flood the bus); :meth:`FaultReporter._clear_fault` reports the
recovery once, when the next good session delivers (P2OS: its first SIP; LMS: its first scan).
Subscriber callbacks run on the event loop through :meth:`FaultReporter._call`, which counts and logs (once) whatever they raise so that a
subscriber's bug cannot stop a driver that keeps a robot under control.
"""

from __future__ import annotations

import logging
from typing import Any, Callable

FaultCallback = Callable[[str, str, bool], None]  # (code, detail, active)


class FaultReporter:
    """Mixin for the drivers.

    The driver class sets ``_log`` (its logger) and ``_log_name`` (the prefix of its messages);
    each instance has ``fault`` (None or the active code), ``on_fault`` (a FaultCallback or
    None) and ``stats`` with ``faults`` and ``callback_errors`` counters.
    """

    _log: logging.Logger
    stats: Any          # the driver's counters (faults, callback_errors and its own)
    _log_name: str
    fault: str | None
    on_fault: FaultCallback | None

    def _set_fault(self, code: str, detail: str) -> None:
        if code != self.fault:
            self.fault = code
            self.stats.faults += 1
            self._log.warning("%s fault %s: %s", self._log_name, code, detail)
            self._call(self.on_fault, code, detail, True)

    def _clear_fault(self) -> None:
        if self.fault is not None:
            code, self.fault = self.fault, None
            self._log.info("%s: fault %s cleared", self._log_name, code)
            self._call(self.on_fault, code, "recovered", False)

    def _call(self, cb: Callable | None, *args) -> None:
        if cb is None:
            return
        try:
            cb(*args)
        except Exception:  # noqa: BLE001 - a subscriber's bug must not stop the driver
            self.stats.callback_errors += 1
            if self.stats.callback_errors == 1:
                self._log.exception("%s: callback %r raised", self._log_name, cb)
