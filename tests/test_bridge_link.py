"""The link over byte streams (TCP both ways) and UDP out: frames split across reads, logging."""

import socket
import threading
import time

from bridge.mavlink import Link, mavlink
from bridge.tlog import TlogWriter, read_tlog


class _Null:
    def write(self, b):
        pass


def _hb_bytes(n=3):
    mav = mavlink.MAVLink(_Null(), srcSystem=1, srcComponent=1)
    return b"".join(bytes(mav.heartbeat_encode(2, 3, 1, 4, 4).pack(mav)) for _ in range(n))


def _dribble(sock, data):
    # one byte at a time: every frame is split across reads
    for i in range(len(data)):
        sock.sendall(data[i : i + 1])
        time.sleep(0.001)


def test_tcp_client_frames_split_across_reads(tmp_path):
    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    port = srv.getsockname()[1]
    got = []

    def serve():
        c, _ = srv.accept()
        _dribble(c, _hb_bytes())
        got.append(c.recv(4096))  # our GCS heartbeat
        time.sleep(0.3)
        c.close()

    th = threading.Thread(target=serve, daemon=True)
    th.start()
    log = tmp_path / "t.tlog"
    w = TlogWriter(log)
    link = Link(f"tcp:127.0.0.1:{port}", tlog=w)
    try:
        hb = link.wait_heartbeat(3.0)
        assert hb.autopilot == 3 and link.vehicle_sysid == 1
    finally:
        th.join()
        link.close()
        w.close()
        srv.close()
    assert got and got[0][0] == 0xFD  # MAVLink 2 from us
    recs = list(read_tlog(log))
    assert {r.direction for r in recs} == {"in", "out"}


def test_tcpin_server():
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    link = Link(f"tcpin:127.0.0.1:{port}")
    try:

        def client():
            time.sleep(0.1)
            c = socket.create_connection(("127.0.0.1", port))
            _dribble(c, _hb_bytes())
            time.sleep(0.3)
            c.close()

        th = threading.Thread(target=client, daemon=True)
        th.start()
        assert link.wait_heartbeat(3.0).get_srcSystem() == 1
        th.join()
    finally:
        link.close()


def test_udpout_speaks_first():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(2.0)
    port = s.getsockname()[1]
    link = Link(f"udpout:127.0.0.1:{port}")
    try:

        def vehicle():
            data, addr = s.recvfrom(4096)  # the GCS heartbeat tells us where the bridge is
            assert data[0] == 0xFD and data[5] == 255 and data[6] == 190
            s.sendto(_hb_bytes(1), addr)

        th = threading.Thread(target=vehicle, daemon=True)
        th.start()
        hb = link.wait_heartbeat(3.0)
        assert hb.get_srcComponent() == 1
        th.join()
    finally:
        link.close()
        s.close()
