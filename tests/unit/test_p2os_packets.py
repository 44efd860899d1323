"""P2OS codec and protocol core: byte vectors from the manual, properties, pure state machine."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.p2os import packets as pk
from drivers.p2os.packets import ArgType, Cmd, FrameDecoder, PacketError
from drivers.p2os.protocol import (
    NEED_DATA,
    ROBOT_PARAMS,
    Connected,
    Odometry,
    P2OSProtocol,
    ProtocolError,
    SessionReset,
    State,
    robot_params,
    unwrap15,
)
from tests.unit.stream_helpers import decode, decode_all, drain_events, in_order

H = bytes.fromhex

# ---- byte vectors ---------------------------------------------------------------------------
# SYNC0/1/2 are the fixed packets of the P2OS manual's connection procedure; the others are
# client commands as commonly captured from Pioneer 3-DX robots (checksums verified by hand with
# the manual's rule: big-endian byte pairs summed, odd byte XORed into the low byte).
VECTORS = [
    ((Cmd.SYNC0, None), "fa fb 03 00 00 00"),
    ((Cmd.SYNC1, None), "fa fb 03 01 00 01"),
    ((Cmd.SYNC2, None), "fa fb 03 02 00 02"),
    ((Cmd.ENABLE, 1), "fa fb 06 04 3b 01 00 05 3b"),
    ((Cmd.ENABLE, 0), "fa fb 06 04 3b 00 00 04 3b"),
    ((Cmd.SETA, 1000), "fa fb 06 05 3b e8 03 ed 3e"),
    ((Cmd.SETA, -1000), "fa fb 06 05 1b e8 03 ed 1e"),
    ((Cmd.SONAR, 0), "fa fb 06 1c 3b 00 00 1c 3b"),
]


@pytest.mark.parametrize("command, wire", VECTORS)
def test_command_vectors(command, wire):
    assert pk.encode_command(*command) == H(wire)


def test_checksum_rule_even_and_odd():
    # manual: successive byte pairs, high byte first, summed; an odd last byte XORs the low byte
    assert pk.checksum(b"") == 0
    assert pk.checksum(b"\x01") == 0x0001
    assert pk.checksum(b"\x12\x34") == 0x1234
    assert pk.checksum(b"\x12\x34\x56") == 0x1234 ^ 0x56
    assert pk.checksum(b"\xff\xff\x00\x02") == (0xFFFF + 0x0002) & 0xFFFF  # overflow ignored


def test_argument_types():
    assert pk.command_payload(Cmd.VEL, 300) == bytes((11, ArgType.INT)) + struct.pack("<H", 300)
    assert pk.command_payload(Cmd.RVEL, -15) == bytes((21, ArgType.NINT)) + struct.pack("<H", 15)
    assert pk.command_payload(Cmd.SAY, b"\x01\x02") == bytes((15, ArgType.STR, 2, 1, 2))
    assert pk.decode_command(pk.command_payload(Cmd.RVEL, -15)) == pk.Command(21, -15)


def test_vel2_argument_layout():
    # right wheel in the low byte, left in the high byte (P3 operations manual, VEL2 #32)
    arg = pk.vel2_argument(left=-5, right=10)
    assert pk.command_payload(Cmd.VEL2, arg)[2:] == bytes((10, 0xFB))
    assert pk.split_vel2_argument(arg) == (-5, 10)


@pytest.mark.parametrize("bad", [-0x10000, 0x10000])
def test_integer_argument_out_of_range(bad):
    with pytest.raises(PacketError, match="2 bytes"):
        pk.command_payload(Cmd.VEL, bad)


def test_oversized_and_malformed():
    with pytest.raises(PacketError):
        pk.encode_frame(b"x" * (pk.MAX_PAYLOAD + 1))
    with pytest.raises(PacketError):
        pk.encode_frame(b"")
    with pytest.raises(PacketError, match="argument type"):
        pk.decode_command(b"\x0b\x99\x00\x00")
    with pytest.raises(PacketError, match="string length"):
        pk.decode_command(b"\x0f\x2b\x05ab")


def _manual_sip(**kw) -> bytes:
    """A standard SIP laid out field by field as the manual's SIP table lists them."""
    f = dict(type=0x33, x=0x1234, y=0x7FF0, th=-512, lv=-120, rv=250, batt=124, stall=0x0301,
             control=77, flags=0x0001, compass=45, sonar=((3, 1500), (12, 40)), io=b"\x00\x05\x80\x0f\x01")
    f.update(kw)
    b = struct.pack("<BHHhhhBHhHB", f["type"], f["x"], f["y"], f["th"], f["lv"], f["rv"],
                    f["batt"], f["stall"], f["control"], f["flags"], f["compass"])
    b += bytes((len(f["sonar"]),)) + b"".join(struct.pack("<BH", n, r) for n, r in f["sonar"])
    return b + f["io"]


def test_standard_sip_layout():
    sip = pk.decode_standard_sip(_manual_sip())
    assert sip.moving and sip.x_raw == 0x1234 and sip.y_raw == 0x7FF0 and sip.th_raw == -512
    assert (sip.lvel_raw, sip.rvel_raw, sip.battery_dv) == (-120, 250, 124)
    assert sip.stall_left and sip.stall_right and sip.bumpers_rear == 0 and sip.bumpers_front == 1
    assert sip.motors_enabled and sip.compass == 45 and sip.control == 77
    assert sip.sonar == ((3, 1500), (12, 40))
    assert sip.user_io == b"\x00\x05\x80\x0f\x01"
    stopped = pk.decode_standard_sip(_manual_sip(type=0x32, x=0xFFFF))
    assert not stopped.moving and stopped.x_raw == 0x7FFF  # only the 15 low bits count


def test_standard_sip_truncated():
    raw = _manual_sip()
    with pytest.raises(PacketError, match="sonar"):
        pk.decode_standard_sip(raw[:24])
    with pytest.raises(PacketError, match="truncated"):
        pk.decode_standard_sip(raw[:10])
    with pytest.raises(PacketError, match="not a standard SIP"):
        pk.decode_standard_sip(b"\x90\x00\x00")


def test_sync2_reply():
    payload = pk.sync2_reply_payload("Robbie", "Pioneer", "p2dx")
    assert payload == b"\x02Robbie\x00Pioneer\x00p2dx\x00"
    assert pk.decode_sync2_reply(payload) == ("Robbie", "Pioneer", "p2dx")


# ---- properties -----------------------------------------------------------------------------

args = st.one_of(st.none(), st.integers(-0xFFFF, 0xFFFF), st.binary(max_size=pk.MAX_STRING))


@settings(max_examples=100, deadline=None)
@given(cmd=st.integers(0, 255), arg=args)
def test_any_command_round_trips(cmd, arg):
    frames = decode(FrameDecoder(), pk.encode_command(cmd, arg))
    assert len(frames) == 1
    assert pk.decode_command(frames[0]) == pk.Command(cmd, arg)


sips = st.builds(
    pk.StandardSIP,
    moving=st.booleans(), x_raw=st.integers(0, 0x7FFF), y_raw=st.integers(0, 0x7FFF),
    th_raw=st.integers(-32768, 32767), lvel_raw=st.integers(-32768, 32767),
    rvel_raw=st.integers(-32768, 32767), battery_dv=st.integers(0, 255),
    stall_bumpers=st.integers(0, 0xFFFF), control=st.integers(-32768, 32767),
    flags=st.integers(0, 0xFFFF), compass=st.integers(0, 255),
    sonar=st.lists(st.tuples(st.integers(0, 31), st.integers(0, 0xFFFF)), max_size=16).map(tuple),
    user_io=st.just(b"\x00\x05\x00\x00\x00"), extra=st.binary(max_size=8),
)


@settings(max_examples=100, deadline=None)
@given(sip=sips)
def test_any_sip_round_trips(sip):
    assert pk.decode_standard_sip(pk.encode_standard_sip(sip)) == sip


payloads = st.binary(min_size=1, max_size=pk.MAX_PAYLOAD)


# derandomize: a 16-bit checksum admits a 1-in-65536 accidental match when garbage happens to
# contain a header; a fixed example set keeps CI deterministic while still covering the space.
@settings(max_examples=100, deadline=None, derandomize=True)
@given(garbage=st.binary(max_size=300), payload=payloads, chunk=st.integers(1, 64))
def test_garbage_then_packet_yields_the_packet(garbage, payload, chunk):
    out = decode_all(FrameDecoder(), garbage + pk.encode_frame(payload), chunk)
    assert out and out[-1] == payload  # found once the line goes idle after the packet


@settings(max_examples=100, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data(), frames=st.lists(payloads, min_size=1, max_size=8))
def test_single_byte_corruption_never_yields_a_wrong_packet(data, frames):
    wires = [bytearray(pk.encode_frame(p)) for p in frames]
    intact = []
    for wire, p in zip(wires, frames):
        if data.draw(st.booleans()):
            i = data.draw(st.integers(3, len(wire) - 1))  # payload or checksum byte
            wire[i] ^= data.draw(st.integers(1, 255))
        else:
            intact.append(p)
    out = decode_all(FrameDecoder(), b"".join(wires))
    assert all(o in frames for o in out)  # nothing that was not sent
    assert in_order(intact, out)  # every untouched frame, in order


@settings(max_examples=100, deadline=None)
@given(noise=st.binary(max_size=2000))
def test_random_bytes_never_crash(noise):
    dec = FrameDecoder()
    decode_all(dec, noise)
    assert dec.pending == 0


# ---- protocol (pure) ------------------------------------------------------------------------

def _frames(b: bytes) -> list[bytes]:
    return decode(FrameDecoder(), b)


def _connect(p: P2OSProtocol, t: float = 0.0) -> None:
    p.start(t)
    assert _frames(p.data_to_send()) == [b"\x00"]
    p.receive_data(pk.encode_frame(b"\x00"), t)
    assert _frames(p.data_to_send()) == [b"\x01"]
    p.receive_data(pk.encode_frame(b"\x01"), t)
    assert _frames(p.data_to_send()) == [b"\x02"]
    p.receive_data(pk.encode_frame(pk.sync2_reply_payload("R2", "Pioneer", "p2dx")), t)


def test_handshake_sequence():
    p = P2OSProtocol(robot_params("p2dx"))
    _connect(p)
    assert p.state is State.CONNECTED
    assert [pk.decode_command(f).cmd for f in _frames(p.data_to_send())] == [Cmd.OPEN, Cmd.SETO]
    (ev,) = drain_events(p)
    assert isinstance(ev, Connected) and (ev.name, ev.robot_class, ev.subclass) == (
        "R2", "Pioneer", "p2dx")
    assert p.next_event() is NEED_DATA


def test_a_line_that_echoes_is_not_a_robot():
    # SYNC0 and SYNC1 are echoed by a robot too; our own SYNC2 coming back is not a reply (a real
    # one names the robot), so an echoing line (a loopback plug, the wrong port) never connects
    p = P2OSProtocol(robot_params("p2dx"))
    p.start(0.0)
    for t in (0.0, 0.01, 0.02):
        for frame in _frames(p.data_to_send()):
            p.receive_data(pk.encode_frame(frame), t)      # every frame sent comes back as it went
    assert p.state is State.SYNC2 and not p.connected and p.echoes == 1
    assert drain_events(p) == []
    p.receive_data(pk.encode_frame(pk.sync2_reply_payload("R2", "Pioneer", "p2dx")), 0.03)
    assert p.connected            # a robot's reply after it still connects


def test_handshake_retries_from_sync0_and_closes_stale_session():
    p = P2OSProtocol(robot_params("p2dx"), sync_retry_s=0.3)
    p.start(0.0)
    p.data_to_send()
    p.receive_data(pk.encode_frame(b"\x00"), 0.1)
    p.data_to_send()  # SYNC1, whose echo gets lost
    p.tick(0.2)
    assert p.data_to_send() == b""
    p.tick(0.45)
    assert _frames(p.data_to_send()) == [b"\x00"] and p.state is State.SYNC0
    # SIPs during the handshake: the robot is still in an old session -> CLOSE, then SYNC0
    sip = pk.encode_frame(pk.encode_standard_sip(pk.decode_standard_sip(_manual_sip())))
    p.receive_data(sip, 1.0)
    assert [pk.decode_command(f).cmd for f in _frames(p.data_to_send())] == [Cmd.CLOSE, Cmd.SYNC0]
    assert isinstance(drain_events(p)[0], SessionReset)


def test_keepalive_pulse_when_idle():
    p = P2OSProtocol(robot_params("p2dx"), pulse_s=0.5)
    _connect(p, 0.0)
    p.data_to_send()
    p.tick(0.3)
    assert p.data_to_send() == b""
    p.tick(0.6)
    assert _frames(p.data_to_send()) == [b"\x00"]  # PULSE is command 0 once connected


def _sip(x=0, y=0, th=0, lv=0, rv=0) -> bytes:
    return pk.encode_frame(_manual_sip(x=x & 0x7FFF, y=y & 0x7FFF, th=th, lv=lv, rv=rv,
                                       sonar=((2, 1000),)))


def test_odometry_conversion_p2dx():
    # jump limits out of the way: this checks the unit conversion of one big step
    p = P2OSProtocol(robot_params("p2dx"), max_jump_mm=1e9, max_jump_rad=10.0)
    _connect(p)
    drain_events(p)
    p.receive_data(_sip(), 0.5)  # the first SIP is the origin
    drain_events(p)
    p.receive_data(_sip(x=1000, y=-200, th=1024, lv=-100, rv=100), 1.0)
    (odo,) = drain_events(p)
    assert isinstance(odo, Odometry)
    assert odo.x == pytest.approx(1000 * 0.84 / 1000)
    assert odo.y == pytest.approx(-200 * 0.84 / 1000)  # -200 wraps to 32568, unwrapped back
    assert odo.theta == pytest.approx(1024 * 0.001534)
    assert odo.v == pytest.approx(0.0) and odo.w == pytest.approx(100 * 0.0056)
    assert odo.sonar == ((2, pytest.approx(1000 * 0.268 / 1000)),)
    assert odo.battery_v == pytest.approx(12.4)


def test_odometry_survives_encoder_wrap():
    p = P2OSProtocol(robot_params("p3dx"), max_jump_mm=1e9)
    _connect(p)
    drain_events(p)
    p.receive_data(_sip(), 0.0)  # the first SIP is the origin
    drain_events(p)
    xs = []
    raw = 0
    for step in range(200):  # ~ 2.4 wraps of the 15-bit counter, 400 units per SIP
        raw += 400
        p.receive_data(_sip(x=raw), float(step))
        xs.append(drain_events(p)[0].x)
    assert xs[-1] == pytest.approx(200 * 400 * 0.485 / 1000)
    assert all(b > a for a, b in zip(xs, xs[1:]))
    # and backwards across zero
    p.receive_data(_sip(x=raw - 1000), 300.0)
    assert drain_events(p)[0].x == pytest.approx((200 * 400 - 1000) * 0.485 / 1000)


def test_unwrap15():
    assert unwrap15(32760, 5) == 13
    assert unwrap15(5, 32760) == -13
    assert unwrap15(0, 16383) == 16383


def test_velocity_commands_vel_rvel_and_vel2():
    p = P2OSProtocol(robot_params("p2dx"))
    _connect(p)
    p.data_to_send()
    v, w = p.set_velocity(0.25, -0.3, 1.0)
    cmds = [pk.decode_command(f) for f in _frames(p.data_to_send())]
    assert cmds == [pk.Command(Cmd.VEL, 250), pk.Command(Cmd.RVEL, round(math.degrees(-0.3)))]
    assert (v, w) == (0.25, pytest.approx(math.radians(-17)))

    q = P2OSProtocol(robot_params("p2dx"), use_vel2=True)
    _connect(q)
    q.data_to_send()
    v, w = q.set_velocity(0.2, 0.5, 1.0)
    (cmd,) = [pk.decode_command(f) for f in _frames(q.data_to_send())]
    left, right = pk.split_vel2_argument(cmd.arg)
    half = 1 / 0.0056
    assert cmd.cmd == Cmd.VEL2
    assert (left, right) == (round((200 - 0.5 * half) / 20), round((200 + 0.5 * half) / 20))
    assert v == pytest.approx((left + right) * 20 / 2000)


def test_velocity_is_clamped_and_validated():
    p = P2OSProtocol(robot_params("p2dx"), max_vel=0.5, max_rot_vel=1.0)
    with pytest.raises(ProtocolError, match="not connected"):
        p.set_velocity(0.1, 0.0, 0.0)
    _connect(p)
    assert p.set_velocity(3.0, -9.0, 0.0) == (0.5, pytest.approx(math.radians(-57)))
    with pytest.raises(ProtocolError, match="finite"):
        p.set_velocity(float("nan"), 0.0, 0.0)
    # a cap above the robot's own limits ([drivers.p2os] max_speed = 1e6) is the robot's limits
    q = P2OSProtocol(robot_params("p2dx"), max_vel=1e6, max_rot_vel=1e6)
    _connect(q)
    top = robot_params("p2dx")
    assert (q.max_vel, q.max_rot_vel) == (top.max_vel / 1000.0, pytest.approx(math.radians(top.max_rot_vel)))
    v, w = q.set_velocity(50.0, 90.0, 0.0)
    assert v <= top.max_vel / 1000.0 and w <= math.radians(top.max_rot_vel) + 1e-9


def test_close_stops_and_disables():
    p = P2OSProtocol(robot_params("p2dx"))
    _connect(p)
    p.data_to_send()
    p.close(2.0)
    cmds = [pk.decode_command(f) for f in _frames(p.data_to_send())]
    assert cmds == [pk.Command(Cmd.VEL, 0), pk.Command(Cmd.RVEL, 0), pk.Command(Cmd.ENABLE, 0),
                    pk.Command(Cmd.CLOSE)]


def test_robot_table():
    assert {"p2dx", "p3dx"} <= set(ROBOT_PARAMS)
    assert robot_params("P3DX").dist_conv == 0.485
    with pytest.raises(ProtocolError, match="known models"):
        robot_params("roomba")


def test_driver_config_validation():
    import msgspec

    from drivers.p2os.driver import P2OSConfig

    cfg = msgspec.convert({"port": "/dev/ttyUSB1", "robot_model": "p3dx", "use_vel2": True},
                          P2OSConfig)
    assert cfg.baud == 9600 and cfg.watchdog_s == 0.5
    with pytest.raises(ValueError, match="baud"):
        P2OSConfig(baud=1234)
    with pytest.raises(ValueError, match="known models"):
        P2OSConfig(robot_model="tank")
    with pytest.raises(ValueError, match="watchdog_s"):
        P2OSConfig(watchdog_s=0)
    with pytest.raises(msgspec.ValidationError, match="unknown field"):
        msgspec.convert({"prot": "/dev/ttyS0"}, P2OSConfig)
