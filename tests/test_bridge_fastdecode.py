"""bridge.fastdecode gives exactly what pymavlink's decode gives, for every message type."""

import random

import pytest

from bridge.fastdecode import DatagramDecoder
from bridge.mavlink import mavlink


class _Null:
    def write(self, b):
        pass


_INT_BITS = {
    "uint8_t": 8,
    "int8_t": 8,
    "uint16_t": 16,
    "int16_t": 16,
    "uint32_t": 32,
    "int32_t": 32,
    "uint64_t": 64,
    "int64_t": 64,
}


def _random_message(cls, rng):
    args = []
    for name in cls.fieldnames:
        t = cls.fieldtypes[cls.fieldnames.index(name)]
        n = cls.array_lengths[cls.ordered_fieldnames.index(name)]

        def one(t=t):
            if t in ("float", "double"):
                return rng.choice([0.0, rng.uniform(-1e3, 1e3)])
            bits = _INT_BITS[t]
            if t.startswith("u"):
                return rng.choice([0, rng.randrange(2**bits)])
            return rng.choice([0, rng.randrange(-(2 ** (bits - 1)), 2 ** (bits - 1))])

        if t == "char":
            k = rng.randrange(0, max(n, 1) + 1) if n else 1
            args.append(bytes(rng.choice(b"ABCxyz") for _ in range(k)))
        elif n:
            args.append([one() for _ in range(n)])
        else:
            args.append(one())
    return cls(*args)


def _same(a, b):
    assert a.get_type() == b.get_type()
    assert a.to_dict() == b.to_dict()
    assert a.get_msgbuf() == b.get_msgbuf()
    assert a.get_header().__dict__ == b.get_header().__dict__
    assert a._payload == b._payload and a._crc == b._crc


def test_every_message_type_matches_pymavlink():
    rng = random.Random(7)
    enc = mavlink.MAVLink(_Null(), 7, 9)
    ref = mavlink.MAVLink(None)
    fast = DatagramDecoder(mavlink.MAVLink(None), mavlink)
    tested = 0
    for cls in mavlink.mavlink_map.values():
        for _ in range(2):
            try:
                buf = bytes(_random_message(cls, rng).pack(enc))
            except Exception:
                continue  # a field combination the dialect cannot pack
            (got,) = fast.decode(buf)
            _same(ref.decode(bytearray(buf)), got)
            tested += 1
    assert tested > 300


def _burst():
    e = mavlink.MAVLink(_Null(), 1, 1)
    return [
        bytes(m.pack(e))
        for m in (
            e.distance_sensor_encode(0, 10, 1500, 500, 0, 0, 0, 0),
            e.obstacle_distance_encode(0, 0, [1501] * 72, 5, 10, 1500, 5.0, 0.0, 12),
            e.local_position_ned_encode(0, 1.0, 2.0, -20.0, 0, 0, 0),
        )
    ]


def test_datagram_of_many_frames_and_damage():
    frames = _burst()
    fast = DatagramDecoder(mavlink.MAVLink(None), mavlink)
    assert [m.get_type() for m in fast.decode(b"".join(frames))] == [
        "DISTANCE_SENSOR",
        "OBSTACLE_DISTANCE",
        "LOCAL_POSITION_NED",
    ]
    bad = bytearray(frames[0])
    bad[12] ^= 0x55
    got = fast.decode(bytes(bad) + frames[2])
    assert [m.get_type() for m in got] == ["BAD_DATA", "LOCAL_POSITION_NED"]
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    fast = DatagramDecoder(parser, mavlink)
    got = fast.decode(frames[2] + b"\x01\x02garbage" + frames[0][:7])  # garbage, then a cut frame
    assert got[0].get_type() == "LOCAL_POSITION_NED"
    assert len(got) >= 2 and all(m.get_type() == "BAD_DATA" for m in got[1:])
    assert parser.buf_len() == 0  # nothing left over to spoil the next datagram
    assert [m.get_type() for m in fast.decode(frames[2])] == ["LOCAL_POSITION_NED"]


def test_mavlink1_and_signed_frames():
    v1 = mavlink.MAVLink(_Null(), 1, 1)
    buf1 = bytes(v1.heartbeat_encode(2, 12, 0, 0, 3).pack(v1, force_mavlink1=True))
    parser = mavlink.MAVLink(None)
    (m,) = DatagramDecoder(parser, mavlink).decode(buf1)
    assert m.get_type() == "HEARTBEAT" and m.autopilot == 12
    key = bytes(range(32))
    signer = mavlink.MAVLink(_Null(), 1, 1)
    signer.signing.secret_key = key
    signer.signing.sign_outgoing = True
    signer.signing.timestamp = 10**11
    signed = bytes(signer.heartbeat_encode(2, 12, 0, 0, 3).pack(signer))
    # no key here: accepted unchecked, as pymavlink does
    (m,) = DatagramDecoder(mavlink.MAVLink(None), mavlink).decode(signed)
    assert m.get_type() == "HEARTBEAT"
    # a key: the signature is checked by pymavlink (a wrong key -> BAD_DATA)
    checker = mavlink.MAVLink(None)
    checker.robust_parsing = True
    checker.signing.secret_key = key
    (m,) = DatagramDecoder(checker, mavlink).decode(signed)
    assert m.get_type() == "HEARTBEAT" and m.get_signed()
    wrong = mavlink.MAVLink(None)
    wrong.signing.secret_key = bytes(32)
    (m,) = DatagramDecoder(wrong, mavlink).decode(signed)
    assert m.get_type() == "BAD_DATA"


@pytest.mark.parametrize("seed", range(5))
def test_random_bytes_never_raise(seed):
    rng = random.Random(seed)
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    fast = DatagramDecoder(parser, mavlink)
    frames = _burst()
    for _ in range(200):
        data = bytearray(b"".join(rng.sample(frames, k=rng.randrange(1, 4))))
        for _ in range(rng.randrange(0, 4)):
            data[rng.randrange(len(data))] = rng.randrange(256)
        fast.decode(bytes(data))
        assert parser.buf_len() == 0
