"""Hostile input at the mock: random bytes, and well-framed messages of every type it handles
with random payloads (NaN, infinities, huge numbers, odd ids). Nothing may raise, and no handler
may fail (``rx_errors`` counts handlers that did)."""

from __future__ import annotations

import math
import re
import struct

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bridge.geo import GeoFrame
from sim.sitl.codec import Encoder, spec
from sim.sitl.testing import Harness
from sim.textmap import parse_map

M = parse_map("..P..\n.#...\nS....\n", dynamic=True, move_prob=0.5)
GEO = GeoFrame(47.0, 8.0, 400.0, 10.0, M.width, M.height)
HANDLED = [76, 75, 11, 84, 86, 21, 20, 23, 66, 43, 111, 110, 73, 39, 0]
SENDER = Encoder(255, 190)


def field_offsets(msgid: int) -> dict[str, int]:
    """Byte offset of each wire field: one struct token per field ("72H", "16s", "f")."""
    s = spec(msgid)
    offsets, off = {}, 0
    tokens = re.findall(r"(\d*)([a-zA-Z?])", s.st.format.lstrip("<>=!@"))
    for name, (count, code) in zip(s.wire_names, tokens, strict=True):
        offsets[name] = off
        off += struct.calcsize("<" + count + code)
    return offsets


def frame(msgid: int, payload: bytes, aim: bool) -> bytes:
    s = spec(msgid)
    p = bytearray(payload[: s.size].ljust(s.size, b"\0"))
    if aim:  # address half the messages to us so the handlers run, not just the filters
        offs = field_offsets(msgid)
        for name in ("target_system", "target_component"):
            if name in offs:
                p[offs[name]] = 1
    return SENDER.frame(msgid, s.crc_extra, bytes(p))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.lists(
        st.tuples(st.sampled_from(HANDLED), st.binary(min_size=0, max_size=260), st.booleans()),
        min_size=1,
        max_size=12,
    ),
    st.sampled_from(["px4", "ardupilot"]),
    st.binary(max_size=64),
)
def test_random_messages_never_break_the_mock(msgs, flavour, junk):
    h = Harness(M, GEO, flavour=flavour)
    fly = [
        h.mav.command_long_encode(
            1, 1, 176, 0, 1, 4 if flavour == "ardupilot" else 6, 0, 0, 0, 0, 0
        ),
        h.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
        h.mav.command_long_encode(1, 1, 22, 0, 0, 0, 0, 0, 0, 0, 10),
    ]
    h.setpoint(0, 0, -10)
    for m in fly:
        h.send(m)
    for msgid, payload, aim in msgs:
        h.ap.receive(junk + frame(msgid, payload, aim) + junk, ("127.0.0.1", 1), h.t)
        h.advance(0.05, step=0.05)
    h.take()
    assert h.ap.counters.rx_errors == 0, h.ap.last_error
    ap = h.ap
    assert 0 <= ap.s < M.n_states and not ap.obst[ap.s]
    assert math.isfinite(ap.n) and math.isfinite(ap.e) and math.isfinite(ap.alt)
    assert ap.alt >= 0


F32 = st.floats(width=32, allow_nan=True, allow_infinity=True)
CMDS = [400, 176, 22, 21, 20, 512, 511, 510, 410, 520, 178, 0, 65535]


@settings(max_examples=300, deadline=None)
@given(
    st.lists(
        st.one_of(
            st.tuples(st.just("cmd"), st.sampled_from(CMDS), st.lists(F32, min_size=7, max_size=7)),
            st.tuples(
                st.just("sp"),
                st.sampled_from([1, 7, 8, 9, 0, 21]),
                st.lists(F32, min_size=3, max_size=3),
                st.integers(0, 0xFFFF),
            ),
            st.tuples(st.just("set_mode"), st.integers(0, 255), st.integers(0, 2**32 - 1)),
            st.tuples(st.just("param"), st.sampled_from(["COM_OF_LOSS_T", "WPNAV_SPEED"]), F32),
        ),
        min_size=1,
        max_size=25,
    ),
    st.sampled_from(["px4", "ardupilot"]),
    st.booleans(),
)
def test_random_commands_and_setpoints_keep_the_vehicle_sane(ops, flavour, instant):
    h = Harness(M, GEO, flavour=flavour, instant=instant)
    for op in ops:
        if op[0] == "cmd":
            h.command(op[1], *op[2])
        elif op[0] == "sp":
            x, y, z = op[2]
            h.send(
                h.mav.set_position_target_local_ned_encode(
                    0, 1, 1, op[1], op[3], x, y, z, 0, 0, 0, 0, 0, 0, 0, 0
                )
            )
        elif op[0] == "set_mode":
            h.send(h.mav.set_mode_encode(1, op[1], op[2]))
        else:
            h.send(h.mav.param_set_encode(1, 1, op[1].encode(), op[2], 9))
        h.advance(0.1, step=0.05)
    h.take()
    ap = h.ap
    assert ap.counters.rx_errors == 0, ap.last_error
    assert 0 <= ap.s < M.n_states and not ap.obst[ap.s]
    assert math.isfinite(ap.n) and math.isfinite(ap.e) and math.isfinite(ap.alt) and ap.alt >= 0
    assert ap.speed_mps > 0 and math.isfinite(ap.speed_mps)
