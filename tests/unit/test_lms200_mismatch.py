"""Measured-value telegrams that disagree with the laser's configuration (a valid CRC, but the
other unit, or the value count of another variant) are bad telegrams, never scans; a run of
them is the driver's device fault ``bad_telegrams``."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.lms200 import telegrams as tg
from drivers.lms200.driver import BAD_TELEGRAM_FAULT_AFTER, LMS200Config, LMS200Driver
from drivers.lms200.protocol import BadTelegram, LMS200Protocol, Scan, Stale
from drivers.lms200.telegrams import Reply
from tests.unit.stream_helpers import drain_events
from tests.unit.test_lms200_telegrams import _answer, _configure


def _streaming() -> LMS200Protocol:
    p = LMS200Protocol(baud=38400, resolution_deg=0.5, stale_s=0.5)  # 180 deg, 361 values, mm
    _configure(p)
    drain_events(p)
    return p


def _send(p: LMS200Protocol, values: np.ndarray, units: int, t: float) -> None:
    _answer(p, Reply.MEASUREMENTS, tg.encode_measurements(values, units), t, ack=False)


def test_values_in_cm_while_configured_for_mm_are_refused():
    p = _streaming()
    _send(p, np.full(361, 150, dtype=np.uint16), tg.UNITS_CM, 1.0)  # 1.5 m read as 15 m
    (ev,) = drain_events(p)
    assert isinstance(ev, BadTelegram) and "cm" in ev.detail and "mm" in ev.detail
    assert p.bad_telegrams == 1 and p.unit_mismatches == 1 and p.scans == 0


@pytest.mark.parametrize("n", [201, 181, 360, 401])
def test_another_variants_value_count_is_refused(n):
    p = _streaming()
    _send(p, np.full(n, 1500, dtype=np.uint16), tg.UNITS_MM, 1.0)
    (ev,) = drain_events(p)
    assert isinstance(ev, BadTelegram) and f"{n} measured values" in ev.detail and "361" in ev.detail
    assert p.count_mismatches == 1 and p.scans == 0


def test_a_good_scan_ends_the_run_of_bad_telegrams():
    p = _streaming()
    for i in range(2):
        _send(p, np.full(361, 100, dtype=np.uint16), tg.UNITS_CM, 1.0 + i * 0.01)
    assert [e.consecutive for e in drain_events(p)] == [1, 2]
    _send(p, np.full(361, 1000, dtype=np.uint16), tg.UNITS_MM, 1.1)
    (scan,) = drain_events(p)
    assert isinstance(scan, Scan) and scan.ranges[0] == pytest.approx(1.0)
    assert scan.range_max == pytest.approx(8.183)
    _send(p, np.full(201, 1000, dtype=np.uint16), tg.UNITS_MM, 1.2)
    assert [e.consecutive for e in drain_events(p)] == [1]


def test_refused_telegrams_are_no_scans_for_the_stale_watch():
    p = _streaming()
    _send(p, np.full(361, 1000, dtype=np.uint16), tg.UNITS_MM, 1.0)
    drain_events(p)
    for i in range(10):
        _send(p, np.full(361, 100, dtype=np.uint16), tg.UNITS_CM, 1.05 + i * 0.05)
    p.tick(1.6)
    evs = drain_events(p)
    assert isinstance(evs[-1], Stale) and evs[-1].refused == 10


def _driver() -> tuple[LMS200Driver, list]:
    faults: list = []
    drv = LMS200Driver(LMS200Config(baud=38400, resolution_deg=0.5, stale_timeout_s=0.5),
                       on_fault=lambda code, detail, active: faults.append((code, detail, active)),
                       on_scan=lambda *a: faults.append(("scan",)))
    _configure(drv.proto)
    drv._drain_events()
    return drv, faults


def test_a_run_of_bad_telegrams_is_a_device_fault_cleared_by_a_good_scan():
    drv, faults = _driver()
    for i in range(BAD_TELEGRAM_FAULT_AFTER - 1):
        _send(drv.proto, np.full(361, 100, dtype=np.uint16), tg.UNITS_CM, 1.0 + i * 0.01)
        drv._drain_events()
    assert faults == [] and drv.stats.bad_telegrams == BAD_TELEGRAM_FAULT_AFTER - 1
    for i in range(3):
        _send(drv.proto, np.full(201, 1000, dtype=np.uint16), tg.UNITS_MM, 1.1 + i * 0.01)
        drv._drain_events()
    (fault,) = faults  # reported once, not once per telegram
    assert fault[0] == "bad_telegrams" and fault[2] is True and "201 measured values" in fault[1]
    assert drv.fault == "bad_telegrams"
    # the stream goes stale while the telegrams are refused: still the same fault, not "stale"
    drv.proto.tick(1.8)
    drv._drain_events()
    assert drv.fault == "bad_telegrams" and len(faults) == 1
    assert drv.stats.stale == 1


def test_a_stale_stream_without_bad_telegrams_is_still_stale():
    drv, faults = _driver()
    _send(drv.proto, np.full(361, 1000, dtype=np.uint16), tg.UNITS_MM, 1.0)
    drv._drain_events()
    drv.proto.tick(1.6)
    drv._drain_events()
    assert drv.fault == "stale"
    assert faults[0] == ("scan",) and faults[1][0] == "stale"


def test_good_scan_clears_the_bad_telegram_fault():
    drv, faults = _driver()
    for i in range(BAD_TELEGRAM_FAULT_AFTER):
        _send(drv.proto, np.full(361, 100, dtype=np.uint16), tg.UNITS_CM, 1.0 + i * 0.01)
    drv._drain_events()
    assert drv.fault == "bad_telegrams"
    _send(drv.proto, np.full(361, 1000, dtype=np.uint16), tg.UNITS_MM, 1.2)
    drv._drain_events()
    assert drv.fault is None
    assert faults[-2:] == [("bad_telegrams", "recovered", False), ("scan",)]
