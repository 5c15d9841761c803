"""The .tlog writer and reader: both directions, truncated/corrupt tails, mavlogdump.py."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from bridge.mavlink import mavlink
from bridge.tlog import IN, OUT, TlogWriter, read_tlog

MAVLOGDUMP = Path(sys.executable).parent / "mavlogdump.py"


class _Null:
    def write(self, b):
        pass


def _packets():
    gcs = mavlink.MAVLink(_Null(), srcSystem=255, srcComponent=190)
    veh = mavlink.MAVLink(_Null(), srcSystem=1, srcComponent=1)
    det = mavlink.MAVLink(_Null(), srcSystem=1, srcComponent=191)
    return [
        ("out", gcs.heartbeat_encode(6, 8, 0, 0, 4).pack(gcs)),
        ("in", veh.heartbeat_encode(2, 12, 129, 0x60000, 4).pack(veh)),
        (
            "out",
            gcs.set_position_target_local_ned_encode(
                5, 1, 1, 1, 0x9F8, 10.0, 20.0, -30.0, 0, 0, 0, 0, 0, 0, 0.5, 0
            ).pack(gcs),
        ),
        ("in", veh.local_position_ned_encode(6, 10.0, 20.0, -30.0, 0, 0, 0).pack(veh)),
        ("in", det.named_value_int_encode(7, b"PATIENT", 2).pack(det)),
        (
            "in",
            veh.obstacle_distance_encode(0, 0, [65535] * 72, 5, 10, 1500, 0.0, 0.0, 12).pack(veh),
        ),
    ]


def _write(path):
    pk = _packets()
    with TlogWriter(path) as w:
        for i, (_, buf) in enumerate(pk):
            w.write(buf, t_us=1_700_000_000_000_000 + i * 1000)
    return pk


def test_round_trip_and_direction(tmp_path):
    p = tmp_path / "f.tlog"
    pk = _write(p)
    r = read_tlog(p)
    recs = list(r)
    assert r.error is None and r.error_offset is None
    assert [x.direction for x in recs] == [d for d, _ in pk]
    assert [x.msg.get_type() for x in recs] == [
        "HEARTBEAT",
        "HEARTBEAT",
        "SET_POSITION_TARGET_LOCAL_NED",
        "LOCAL_POSITION_NED",
        "NAMED_VALUE_INT",
        "OBSTACLE_DISTANCE",
    ]
    assert recs[4].msg.name == "PATIENT" and recs[4].msg.value == 2
    assert recs[1].timestamp_us == 1_700_000_000_001_000
    t, direction, msg = recs[2]
    assert t == pytest.approx(1_700_000_000.002) and direction == OUT
    assert msg.x == 10.0
    assert recs[0].offset == 0 and recs[1].offset == 8 + len(pk[0][1])
    assert os.path.getsize(p) == sum(8 + len(b) for _, b in pk)


def test_own_system_override(tmp_path):
    p = tmp_path / "f.tlog"
    _write(p)
    dirs = [r.direction for r in read_tlog(p, own_system=1)]
    assert dirs[0] == IN and dirs[1] == OUT


def test_truncated_tail(tmp_path):
    p = tmp_path / "f.tlog"
    pk = _write(p)
    full = p.read_bytes()
    last_start = len(full) - (8 + len(pk[-1][1]))
    for cut in (1, 5, 9, 20):
        p.write_bytes(full[: len(full) - cut])
        r = read_tlog(p)
        recs = list(r)
        assert len(recs) == len(pk) - 1
        assert r.error_offset == last_start
        assert f"at byte {last_start}" in r.error and "truncated" in r.error


def test_corrupt_record(tmp_path):
    p = tmp_path / "f.tlog"
    pk = _write(p)
    data = bytearray(p.read_bytes())
    third = 8 + len(pk[0][1]) + 8 + len(pk[1][1])
    data[third + 8 + 12] ^= 0xFF  # a payload byte of the setpoint: CRC fails
    p.write_bytes(bytes(data))
    r = read_tlog(p)
    assert len(list(r)) == 2
    assert r.error_offset == third and "corrupt" in r.error
    data[third + 8] = 0x00  # not a start byte
    p.write_bytes(bytes(data))
    r = read_tlog(p)
    assert len(list(r)) == 2 and "start byte" in r.error


def test_writer_survives_kill(tmp_path):
    # records reach the OS immediately: a SIGKILLed writer loses nothing it logged
    p = tmp_path / "k.tlog"
    code = (
        "import os, signal\n"
        "from bridge.tlog import TlogWriter\n"
        "from tests.test_tlog import _packets\n"
        f"w = TlogWriter({str(p)!r})\n"
        "for _, b in _packets(): w.write(b)\n"
        "os.kill(os.getpid(), signal.SIGKILL)\n"
    )
    subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).parents[1], check=False)
    assert len(list(read_tlog(p))) == len(_packets())


def test_append(tmp_path):
    p = tmp_path / "a.tlog"
    _write(p)
    with TlogWriter(p, append=True) as w:
        w.write(_packets()[0][1])
    assert len(list(read_tlog(p))) == len(_packets()) + 1


@pytest.mark.skipif(not MAVLOGDUMP.exists(), reason="mavlogdump.py not installed")
def test_mavlogdump_reads_it(tmp_path):
    p = tmp_path / "d.tlog"
    _write(p)
    env = dict(os.environ, MAVLINK20="1")
    out = subprocess.run(
        [sys.executable, str(MAVLOGDUMP), str(p)],
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    for name in (
        "HEARTBEAT",
        "SET_POSITION_TARGET_LOCAL_NED",
        "LOCAL_POSITION_NED",
        "NAMED_VALUE_INT",
        "OBSTACLE_DISTANCE",
    ):
        assert name in out.stdout
    assert "PATIENT" in out.stdout
