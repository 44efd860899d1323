"""The drivers' findings of issue 8 in the pure cores: conversion factors from the SYNC2 reply,
the first SIP as the odometry origin with jumps rejected, and the laser parked on exit."""

from __future__ import annotations

import math

import pytest

from drivers.lms200.protocol import LMS200Protocol, State as LState
from drivers.lms200.telegrams import Reply
from drivers.p2os import packets as pk
from drivers.p2os.protocol import (
    Connected,
    Odometry,
    OdometryJump,
    P2OSProtocol,
    model_for,
    robot_params,
)
from tests.unit.stream_helpers import drain_events
from tests.unit.test_lms200_telegrams import _answer, _configure, _requests


def _connect(p: P2OSProtocol, subclass: str, t: float = 0.0) -> Connected:
    p.start(t)
    for reply in (b"\x00", b"\x01", pk.sync2_reply_payload("R", "Pioneer", subclass)):
        p.receive_data(pk.encode_frame(reply), t)
    p.data_to_send()
    (ev,) = drain_events(p)
    return ev


def _sip(x: int = 0, y: int = 0, th: int = 0) -> bytes:
    return pk.encode_frame(pk.encode_standard_sip(pk.StandardSIP(
        moving=False, x_raw=x & 0x7FFF, y_raw=y & 0x7FFF, th_raw=th, lvel_raw=0, rvel_raw=0,
        battery_dv=120, stall_bumpers=0, control=0, flags=1, compass=0)))


def test_model_for_sync2_names():
    assert model_for("Pioneer", "P3DX-SH") == "p3dx-sh"
    assert model_for("Pioneer", " p2dx ") == "p2dx"
    assert model_for("Pioneer", "P3DX_SH") == "p3dx-sh"
    assert model_for("Amigo", "") == "amigo"
    assert model_for("Pioneer", "p3at-sh") is None  # not in the table


def test_factors_come_from_the_sync2_reply():
    p = P2OSProtocol(robot_params("p2dx"), model_from_robot=True)
    ev = _connect(p, "P3DX-SH")
    assert (ev.model, ev.reported_model) == ("p3dx-sh", "p3dx-sh")
    assert p.params.dist_conv == 1.0
    p.receive_data(_sip(), 0.1)
    p.receive_data(_sip(x=90), 0.2)
    odo = drain_events(p)[-1]
    assert odo.x == pytest.approx(0.090)  # 90 units of 1 mm, not 0.84 mm


def test_unknown_robot_falls_back_and_configured_model_overrides():
    p = P2OSProtocol(robot_params("p2dx"), model_from_robot=True)
    ev = _connect(p, "XYZ")
    assert (ev.model, ev.reported_model) == ("p2dx", None)
    q = P2OSProtocol(robot_params("p2dx"))  # configured: kept, but the reply is still reported
    ev = _connect(q, "P3DX-SH")
    assert (ev.model, ev.reported_model) == ("p2dx", "p3dx-sh")
    assert q.params.dist_conv == 0.84


def test_first_sip_is_the_origin_and_a_jump_is_not_published():
    p = P2OSProtocol(robot_params("p3dx-sh"))
    _connect(p, "p3dx-sh")
    # a SIP sent before SETO took effect: the old counters (1300 mm, 1300 mm, 2.9 rad)
    p.receive_data(_sip(x=1300, y=1300, th=round(2.901 / 0.001534)), 0.1)
    (first,) = drain_events(p)
    assert isinstance(first, Odometry) and (first.x, first.y, first.theta) == (0.0, 0.0, 0.0)
    p.receive_data(_sip(), 0.2)  # SETO done: counters at 0, a jump of 1.84 m
    (jump,) = drain_events(p)
    assert isinstance(jump, OdometryJump) and jump.distance_m == pytest.approx(math.hypot(1.3, 1.3))
    assert p.jumps == 1
    p.receive_data(_sip(x=50, y=20), 0.3)  # and on from the last good pose
    (odo,) = drain_events(p)
    assert (odo.x, odo.y, odo.theta) == (pytest.approx(0.050), pytest.approx(0.020), 0.0)


def test_jump_limits_and_continuity_after_a_heading_jump():
    p = P2OSProtocol(robot_params("p3dx-sh"))
    _connect(p, "p3dx-sh")
    p.receive_data(_sip(), 0.1)
    p.receive_data(_sip(x=100), 0.2)  # exactly 100 mm: allowed
    p.receive_data(_sip(x=100, th=round(1.5 / 0.001534)), 0.3)  # 1.5 rad in one SIP: rejected
    p.receive_data(_sip(x=100, th=round(1.5 / 0.001534)), 0.4)
    p.receive_data(_sip(x=100, y=50, th=round(1.5 / 0.001534)), 0.5)
    evs = drain_events(p)
    kinds = [type(e).__name__ for e in evs]
    assert kinds == ["Odometry", "Odometry", "OdometryJump", "Odometry", "Odometry"]
    assert (evs[3].x, evs[3].theta) == (pytest.approx(0.1), pytest.approx(0.0))
    # 50 mm along the raw y axis; the raw frame turned by 1.5 rad at the jump, the pose did not
    last, th = evs[4], round(1.5 / 0.001534) * 0.001534
    assert last.x == pytest.approx(0.1 + 0.05 * math.sin(th), abs=1e-9)
    assert last.y == pytest.approx(0.05 * math.cos(th), abs=1e-9)


def test_jump_limit_grows_with_lost_sips():
    p = P2OSProtocol(robot_params("p3dx-sh"))
    _connect(p, "p3dx-sh")
    p.receive_data(_sip(), 0.1)
    p.receive_data(_sip(x=150), 0.4)  # 150 mm, but two SIPs were lost on the way: real motion
    p.receive_data(_sip(x=300), 0.5)  # 150 mm in one period: a jump
    kinds = [type(e).__name__ for e in drain_events(p)]
    assert kinds == ["Odometry", "Odometry", "OdometryJump"]


def test_reset_odometry_makes_the_next_sip_the_origin():
    p = P2OSProtocol(robot_params("p3dx-sh"))
    _connect(p, "p3dx-sh")
    p.receive_data(_sip(), 0.1)
    p.receive_data(_sip(x=80), 0.2)
    p.reset_odometry(0.3)
    p.receive_data(_sip(x=90), 0.4)  # before SETO took effect
    p.receive_data(_sip(x=5), 0.5)
    evs = drain_events(p)
    assert [round(e.x, 3) for e in evs if isinstance(e, Odometry)] == [0.0, 0.08, 0.0, -0.085]


# ---- LMS200 parking -------------------------------------------------------------------------

def test_lms_parks_in_request_mode_then_9600_each_step_confirmed():
    p = LMS200Protocol(baud=38400, resolution_deg=0.5)
    _configure(p)
    drain_events(p)
    p.stop(1.0)
    assert [(r.command, r.data) for r in _requests(p)] == [(0x20, b"\x25")]
    assert not p.parked
    p.tick(1.1)
    assert _requests(p) == []  # waits for the reply
    _answer(p, Reply.CHANGE_MODE, b"\x00", 1.15)
    assert [(r.command, r.data) for r in _requests(p)] == [(0x20, b"\x42")]  # 9600
    assert p.baud == 38400  # its reply comes at the old rate
    _answer(p, Reply.CHANGE_MODE, b"\x00", 1.2)
    assert p.parked and p.baud == 9600 and p.state is LState.STOPPED


def test_lms_parking_goes_on_without_replies_and_park_now_sends_the_rest():
    p = LMS200Protocol(baud=38400, resolution_deg=0.5, park_step_s=0.2)
    _configure(p)
    p.stop(1.0)
    _requests(p)
    p.tick(1.25)  # no reply: best effort, next step
    assert [r.data for r in _requests(p)] == [b"\x42"]
    p.tick(1.5)
    assert p.parked and p.baud == 9600
    q = LMS200Protocol(baud=38400, resolution_deg=0.5)
    _configure(q)
    q.stop(1.0)
    q.park_now(1.01)  # out of time: everything at once
    assert [r.data for r in _requests(q)] == [b"\x25", b"\x42"] and q.parked


def test_lms_parking_at_9600_or_during_discovery_only_stops_the_stream():
    p = LMS200Protocol(baud=9600, resolution_deg=0.5)
    p.start(0.0)
    _answer(p, Reply.CHANGE_MODE, b"\x00", 0.0)  # found at 9600, target 9600
    _requests(p)
    p.stop(0.1)
    assert [r.data for r in _requests(p)] == [b"\x25"]
    q = LMS200Protocol(baud=38400)
    q.start(0.0)
    q.data_to_send()
    q.stop(0.1)  # the laser's rate is unknown: don't guess
    assert [r.data for r in _requests(q)] == [b"\x25"]
    q.tick(0.6)
    assert q.parked


def test_a_stop_stamped_before_the_last_command_is_still_taken():
    # a command stamped 0.45 s ahead (the answer to a forged scan) must not keep the base from
    # stopping when the daemon's next answer, stamped with the real scan, is a stop
    from drivers.p2os.config import P2OSConfig
    from drivers.p2os.driver import P2OSDriver
    d = P2OSDriver(P2OSConfig())
    assert d.set_command(0.4, 0.0, 10.45)
    assert d.set_command(0.3, 0.1, 10.1) is False      # a drive command out of order: ignored
    assert d.set_command(0.0, 0.0, 10.1)                # a stop: taken
    assert d.set_command(0.2, 0.0, 10.2)                # and what follows it is ordered from there
    assert d.set_command(0.2, 0.0, 10.15) is False
