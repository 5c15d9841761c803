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
from helpers import small_flight

from planner.flight import connect as fc
from planner.flight.decision_log import read_decision_log
from planner.flight.loop import FlyOptions, fly
from planner.flight.replay import load_flight, verify
from planner.mission import parse_mission
from sim.sitl.server import Link


def mission_text(flavour: str, action: str) -> str:
    return small_flight(
        "linkloss",
        flavour,
        "{step_budget: 700}",
        f"{{max_alt_m: 60, link_timeout_s: 1.5, link_loss_action: {action}}}",
    )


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
    mission = parse_mission(mission_text(flavour, action), source="ll.yaml")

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
        mission_text("px4", "hold").replace(
            "search: {step_budget: 700}", "search: {step_budget: 3000, expected_patients: 9}"
        )
        # 0.5 ms each way: at most ~1,000 steps a second, so the drop at 2.5 s always falls
        # inside the 3,000 steps (a warm, fast machine flew them all before it otherwise)
        + "sitl: {faults: {latency_ms: 0.5, drops: [[2.5, 2.5]]}}\n"
    )
    mission = parse_mission(text, source="ll.yaml")
    res = fly(mission, FlyOptions(log_dir=str(tmp_path / "f"), quiet=True, no_kb=True))
    recs = list(read_decision_log(tmp_path / "f" / "decisions.jsonl"))
    steps = [r for r in recs if r["type"] == "step"]
    assert [r["step"] for r in steps] == list(range(1, 3001))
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


# -- taking the vehicle back, and watching an idle link (fake vehicles, no MAVLink) ------------


class GridVehicle:
    """An open grid (``walls``: cells it refuses), the bridge's gate on ``sensed_blocked``."""

    def __init__(self, w: int, h: int, cell: tuple[int, int], walls: set = frozenset()) -> None:
        self.w, self.h, self.cell = w, h, cell
        self.walls = set(walls)
        self.sensed_blocked: set[tuple[int, int]] = set()
        self.calls = 0

    def _nb(self) -> list[bool]:
        x, y = self.cell
        return [
            not (0 <= c[0] < self.w and 0 <= c[1] < self.h) or c in self.walls
            for c in ((x, y + 1), (x, y - 1), (x - 1, y), (x + 1, y))
        ]

    def sense(self) -> Any:
        from types import SimpleNamespace

        return SimpleNamespace(cell=self.cell, neighbours_blocked=self._nb(), detections=[])

    def goto_cell(self, x: int, y: int) -> Any:
        from types import SimpleNamespace

        self.calls += 1
        adjacent = abs(x - self.cell[0]) + abs(y - self.cell[1]) == 1
        ok = adjacent and (x, y) not in self.walls and (x, y) not in self.sensed_blocked
        sent = (x, y) not in self.sensed_blocked
        if ok:
            self.cell = (x, y)
        return SimpleNamespace(cell=self.cell, moved=ok, blocked=not ok, sent=sent)


def _state(w: int = 5, h: int = 5) -> Any:
    from planner.flight.state import FlightConfig, FlightState, make_flight_learner

    cfg = FlightConfig(width=w, height=h, learner="sarsa_lambda", step_budget=100)
    return FlightState(cfg, make_flight_learner(cfg))


def test_reposition_goes_through_stale_marks() -> None:
    from planner.flight.linkloss import reposition

    st = _state()
    st.begin(st.state_of(4, 4))
    for x in range(5):  # a row of false marks cuts the vehicle (RTL'd home) off the step's cell
        st.sensed[st.state_of(x, 2)] = 1
    v = GridVehicle(5, 5, (0, 0))
    v.sensed_blocked = {(x, 2) for x in range(5)}
    flown = reposition(st, v)  # before: BridgeError "no known free path"
    assert v.cell == (4, 4) and flown == 8


def test_reposition_avoids_a_cell_that_refuses() -> None:
    from planner.flight.linkloss import reposition

    st = _state()
    st.begin(st.state_of(2, 0))
    v = GridVehicle(5, 5, (2, 4), walls={(2, 1), (2, 2), (1, 2)})  # unknown to the flight
    assert reposition(st, v) > 0 and v.cell == (2, 0)


def test_no_way_back_settles_the_step_where_the_vehicle_is() -> None:
    from planner.flight.linkloss import LinkGuard, resolve

    st = _state()
    st.begin(st.state_of(4, 4))
    mv = st.next_move()
    # the vehicle sits in a pocket it cannot leave (walls the flight does not know)
    v = GridVehicle(5, 5, (0, 0), walls={(1, 0), (0, 1)})
    guard = LinkGuard(v, "rtl", 15.0, 2.0)
    rec = resolve(st, v, mv, guard=guard)  # before: BridgeError, the flight ended
    assert rec is not None and rec["resolved"] == "rebased" and "rebased" in rec["events"]
    assert st.step == 1 and st.xy(st.s) == (0, 0)
    assert guard.rebased == 1 and guard.resolved_resent == 0
    assert st.next_move() is not None  # the learner goes on from there


class IdleVehicle:
    """The bridge's heartbeat age only moves when something reads the socket (pump)."""

    def __init__(self) -> None:
        self.pumps = 0
        self.stale = True  # a silent link: the first pump finds the heartbeat old

    @property
    def last_heartbeat_age_s(self) -> float:
        return 9.0 if self.stale and self.pumps else 0.0

    def pump(self, timeout: float = 0.0) -> int:
        self.pumps += 1
        return 0

    def sense(self) -> Any:
        from types import SimpleNamespace

        return SimpleNamespace(cell=(1, 1), neighbours_blocked=[True] * 4, detections=[])

    def goto_cell(self, x: int, y: int) -> Any:
        raise AssertionError("walled in by the mission map: no traffic expected")


def test_link_is_pumped_and_watched_while_bumping(monkeypatch: pytest.MonkeyPatch) -> None:
    from planner.flight import linkloss
    from planner.flight.loop import run_steps
    from planner.flight.state import FlightConfig, FlightState, make_flight_learner

    monkeypatch.setattr(linkloss, "IDLE_CHECK_S", 0.0)
    cfg = FlightConfig(
        width=3, height=3, learner="sarsa_lambda", step_budget=40,
        known_obstacles=[1, 3, 5, 7],  # the mission map walls the centre in: bumps only
    )  # fmt: skip
    st = FlightState(cfg, make_flight_learner(cfg))
    st.begin(4)
    v = IdleVehicle()
    guard = linkloss.LinkGuard(v, "hold", 15.0, 2.0)
    rides: list[str] = []

    def ride_out(step: int, why: str) -> None:
        rides.append(why)
        v.stale = False  # the link is back

    monkeypatch.setattr(guard, "ride_out", ride_out)
    run_steps(st, v, guard=guard)
    assert st.step == 40 and st.bumps == 40
    assert rides == ["heartbeat_idle"], "a loss while idle is seen (and ridden out once)"
    assert v.pumps > 40


def test_mission_gcs_failsafe_reaches_the_mock_and_its_counters_the_summary(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import io

    from planner.errors import UserError

    text = mission_text("ardupilot", "rtl")
    m = parse_mission(text + "sitl: {gcs_failsafe: land, gcs_timeout_s: 3}\n", source="g.yaml")
    assert (m.sitl.gcs_failsafe, m.sitl.gcs_timeout_s) == ("land", 3.0)
    assert fc.mock_options(m) == {"gcs_failsafe": "land", "gcs_timeout_s": 3.0}
    assert "gcs_failsafe" not in fc.mock_options(parse_mission(text, source="g.yaml"))
    for bad in ("gcs_failsafe: loiter", "gcs_timeout_s: 0"):
        with pytest.raises(UserError, match="sitl." + bad.split(":")[0]):
            parse_mission(text + f"sitl: {{{bad}}}\n", source="g.yaml")
    seen: dict[str, Any] = {}
    import sim.sitl  # start_mock imports MockAutopilot from there at call time

    orig = sim.sitl.MockAutopilot

    def spy(*a: Any, **kw: Any) -> Any:
        seen.update(kw)
        return orig(*a, **kw)

    monkeypatch.setattr(sim.sitl, "MockAutopilot", spy)
    opts = FlyOptions(log_dir=str(tmp_path / "g"), quiet=True, no_kb=True, steps=20,
                      stream=io.StringIO())  # fmt: skip
    res = fly(m, opts)
    assert seen["gcs_failsafe"] == "land" and seen["gcs_timeout_s"] == 3.0
    mk = res.summary["mock"]
    assert mk["gcs_failsafes"] == 0 and mk["battery_failsafes"] == 0 and "sig_bad" in mk
    assert "GCS-loss" in opts.stream.getvalue()
