"""MAVLink 2 signing in the mock (sim.sitl.signing): outgoing frames signed; unsigned, wrongly
signed, replayed and stale incoming frames rejected and counted (0 accepted); a forged future
timestamp does not poison a stream; SETUP_SIGNING; keys from files and the environment; a
signed pymavlink client flies over UDP while an attacker's packets are all rejected."""

from __future__ import annotations

import argparse
import hashlib
import os
import socket
import struct
import subprocess
import sys
import time

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as ml  # noqa: E402

from bridge.geo import GeoFrame  # noqa: E402
from planner.cli import sitl as cli  # noqa: E402
from sim.sitl import MockAutopilot  # noqa: E402
from sim.sitl.signing import EPOCH_2015, Signing, key_from_text, load_key  # noqa: E402
from sim.sitl.testing import Harness  # noqa: E402
from sim.textmap import parse_map  # noqa: E402

PICTURE = """
....P
.##..
.#...
S....
"""
KEY = hashlib.sha256(b"quake passphrase").digest()
WRONG = hashlib.sha256(b"not the passphrase").digest()
CELL = 10.0


@pytest.fixture(scope="module")
def world():
    m = parse_map(PICTURE)
    return m, GeoFrame(47.0, 8.0, 400.0, CELL, m.width, m.height)


def gcs(key: bytes | None, ts_offset_s: float = 0.0, link_id: int = 0) -> ml.MAVLink:
    mav = ml.MAVLink(None, srcSystem=255, srcComponent=190)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = link_id
        mav.signing.timestamp = int((time.time() + ts_offset_s - EPOCH_2015) * 1e5)
    return mav


def arm(mav: ml.MAVLink) -> bytes:
    return bytes(mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav))


def signed_harness(world, **kw) -> Harness:
    return Harness(*world, flavour="ardupilot", signing_key=KEY, **kw)


def test_outgoing_frames_are_signed_with_the_key(world):
    h = signed_harness(world)
    h.advance(0.01)
    box = [f for f, _ in h.ap.outbox]
    assert box and all(f[2] & 0x01 for f in box)
    check = ml.MAVLink(None)
    check.signing.secret_key = KEY
    for f in box:
        m = check.decode(bytearray(f))
        assert m.get_signed()
    assert check.signing.badsig_count == 0 and check.signing.goodsig_count == len(box)
    wrong = ml.MAVLink(None)
    wrong.signing.secret_key = WRONG
    wrong.robust_parsing = True
    with pytest.raises(Exception):  # noqa: B017 - pymavlink raises MAVError on a bad signature
        wrong.decode(bytearray(box[0]))


def test_signed_command_accepted_others_rejected_and_counted(world):
    h = signed_harness(world)
    c = h.ap.counters
    h.command(176, 1, 4)  # the harness's client is unsigned: rejected
    assert h.ap.mode == "STABILIZE" and c.commands == 0 and c.sig_unsigned == 1
    h.ap.receive(arm(gcs(WRONG)), None, h.t)  # wrong key
    assert c.sig_bad == 1 and not h.ap.armed and c.commands == 0
    good = gcs(KEY)
    pkt = bytes(good.command_long_encode(1, 1, 176, 0, 1, 4, 0, 0, 0, 0, 0).pack(good))
    assert h.ap.receive(pkt, None, h.t) == 1
    assert h.ap.mode == "GUIDED" and c.sig_good == 1 and c.commands == 1
    # replay: the same bytes again, and an older packet of the same stream
    old = bytes(good.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(good))
    newer = arm(good)
    assert h.ap.receive(pkt, None, h.t) == 0 and c.sig_replay == 1
    assert h.ap.receive(newer, None, h.t) == 1 and h.ap.armed
    h.command(400, 0)  # an unsigned disarm: refused
    assert h.ap.armed
    assert h.ap.receive(old, None, h.t) == 0 and c.sig_replay == 2
    assert c.commands == 2  # only the two genuine ones


def test_setpoints_unsigned_or_forged_are_never_acted_on(world):
    h = signed_harness(world)
    good = gcs(KEY)
    for cmd in ((176, 1, 4), (400, 1), (22, 0, 0, 0, 0, 0, 0, 10.0)):
        p = list(cmd[1:]) + [0.0] * (7 - len(cmd) + 1)
        h.ap.receive(bytes(good.command_long_encode(1, 1, cmd[0], 0, *p).pack(good)), None, h.t)
    assert h.ap.armed and h.ap.alt == 10.0
    bad = gcs(WRONG)
    for mav in (ml.MAVLink(None, srcSystem=255, srcComponent=190), bad):
        sp = mav.set_position_target_local_ned_encode(
            0, 1, 1, 1, 0xDF8, 0, CELL, -10, 0, 0, 0, 0, 0, 0, 0, 0
        )
        h.ap.receive(bytes(sp.pack(mav)), None, h.t)
    c = h.ap.counters
    assert c.setpoints_received == 0 and h.ap.cell() == (0, 0)
    assert c.sig_unsigned == 1 and c.sig_bad == 1
    sp = good.set_position_target_local_ned_encode(
        0, 1, 1, 1, 0xDF8, 0, CELL, -10, 0, 0, 0, 0, 0, 0, 0, 0
    )
    h.ap.receive(bytes(sp.pack(good)), None, h.t)
    assert h.ap.cell() == (1, 0) and c.setpoints_accepted == 1


def test_stale_new_stream_rejected(world):
    h = signed_harness(world)
    old = gcs(KEY, ts_offset_s=-120.0)  # two minutes behind: a recorded packet
    assert h.ap.receive(arm(old), None, h.t) == 0
    assert h.ap.counters.sig_stale == 1 and not h.ap.armed
    recent = gcs(KEY, ts_offset_s=-30.0, link_id=3)  # within the minute: fine
    h.command(176, 1, 4)
    h.ap.receive(
        bytes(recent.command_long_encode(1, 1, 176, 0, 1, 4, 0, 0, 0, 0, 0).pack(recent)),
        None,
        h.t,
    )
    assert h.ap.mode == "GUIDED"


def test_forged_future_timestamp_does_not_poison_the_stream(world):
    """pymavlink stores a stream's timestamp before checking the signature; the mock must not."""
    h = signed_harness(world)
    forged = gcs(WRONG, ts_offset_s=3600.0)  # same stream (link 0, 255, 190), an hour ahead
    assert h.ap.receive(arm(forged), None, h.t) == 0
    good = gcs(KEY)
    pkt = bytes(good.command_long_encode(1, 1, 176, 0, 1, 4, 0, 0, 0, 0, 0).pack(good))
    assert h.ap.receive(pkt, None, h.t) == 1 and h.ap.mode == "GUIDED"
    # the same attack against pymavlink's own receiver does poison it (why we verify first)
    rx = ml.MAVLink(None)
    rx.signing.secret_key = KEY
    rx.robust_parsing = True
    rx.parse_buffer(arm(gcs(WRONG, ts_offset_s=3600.0)))
    rx.parse_buffer(arm(gcs(KEY)))
    assert rx.signing.goodsig_count == 0


def test_radio_status_passes_unsigned(world):
    h = signed_harness(world)
    mav = ml.MAVLink(None, srcSystem=51, srcComponent=68)
    assert h.ap.receive(bytes(mav.radio_status_encode(1, 1, 1, 1, 1, 1, 1).pack(mav))) == 1
    assert h.ap.counters.sig_unsigned_allowed == 1


def _setup(mav: ml.MAVLink, key: bytes, ts: int = 0) -> bytes:
    ts = ts or int((time.time() - EPOCH_2015) * 1e5)
    return bytes(mav.setup_signing_encode(1, 1, list(key), ts).pack(mav))


def test_setup_signing_provisions_rotates_and_disables(world):
    h = Harness(*world, flavour="ardupilot")
    c = h.ap.counters
    assert not h.ap.signing.active
    h.ap.receive(_setup(ml.MAVLink(None, srcSystem=255, srcComponent=190), KEY), None, h.t)
    assert h.ap.signing.active and c.signing_setups == 1
    assert h.ap.outbox and all(f[2] & 1 for f, _ in h.ap.outbox)  # signed from now on
    msgs = h.take()
    assert "Signing: key set" in [m.text for m in h.of(msgs, "STATUSTEXT")]
    # now an unsigned or forged rotation is refused, like any unsigned message
    h.ap.receive(_setup(ml.MAVLink(None, srcSystem=255, srcComponent=190), WRONG), None, h.t)
    h.ap.receive(_setup(gcs(WRONG), WRONG), None, h.t)
    assert c.signing_setups_refused == 2 and c.signing_setups == 1
    good = gcs(KEY)
    h.ap.receive(arm(good), None, h.t)
    assert c.sig_good == 1
    # a signed rotation to a new key works; the old key then fails
    h.ap.receive(_setup(good, WRONG), None, h.t)
    assert c.signing_setups == 2
    h.ap.receive(arm(gcs(KEY)), None, h.t)
    assert c.sig_bad == 2  # the forged rotation above, and this one
    # all-zero key and timestamp 0, signed with the current key: signing off
    zero = gcs(WRONG)
    h.ap.receive(bytes(zero.setup_signing_encode(1, 1, [0] * 32, 0).pack(zero)), None, h.t)
    assert not h.ap.signing.active
    h.take()
    h.advance(1.1)
    assert h.ap.outbox and not any(f[2] & 1 for f, _ in h.ap.outbox)


def test_setup_signing_can_be_refused(world):
    h = Harness(*world, flavour="px4", signing_setup=False)
    h.ap.receive(_setup(ml.MAVLink(None, srcSystem=255, srcComponent=190), KEY), None, h.t)
    assert not h.ap.signing.active and h.ap.counters.signing_setups_refused == 1


def test_key_files_and_environment(tmp_path, monkeypatch):
    (tmp_path / "hex").write_text(KEY.hex() + "\n")
    (tmp_path / "pass").write_text("quake passphrase\n")
    raw = bytes(range(200, 232))
    (tmp_path / "raw").write_bytes(raw)
    assert load_key(tmp_path / "hex") == KEY
    assert load_key(tmp_path / "pass") == KEY  # MAVProxy: sha256(passphrase)
    assert load_key(tmp_path / "raw") == raw
    assert key_from_text("quake passphrase") == KEY
    monkeypatch.setenv("QUAKE_SIGNING_KEY", "quake passphrase")
    assert load_key() == KEY
    monkeypatch.setenv("MY_KEY", KEY.hex())
    assert load_key(env="MY_KEY") == KEY
    with pytest.raises(ValueError, match="NOPE is not set"):
        load_key(env="NOPE")
    with pytest.raises(ValueError, match="missing"):
        load_key(tmp_path / "missing")
    (tmp_path / "empty").write_text("\n")
    with pytest.raises(ValueError, match="empty") as ei:
        load_key(tmp_path / "empty")
    assert "quake" not in str(ei.value)
    s = Signing(KEY)
    assert KEY.hex() not in repr(s) and str(KEY) not in repr(s)


def test_cli_has_no_key_option_and_never_prints_the_key(tmp_path, world):
    p = argparse.ArgumentParser()
    cli.add_parser(p.add_subparsers())
    opts = {
        o
        for a in p._subparsers._group_actions[0].choices["sitl"]._actions
        for o in a.option_strings
    }  # noqa: SLF001
    assert "--signing-key" not in opts and "--signing-key-file" in opts
    kf = tmp_path / "key"
    kf.write_text("quake passphrase\n")
    (tmp_path / "m.txt").write_text(PICTURE)
    out = subprocess.run(
        [sys.executable, "-m", "planner", "sitl", "--map", str(tmp_path / "m.txt"), "--bind",
         "127.0.0.1:0", "--duration", "0.5", "--quiet", "--signing-key-file", str(kf)],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    text = out.stdout + out.stderr
    assert out.returncode == 0, text
    assert "signing on" in text and "signing:" in text
    assert KEY.hex() not in text and "quake passphrase" not in text


# ------------------------------------------------------------------------------ over UDP


def _recv_ack(c: mavutil.mavfile, command: int, timeout: float = 3.0) -> int:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = c.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
        if m is not None and m.command == command:
            return m.result
    raise AssertionError(f"no ack for {command}")


def test_signed_pymavlink_client_flies_and_attacks_are_rejected(world):
    mk = MockAutopilot(*world, flavour="ardupilot", signing_key=KEY)
    mk.start_in_thread()
    c = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{mk.port}", source_system=255, source_component=190
    )
    atk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # replays a captured packet
    atk2 = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # unsigned and forged only
    try:
        c.setup_signing(KEY, sign_outgoing=True)
        c.mav.heartbeat_send(6, 8, 0, 0, 0)
        hb = c.wait_heartbeat(timeout=3)
        assert hb is not None and hb.get_signed()
        for cmd, p in ((176, (1, 4)), (400, (1,)), (22, (0, 0, 0, 0, 0, 0, 10.0))):
            pp = list(p) + [0.0] * (7 - len(p))
            c.mav.command_long_send(1, 1, cmd, 0, *pp)
            assert _recv_ack(c, cmd) == 0
        ctr = mk.counters
        base_cmds, base_sp = ctr.commands, ctr.setpoints_received
        # the attacker: unsigned, wrong key, and a replay of a genuine signed packet
        plain = ml.MAVLink(None, srcSystem=255, srcComponent=190)
        forged = gcs(WRONG)
        genuine = gcs(KEY, link_id=7)
        captured = bytes(
            genuine.set_position_target_local_ned_encode(
                0, 1, 1, 1, 0xDF8, 0, 4 * CELL, -10, 0, 0, 0, 0, 0, 0, 0, 0
            ).pack(genuine)
        )
        c.mav.heartbeat_send(6, 8, 0, 0, 0)
        attacks = 0
        for mav in (plain, forged):
            for _ in range(5):
                atk2.sendto(
                    bytes(mav.command_long_encode(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0).pack(mav)),
                    ("127.0.0.1", mk.port),
                )
                atk2.sendto(
                    bytes(
                        mav.set_position_target_local_ned_encode(
                            0, 1, 1, 1, 0xDF8, 0, 4 * CELL, -10, 0, 0, 0, 0, 0, 0, 0, 0
                        ).pack(mav)
                    ),
                    ("127.0.0.1", mk.port),
                )
                attacks += 2
        # the genuine packet once (it flies), then replayed from the attacker's socket
        atk.sendto(captured, ("127.0.0.1", mk.port))
        time.sleep(0.2)
        moved_to = mk.autopilot.cell()
        c.mav.set_position_target_local_ned_send(
            0, 1, 1, 1, 0xDF8, 0, 0, -10, 0, 0, 0, 0, 0, 0, 0, 0
        )
        time.sleep(0.2)
        for _ in range(5):
            atk.sendto(captured, ("127.0.0.1", mk.port))
        time.sleep(0.3)
        a = mk.autopilot
        assert moved_to == (4, 0)
        assert a.cell() == (0, 0) and a.armed and a.alt == 10.0  # the replays did nothing
        assert ctr.commands == base_cmds  # no forged disarm got through
        assert ctr.setpoints_received == base_sp + 2  # the genuine two only
        assert ctr.sig_unsigned >= 10 and ctr.sig_bad >= 10 and ctr.sig_replay >= 5
        # forged and unsigned senders never become peers (no telemetry for them)
        assert atk2.getsockname()[1] not in {p for _, p in mk.peers}
        assert attacks == 20
    finally:
        atk.close()
        atk2.close()
        c.close()
        mk.stop()


def test_child_process_mock_signs_and_reports_counts(world):
    mk = MockAutopilot(*world, flavour="px4", signing_key=KEY)
    mk.start_in_process()
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.settimeout(2.0)
        plain = ml.MAVLink(None, srcSystem=255, srcComponent=190)
        for _ in range(3):
            s.sendto(arm(plain), ("127.0.0.1", mk.port))
        good = gcs(KEY)
        s.sendto(bytes(good.heartbeat_encode(6, 8, 0, 0, 0).pack(good)), ("127.0.0.1", mk.port))
        data, _ = s.recvfrom(65535)
        assert data[2] & 1  # signed
        assert struct.unpack_from("<B", data, 0)[0] == 0xFD
    finally:
        s.close()
        mk.stop()
    assert mk.counters.sig_unsigned == 3 and mk.counters.sig_good >= 1
