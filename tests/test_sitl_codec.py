"""The mock's fast MAVLink 2 codec against pymavlink's reference implementation."""

from __future__ import annotations

import os

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import ardupilotmega as ml  # noqa: E402

from sim.sitl.codec import Counts, Encoder, crc16, decode, parse_frames  # noqa: E402

CASES = [
    ("HEARTBEAT", (2, 12, 29, 0x60000, 4, 3)),
    ("DISTANCE_SENSOR", (1234, 10, 1500, 500, 0, 1, 2, 255)),
    ("OBSTACLE_DISTANCE", (99, 0, list(range(72)), 5, 10, 1500, 5.0, 0.0, 12)),
    ("NAMED_VALUE_INT", (7, b"PATIENT", 2)),
    ("STATUSTEXT", (4, b"target blocked")),
    ("GLOBAL_POSITION_INT", (1, 470000000, 80000000, 410000, 10000, 1, -2, 3, 9000)),
    ("COMMAND_ACK", (400, 0, 0, 0, 255, 190)),
    ("PARAM_VALUE", (b"COM_OF_LOSS_T", 0.5, 9, 12, 3)),
    ("BATTERY_STATUS", (0, 1, 1, 32767, [16800] + [65535] * 9, 50, -1, -1, 100, 0, 1)),
    ("HOME_POSITION", (470000000, 80000000, 400000, 0.0, 0.0, 0.0, [1, 0, 0, 0], 0, 0, 0, 5)),
]


@pytest.mark.parametrize("name,args", CASES)
def test_frames_are_byte_identical_to_pymavlink(name, args):
    ref = ml.MAVLink(None, srcSystem=1, srcComponent=1)
    ref.seq = 17
    cls = ml.mavlink_map[ml.__dict__[f"MAVLINK_MSG_ID_{name}"]]
    want = cls(*args).pack(ref)
    enc = Encoder(1, 1)
    enc.seq = 17
    got = enc.msg(name, *args)
    assert got == want
    back = decode(parse_frames(got)[0])
    assert back.get_type() == name


def test_crc_matches_the_reference():
    from pymavlink.generator.mavcrc import x25crc_slow

    data = bytes(range(256)) * 3
    assert crc16(data) == x25crc_slow(data).crc


def test_parser_handles_v1_truncation_garbage_and_flags():
    mav1 = ml.MAVLink(None, 255, 190)
    v2 = ml.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav1)
    v1 = ml.MAVLink_command_long_message(1, 1, 22, 0, 0, 0, 0, 0, 0, 0, 10).pack(
        mav1, force_mavlink1=True
    )
    bad_flag = bytearray(v2)
    bad_flag[2] = 0x02  # an incompat flag nobody knows: drop the frame
    c = Counts()
    frames = parse_frames(b"\x00junk" + v2 + bytes(bad_flag) + v1 + v2[:7], c)
    msgs = [decode(f) for f in frames]
    assert [(m.command, m.param7) for m in msgs] == [(400, 0.0), (22, 10.0)]
    assert msgs[0].param1 == 1.0 and frames[0].sysid == 255 and frames[0].compid == 190
    assert c.garbage >= 5 and c.unknown == 1 and c.frames == 2
    assert len(v2) < 12 + 33  # MAVLink 2 truncated the trailing zero bytes


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=80), st.binary(max_size=80), st.integers(0, 255))
def test_good_frames_survive_any_garbage_around_them(before, after, seq):
    enc = Encoder(255, 190)
    enc.seq = seq
    good = enc.msg("COMMAND_LONG", 1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    frames = parse_frames(before + good + after)
    assert any(f.raw == good for f in frames)
