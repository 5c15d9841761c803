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
