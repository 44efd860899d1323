"""Attack the two serial decoders through their sans-I/O protocol cores: well over 10^5 bytes of
random noise, corrupted and truncated frames, fake headers and checksum-valid frames with random
content, in random chunks and with idle gaps. Nothing may raise, the state machines stay usable,
the valid frames mixed in are found again and a valid frame after the garbage decodes.

Seeded numpy RNGs, so every run feeds the same bytes; every loop is bounded by a byte budget.
"""

from __future__ import annotations

import numpy as np
import pytest

from drivers.lms200 import telegrams as tg
from drivers.lms200.protocol import LMS200Protocol, Scan, State
from drivers.lms200.protocol import Event as LMSEvent
from drivers.p2os import packets as pk
from drivers.p2os.protocol import Event as P2OSEvent
from drivers.p2os.protocol import Odometry, P2OSProtocol, robot_params
from tests.unit.stream_helpers import drain_events
from tests.unit.test_lms200_telegrams import _configure

BUDGET = 150_000  # bytes per decoder: comfortably over the 10^5 asked for


def _corrupt(rng: np.random.Generator, frame: bytes) -> bytes:
    b = bytearray(frame)
    for _ in range(int(rng.integers(1, 4))):
        b[int(rng.integers(len(b)))] ^= int(rng.integers(1, 256))
    return bytes(b)


def _attack(rng, proto, valid: bytes, fake_header: bytes, checked_junk, t: float):
    """Feed the budget of hostile bytes (with `valid` frames mixed in) to `proto`; returns how
    many valid frames went in, the payloads `proto` handled, the bytes fed and the time reached."""
    handled: list = []
    orig = proto._handle

    def spy(item, now):
        handled.append(item)
        orig(item, now)

    proto._handle = spy  # an instance attribute: receive_data and the idle flush both call it
    fed = injected = 0
    while fed < BUDGET:
        kind = int(rng.integers(7))
        if kind == 0:
            chunk = rng.integers(0, 256, int(rng.integers(1, 400)), dtype=np.uint8).tobytes()
        elif kind == 1:
            chunk = _corrupt(rng, valid)
        elif kind == 2:
            chunk = valid[: int(rng.integers(1, len(valid)))]  # cut short
        elif kind == 3:  # a header announcing a long frame, then too little of it
            chunk = fake_header + bytes((int(rng.integers(256)), int(rng.integers(256)))) \
                + rng.integers(0, 256, int(rng.integers(0, 60)), dtype=np.uint8).tobytes()
        elif kind == 4:
            chunk = checked_junk(rng)  # passes the checksum / CRC, content is random
        else:
            chunk = valid
            injected += 1
        # random split points: a frame may arrive over several reads
        cuts = sorted(int(c) for c in rng.integers(0, len(chunk) + 1, int(rng.integers(0, 3))))
        for a, b in zip([0, *cuts], [*cuts, len(chunk)]):
            proto.receive_data(chunk[a:b], t)
            t += 0.0005
        fed += len(chunk)
        if rng.random() < 0.05:
            t += proto.idle_gap_s  # the line goes idle: the decoder abandons what it holds
        proto.tick(t)
        proto.data_to_send()
        drain_events(proto)
    proto._handle = orig
    return injected, handled, fed, t


def _sip_frame(x: int = 0) -> bytes:
    sip = pk.StandardSIP(moving=False, x_raw=x, y_raw=0, th_raw=0, lvel_raw=0, rvel_raw=0,
                         battery_dv=125, stall_bumpers=0, control=0, flags=1, compass=0,
                         sonar=((1, 300), (2, 400)), user_io=b"\x00\x05\x00\x00\x00")
    return pk.encode_frame(pk.encode_standard_sip(sip))


def _connected_p2os(t: float = 0.0) -> P2OSProtocol:
    p = P2OSProtocol(robot_params("p2dx"))
    p.start(t)
    for reply in (b"\x00", b"\x01", pk.sync2_reply_payload("R", "Pioneer", "p2dx")):
        p.receive_data(pk.encode_frame(reply), t)
    p.data_to_send()
    drain_events(p)
    return p


def _p2os_junk(rng) -> bytes:
    n = int(rng.integers(1, pk.MAX_PAYLOAD + 1))
    payload = bytearray(rng.integers(0, 256, n, dtype=np.uint8).tobytes())
    if rng.random() < 0.7:
        payload[0] = 0x30 | int(rng.integers(16))  # a "standard SIP" of random content
    return pk.encode_frame(bytes(payload))


@pytest.mark.parametrize("seed", [1, 2])
def test_p2os_core_survives_hostile_bytes_and_resyncs(seed):
    rng = np.random.default_rng(seed)
    p = _connected_p2os()
    valid = _sip_frame()
    injected, handled, fed, t = _attack(rng, p, valid, b"\xfa\xfb\xc8", _p2os_junk, 1.0)
    assert fed >= 100_000
    assert p.connected  # garbage never ends the session
    payload = valid[3:-2]
    found = sum(1 for h in handled if h == payload)
    assert found >= 0.99 * injected, (found, injected)
    # after the garbage: two valid SIPs at the same pose; the second is ordinary odometry
    t += 1.0
    p.tick(t)
    drain_events(p)
    p.receive_data(_sip_frame(), t)
    p.receive_data(_sip_frame(), t + 0.1)
    evs = [e for e in drain_events(p) if isinstance(e, P2OSEvent.__args__)]
    assert isinstance(evs[-1], Odometry) and evs[-1].raw.x_raw == 0
    st = p.decoder.stats
    assert st.garbage_bytes > 0 and st.checksum_errors > 0 and st.abandoned > 0


def _scan_telegram() -> bytes:
    values = (np.arange(361, dtype=np.uint16) % 800) + 100
    return tg.encode_telegram(bytes((tg.Reply.MEASUREMENTS,)) + tg.encode_measurements(values)
                              + b"\x10", tg.HOST_ADDRESS)


_LMS_REPLIES = [tg.Reply.MEASUREMENTS, tg.Reply.CHANGE_MODE, tg.Reply.VARIANT,
                tg.Reply.CONFIG_GET, tg.Reply.CONFIG_SET, tg.Reply.STATUS]


def _lms_junk(rng) -> bytes:
    cmd = _LMS_REPLIES[int(rng.integers(len(_LMS_REPLIES)))]
    n = int(rng.integers(0, 800))
    body = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
    if cmd == tg.Reply.MEASUREMENTS and n >= 2 and rng.random() < 0.5:
        # a plausible header (count, units) over random or missing values
        count = int(rng.integers(0, 1024))
        body = (count | (int(rng.integers(4)) << 14)).to_bytes(2, "little") + body[2:]
    return tg.encode_telegram(bytes((cmd,)) + body + b"\x10", tg.HOST_ADDRESS)


@pytest.mark.parametrize("seed", [1, 2])
def test_lms200_core_survives_hostile_bytes_and_resyncs(seed):
    rng = np.random.default_rng(seed)
    # no stale restart in the middle: this is about the decoder, not the stream watchdog
    p = LMS200Protocol(baud=38400, resolution_deg=0.5, stale_s=1e9)
    _configure(p)
    drain_events(p)
    assert p.state is State.STREAMING
    valid = _scan_telegram()
    header = bytes((tg.STX, tg.HOST_ADDRESS))
    injected, handled, fed, t = _attack(rng, p, valid, header, _lms_junk, 1.0)
    assert fed >= 100_000
    found = sum(1 for h in handled if isinstance(h, tg.Telegram) and h.encode() == valid)
    assert found >= 0.99 * injected, (found, injected)
    t += 1.0
    p.tick(t)
    drain_events(p)
    if p.state is not State.STREAMING:
        # a checksum-valid random telegram may legitimately have restarted the set-up
        _configure(p, t)
        drain_events(p)
    p.receive_data(valid, t)
    evs = [e for e in drain_events(p) if isinstance(e, LMSEvent.__args__)]
    assert isinstance(evs[-1], Scan) and evs[-1].ranges.shape == (361,)
    st = p.decoder.stats
    assert st.garbage_bytes > 0 and st.crc_errors > 0
