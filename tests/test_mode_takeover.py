"""Pilot takeover / the autopilot's own failsafe (planner.flight.takeover), against the mock.

A second ground station (its own socket and system id, as a pilot's GCS or an RC switch
would) switches the mock out of the setpoint mode in the middle of a flight. The planner must
stop stepping, send nothing, wait for the hand-back, and then either go on (no step counted
twice, nothing lost) or end the flight cleanly and resumably."""

from __future__ import annotations

import io
import os
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from helpers import small_flight

from planner.flight import connect as fc
from planner.flight.checkpoint import CHECKPOINT, load
from planner.flight.decision_log import read_decision_log
from planner.flight.loop import FlyOptions, fly, resume
from planner.flight.replay import load_flight, verify
from planner.mission import parse_mission


def mission_text(flavour: str, wait: float) -> str:
    return small_flight(
        "takeover",
        flavour,
        "{step_budget: 700, expected_patients: 2}",
        f"{{max_alt_m: 60, link_timeout_s: 1.5, takeover_wait_s: {wait}}}",
    )


# DO_SET_MODE parameters (custom mode enabled = 1): PX4 (main, sub); ArduPilot custom mode
PX4_MODES = {"HOLD": (4, 3), "RTL": (4, 5), "OFFBOARD": (6, 0)}
APM_MODES = {"LOITER": 5, "GUIDED": 4}


class OtherGcs:
    """A second ground station (system 42) that switches modes once the mock has accepted
    ``after`` setpoints: ``plan`` is ``[(mode, seconds_after_previous), ...]``."""

    def __init__(self, mock: Any, flavour: str, after: int, plan: list[tuple[str, float]]):
        os.environ.setdefault("MAVLINK20", "1")
        from pymavlink import mavutil

        self.mock, self.flavour, self.after, self.plan = mock, flavour, after, plan
        self.c = mavutil.mavlink_connection(mock.url, source_system=42, source_component=190)
        self.sent: list[tuple[str, float]] = []
        self._stop = threading.Event()
        self.t = threading.Thread(target=self._run, daemon=True)
        self.t.start()

    def _set_mode(self, mode: str) -> None:
        if self.flavour == "px4":  # COMMAND_LONG DO_SET_MODE, as QGroundControl sends it
            main, sub = PX4_MODES[mode]
            self.c.mav.command_long_send(1, 1, 176, 0, 1, main, sub, 0, 0, 0, 0)
        else:  # SET_MODE, as MAVProxy's "mode LOITER" sends it
            self.c.mav.set_mode_send(1, 1, APM_MODES[mode])

    def _run(self) -> None:
        while self.mock.counters.setpoints_accepted < self.after:
            if self._stop.wait(0.005):
                return
        for mode, delay in self.plan:
            if self._stop.wait(delay):
                return
            self._set_mode(mode)
            self.sent.append((mode, time.monotonic()))

    def close(self) -> None:
        self._stop.set()
        self.t.join(2)
        self.c.close()


def _mock(mission: Any, flavour: str) -> Any:
    from sim.sitl import MockAutopilot

    mock = MockAutopilot(
        mission.truth_map(), mission.geo_frame(), flavour=flavour, instant=True, sysid=1
    )
    mock.start_in_thread("127.0.0.1:0")
    return mock


def _steps(recs: list[dict]) -> list[dict]:
    return [r for r in recs if r["type"] == "step"]


def _consistent(steps: list[dict]) -> None:
    """Numbered 1..N, none twice, each step starting where the one before ended."""
    assert [r["step"] for r in steps] == list(range(1, len(steps) + 1))
    for a, b in zip(steps, steps[1:], strict=False):
        assert b["cell"] == a["outcome"]["cell"], (a["step"], b["step"])


@pytest.mark.parametrize(
    "flavour,away,handback", [("ardupilot", "LOITER", "GUIDED"), ("px4", "HOLD", "OFFBOARD")]
)
def test_handed_back_after_a_second_the_flight_completes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, flavour: str, away: str, handback: str
) -> None:
    """Another GCS switches to LOITER/HOLD mid-flight and back to GUIDED/OFFBOARD ~1.5 s later.
    (PX4 takes OFFBOARD only with a live stream: the bridge streams a hold where the vehicle
    is meanwhile, which PX4 ignores until the switch.)"""
    mission = parse_mission(mission_text(flavour, 30), source="t.yaml")
    gcs: list[OtherGcs] = []

    def start_mock(m: Any, mode: Any = None, in_process: bool = False, **_kw: Any):
        mock = _mock(m, flavour)
        gcs.append(OtherGcs(mock, flavour, after=150, plan=[(away, 0.0), (handback, 1.5)]))
        return mock, mock.url

    monkeypatch.setattr(fc, "start_mock", start_mock)
    out = io.StringIO()
    try:
        res = fly(mission, FlyOptions(log_dir=str(tmp_path / "a"), no_kb=True, stream=out))
    finally:
        gcs[0].close()
    assert [m for m, _ in gcs[0].sent] == [away, handback]
    recs = list(read_decision_log(tmp_path / "a" / "decisions.jsonl"))
    steps = _steps(recs)
    _consistent(steps)
    assert res.ok and res.summary["end_reason"] in ("all_found", "budget")
    changed = [r for r in recs if r["type"] == "mode_changed"]
    back = [r for r in recs if r["type"] == "mode_back"]
    assert len(changed) == 1 and changed[0]["mode"] == away and len(back) == 1
    # the vehicle's 1 Hz heartbeat tells the bridge of the switch up to a second late: the
    # pause is what is left of the 1.5 s, never more than 1.5 s plus a few polls
    assert 0.2 < back[0]["paused_s"] < 1.5 + 1.0
    # the step after the pause starts (or, settled, ends) in the cell the vehicle was handed
    # back in
    i = recs.index(back[0])
    nxt = next(r for r in recs[i:] if r["type"] == "step")
    assert back[0]["cell"] in (nxt["cell"], nxt["outcome"]["cell"])
    assert nxt["step"] == changed[0]["step"] + 1  # the paused step counted once
    tk = res.summary["takeover"]
    assert tk["takeovers"] == 1 and tk["handed_back"] == 1
    assert tk["paused_s"] == pytest.approx(back[0]["paused_s"], abs=1e-3)
    text = out.getvalue()
    mode = "GUIDED" if flavour == "ardupilot" else "OFFBOARD"
    assert f"vehicle left {mode} (now {away}): planner paused, waiting up to 30 s" in text
    assert "takeovers        1" in text
    v = verify(load_flight(tmp_path / "a"))
    assert v.identical, v.message()


def test_not_handed_back_ends_cleanly_and_resumes(tmp_path: Path) -> None:
    """PX4: another GCS switches to HOLD and keeps it; takeover_wait_s 0.5 ends the
    flight (checkpoint, no end action, stopped: mode_changed); --resume goes on."""
    mission = parse_mission(mission_text("px4", 0.5), source="t.yaml")
    mock = _mock(mission, "px4")
    gcs = OtherGcs(mock, "px4", after=150, plan=[("HOLD", 0.0)])
    d = tmp_path / "b"
    out = io.StringIO()
    try:
        res = fly(mission, FlyOptions(connect=mock.url, arm=True, log_dir=str(d), no_kb=True,
                                      stream=out))  # fmt: skip
        assert not res.ok  # the vehicle ended it: planner fly exits 1
        s = res.summary
        assert s["end_reason"] == "mode_changed" and s["stopped"] == "mode_changed (HOLD)"
        assert "stopped: mode_changed (HOLD)" in out.getvalue()
        assert mock.autopilot.mode == "HOLD"  # no RTL sent over the pilot's choice
        recs = list(read_decision_log(d / "decisions.jsonl"))
        steps = _steps(recs)
        _consistent(steps)
        ended = [r for r in recs if r["type"] == "mode_end"]
        assert len(ended) == 1 and ended[0]["how"] == "wait expired"
        _h, snap = load(d / CHECKPOINT)
        assert snap["state"]["step"] == len(steps) and not snap["state"]["done"]
        # the operator hands control back by resuming the flight
        res2 = resume(FlyOptions(resume=str(d), stream=io.StringIO()))
        assert res2.ok and res2.summary["end_reason"] in ("all_found", "budget")
        steps2 = _steps(list(read_decision_log(d / "decisions.jsonl")))
        _consistent(steps2)
        assert len(steps2) > len(steps)
        assert res2.summary["takeover"]["takeovers"] == 1  # carried over from the checkpoint
    finally:
        gcs.close()
        mock.stop()


def test_rtl_by_the_pilot_lands_and_ends_the_flight_before_the_wait(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """PX4 RTL from another GCS: the instant mock lands and disarms at home; the flight ends
    at once (not after the 60 s wait), stopped: mode_changed (RTL)."""
    mission = parse_mission(mission_text("px4", 60), source="t.yaml")
    gcs: list[OtherGcs] = []

    def start_mock(m: Any, flavour: Any = None, mode: Any = None, in_process: bool = False):
        mock = _mock(m, "px4")
        gcs.append(OtherGcs(mock, "px4", after=150, plan=[("RTL", 0.0)]))
        return mock, mock.url

    monkeypatch.setattr(fc, "start_mock", start_mock)
    t0 = time.monotonic()
    try:
        res = fly(mission, FlyOptions(log_dir=str(tmp_path / "c"), no_kb=True,
                                      stream=io.StringIO()))  # fmt: skip
    finally:
        gcs[0].close()
    assert time.monotonic() - t0 < 30
    assert not res.ok and res.summary["stopped"] == "mode_changed (RTL)"
    ended = res.summary["takeover"]["events"][-1]
    assert ended["how"] in ("disarmed", "landed")
    _consistent(_steps(list(read_decision_log(tmp_path / "c" / "decisions.jsonl"))))


def test_takeover_wait_in_the_mission_is_checked() -> None:
    from planner.errors import UserError

    m = parse_mission(mission_text("px4", 0), source="t.yaml")
    assert m.safety.takeover_wait_s == 0.0
    with pytest.raises(UserError) as ei:
        parse_mission(mission_text("px4", -1), source="t.yaml")
    assert str(ei.value) == "t.yaml: safety.takeover_wait_s: must be in [0, 86400], got -1"
