"""The flight's state and the planner's decisions, with no I/O.

:class:`FlightState` holds everything a flight knows (learner, known map, visited cells, finds,
counters, the current leg and return path), so one object can be checkpointed (issue 5) and the
same code decides in a real flight (:mod:`planner.flight.loop`) and when a recorded flight is
re-run on its logged observations (``planner replay --verify``). It only ever sees what the
vehicle reported (:class:`Outcome`); the truth is never consulted.

One step:

1. ``move = state.next_move()`` — the learner's action in the search phase, or the next cell of
   the shortest known free path home in the return phase; ``None`` when the flight is over.
2. The loop asks ``state.must_bump(move)``: a target off the grid or known to be blocked is a
   bump without any MAVLink traffic (the paper's transition model); otherwise the vehicle flies.
3. ``record = state.apply(move, outcome)`` — updates the known map from the senses, the reward,
   the learner (``observe``), finds, counters; returns the decision-log record of the step.

Rules (DESIGN.md, docs/MISSIONS.md):

- Reward is the environment reward: ``+2`` when the vehicle's detector reports a patient on
  arrival at the new cell. ``mission`` protocol: each patient pays once; the flight ends when
  ``expected_patients`` are found. ``paper`` protocol: a patient pays every time it is reached,
  the transition is terminal for the learner and the drone flies back to the start cell.
- Breadth-first: after ``leg_steps`` learner steps the drone flies home along the shortest path
  through cells it has visited and not since seen blocked (BFS), then a new leg starts there
  (``learner.start``, traces reset). Every step counts toward ``step_budget``: learner steps,
  bumps and steps home. If no known path exists (a moving obstacle shut it), the BFS may use
  cells not known to be blocked; after ``4 * W * H`` steps home without arriving, the drone gives
  up and the next leg starts where it is.
- Stale marks (issue 5). A sensed-blocked mark is cleared only by a free reading from next door,
  so a false one (a timeout under loss, a late proximity report) could wall the drone in for
  the rest of the flight, bumping without traffic. So a mark is forgotten (and the vehicle's gate
  told, :attr:`FlightState.cleared`) when every neighbour of the drone's cell is believed blocked
  and some only by a mark, when no path home exists through unmarked cells, or after the learner
  has bumped into it ``MARK_PATIENCE`` times without traffic (doubling each time the re-test
  finds it blocked again): the next setpoint re-tests the cell (a real obstacle is refused and
  marked again). The map's ``met`` keeps them. The other way round, one "no progress" (a
  timeout under loss) marks nothing, but ``STUCK_LIMIT`` of them in a row at the same target
  mark it (a refusal whose report was lost: the mock, like an autopilot, does not repeat it),
  and the vehicle's gate is told (:attr:`FlightState.marked`).
- A jump: an outcome more than one cell from where the drone was, or a neighbour other than the
  target (a link-loss action took it away and it could not be flown back,
  :func:`planner.flight.linkloss.resolve`; a pilot who took over handed it back there,
  :mod:`planner.flight.takeover`). The step counts once,
  its detections are finds without reward, and the learner goes on from the vehicle's cell as a
  new segment (no update across the jump: the learner did not fly it).
- Detections on the way home are finds (a person found is found) but pay no reward: the learner
  did not choose those steps.
- The flight's contribution to the knowledge base is its best learner segment (highest
  environment return, ties to the shorter), cut after its last rewarded step: the steps after the
  last find add nothing to the return and would only dilute the shaping reward.
"""

from __future__ import annotations

from collections import deque
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from sim.grid import DX, DY

SEARCH, RETURN = "search", "return"
R_PATIENT = 2.0
MARK_PATIENCE = 20  # no-traffic bumps into one sensed mark before it is re-tested
STUCK_LIMIT = 3  # "no progress" outcomes in a row at one target before it is marked


@dataclass
class FlightConfig:
    """Everything that determines the planner's decisions (saved as ``settings.json``)."""

    width: int
    height: int
    cell_m: float = 1.0
    protocol: str = "mission"
    strategy: str = "depth_first"
    leg_steps: int = 200
    step_budget: int = 10_000
    expected_patients: int | None = None
    known_obstacles: list[int] = field(default_factory=list)
    learner: str = "sarsa_lambda"
    learner_settings: dict[str, Any] = field(default_factory=dict)
    learner_seed: int = 0
    use_sr: bool = True
    learner_dynamic: bool = True  # the explorer only: sensed obstacles may move (go stale)
    mission_name: str = ""
    map_hash: str = ""

    @property
    def n_states(self) -> int:
        return self.width * self.height

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FlightConfig:
        names = set(cls.__dataclass_fields__)
        return cls(**{k: v for k, v in d.items() if k in names})


@dataclass
class Outcome:
    """What one setpoint produced (``sent=False``: a bump decided without any traffic)."""

    cell: tuple[int, int]
    moved: bool
    blocked: bool
    detections: list[int] = field(default_factory=list)
    neighbours_blocked: list[bool] | None = None  # action order: up, down, left, right
    elapsed_s: float = 0.0
    retries: int = 0
    sent: bool = True

    @classmethod
    def from_vehicle(cls, o: Any) -> Outcome:
        """From the bridge's ``CellOutcome`` (attribute access, documented fields)."""
        nb = getattr(o, "neighbours_blocked", None)
        return cls(
            cell=(int(o.cell[0]), int(o.cell[1])),
            moved=bool(o.moved),
            blocked=bool(o.blocked),
            detections=[int(d) for d in (getattr(o, "detections", None) or [])],
            neighbours_blocked=None if nb is None else [bool(b) for b in nb],
            elapsed_s=float(getattr(o, "elapsed_s", 0.0) or 0.0),
            retries=int(getattr(o, "retries", 0) or 0),
            sent=bool(getattr(o, "sent", True)),
        )

    def to_dict(self) -> dict[str, Any]:
        # by hand: dataclasses.asdict deep-copies and costs more than the rest of a step
        nb = self.neighbours_blocked
        return {
            "cell": [self.cell[0], self.cell[1]],
            "moved": self.moved,
            "blocked": self.blocked,
            "detections": list(self.detections),
            "neighbours_blocked": None if nb is None else list(nb),
            "elapsed_s": self.elapsed_s,
            "retries": self.retries,
            "sent": self.sent,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Outcome:
        return cls(
            cell=(int(d["cell"][0]), int(d["cell"][1])),
            moved=bool(d["moved"]),
            blocked=bool(d["blocked"]),
            detections=[int(x) for x in d.get("detections") or []],
            neighbours_blocked=d.get("neighbours_blocked"),
            elapsed_s=float(d.get("elapsed_s", 0.0)),
            retries=int(d.get("retries", 0)),
            sent=bool(d.get("sent", True)),
        )


@dataclass
class Move:
    """The next step's decision."""

    step: int  # 1-based number of the step this move will be
    phase: str  # SEARCH or RETURN
    s: int  # current state
    action: int
    target: tuple[int, int]  # may be off the grid
    decision: dict[str, Any] | None = None  # learner.last_decision (search phase)

    def key(self) -> tuple[Any, ...]:
        """What ``--verify`` compares: the decision and the Q values that made it."""
        q = None if self.decision is None else tuple(self.decision["q"])
        return (self.phase, self.action, tuple(self.target), q)


class FlightState:
    """All state of one flight (see the module docstring)."""

    def __init__(self, cfg: FlightConfig, learner: Any) -> None:
        self.cfg = cfg
        self.learner = learner
        # the explorer learner takes the drone's senses too (docs/INTERFACES.md, "explorer")
        self.senses = hasattr(learner, "sense")
        n = cfg.n_states
        self.w, self.h = cfg.width, cfg.height
        self.mission_known = np.zeros(n, dtype=np.uint8)
        if cfg.known_obstacles:
            self.mission_known[np.asarray(cfg.known_obstacles, dtype=np.int64)] = 1
        self.sensed = np.zeros(n, dtype=np.uint8)  # blocked as last sensed (dynamic: may clear)
        self.visited = np.zeros(n, dtype=np.uint8)
        self.met = np.zeros(n, dtype=np.uint8)  # ever sensed blocked (for the map)
        self.mark_bumps = np.zeros(n, dtype=np.uint16)  # no-traffic bumps into a mark
        self.mark_retests = np.zeros(n, dtype=np.uint8)  # re-tests that found it blocked
        self.cleared: list[int] = []  # forgotten marks the vehicle's gate must forget too
        self.marked: list[int] = []  # marks from repeated no progress, for the vehicle's gate
        self.marks_cleared = 0
        self.stuck = (-1, 0)  # (target, "no progress" outcomes in a row there)
        self.s = -1
        self.start = -1
        self.phase = SEARCH
        self.action = -1
        self.decision: dict[str, Any] | None = None
        self.path: list[int] = []
        self.return_steps_now = 0
        self.step = 0
        self.learner_steps = 0
        self.return_steps = 0
        self.leg = 0
        self.leg_step = 0
        self.bumps = 0
        self.setpoints = 0
        self.moves = 0
        self.found: dict[int, int] = {}  # patient id -> step of its first detection
        self.finds: list[dict[str, Any]] = []  # every rewarded (or first) detection
        self.first_find_step = -1
        self.env_return = 0.0
        self.shaped_return = 0.0
        self.seg_s: list[int] = []
        self.seg_a: list[int] = []
        self.seg_s2: list[int] = []
        self.seg_return = 0.0
        self.seg_last_reward = -1  # index in the segment of the last rewarded step
        self.best: tuple[float, list[int], list[int], list[int]] | None = None
        self.done = False
        self.end_reason = ""

    # -- geometry ------------------------------------------------------------------------------

    def xy(self, s: int) -> tuple[int, int]:
        return s % self.w, s // self.w

    def state_of(self, x: int, y: int) -> int:
        return y * self.w + x

    def in_grid(self, x: int, y: int) -> bool:
        return 0 <= x < self.w and 0 <= y < self.h

    def blocked(self, s: int) -> bool:
        return bool(self.mission_known[s] or self.sensed[s])

    def target_of(self, s: int, a: int) -> tuple[int, int]:
        x, y = self.xy(s)
        return x + int(DX[a]), y + int(DY[a])

    # -- the step protocol ---------------------------------------------------------------------

    def begin(self, s0: int, neighbours_blocked: list[bool] | None = None) -> None:
        """Take off at state ``s0`` (the vehicle's reported cell, with what it senses there):
        the first leg starts."""
        self.s = self.start = int(s0)
        self.visited[self.s] = 1
        if neighbours_blocked is not None:
            x0, y0 = self.xy(self.s)
            for a, b in enumerate(neighbours_blocked[:4]):
                nx, ny = x0 + int(DX[a]), y0 + int(DY[a])
                if self.in_grid(nx, ny):
                    self._mark(self.state_of(nx, ny), bool(b))
            if self.senses:
                self.learner.sense(self.s, [bool(b) for b in neighbours_blocked[:4]])
        self._start_segment()
        if self.cfg.expected_patients == 0 and self.cfg.protocol == "mission":
            self.done, self.end_reason = True, "all_found"
        self._check_budget()

    def next_move(self) -> Move | None:
        if self.done:
            return None
        self._unwall()
        if self.phase == RETURN:
            mv = self._return_move()
            if mv is not None:
                return mv
            # home (or given up): the next leg starts here
            self.phase = SEARCH
            self._start_segment()
        x, y = self.target_of(self.s, self.action)
        return Move(self.step + 1, SEARCH, self.s, self.action, (x, y), self.decision)

    def must_bump(self, move: Move) -> bool:
        """A target off the grid or known blocked: bump without sending anything."""
        x, y = move.target
        return not self.in_grid(x, y) or self.blocked(self.state_of(x, y))

    def bump_outcome(self) -> Outcome:
        """The outcome of a bump decided here (no traffic): stay, senses unchanged."""
        return Outcome(cell=self.xy(self.s), moved=False, blocked=True, sent=False)

    def apply(self, move: Move, outcome: Outcome) -> dict[str, Any]:
        """Account for one step's outcome; returns its decision-log record."""
        if self.done:
            raise RuntimeError("apply() after the flight ended")
        self.step += 1
        s = self.s
        ox, oy = outcome.cell
        if not self.in_grid(ox, oy):  # a vehicle reported off the grid: treat as not moved
            ox, oy = self.xy(s)
        s2 = self.state_of(ox, oy)
        tx, ty = move.target
        t_in = self.in_grid(tx, ty)
        events: list[str] = []
        if outcome.sent:
            self.setpoints += 1
        dist = abs(ox - self.xy(s)[0]) + abs(oy - self.xy(s)[1])
        # the vehicle was taken elsewhere (see the module docstring): also a neighbour that is
        # not the target (a pilot or a hold stopped it there; the learner did not fly that)
        jump = dist > 1 or (dist == 1 and (ox, oy) != tuple(move.target))
        if s2 != s:
            self.moves += dist
        else:
            self.bumps += 1
        if outcome.blocked and t_in and s2 == s:
            t = self.state_of(tx, ty)
            if not outcome.sent and self.sensed[t] and not self.mission_known[t]:
                # the learner keeps running into a mark: worth one setpoint to re-test it
                self.mark_bumps[t] += 1
                if self.mark_bumps[t] >= MARK_PATIENCE << min(int(self.mark_retests[t]), 6):
                    self.mark_retests[t] = min(int(self.mark_retests[t]) + 1, 255)
                    self._forget([t])
            else:
                self._mark(t, True)
        if outcome.neighbours_blocked is not None:
            for a, b in enumerate(outcome.neighbours_blocked[:4]):
                nx, ny = ox + int(DX[a]), oy + int(DY[a])
                if self.in_grid(nx, ny):
                    self._mark(self.state_of(nx, ny), bool(b))
        if outcome.sent and t_in and s2 == s and not outcome.blocked and not outcome.moved:
            t = self.state_of(tx, ty)
            n_stuck = self.stuck[1] + 1 if self.stuck[0] == t else 1
            self.stuck = (t, n_stuck)
            if n_stuck >= STUCK_LIMIT:
                self._mark(t, True)
                self.marked.append(t)
                self.stuck = (-1, 0)
        else:
            self.stuck = (-1, 0)
        self.visited[s2] = 1
        self.sensed[s2] = 0  # we are in it, so it is free now
        new = [p for p in outcome.detections if p not in self.found]
        for p in new:
            self.found[p] = self.step
            if self.first_find_step < 0:
                self.first_find_step = self.step
        paper = self.cfg.protocol == "paper"
        reward = 0.0
        if move.phase == SEARCH and not jump:
            # paper: every arrival at a patient pays; mission: a patient pays once
            reward = R_PATIENT if (outcome.detections and s2 != s if paper else new) else 0.0
        if reward or new:
            who = list(outcome.detections) if paper and reward else new
            self.finds.append(
                {
                    "step": self.step,
                    "cell": [ox, oy],
                    "patients": who,
                    "phase": move.phase,
                    "reward": reward,
                }
            )
        self.s = s2
        all_found = (
            self.cfg.expected_patients is not None
            and self.cfg.protocol == "mission"
            and len(self.found) >= self.cfg.expected_patients
        )
        terminal = False
        if move.phase == SEARCH and jump:
            events.append("rebased")
            self._end_segment()
            if not all_found:
                self._start_segment()  # the learner goes on from the vehicle's cell
        elif move.phase == SEARCH:
            self.learner_steps += 1
            self.leg_step += 1
            terminal = all_found or (self.cfg.protocol == "paper" and reward > 0)
            before = self.learner.shaped_return
            if self.senses:
                a2 = self.learner.observe(reward, s2, terminal, blocked=outcome.neighbours_blocked)
            else:
                a2 = self.learner.observe(reward, s2, terminal)
            self.env_return += reward
            self.shaped_return += self.learner.shaped_return - before
            self.seg_s.append(s)
            self.seg_a.append(move.action)
            self.seg_s2.append(s2)
            self.seg_return += reward
            if reward:
                self.seg_last_reward = len(self.seg_s) - 1
            self.action = a2
            self.decision = None if a2 < 0 else self.learner.last_decision
            leg_over = self.cfg.strategy == "breadth_first" and self.leg_step >= self.cfg.leg_steps
            if terminal or leg_over:
                events.append("segment_end" if terminal else "leg_end")
                self._end_segment()
                if not all_found:
                    self._go_home(events)
        else:
            if self.senses and outcome.neighbours_blocked is not None:
                self.learner.sense(s2, outcome.neighbours_blocked)  # searched on the way home
            self.return_steps += 1
            self.return_steps_now += 1
            if s2 != s and self.path and self.path[0] == s2:
                self.path.pop(0)
            else:
                self.path = []  # blocked or pushed off course: plan again
            if s2 == self.start:
                events.append("home")
        if all_found:
            self.done, self.end_reason = True, "all_found"
            if move.phase == RETURN:
                self._end_segment()
        self._check_budget()
        if self.done and "end" not in events:
            events.append("end")
        return {
            "type": "step",
            "step": self.step,
            "phase": move.phase,
            "cell": list(self.xy(s)),
            "action": move.action,
            "target": [tx, ty],
            "decision": move.decision,
            "outcome": outcome.to_dict(),
            "reward": reward,
            "found": new,
            "terminal": terminal,
            "events": events,
        }

    # -- segments and the way home -------------------------------------------------------------

    def _mark(self, s: int, blocked: bool) -> None:
        self.sensed[s] = 1 if blocked else 0
        self.mark_bumps[s] = 0
        if blocked:
            self.met[s] = 1

    def _forget(self, cells: list[int]) -> None:
        """Drop sensed marks that may be stale (see the module docstring)."""
        for c in cells:
            self.sensed[c] = 0
            self.mark_bumps[c] = 0
        self.cleared.extend(cells)
        self.marked = [c for c in self.marked if c not in cells]
        self.marks_cleared += len(cells)

    def neighbours(self, s: int) -> list[bool]:
        """Believed blocked, action order (off the grid: blocked)."""
        x, y = self.xy(s)
        out = []
        for a in range(4):
            nx, ny = x + int(DX[a]), y + int(DY[a])
            out.append(not self.in_grid(nx, ny) or self.blocked(self.state_of(nx, ny)))
        return out

    def _unwall(self) -> None:
        """Every neighbour believed blocked, some only by a mark: forget those marks."""
        x, y = self.xy(self.s)
        marked: list[int] = []
        for a in range(4):
            nx, ny = x + int(DX[a]), y + int(DY[a])
            if not self.in_grid(nx, ny):
                continue
            n = self.state_of(nx, ny)
            if self.mission_known[n]:
                continue
            if not self.sensed[n]:
                return  # a way out
            marked.append(n)
        if not marked:
            return  # walled in by the mission map itself: nothing to re-test
        self._forget(marked)
        if self.senses:
            self.learner.sense(self.s, self.neighbours(self.s))

    def _start_segment(self) -> None:
        self.leg += 1
        self.leg_step = 0
        self.learner.reset_returns()
        self.action = self.learner.start(self.s)
        self.decision = self.learner.last_decision
        self.seg_s, self.seg_a, self.seg_s2 = [], [], []
        self.seg_return = 0.0
        self.seg_last_reward = -1

    def _end_segment(self) -> None:
        if not self.seg_s:
            return
        k = self.seg_last_reward + 1 if self.seg_last_reward >= 0 else len(self.seg_s)
        cand = (self.seg_return, self.seg_s[:k], self.seg_a[:k], self.seg_s2[:k])
        if self.best is None or (cand[0], -len(cand[1])) > (self.best[0], -len(self.best[1])):
            self.best = cand
        self.seg_s, self.seg_a, self.seg_s2 = [], [], []
        self.seg_return = 0.0
        self.seg_last_reward = -1

    def _go_home(self, events: list[str]) -> None:
        self.action = -1
        self.decision = None
        self.path = []
        self.return_steps_now = 0
        self.phase = RETURN
        if self.s == self.start:
            events.append("home")

    def _return_move(self) -> Move | None:
        if self.s == self.start:
            return None
        if self.return_steps_now >= 4 * self.cfg.n_states:
            self.path = []
            return None  # give up: the next leg starts here
        if self.path and self.blocked(self.path[0]):
            self.path = []
        if not self.path:
            self.path = self._plan_home()
            if not self.path and self.sensed.any():
                # no way home but through marks: they may be stale, re-test them on the way
                self._forget([int(c) for c in np.flatnonzero(self.sensed)])
                self.path = self._plan_home()
            if not self.path:
                return None
        nxt = self.path[0]
        x, y = self.xy(self.s)
        nx, ny = self.xy(nxt)
        a = {(0, 1): 0, (0, -1): 1, (-1, 0): 2, (1, 0): 3}[(nx - x, ny - y)]
        return Move(self.step + 1, RETURN, self.s, a, (nx, ny), None)

    def _plan_home(self) -> list[int]:
        """Shortest path home through visited, unblocked cells; else through any cell not
        known blocked (a moving obstacle may have shut every known way)."""
        free_known = (self.visited == 1) & (self.mission_known == 0) & (self.sensed == 0)
        path = bfs_path(free_known, self.w, self.h, self.s, self.start)
        if path:
            return path
        free_any = (self.mission_known == 0) & (self.sensed == 0)
        return bfs_path(free_any, self.w, self.h, self.s, self.start)

    def _check_budget(self) -> None:
        if not self.done and self.step >= self.cfg.step_budget:
            self.done, self.end_reason = True, "budget"
        if self.done:
            self._end_segment()

    # -- results -------------------------------------------------------------------------------

    def best_trajectory(self) -> tuple[float, np.ndarray, np.ndarray, np.ndarray] | None:
        """``(env_return, states, actions, next_states)`` of the best segment, or None."""
        self._end_segment()
        if self.best is None:
            return None
        r, s, a, s2 = self.best
        return (r, np.array(s, np.int64), np.array(a, np.int64), np.array(s2, np.int64))

    def summary(self) -> dict[str, Any]:
        exp = self.cfg.expected_patients
        return {
            "steps": self.step,
            "learner_steps": self.learner_steps,
            "return_steps": self.return_steps,
            "legs": self.leg,
            "bumps": self.bumps,
            "setpoints": self.setpoints,
            "cells_moved": self.moves,
            "distance_m": self.moves * self.cfg.cell_m,
            "steps_to_first_patient": self.first_find_step,
            "patients_found": len(self.found),
            "patients_expected": exp,
            "found_fraction": (len(self.found) / exp) if exp else None,
            "found": {str(k): v for k, v in sorted(self.found.items())},
            "rewarded_finds": sum(1 for f in self.finds if f["reward"] > 0),
            "env_return": self.env_return,
            "shaped_return": self.shaped_return,
            "end_reason": self.end_reason,
            "marks_cleared": self.marks_cleared,
            "start_cell": list(self.xy(self.start)) if self.start >= 0 else None,
            "final_cell": list(self.xy(self.s)) if self.s >= 0 else None,
        }

    # -- checkpoint (issue 5) ------------------------------------------------------------------

    _SCALARS = (
        "s",
        "start",
        "phase",
        "action",
        "decision",
        "path",
        "return_steps_now",
        "step",
        "learner_steps",
        "return_steps",
        "leg",
        "leg_step",
        "bumps",
        "setpoints",
        "moves",
        "first_find_step",
        "env_return",
        "shaped_return",
        "seg_s",
        "seg_a",
        "seg_s2",
        "seg_return",
        "seg_last_reward",
        "best",
        "done",
        "end_reason",
        "finds",
    )
    _ARRAYS = ("mission_known", "sensed", "visited", "met")

    def snapshot(self, copy: bool = True) -> dict[str, Any]:
        """Everything needed to continue the flight bit for bit (with the learner's state).
        ``copy=False`` shares the lists and arrays with the live state: only for a caller that
        serialises at once (the checkpoint writer), where copying long segments costs more
        than writing them."""
        cp = _copy if copy else (lambda v: v)
        d: dict[str, Any] = {k: cp(getattr(self, k)) for k in self._SCALARS}
        d.update(
            {k: cp(getattr(self, k).copy() if copy else getattr(self, k)) for k in self._ARRAYS}
        )
        d["found"] = dict(self.found)
        d["mark_bumps"] = self.mark_bumps.copy() if copy else self.mark_bumps
        d["mark_retests"] = self.mark_retests.copy() if copy else self.mark_retests
        d["marks_cleared"] = self.marks_cleared
        d["cleared"] = list(self.cleared)
        d["marked"] = list(self.marked)
        d["stuck"] = list(self.stuck)
        d["cfg"] = self.cfg.to_dict()
        d["learner"] = self.learner.get_state()
        return d

    def restore(self, d: dict[str, Any]) -> None:
        for k in self._SCALARS:
            setattr(self, k, _copy(d[k]))
        for k in self._ARRAYS:
            np.copyto(getattr(self, k), np.asarray(d[k], dtype=np.uint8))
        self.found = {int(k): int(v) for k, v in d["found"].items()}
        for k in ("mark_bumps", "mark_retests"):  # absent from older checkpoints
            a = getattr(self, k)
            if k in d:
                np.copyto(a, np.asarray(d[k], dtype=a.dtype))
            else:
                a[:] = 0
        self.marks_cleared = int(d.get("marks_cleared", 0))
        self.cleared = [int(c) for c in d.get("cleared", [])]
        self.marked = [int(c) for c in d.get("marked", [])]
        st = d.get("stuck") or (-1, 0)
        self.stuck = (int(st[0]), int(st[1]))
        self.learner.set_state(d["learner"])


def _copy(v: Any) -> Any:
    if isinstance(v, list):
        return [_copy(x) for x in v]
    if isinstance(v, tuple):
        return tuple(_copy(x) for x in v)
    if isinstance(v, dict):
        return {k: _copy(x) for k, x in v.items()}
    return v


def bfs_path(free: np.ndarray, w: int, h: int, src: int, dst: int) -> list[int]:
    """Cells after ``src`` up to and including ``dst`` along a shortest 4-neighbour path
    through ``free`` cells (``dst`` always allowed); ``[]`` if there is none."""
    if src == dst:
        return []
    prev = np.full(w * h, -1, dtype=np.int64)
    prev[src] = src
    q: deque[int] = deque([src])
    while q:
        c = q.popleft()
        x, y = c % w, c // w
        for a in range(4):
            nx, ny = x + int(DX[a]), y + int(DY[a])
            if not (0 <= nx < w and 0 <= ny < h):
                continue
            n = ny * w + nx
            if prev[n] >= 0 or not (free[n] or n == dst):
                continue
            prev[n] = c
            if n == dst:
                out = [n]
                while prev[out[-1]] != src:
                    out.append(int(prev[out[-1]]))
                return out[::-1]
            q.append(n)
    return []


def make_flight_learner(cfg: FlightConfig, sr: Any = None) -> Any:
    """The flight's learner: stream ``spawn(learner_seed, 2, 0)`` (INTERFACES.md, Randomness).
    The explorer also learns the mission's known obstacles."""
    from planner.learners import EXPLORERS, LearnerSettings, make_learner
    from sim.rng import spawn

    settings = LearnerSettings(**cfg.learner_settings)
    rng = spawn(cfg.learner_seed, 2, 0)
    sr = sr if cfg.use_sr else None
    if cfg.learner in EXPLORERS:
        from planner.learners.explorer import make_explorer

        learner = make_explorer(
            cfg.n_states,
            settings,
            sr=sr,
            rng=rng,
            width=cfg.width,
            height=cfg.height,
            dynamic=cfg.learner_dynamic,
        )
        if cfg.known_obstacles:
            learner.know_blocked(cfg.known_obstacles)
        return learner
    return make_learner(cfg.learner, n_states=cfg.n_states, settings=settings, rng=rng, sr=sr)


def found_cells(state: FlightState) -> list[int]:
    """The cells where patients were first detected, in the order they were found."""
    cells: list[int] = []
    for f in state.finds:
        c = state.state_of(*f["cell"])
        if (
            f["patients"]
            and c not in cells
            and any(state.found.get(p) == f["step"] for p in f["patients"])
        ):
            cells.append(c)
    return cells
