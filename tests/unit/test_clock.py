"""navd.clock: a source's stamps on the daemon's timeline (issue 8, part 3: time is data, not trust)."""
from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from navd.clock import SourceClock


def feed(c: SourceClock, stamps, t0: float = 0.0, dt: float = 0.1):
    return [c.map(s, t0 + i * dt) for i, s in enumerate(stamps)]


def test_a_steady_stream_maps_onto_itself():
    c = SourceClock("scan")
    out = feed(c, [5.0 + 0.1 * i for i in range(20)])
    assert [r.time for r in out] == pytest.approx([5.0 + 0.1 * i for i in range(20)])
    assert out[0].event == "first" and all(r.event is None and r.accepted for r in out[1:])


def test_lockstep_runs_faster_than_the_wall_clock():
    c = SourceClock("scan")
    out = [c.map(0.1 * i, 0.001 * i) for i in range(500)]     # 50 s of stamps in 0.5 s of wall time
    assert all(r.accepted for r in out) and out[-1].time == pytest.approx(49.9)


def test_one_stamp_far_ahead_changes_nothing():
    c = SourceClock("scan")
    feed(c, [10.0, 10.1, 10.2])
    bad = c.map(1e12, 0.3)
    assert not bad.accepted and bad.time == pytest.approx(10.2)
    after = c.map(10.4, 0.4)
    assert after.accepted and after.time == pytest.approx(10.4) and c.rebases == 0


def test_one_stamp_far_back_changes_nothing():
    c = SourceClock("scan")
    feed(c, [100.0, 100.1])
    assert c.map(0.0, 0.2).time == pytest.approx(100.1)
    assert c.map(100.3, 0.3).time == pytest.approx(100.3) and c.rebases == 0


def test_a_restarted_source_is_rebased_and_time_goes_on():
    c = SourceClock("scan", confirm=3)
    feed(c, [30.0 + 0.1 * i for i in range(10)])                # old source, wall 0..0.9
    last = c.last_mapped
    # the source restarts: 2 s of silence, then its clock starts at 0
    out = [c.map(0.1 * i, 2.9 + 0.1 * i) for i in range(6)]
    assert [r.accepted for r in out[:2]] == [False, False]
    assert all(r.time == pytest.approx(last) for r in out[:2])  # time does not move on a hunch
    assert out[2].event == "restart" and out[2].accepted
    assert out[2].time == pytest.approx(last + 2.2)             # + the wall time since the last good stamp
    assert [r.time - out[2].time for r in out[3:]] == pytest.approx([0.1, 0.2, 0.3])
    assert c.rebases == 1


def test_a_clock_that_jumps_ahead_for_good_is_followed():
    c = SourceClock("scan", confirm=3)
    feed(c, [1.0, 1.1, 1.2])
    out = [c.map(5000.0 + 0.1 * i, 0.3 + 0.1 * i) for i in range(4)]
    assert out[2].event == "jump" and out[2].time == pytest.approx(1.2 + 0.3)
    assert out[3].time == pytest.approx(1.6)


def test_a_long_silence_allows_a_matching_jump():
    c = SourceClock("scan")
    feed(c, [1.0, 1.1])
    # 60 s of wall time without samples, the source's clock moved on 60 s too (a paused realtime sim)
    r = c.map(61.2, 60.1)
    assert r.accepted and r.event is None and r.time == pytest.approx(61.2)


def test_non_finite_stamps_never_count():
    c = SourceClock("scan")
    feed(c, [1.0])
    for v in (math.nan, math.inf, -math.inf):
        assert not c.map(v, 0.5).accepted
    assert c.last_mapped == 1.0


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.one_of(st.floats(-1e12, 1e12), st.sampled_from([0.0, 1e12, -1e12, math.nan])),
                          st.floats(0.0, 5.0)), min_size=1, max_size=60))
def test_mapped_time_never_goes_back_nor_outruns_the_wall_clock_by_much(samples):
    c = SourceClock("x", max_ahead_s=10.0)
    recv = 0.0
    for stamp, gap in samples:
        recv += gap
        before, ref_recv, started = c.last_mapped, c.last_received, c.last_stamp is not None
        r = c.map(stamp, recv)
        if started:
            assert r.time >= before
            # at most the wall time since the reference was taken, plus the allowed lead
            assert r.time - before <= (recv - ref_recv) + 10.0 + 1e-6 * max(1.0, abs(before))
