"""Crash recovery (issue 5, item 4): checkpoints and ``planner fly --resume``.

The end-to-end test runs the mock in its own process and the planner in another, kills the
planner with SIGKILL at a random step, resumes, and checks that no step is counted twice, that
the finds are kept, that the result is consistent, and that the logs read across the restart
(our tlog reader, mavlogdump.py, ``replay --verify``)."""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import TEST_PICTURE_YAML, mavlogdump

from planner.cli import main
from planner.errors import UserError
from planner.flight import checkpoint as ck
from planner.flight.decision_log import read_decision_log
from planner.flight.replay import load_flight, verify

MISSION = (
    """\
name: resume
area:
  origin: {lat: 36.2025, lon: 36.1606, alt_m: 90}
  cell_m: 10
  width: 8
  height: 6
flight: {altitude_m: 15, speed_mps: 5}
truth:
"""
    + TEST_PICTURE_YAML
    + """\
  flavour: px4
learner: {name: sarsa_lambda, seed: 3, epsilon: 0.2}
search: {step_budget: 2500, expected_patients: 3}
safety: {max_alt_m: 60}
"""
)


def _snapshot_tree() -> dict:
    return {
        "state": {
            "q": np.arange(24, dtype=np.float64).reshape(6, 4) / 7.0,
            "rng": np.array([1, 2**63, 3, 4], dtype=np.uint64),
            "seg_s": list(range(100)),
            "short": [1, 2, 3],
            "best": [2.0, list(range(40)), [0, 1]],
            "decision": {"q": [0.1, 0.2, 0.3, 0.4], "u": 0.25},
            "done": False,
            "none": None,
        }
    }


def test_checkpoint_round_trip(tmp_path: Path) -> None:
    p = tmp_path / ck.CHECKPOINT
    ck.save(p, _snapshot_tree(), step=17)
    hdr, snap = ck.load(p)
    assert hdr["step"] == 17 and hdr["format"] == ck.FORMAT and hdr["version"] == ck.VERSION
    st = snap["state"]
    want = _snapshot_tree()["state"]
    assert np.array_equal(st["q"], want["q"]) and st["q"].dtype == np.float64
    assert np.array_equal(st["rng"], want["rng"]) and st["rng"].dtype == np.uint64
    assert st["seg_s"] == want["seg_s"] and st["short"] == [1, 2, 3]
    assert st["best"] == [2.0, list(range(40)), [0, 1]]
    assert st["decision"] == want["decision"] and st["done"] is False and st["none"] is None
    assert not (tmp_path / (ck.CHECKPOINT + ".tmp")).exists()


@pytest.mark.parametrize("damage", ["truncate", "flip", "header", "magic", "version", "empty"])
def test_damaged_checkpoint_is_one_line_naming_the_file(tmp_path: Path, damage: str) -> None:
    p = tmp_path / ck.CHECKPOINT
    ck.save(p, _snapshot_tree(), step=3)
    data = bytearray(p.read_bytes())
    if damage == "truncate":
        data = data[: len(data) - 9]
    elif damage == "flip":
        data[-5] ^= 0x40
    elif damage == "header":
        i = data.index(b"\n") + 3
        data[i] = ord("#")
    elif damage == "magic":
        data[:4] = b"XXXX"
    elif damage == "version":
        data[5:6] = b"9"
    else:
        data = bytearray()
    p.write_bytes(bytes(data))
    with pytest.raises(UserError) as ei:
        ck.load(p)
    msg = str(ei.value)
    assert str(p) in msg and "\n" not in msg


def test_flight_state_round_trips_through_a_checkpoint(tmp_path: Path) -> None:
    """A FlightState (explorer learner: the biggest state) -> file -> a fresh state continues
    bit for bit."""
    from test_flight_state import PICTURE, FakeVehicle

    from planner.flight.state import FlightConfig, FlightState, Outcome, make_flight_learner
    from sim.textmap import parse_map

    gm = parse_map(PICTURE, "t")
    cfg = FlightConfig(
        width=gm.width,
        height=gm.height,
        expected_patients=len(gm.patients),
        learner="explorer",
        learner_seed=2,
        step_budget=400,
        strategy="breadth_first",
        leg_steps=30,
    )

    def step(st: FlightState, v: FakeVehicle) -> bool:
        mv = st.next_move()
        if mv is None:
            return False
        out = (
            st.bump_outcome() if st.must_bump(mv) else Outcome.from_vehicle(v.goto_cell(*mv.target))
        )
        st.apply(mv, out)
        return True

    v1, v2 = FakeVehicle(gm), FakeVehicle(gm)
    a = FlightState(cfg, make_flight_learner(cfg))
    a.begin(a.state_of(*v1.sense().cell), v1.sense().neighbours_blocked)
    for _ in range(57):
        step(a, v1)
    ck.save(tmp_path / "c.qpck", {"state": a.snapshot()}, a.step)
    _h, snap = ck.load(tmp_path / "c.qpck")
    b = FlightState(cfg, make_flight_learner(cfg))
    b.restore(snap["state"])
    v2.s = v1.s
    while step(a, v1):
        pass
    while step(b, v2):
        pass
    assert a.summary() == b.summary()
    assert np.array_equal(a.learner.q, b.learner.q)


# ----------------------------------------------------------------------------------------------
# kill -9 and resume, end to end


def _planner(*args: str) -> list[str]:
    return [sys.executable, "-m", "planner", "fly", "--quiet", *args]


def _steps(path: Path) -> list[dict]:
    return [r for r in read_decision_log(path) if r["type"] == "step"]


def _count_steps(path: Path) -> int:
    try:
        with open(path, "rb") as f:
            return f.read().count(b'{"type":"step"')
    except FileNotFoundError:
        return 0


def _run_and_kill(cmd: list[str], log: Path, at_steps: int, env: dict) -> None:
    """Start the planner, SIGKILL it once the decision log holds ``at_steps`` steps."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    deadline = time.monotonic() + 120
    while _count_steps(log) < at_steps:
        assert proc.poll() is None, proc.communicate()[1].decode()[-2000:]
        assert time.monotonic() < deadline, "the flight did not get going"
        time.sleep(0.002)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()


@pytest.mark.parametrize("seed,flavour", [(11, "px4"), (12, "ardupilot")])
def test_kill_9_then_resume(
    tmp_path: Path, seed: int, flavour: str, capsys: pytest.CaptureFixture[str]
) -> None:
    """Two kills: the first resume has no checkpoint (the state is rebuilt from the decision
    log alone), the second a normal one."""
    from bridge.tlog import read_tlog
    from planner.flight.connect import start_mock
    from planner.mission import load_mission

    mfile = tmp_path / "m.yaml"
    mfile.write_text(MISSION.replace("flavour: px4", f"flavour: {flavour}"))
    mission = load_mission(mfile)
    mock, url = start_mock(mission, in_process=True)  # outlives the planner it serves
    logs = tmp_path / "flight"
    dlog = logs / "decisions.jsonl"
    rnd = random.Random(seed)
    k1 = rnd.randrange(150, 900)
    k2 = k1 + rnd.randrange(100, 600)
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    try:
        first = _planner("--mission", str(mfile), "--connect", url, "--arm", "--log-dir", str(logs))
        _run_and_kill(first, dlog, k1, env)
        t_kill = time.time()
        before = _steps(dlog)
        n1 = len(before)
        assert k1 <= n1 < 2500
        found_before = {p: r["step"] for r in before for p in r["found"]}

        # a damaged checkpoint is one clear line naming the file (on a copy of the logs)
        bad = tmp_path / "bad"
        shutil.copytree(logs, bad)
        c = bad / ck.CHECKPOINT
        c.write_bytes(c.read_bytes()[:-7])
        rc = main(["fly", "--quiet", "--resume", str(bad)])
        assert rc == 2

        (logs / ck.CHECKPOINT).unlink()  # resume 1: from the decision log alone
        _run_and_kill(_planner("--resume", str(logs), "--arm"), dlog, k2, env)
        mid = _steps(dlog)
        n2 = len(mid)
        assert n2 >= k2 and mid[:n1] == before
        assert (logs / ck.CHECKPOINT).exists()

        res = subprocess.run(
            _planner("--resume", str(logs), "--arm"),
            capture_output=True,
            text=True,
            env=env,
            timeout=180,
        )
        assert res.returncode == 0, res.stderr[-3000:]
    finally:
        mock.stop()

    recs = list(read_decision_log(logs / "decisions.jsonl"))
    steps = [r for r in recs if r["type"] == "step"]
    # no step counted twice, none missing: 1..N exactly once
    assert [r["step"] for r in steps] == list(range(1, len(steps) + 1))
    resumes = [r for r in recs if r["type"] == "resume"]
    assert len(resumes) == 2
    # nothing logged before a kill was lost: each resume starts right after it
    assert [r["after_step"] for r in resumes] == [n1, n2]
    assert resumes[0]["from_checkpoint_step"] == 0 and resumes[0]["replayed_from_log"] == n1
    assert 0 < resumes[1]["from_checkpoint_step"] <= n2
    assert steps[:n1] == before and steps[:n2] == mid
    s = json.loads((logs / "summary.json").read_text())
    assert s["steps"] == len(steps) and s["end_reason"] in ("budget", "all_found")
    assert s["link"]["resumes"] == 2
    final_found = {int(p): v for p, v in s["found"].items()}
    for p, st in found_before.items():
        assert final_found[p] == st  # finds kept, with the step they were made at
    assert sum(len(r["found"]) for r in steps) == s["patients_found"]

    # the tlog reads straight across the restart (ours and mavlogdump.py)
    reader = read_tlog(logs / "flight.tlog")
    stamps = [r.timestamp for r in reader]
    assert reader.error is None and len(stamps) > 100
    after = [t for t in stamps if t > t_kill]
    assert len(after) > 100  # the resumed run logs into the same file
    dump = mavlogdump(logs / "flight.tlog", "HEARTBEAT", timeout=120)
    assert dump.returncode == 0 and dump.stdout.count("HEARTBEAT") > 2
    # and the whole flight re-runs to the same decisions, across the resumes
    v = verify(load_flight(logs))
    assert v.identical, v.message()
    assert main(["replay", str(logs), "--no-png"]) == 0
    assert "2 resumes" in capsys.readouterr().out


def test_resume_refusals(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["fly", "--resume", str(tmp_path)]) == 2
    assert "decisions.jsonl" in capsys.readouterr().err
    assert main(["fly", "--resume", str(tmp_path), "--seed", "3"]) == 2
    assert "--seed" in capsys.readouterr().err
    assert main(["fly"]) == 2
    assert "--mission" in capsys.readouterr().err


# -- damaged headers (fuzz/crashes, fixed): checked before anything is allocated; the header is
# -- covered by its own checksum since format version 2, and version 1 files are still read


def _split(data: bytes) -> tuple[dict, bytes]:
    _first, _, rest = data.partition(b"\n")
    line, _, body = rest.partition(b"\n")
    return json.loads(line), body


def _join(version: int, header: dict, body: bytes, reseal: bool = True) -> bytes:
    import hashlib

    if reseal:
        header = dict(header, body_bytes=len(body), sha256=hashlib.sha256(body).hexdigest())
    return f"QPCK {version}\n".encode() + json.dumps(header).encode() + b"\n" + body


def _v1(data: bytes) -> bytes:
    """What version 1 wrote: the same, without header_sha256."""
    header, body = _split(data)
    del header["header_sha256"]
    header["version"] = 1
    return _join(1, header, body)


def _load_error(data: bytes, *fragments: str) -> str:
    with pytest.raises(UserError) as ei:
        ck.loads(data, "ck.qpck")
    msg = str(ei.value)
    assert msg.startswith("ck.qpck: checkpoint: ") and "\n" not in msg, msg
    for frag in fragments:
        assert frag in msg, msg
    return msg


def test_version_1_checkpoints_are_still_read() -> None:
    new = ck.dumps(_snapshot_tree(), step=5)
    hdr, snap = ck.loads(_v1(new))
    assert hdr["version"] == 1 and hdr["step"] == 5
    assert np.array_equal(snap["state"]["q"], _snapshot_tree()["state"]["q"])
    assert ck.VERSION == 2 and ck.loads(new)[0]["version"] == 2


@pytest.mark.parametrize(
    "arrays_0, fragment",
    [
        # the fuzzer's reproducer: OverflowError from np.prod on a huge shape
        ({"shape": [10**110, 4]}, "arrays[0].shape [1000"),
        ({"shape": [-3, 4]}, "arrays[0].shape [-3, 4]"),
        ({"shape": [True, 4]}, "arrays[0].shape"),
        ({"shape": [3.0, 4]}, "arrays[0].shape"),
        ({"shape": [1] * 40}, "arrays[0].shape"),
        ({"shape": "34"}, "arrays[0].shape '34'"),
        ({"shape": [4, 4]}, "arrays[1].offset"),  # the next array is not where it says
        ({"shape": [2, 4]}, "arrays[1].offset"),
        ({"offset": 3}, "arrays[0].offset 3"),
        ({"offset": 10**30}, "arrays[0].offset"),
        ({"dtype": "<U8"}, "arrays[0].dtype '<U8'"),
        ({"dtype": None}, "arrays[0].dtype None"),
    ],
)
def test_damaged_array_header_is_one_line(arrays_0: dict, fragment: str) -> None:
    header, body = _split(_v1(ck.dumps(_snapshot_tree(), step=5)))
    header["arrays"][0].update(arrays_0)
    _load_error(_join(1, header, body), "damaged header", fragment)
    # version 2: the header checksum sees it first (a resealed body does not hide it)
    header2, body2 = _split(ck.dumps(_snapshot_tree(), step=5))
    header2["arrays"][0].update(arrays_0)
    _load_error(_join(2, header2, body2), "header checksum mismatch")


@pytest.mark.parametrize(
    "change, fragment",
    [
        ({"body_bytes": -1}, "body_bytes -1"),
        ({"json_bytes": "12"}, "json_bytes '12'"),
        ({"json_bytes": 10**6}, "json_bytes"),
        ({"arrays": {"a": 1}}, "arrays {'a': 1}"),
        ({"arrays": [1]}, "arrays[0] 1"),
        ({"sha256": 5}, "sha256 5"),
        ({"version": 2}, "version 2, line 1 says 1"),
    ],
)
def test_damaged_header_fields_are_one_line(change: dict, fragment: str) -> None:
    header, body = _split(_v1(ck.dumps(_snapshot_tree(), step=5)))
    header.update(change)
    _load_error(_join(1, header, body, reseal=False), "damaged header", fragment)


def test_version_2_header_is_checksummed() -> None:
    data = ck.dumps(_snapshot_tree(), step=5)
    header, body = _split(data)
    for change in ({"step": 6}, {"written": 0.0}, {"arrays": header["arrays"][::-1]}):
        _load_error(_join(2, dict(header, **change), body), "header checksum mismatch")
    swapped = [
        dict(a, dtype="<i8" if a["dtype"] == "<f8" else a["dtype"]) for a in header["arrays"]
    ]
    _load_error(_join(2, dict(header, arrays=swapped), body), "header checksum mismatch")
    no_sum = {k: v for k, v in header.items() if k != "header_sha256"}
    _load_error(_join(2, no_sum, body), "header checksum mismatch")
    # a damaged body with a matching body checksum still reaches the body checks
    _load_error(_join(2, header, b"xyz" + body[3:]), "damaged body")
    # line 1 claiming version 1 does not skip the header checksum
    _load_error(_join(1, dict(header, step=6), body), "header checksum mismatch")
