"""Link loss in the flight loop (issue 5, item 3), against the mock over real MAVLink.

The mock's ``link_factory``/``rx_filter`` hooks cut the link for a few seconds in the middle of a
step (the mock has already moved; its arrival never reaches the planner). The flight must stop
stepping, take the mission's link-loss action once, take the vehicle back when the link returns,
settle the step in flight exactly once, and end with the very same steps, decisions and finds as
the same flight without the loss."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from planner.flight import connect as fc
from planner.flight.decision_log import read_decision_log
from planner.flight.loop import FlyOptions, fly
from planner.flight.replay import load_flight, verify
from planner.mission import parse_mission
from sim.sitl.server import Link

MISSION = """\
name: linkloss
area:
  origin: {{lat: 36.2025, lon: 36.1606, alt_m: 90}}
  cell_m: 10
  width: 8
  height: 6
flight: {{altitude_m: 15}}
truth:
  picture: |
    ......P.
    .##.###.
    ...P....
    .#.###.#
    S.......
    SS...#..
  flavour: {flavour}
learner: {{name: sarsa_lambda, seed: 3, epsilon: 0.2}}
search: {{step_budget: 700}}
safety: {{max_alt_m: 60, link_timeout_s: 1.5, link_loss_action: {action}}}
"""


class Cut:
    """Cuts the link (one way or both) for ``seconds`` once the mock has accepted ``after``
    setpoints: the cut starts right after a setpoint is acted on, before its arrival goes out."""

    def __init__(self, after: int, seconds: float, uplink: bool = True) -> None:
        self.after, self.seconds, self.uplink = after, seconds, uplink
        self.until = -1.0
        self.mock: Any = None
        self.dropped_out = self.dropped_in = 0

    def active(self, now: float) -> bool:
        if self.until < 0 and self.mock.counters.setpoints_accepted >= self.after:
            self.until = now + self.seconds
        return 0 <= now < self.until

    def factory(self, sock: Any) -> Link:
        cut = self

        class CutLink(Link):
            def send(self, data: bytes, addr: Any, now: float) -> None:
                if cut.active(now):
                    cut.dropped_out += 1
                    return
                super().send(data, addr, now)

        return CutLink(sock)

    def rx(self, data: bytes, addr: Any, now: float) -> bytes | None:
        if self.uplink and self.active(now):
            self.dropped_in += 1
            return None
        return data


def _fly(tmp: Path, name: str, monkeypatch: pytest.MonkeyPatch, cut: Cut | None, **kw: Any):
    from sim.sitl import MockAutopilot

    flavour, action = kw.get("flavour", "px4"), kw.get("action", "hold")
    mission = parse_mission(MISSION.format(flavour=flavour, action=action), source="ll.yaml")

    def start_mock(m: Any, flavour: Any = None, mode: Any = None, in_process: bool = False):
        mock = MockAutopilot(
            m.truth_map(),
            m.geo_frame(),
            flavour=flavour or m.truth.flavour,
            instant=True,
            sysid=1,
            link_factory=None if cut is None else cut.factory,
        )
        if cut is not None:
            cut.mock = mock
            mock.rx_filter = cut.rx
        mock.start_in_thread("127.0.0.1:0")
        return mock, mock.url

    monkeypatch.setattr(fc, "start_mock", start_mock)
    opts = FlyOptions(log_dir=str(tmp / name), quiet=True, no_kb=True, **kw.get("opts", {}))
    res = fly(mission, opts)
    recs = list(read_decision_log(tmp / name / "decisions.jsonl"))
    return res, recs


def _key(r: dict) -> tuple:
    o = r["outcome"]
    return (
        r["step"],
        r["phase"],
        r["action"],
        tuple(r["target"]),
        tuple(o["cell"]),
        tuple(r["found"]),
    )


@pytest.mark.parametrize(
    "flavour,action,uplink,how",
    [
        # PX4: the stream is cut too, its own offboard-loss failsafe holds
        ("px4", "hold", True, "in effect when the link returned"),
        # ArduPilot holds its last target: nothing gets through, RTL is commanded on return
        ("ardupilot", "rtl", True, "commanded when the link returned"),
        # only the downlink is cut: our fire-and-forget LAND gets through at once
        ("px4", "land", False, "in effect when the link returned"),
    ],
)
def test_link_loss_mid_step(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    flavour: str,
    action: str,
    uplink: bool,
    how: str,
) -> None:
    ref, ref_recs = _fly(tmp_path, "ref", monkeypatch, None, flavour=flavour, action=action)
    cut = Cut(after=120, seconds=3.5, uplink=uplink)
    res, recs = _fly(tmp_path, "cut", monkeypatch, cut, flavour=flavour, action=action)
    assert cut.dropped_out > 0
    steps = [r for r in recs if r["type"] == "step"]
    ref_steps = [r for r in ref_recs if r["type"] == "step"]
    # no step twice, none lost, the same decisions and finds as without the loss
    assert [r["step"] for r in steps] == list(range(1, len(steps) + 1))
    assert [_key(r) for r in steps] == [_key(r) for r in ref_steps]
    assert res.summary["found"] == ref.summary["found"]
    # the flight stopped, took the action once, came back
    lost = [r for r in recs if r["type"] == "link_lost"]
    back = [r for r in recs if r["type"] == "link_back"]
    assert len(lost) == 1 and len(back) == 1
    link = res.summary["link"]
    assert link["losses"] == 1 and link["time_without_link_s"] > 1.0
    acts = link["failsafe_actions"]
    assert len(acts) == 1 and acts[0]["action"] == action
    if uplink and flavour == "ardupilot":
        # the once-a-second fire-and-forget RTL may be the first packet through when the cut
        # ends, ahead of the heartbeat that shows the link back: either way it is taken once
        assert acts[0]["how"] in (how, "in effect when the link returned")
    else:
        assert acts[0]["how"] == how
    assert link["steps_in_flight_applied"] + link["steps_in_flight_resent"] == 1
    if action == "rtl":
        assert link["reposition_cells"] > 0  # flown back from home to where the step began
    # the log of the flight with the loss verifies like any other
    v = verify(load_flight(tmp_path / "cut"))
    assert v.identical, v.message()
    s = json.loads((tmp_path / "cut" / "summary.json").read_text())
    assert s["link"]["losses"] == 1


def test_link_drop_from_the_mission_faults_section(tmp_path: Path) -> None:
    """The same promise with the mock's own fault link, set up by the mission's ``sitl.faults``
    (a 2.5 s drop, both ways, while the flight is under way)."""
    text = (
        MISSION.format(flavour="px4", action="hold").replace(
            "search: {step_budget: 700}", "search: {step_budget: 5000, expected_patients: 9}"
        )
        + "sitl: {faults: {drops: [[2.5, 2.5]]}}\n"
    )
    mission = parse_mission(text, source="ll.yaml")
    res = fly(mission, FlyOptions(log_dir=str(tmp_path / "f"), quiet=True, no_kb=True))
    recs = list(read_decision_log(tmp_path / "f" / "decisions.jsonl"))
    steps = [r for r in recs if r["type"] == "step"]
    assert [r["step"] for r in steps] == list(range(1, 5001))
    link = res.summary["link"]
    assert link["losses"] >= 1 and len(link["failsafe_actions"]) == link["losses"]
    assert link["time_without_link_s"] > 1.5  # the 2.5 s drop, give or take a heartbeat
    assert any(r["type"] == "link_back" for r in recs)
    v = verify(load_flight(tmp_path / "f"))
    assert v.identical, v.message()


def test_link_that_stays_down_ends_the_flight_resumably(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from bridge.errors import BridgeError
    from planner.flight.checkpoint import CHECKPOINT, load

    cut = Cut(after=60, seconds=3600.0)
    with pytest.raises(BridgeError) as ei:
        _fly(tmp_path, "down", monkeypatch, cut, opts={"link_give_up_s": 1.0})
    msg = str(ei.value)
    assert "stayed down" in msg and "--resume" in msg and "\n" not in msg
    recs = list(read_decision_log(tmp_path / "down" / "decisions.jsonl"))
    steps = [r for r in recs if r["type"] == "step"]
    _hdr, snap = load(tmp_path / "down" / CHECKPOINT)
    assert snap["state"]["step"] <= len(steps)  # the resume would re-apply the rest
    assert recs[-1]["type"] == "summary" and recs[-1]["end_reason"] == "error"
