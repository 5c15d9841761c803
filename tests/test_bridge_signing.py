"""MAVLink 2 signing on the link (the hook issue 5 builds on): signed traffic out, unsigned and
wrongly signed traffic in rejected and counted."""

import hashlib
import socket
import time

import pytest

from bridge import BridgeError
from bridge.mavlink import Link, mavlink
from bridge.vehicle import signing_key_from

KEY = hashlib.sha256(b"quake passphrase").digest()


class _Null:
    def write(self, b):
        pass


def _vehicle(key=None):
    mav = mavlink.MAVLink(_Null(), srcSystem=1, srcComponent=1)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
    return mav


def _hb(mav):
    return bytes(mav.heartbeat_encode(2, 12, 1, 0, 4).pack(mav))


@pytest.fixture
def pair():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(2.0)
    link = Link(f"udpout:127.0.0.1:{s.getsockname()[1]}")
    link.setup_signing(KEY)
    link.send_gcs_heartbeat()
    data, addr = s.recvfrom(4096)
    yield link, s, addr, data
    link.close()
    s.close()


def test_outgoing_is_signed(pair):
    _, _, _, data = pair
    assert data[0] == 0xFD and data[2] & 0x01  # incompat flag: signed
    check = mavlink.MAVLink(None)
    check.signing.secret_key = KEY
    assert check.decode(bytearray(data)).get_signed()


def test_signed_accepted_unsigned_and_forged_rejected(pair):
    link, s, addr, _ = pair
    s.sendto(_hb(_vehicle()), addr)  # unsigned
    s.sendto(_hb(_vehicle(hashlib.sha256(b"wrong").digest())), addr)  # wrong key
    with pytest.raises(BridgeError, match="no heartbeat"):
        link.wait_heartbeat(0.3)
    counts = link.signing_counts
    assert counts["rejected"] >= 1 and counts["bad"] >= 1
    assert link.bad_packets >= 2
    s.sendto(_hb(_vehicle(KEY)), addr)
    hb = link.wait_heartbeat(1.0)
    assert hb.get_signed() and link.signing_counts["good"] >= 1


def test_bad_key_and_passphrase():
    link = Link("udpin:127.0.0.1:0".replace(":0", f":{_free()}"))
    try:
        with pytest.raises(BridgeError, match="32 bytes"):
            link.setup_signing(b"short")
    finally:
        link.close()
    assert signing_key_from("quake passphrase") == KEY  # MAVProxy: sha256(passphrase)
    assert signing_key_from(KEY) == KEY


def _free():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


FLY_MISSION = """\
name: signed-vehicle
area: {origin: {lat: 36.2025, lon: 36.1606, alt_m: 90}, cell_m: 10, width: 6, height: 4}
flight: {altitude_m: 15, speed_mps: 50}
truth:
  picture: |
    ....P.
    .##...
    ......
    S.....
  flavour: ardupilot
search: {step_budget: 40}
"""


def test_fly_connect_with_signing_key_from_env(tmp_path, monkeypatch, capsys):
    """``planner fly --connect URL --signing-key-env NAME``: a vehicle that only talks signed
    (here the mock, keyed on its own) is flown signed; the key is in no log, no option."""
    from planner.cli import main
    from planner.mission import parse_mission
    from sim.sitl.server import MockAutopilot

    secret = "vehicle passphrase for the test"
    monkeypatch.setenv("QP_TEST_VEHICLE_KEY", secret)
    m = tmp_path / "m.yaml"
    m.write_text(FLY_MISSION)
    mission = parse_mission(FLY_MISSION, source=str(m))
    mock = MockAutopilot(
        mission.truth_map(),
        mission.geo_frame(),
        flavour="ardupilot",
        instant=True,
        signing_key=signing_key_from(secret),  # MAVProxy's sha256(passphrase)
    )
    mock.start_in_thread()
    logs = tmp_path / "flight"
    try:
        rc = main(
            [
                "fly",
                "--quiet",
                "--mission",
                str(m),
                "--connect",
                mock.url,
                "--arm",
                "--no-kb",
                "--log-dir",
                str(logs),
                "--signing-key-env",
                "QP_TEST_VEHICLE_KEY",
            ]
        )
    finally:
        mock.stop()
    out = capsys.readouterr().out
    assert rc == 0
    import json

    s = json.loads((logs / "summary.json").read_text())
    assert s["steps"] == 40
    sg = s["link"]["signing"]
    assert sg["good"] > 50 and sg["unsigned_accepted"] == 0
    assert "signing" in out
    assert mock.counters.sig_good > 20 and mock.counters.sig_unsigned == 0
    opts = json.loads((logs / "settings.json").read_text())["options"]
    assert opts["signing_key_env"] == "QP_TEST_VEHICLE_KEY"
    for f in logs.iterdir():
        data = f.read_bytes()
        assert secret.encode() not in data and signing_key_from(secret) not in data, f


def test_fly_signing_key_needs_a_vehicle(tmp_path, capsys):
    from planner.cli import main

    m = tmp_path / "m.yaml"
    m.write_text(FLY_MISSION)
    assert main(["fly", "--mission", str(m), "--signing-key-file", str(m)]) != 0
    assert "--connect" in capsys.readouterr().err
