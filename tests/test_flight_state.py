"""The flight's decision logic against an in-memory vehicle (no MAVLink): protocols,
strategies, the way home, finds, the best trajectory, checkpoints, the decision log and
``--verify``."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from planner.flight.decision_log import DecisionLog, read_decision_log
from planner.flight.loop import run_steps
from planner.flight.replay import load_flight, render_png, summarize, verify
from planner.flight.state import (
    FlightConfig,
    FlightState,
    Outcome,
    bfs_path,
    make_flight_learner,
)
from sim.kernels import move_obstacles, world_arrays
from sim.rng import spawn
from sim.textmap import parse_map

PICTURE = """\
..........
.####.##P.
.#......#.
.#.####.#.
...#..#...
.#.#P.#.#.
.#......#.
.##.####..
S.........
"""


@dataclass
class Out:
    cell: tuple[int, int]
    moved: bool
    blocked: bool
    detections: list[int] = field(default_factory=list)
    neighbours_blocked: list[bool] = field(default_factory=list)
    elapsed_s: float = 0.0
    retries: int = 0


class FakeVehicle:
    """The paper's transition model on a GridMap, with the bridge's CellOutcome fields."""

    def __init__(self, m, seed: int = 0) -> None:
        self.m = m
        self.w = world_arrays(m)
        self.s = int(m.starts[0])
        self.rng = spawn(seed, 3, 0)
        self.calls = 0

    def nb(self, s: int) -> list[bool]:
        x, y = s % self.m.width, s // self.m.width
        out = []
        for dx, dy in ((0, 1), (0, -1), (-1, 0), (1, 0)):
            nx, ny = x + dx, y + dy
            inside = 0 <= nx < self.m.width and 0 <= ny < self.m.height
            out.append(inside and bool(self.w["obst"][ny * self.m.width + nx]))
        return out

    def goto_cell(self, x: int, y: int) -> Out:
        self.calls += 1
        W = self.m.width
        if self.m.dynamic:
            move_obstacles(
                self.w["obst"],
                self.w["dyn_pos"],
                self.w["no_go"],
                self.s,
                self.m.move_prob,
                W,
                self.m.height,
                self.rng,
            )
        t = y * W + x
        if self.w["obst"][t] or abs(x - self.s % W) + abs(y - self.s // W) != 1:
            return Out((self.s % W, self.s // W), False, True, [], self.nb(self.s))
        self.s = t
        p = int(self.w["patient_of"][t])
        return Out((x, y), True, False, [p] if p >= 0 else [], self.nb(t))

    def sense(self) -> Out:
        W = self.m.width
        return Out((self.s % W, self.s // W), False, False, [], self.nb(self.s))


def _cfg(m, **kw) -> FlightConfig:
    base = dict(
        width=m.width,
        height=m.height,
        cell_m=10.0,
        expected_patients=len(m.patients),
        learner_settings={"epsilon": 0.2},
        learner_seed=5,
        step_budget=3000,
    )
    base.update(kw)
    return FlightConfig(**base)


def _fly(m, cfg, log_path: Path | None = None, seed: int = 0):
    v = FakeVehicle(m, seed)
    st = FlightState(cfg, make_flight_learner(cfg))
    x, y = v.sense().cell
    nb = v.sense().neighbours_blocked
    log = None
    if log_path is not None:
        log = DecisionLog(log_path / "decisions.jsonl")
        log.header(cfg.to_dict(), [x, y], mission="test", start_neighbours=nb)
        (log_path / "settings.json").write_text(json.dumps({"flight": cfg.to_dict()}))
    st.begin(st.state_of(x, y), nb)
    run_steps(st, v, log)
    if log is not None:
        log.write({"type": "summary", **st.summary()})
        log.close()
    return st, v


@pytest.fixture(scope="module")
def gm():
    return parse_map(PICTURE, "test")


def test_bfs_path() -> None:
    free = np.ones(9, dtype=np.uint8)
    free[4] = 0
    p = bfs_path(free, 3, 3, 0, 8)
    assert len(p) == 4 and p[-1] == 8 and 4 not in p
    assert bfs_path(np.zeros(9, np.uint8), 3, 3, 0, 8) == []


def test_depth_first_mission_finds_everyone(gm) -> None:
    st, v = _fly(gm, _cfg(gm, step_budget=20000))
    s = st.summary()
    assert s["end_reason"] == "all_found" and s["patients_found"] == 2
    assert 0 < s["steps_to_first_patient"] <= s["steps"]
    assert s["rewarded_finds"] == 2 and s["env_return"] == 4.0
    assert s["return_steps"] == 0
    # bumps into known-blocked cells cost no traffic
    assert v.calls == s["setpoints"] <= s["steps"]
    best = st.best_trajectory()
    assert best is not None and best[0] == 4.0
    r, ss, aa, s2 = best
    assert len(ss) <= s["learner_steps"] and s2[-1] in set(gm.patients.tolist())


def test_budget_and_known_obstacles(gm) -> None:
    known = [int(i) for i in np.flatnonzero(gm.obstacles)][:5]
    st, v = _fly(gm, _cfg(gm, step_budget=50, known_obstacles=known))
    assert st.summary()["steps"] == 50 and st.end_reason in ("budget", "all_found")
    # never sent into a known obstacle
    assert not st.mission_known[st.visited.astype(bool)].any()


def test_breadth_first_returns_home(gm) -> None:
    st, _ = _fly(gm, _cfg(gm, strategy="breadth_first", leg_steps=15, step_budget=400))
    s = st.summary()
    assert s["return_steps"] > 0 and s["legs"] > 1
    assert s["steps"] == s["learner_steps"] + s["return_steps"]


def test_paper_protocol_pays_every_trip(gm) -> None:
    st, _ = _fly(gm, _cfg(gm, protocol="paper", step_budget=6000))
    s = st.summary()
    assert s["end_reason"] == "budget"
    assert s["rewarded_finds"] >= 2 and s["env_return"] == 2.0 * s["rewarded_finds"]
    assert s["return_steps"] > 0


def test_dynamic_obstacles_still_fly(gm) -> None:
    dyn = parse_map(PICTURE, "dyn", dynamic=True, move_prob=0.3)
    st, _ = _fly(dyn, _cfg(dyn, strategy="breadth_first", leg_steps=30, step_budget=600), seed=4)
    assert st.summary()["steps"] == 600 or st.end_reason == "all_found"


def test_same_seed_same_flight(gm) -> None:
    a, _ = _fly(gm, _cfg(gm, step_budget=500))
    b, _ = _fly(gm, _cfg(gm, step_budget=500))
    assert a.summary() == b.summary() and np.array_equal(a.learner.q, b.learner.q)


def test_snapshot_resumes_bit_for_bit(gm) -> None:
    cfg = _cfg(gm, strategy="breadth_first", leg_steps=20, step_budget=300)
    ref, _ = _fly(gm, cfg)
    # fly 137 steps, snapshot, continue in a fresh state object against the same vehicle
    v = FakeVehicle(gm)
    st = FlightState(cfg, make_flight_learner(cfg))
    st.begin(st.state_of(*v.sense().cell))
    for _ in range(137):
        mv = st.next_move()
        from planner.flight.state import Outcome

        st.apply(
            mv,
            st.bump_outcome()
            if st.must_bump(mv)
            else Outcome.from_vehicle(v.goto_cell(*mv.target)),
        )
    snap = st.snapshot()
    st2 = FlightState(cfg, make_flight_learner(cfg))
    st2.restore(snap)
    run_steps(st2, v)
    assert st2.summary() == ref.summary()
    assert np.array_equal(st2.learner.q, ref.learner.q)


def test_decision_log_and_verify(gm, tmp_path: Path) -> None:
    cfg = _cfg(gm, strategy="breadth_first", leg_steps=25, step_budget=400)
    st, _ = _fly(gm, cfg, tmp_path)
    recs = list(read_decision_log(tmp_path / "decisions.jsonl"))
    assert recs[0]["type"] == "header" and recs[-1]["type"] == "summary"
    steps = [r for r in recs if r["type"] == "step"]
    assert len(steps) == st.step and [r["step"] for r in steps] == list(range(1, st.step + 1))
    first = steps[0]
    assert set(first["decision"]) >= {"q", "u_explore", "explored", "tie", "action"}
    assert first["decision"]["action"] == first["action"]
    fl = load_flight(tmp_path)
    res = verify(fl)
    assert res.identical, res.message()
    assert "identical" in res.message()
    s = summarize(fl)
    assert s["steps"] == st.step and s["patients_found"] == len(st.found)
    png = render_png(fl, tmp_path / "map.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    # tamper: change a recorded action at step 60 -> the re-run disagrees exactly there
    lines = (tmp_path / "decisions.jsonl").read_text().splitlines()
    k = next(i for i, ln in enumerate(lines) if json.loads(ln).get("step") == 60)
    rec = json.loads(lines[k])
    rec["action"] = (rec["action"] + 1) % 4
    lines[k] = json.dumps(rec)
    (tmp_path / "decisions.jsonl").write_text("\n".join(lines) + "\n")
    res = verify(load_flight(tmp_path))
    assert not res.identical and res.first_difference == 60
    assert "differs at step 60" in res.message()


def test_torn_last_line_is_skipped(tmp_path: Path) -> None:
    p = tmp_path / "d.jsonl"
    p.write_text('{"type":"header","format":"quake-planner decision log","version":1}\n{"type":"st')
    assert len(list(read_decision_log(p))) == 1


@pytest.mark.parametrize("name", ["q_learning", "dyna_q", "nstep_sarsa"])
def test_other_learners_fly_and_verify(gm, tmp_path: Path, name: str) -> None:
    cfg = _cfg(gm, learner=name, step_budget=300, protocol="paper")
    st, _ = _fly(gm, cfg, tmp_path)
    assert st.step == 300
    assert verify(load_flight(tmp_path)).identical


def test_sr_from_a_flight_trajectory(gm, tmp_path: Path) -> None:
    from planner.knowledge import KnowledgeBase, Trajectory
    from planner.sr import SRHeuristic

    st, _ = _fly(gm, _cfg(gm, step_budget=20000))
    r, s, a, s2 = st.best_trajectory()
    kb = KnowledgeBase(gm.width, gm.height)
    kb.add(Trajectory(states=s, actions=a, next_states=s2, env_return=r, source="flight"))
    sr = SRHeuristic.from_knowledge(kb, gm.width, gm.height)
    cfg = _cfg(gm, step_budget=20000)
    v = FakeVehicle(gm)
    shaped = FlightState(cfg, make_flight_learner(cfg, sr))
    shaped.begin(shaped.state_of(*v.sense().cell))
    run_steps(shaped, v)
    assert shaped.summary()["shaped_return"] > shaped.summary()["env_return"]


@pytest.mark.parametrize("strategy", ["depth_first", "breadth_first"])
def test_explorer_flies_and_verifies(gm, tmp_path: Path, strategy: str) -> None:
    cfg = _cfg(gm, learner="explorer", strategy=strategy, leg_steps=60, step_budget=3000)
    st, v = _fly(gm, cfg, tmp_path)
    s = st.summary()
    assert s["end_reason"] == "all_found" and s["patients_found"] == 2
    assert verify(load_flight(tmp_path)).identical
    from planner.flight.state import found_cells

    cells = found_cells(st)
    assert sorted(cells) == sorted(int(p) for p in gm.patients)
    states, actions, nexts = st.learner.trajectory(st.start, cells)
    assert len(states) > 0 and set(cells) <= set(int(n) for n in nexts)


# -- stale marks and jumps (issue 5: a false "blocked" must not wall the drone in) -------------


class MarkedVehicle(FakeVehicle):
    """A FakeVehicle whose gate has ``sensed_blocked`` cells, as the bridge's has, and refuses
    them without traffic."""

    def __init__(self, m, seed: int = 0) -> None:
        super().__init__(m, seed)
        self.sensed_blocked: set[tuple[int, int]] = set()


def test_false_marks_walling_the_drone_in_are_retested(gm, tmp_path: Path) -> None:
    cfg = _cfg(gm, step_budget=300)
    v = MarkedVehicle(gm)
    st = FlightState(cfg, make_flight_learner(cfg))
    x, y = v.sense().cell
    # every neighbour reported blocked (a stale proximity report): all of them are free in truth
    st.begin(st.state_of(x, y), [True, True, True, True])
    around = [(x + dx, y + dy) for dx, dy in ((0, 1), (0, -1), (-1, 0), (1, 0))]
    v.sensed_blocked.update(c for c in around if 0 <= c[0] < gm.width and 0 <= c[1] < gm.height)
    log = DecisionLog(tmp_path / "decisions.jsonl")
    log.header(cfg.to_dict(), [x, y], mission="test", start_neighbours=[True] * 4)
    (tmp_path / "settings.json").write_text(json.dumps({"flight": cfg.to_dict()}))
    run_steps(st, v, log)
    log.close()
    # before: 300 bumps without a single setpoint
    assert v.calls > 100 and st.moves > 100
    assert st.marks_cleared >= 1 and st.summary()["marks_cleared"] == st.marks_cleared
    assert not (v.sensed_blocked & set(around)), "the vehicle's gate forgot them too"
    res = verify(load_flight(tmp_path))  # the forgetting is part of the decisions
    assert res.identical, res.message()


def test_a_mark_bumped_into_again_and_again_is_retested(gm) -> None:
    from planner.flight.state import MARK_PATIENCE, SEARCH, Move

    cfg = _cfg(gm, step_budget=100)
    st = FlightState(cfg, make_flight_learner(cfg))
    st.begin(st.state_of(4, 4), [True, False, False, False])  # only "up" marked
    up = st.state_of(*st.target_of(st.s, 0))
    assert st.sensed[up] == 1
    mv = Move(st.step + 1, SEARCH, st.s, 0, st.xy(up), None)
    for _k in range(MARK_PATIENCE):
        assert st.must_bump(mv)
        st.apply(mv, st.bump_outcome())
        mv = Move(st.step + 1, SEARCH, st.s, 0, st.xy(up), None)
    assert not st.must_bump(mv) and st.cleared == [up] and st.marks_cleared == 1
    # a real refusal marks it again, and the count starts over
    st.cleared = []
    st.apply(mv, Outcome(st.xy(st.s), False, True, [], [True, False, False, False]))
    assert st.sensed[up] == 1 and st.mark_bumps[up] == 0


def test_no_way_home_but_through_marks_forgets_them(gm) -> None:
    cfg = _cfg(gm, strategy="breadth_first", leg_steps=1, step_budget=50)
    st = FlightState(cfg, make_flight_learner(cfg))
    st.begin(st.state_of(0, 0))
    from planner.flight.state import RETURN

    st.s, st.phase = st.state_of(3, 0), RETURN
    st.visited[st.state_of(1, 0)] = st.visited[st.state_of(2, 0)] = 1
    for c in range(cfg.n_states):  # marks everywhere: no path home without them
        if c not in (st.s, st.start):
            st.sensed[c] = 1
    mv = st.next_move()
    assert mv is not None and mv.phase == RETURN and st.marks_cleared > 0


def test_a_jump_starts_a_new_segment_without_reward(gm) -> None:
    cfg = _cfg(gm, step_budget=100)
    st = FlightState(cfg, make_flight_learner(cfg))
    st.begin(st.state_of(0, 0))
    mv = st.next_move()
    legs, ls = st.leg, st.learner_steps
    p_cell = int(gm.patients[0])
    far = st.xy(p_cell)
    rec = st.apply(mv, Outcome(far, True, False, [0], [False] * 4))
    assert st.s == p_cell and st.step == 1 and "rebased" in rec["events"]
    assert st.leg == legs + 1 and st.learner_steps == ls  # the learner did not fly it
    assert rec["reward"] == 0.0 and 0 in st.found  # a person found is found, unpaid
    assert st.next_move() is not None and st.next_move().s == p_cell


def test_no_progress_again_and_again_marks_the_target(gm) -> None:
    from planner.flight.loop import forget_marks
    from planner.flight.state import SEARCH, STUCK_LIMIT, Move

    cfg = _cfg(gm, step_budget=100)
    st = FlightState(cfg, make_flight_learner(cfg))
    st.begin(st.state_of(4, 4), [False] * 4)
    up = st.state_of(*st.target_of(st.s, 0))
    stuck = Outcome(st.xy(st.s), False, False, [], [False] * 4)  # a timeout: no obstacle
    st.apply(Move(1, SEARCH, st.s, 0, st.xy(up), None), stuck)
    assert st.sensed[up] == 0, "one timeout under loss marks nothing"
    for k in range(2, STUCK_LIMIT + 1):
        st.apply(Move(k, SEARCH, st.s, 0, st.xy(up), None), stuck)
    assert st.sensed[up] == 1 and st.marked == [up]
    v = MarkedVehicle(gm)
    forget_marks(st, v)
    assert v.sensed_blocked == {st.xy(up)} and st.marked == []
