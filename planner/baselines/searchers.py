"""The classical searchers, each behind the same narrow interface.

```python
searcher.reset(knowledge)       # a new search: grid size, start cell, rng, dynamic?, (truth)
a = searcher.act(observation)   # drone in a cell with its 4 neighbours sensed -> action 0..3
```

What a searcher knows: the grid's size, its start cell, whether obstacles may move, and what it
has sensed: after every step the 4 neighbours of its cell (blocked or not; off the grid counts as
blocked), and that a cell holds no patient once it has been there. Patients are only known when
reached. The oracle alone is also given the true map and patients (``needs_truth``).

Each built-in searcher's decision rule is a numba kernel in :mod:`planner.baselines._kernels`;
``act()`` and the compiled loop used by :func:`planner.baselines.search.run_search` call the same
kernel, so a flight and an offline study make identical decisions.

Searchers (decisions documented in docs of each class):

- :class:`RandomWalk`: uniform random actions (the floor).
- :class:`APF`: the paper's Appendix A potential field.
- :class:`RRT`: an RRT grown over the known-free + unknown cells toward a random unvisited goal;
  the drone flies the branch one cell at a time.
- :class:`Frontier`: Yamauchi's frontier exploration.
- :class:`Lawnmower`: boustrophedon sweep with BFS detours.
- :class:`Oracle`: knows the map and patients; shortest paths (the lower bound).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.baselines import _kernels as K
from sim.grid import GridMap


@dataclass
class Knowledge:
    """What a searcher is told before a search."""

    width: int
    height: int
    start: int  # state index of the start cell
    rng: np.ndarray  # sim.rng state (uint64[4]); the searcher owns it and advances it
    dynamic: bool = False  # obstacles may move (the mission says so)
    truth: GridMap | None = None  # only for searchers with needs_truth (the oracle)


@dataclass
class Observation:
    """What the drone senses after a step (and at the start, before the first action)."""

    cell: int  # state index the drone is in
    neighbours_blocked: tuple[bool, bool, bool, bool]  # UP DOWN LEFT RIGHT; off-grid = blocked
    bumped: bool = False  # the last action left the drone where it was
    patient_found: bool = False  # a patient was found in this cell just now
    step: int = 0  # steps taken so far
    obstacles: np.ndarray | None = None  # true obstacles now (needs_truth searchers only)
    found: np.ndarray | None = None  # which patients are rescued (needs_truth searchers only)


class Searcher:
    """Base of the built-in searchers: holds the knowledge arrays and runs the shared kernel.

    Subclasses set ``name`` and ``kind`` and may fill parameters in :meth:`_configure`.
    Custom searchers need only ``name``, ``reset(knowledge)`` and ``act(observation)``.
    """

    name: str = "searcher"
    kind: int = -1
    needs_truth: bool = False

    def __init__(self, stale_after: int = 50) -> None:
        # Dynamic maps: a cell sensed blocked more than stale_after steps ago is planned as
        # unknown (with move_prob 0.1 an obstacle has then tried to move ~5 times).
        self.stale_after = int(stale_after)

    def _configure(self) -> None:
        """Set searcher-specific slots of ``self.state`` / ``self.fp`` (after reset)."""

    def reset(self, knowledge: Knowledge) -> None:
        self.knowledge = knowledge
        w, h = knowledge.width, knowledge.height
        n = w * h
        self.width, self.height = w, h
        self.known = np.full(n, -1, dtype=np.int8)
        self.last_seen = np.full(n, -1, dtype=np.int64)
        self.visits = np.zeros(n, dtype=np.int64)
        self.state = np.zeros(K.N_STATE, dtype=np.int64)
        self.fp = np.zeros(K.N_FP, dtype=np.float64)
        self.plan = np.zeros(n, dtype=np.int64)
        self.qa = np.zeros(n, dtype=np.int64)
        self.qb = np.zeros(n, dtype=np.int64)
        self.qc = np.zeros(n, dtype=np.int64)
        self.bel = np.zeros(n, dtype=np.int8)
        self.rng = knowledge.rng
        self.state[K.ST_DYNAMIC] = 1 if knowledge.dynamic else 0
        self.state[K.ST_STALE] = self.stale_after
        self.state[K.ST_GOAL] = -1
        if self.needs_truth:
            if knowledge.truth is None:
                raise ValueError(f"{self.name} needs the true map (Knowledge.truth)")
            self.patients = np.asarray(knowledge.truth.patients, dtype=np.int64)
        else:
            self.patients = np.zeros(0, dtype=np.int64)
        self._no_truth = np.zeros(n, dtype=np.uint8)
        self._no_found = np.zeros(len(self.patients), dtype=np.uint8)
        self._configure()

    def act(self, obs: Observation) -> int:
        """Fold the observation into the knowledge and decide the next action."""
        nb = np.array(obs.neighbours_blocked, dtype=np.uint8)
        K.fold_observation(
            self.known,
            self.last_seen,
            self.visits,
            obs.cell,
            nb,
            obs.step,
            self.width,
            self.height,
        )
        truth = self._no_truth if obs.obstacles is None else obs.obstacles
        found = self._no_found if obs.found is None else obs.found
        return int(
            K.decide(
                self.kind,
                obs.cell,
                self.width,
                self.height,
                obs.step,
                self.known,
                self.last_seen,
                self.visits,
                self.state,
                self.fp,
                self.plan,
                self.qa,
                self.qb,
                self.qc,
                self.bel,
                self.rng,
                truth,
                self.patients,
                found,
            )
        )

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


class RandomWalk(Searcher):
    """Uniform random actions, blind to what it senses (bumps included): the floor."""

    name = "random_walk"
    kind = K.RANDOM_WALK


class APF(Searcher):
    """Artificial potential field exactly as the paper's Appendix A.

    ``F_total = F_attr + F_rep`` on the drone's known map (cells it has not sensed count as
    free, as W is 1 only for obstacles; in dynamic maps stale obstacles count as unknown):

    - ``F_attr = (1/N) Σ_{(dx,dy) in 8-neighbourhood} (1 - W(x+dx, y+dy)) (dx, dy)``, N the
      number of free neighbours; an off-grid neighbour is not free (it cannot be flown to).
    - ``F_rep = Σ_{known obstacles, d < d_thresh} (1/d²) (x - x_o, y - y_o) / d``, d Euclidean,
      ``d_thresh = 5`` (the paper's five units); the grid edge does not repel.

    Force to move: the axis of the larger |component|, in its sign's direction (``+x`` right,
    ``+y`` up); a tie picks one of the two moves at random; a zero force (open space: the
    neighbourhood is symmetric) a random one of the 4 moves. APF flies where the force points,
    even into a known obstacle (a bump): that is the method, and why it stalls.
    """

    name = "apf"
    kind = K.APF

    def __init__(self, d_thresh: float = 5.0, stale_after: int = 50) -> None:
        super().__init__(stale_after)
        self.d_thresh = float(d_thresh)

    def _configure(self) -> None:
        self.fp[K.FP_DTHRESH] = self.d_thresh

    @property
    def last_force(self) -> tuple[float, float]:
        return float(self.fp[K.FP_FX]), float(self.fp[K.FP_FY])


class RRT(Searcher):
    """An RRT as an online explorer of the unknown grid.

    When it has no branch to fly, it draws a goal uniformly among the unvisited cells reachable
    under its belief (known-free and unknown cells; known obstacles excluded) and grows an RRT
    from its cell: samples uniform over the grid (the goal with probability ``goal_bias``), the
    nearest tree node (squared Euclidean, ties to the older node) extends one cell toward the
    sample (axis of the larger offset, the other axis if blocked or already in the tree), until
    the goal joins the tree or ``max_iter`` samples are drawn (then the node nearest the goal).
    The drone flies the tree branch root -> that node one cell per step, unsmoothed (RRT paths
    wander; that is part of the method). It grows a new tree when the branch ends, when a cell
    of the rest of the branch is sensed blocked, after a bump, or when the goal gets visited on
    the way. Every next cell is a sensed neighbour, so it never flies into a known obstacle.
    """

    name = "rrt"
    kind = K.RRT

    def __init__(
        self, goal_bias: float = 0.1, max_iter: int | None = None, stale_after: int = 50
    ) -> None:
        super().__init__(stale_after)
        self.goal_bias = float(goal_bias)
        self.max_iter = max_iter

    def _configure(self) -> None:
        n = self.width * self.height
        self.fp[K.FP_GOAL_BIAS] = self.goal_bias
        self.state[K.ST_MAX_ITER] = self.max_iter if self.max_iter is not None else 4 * n


class Frontier(Searcher):
    """Frontier-based exploration (Yamauchi 1997) for 4-neighbour sensing: each step, BFS over
    known-free cells from the drone to the nearest cell it has not visited that is not known
    blocked (with 4-neighbour sensing these are the sensed-free cells next to visited ones),
    and take the first move of that path. Ties: BFS order (neighbours UP DOWN LEFT RIGHT).
    Replanning every step costs one BFS and copes with moving obstacles."""

    name = "frontier"
    kind = K.FRONTIER


class Lawnmower(Searcher):
    """Boustrophedon sweep, as survey tools fly it: rows along x, alternating direction,
    stepping along y, starting in the grid corner nearest the start cell. The next target is
    the next cell of the sweep that is unvisited, not known blocked and reachable (BFS over
    known-free and unknown cells, the detour around obstacles); cells that are not are skipped
    for this pass. Cells already covered on a detour are not flown again. After the last cell a
    new pass covers what was skipped (useful when obstacles move)."""

    name = "lawnmower"
    kind = K.LAWNMOWER

    def _configure(self) -> None:
        k = self.knowledge
        x, y = k.start % k.width, k.start // k.width
        corner = (1 if 2 * x > k.width - 1 else 0) | (2 if 2 * y > k.height - 1 else 0)
        self.state[K.ST_CORNER] = corner
        self.state[K.ST_PTR] = 0


class Oracle(Searcher):
    """Knows the true map (as it is now, in dynamic maps) and the patients: each step a BFS on
    the true obstacles and the first move of a shortest path to the next patient of the best
    order, replanned every step. Order: exact over all permutations of the remaining
    reachable patients (up to 6), greedy nearest beyond.

    ``objective="first"`` (default): the nearest patient first (steps to first = the shortest
    path length, a lower bound for every searcher), then the order that finishes soonest.
    ``objective="all"``: the order that finishes soonest (steps to all = the lower bound on
    static maps; its first find may come later than the nearest patient's distance).
    """

    name = "oracle"
    kind = K.ORACLE
    needs_truth = True

    def __init__(self, objective: str = "first") -> None:
        super().__init__(stale_after=0)
        if objective not in ("first", "all"):
            raise ValueError(f"oracle objective must be 'first' or 'all', got {objective!r}")
        self.objective = objective
        if objective == "all":
            self.name = "oracle_all"

    def _configure(self) -> None:
        self.state[K.ST_OBJECTIVE] = K.OBJ_FIRST if self.objective == "first" else K.OBJ_ALL


SEARCHERS: dict[str, type[Searcher]] = {
    "oracle": Oracle,
    "frontier": Frontier,
    "lawnmower": Lawnmower,
    "rrt": RRT,
    "apf": APF,
    "random_walk": RandomWalk,
}


def make_searcher(name: str, **kwargs: object) -> Searcher:
    """A searcher by name (see ``SEARCHERS``); ``oracle_all`` is the oracle with
    ``objective="all"``."""
    if name == "oracle_all":
        return Oracle(objective="all")
    try:
        cls = SEARCHERS[name]
    except KeyError:
        raise ValueError(
            f"unknown searcher {name!r}; choose from {', '.join(SEARCHERS)}, oracle_all"
        ) from None
    return cls(**kwargs)  # type: ignore[arg-type]
