"""Seeded generator of rescue environments (the paper's distribution by default).

An :class:`EnvDistribution` describes a family of maps; ``sample(rng)`` draws one
:class:`sim.grid.GridMap` from a :mod:`sim.rng` stream, ``sample_seeded(seed, k)`` draws
environment ``k`` of a run from the stream ``sim.rng.spawn(seed, 1, k)`` (docs/INTERFACES.md).

Decisions where the paper is vague (DESIGN.md, "Environment generation"):

- **Base (start cells).** The ``n_starts`` start cells are the same for every environment of a
  distribution: the cells nearest to the base centre ``base`` (default ``(1, 1)``, near the
  south-west corner) by Manhattan distance, ties broken by ``(y, x)``. With 5 starts that is the
  plus-shaped pad ``(1, 1), (1, 0), (0, 1), (2, 1), (1, 2)``. Taking whole distance shells
  keeps the pad connected. Start cells are never obstacles.
- **Obstacles.** ``n_obstacles`` distinct cells drawn uniformly among the non-start cells.
- **Reachability.** Distances are BFS shortest-path lengths (4-neighbour moves through free
  cells) from the nearest start cell. A layout is rejected when the region reachable from the
  base holds less than ``min_reachable`` of the free cells (a base walled into a pocket is not a
  search problem) or fewer candidate cells than patients.
- **Patients "far from the start".** Candidates are the reachable, free, non-start cells whose
  distance is at least the median candidate distance (the farther half by shortest path);
  ``n_patients`` distinct cells are drawn uniformly among them. So every patient is reachable.
- **Retries** draw from the same stream, so a seed always gives the same map; after
  ``max_tries`` rejected layouts a :class:`sim.errors.MapError` says the distribution is too dense.
- **Dynamic obstacles** (``dynamic=True``): every obstacle of the map moves by the rule in
  :mod:`sim.kernels` with probability ``move_prob`` per drone step (default 0.1: an obstacle moves
  about once every 10 steps, so the map changes within one 200-step episode but a path seen a few
  steps ago usually still holds). The paper uses 50 moving obstacles: ``paper_distribution(
  dynamic=True)`` sets ``n_obstacles=50`` unless given. Reachability is checked on the initial
  layout; obstacles never enter start or patient cells and keep moving, so no patient is walled
  in for good.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, replace

import numpy as np

from sim.errors import MapError
from sim.grid import DEFAULT_MOVE_PROB, GridMap
from sim.jit import njit
from sim.rng import randint, spawn

MAP_STREAM = 1  # spawn(seed, MAP_STREAM, k): the map of environment k (INTERFACES.md)


@njit
def bfs_distances(obst: np.ndarray, w: int, h: int, sources: np.ndarray) -> np.ndarray:
    """Shortest-path lengths (4-neighbour moves through free cells) from the nearest source;
    ``-1`` for unreachable cells and obstacles. Sources must be free."""
    n = w * h
    dist = np.full(n, -1, dtype=np.int64)
    queue = np.empty(n, dtype=np.int64)
    head = 0
    tail = 0
    for i in range(sources.shape[0]):
        s = sources[i]
        if dist[s] < 0 and not obst[s]:
            dist[s] = 0
            queue[tail] = s
            tail += 1
    while head < tail:
        c = queue[head]
        head += 1
        x = c % w
        y = c // w
        d = dist[c] + 1
        for k in range(4):
            if k == 0:
                if y + 1 >= h:
                    continue
                nb = c + w
            elif k == 1:
                if y == 0:
                    continue
                nb = c - w
            elif k == 2:
                if x == 0:
                    continue
                nb = c - 1
            else:
                if x + 1 >= w:
                    continue
                nb = c + 1
            if dist[nb] < 0 and not obst[nb]:
                dist[nb] = d
                queue[tail] = nb
                tail += 1
    return dist


@njit
def _choose(rng: np.ndarray, candidates: np.ndarray, k: int) -> np.ndarray:
    """``k`` distinct elements of ``candidates`` in draw order (partial Fisher-Yates)."""
    pool = candidates.copy()
    n = pool.shape[0]
    for i in range(k):
        j = i + randint(rng, n - i)
        t = pool[i]
        pool[i] = pool[j]
        pool[j] = t
    return pool[:k].copy()


def base_cells(width: int, height: int, n_starts: int, base: tuple[int, int]) -> np.ndarray:
    """The fixed start cells: the ``n_starts`` cells nearest to ``base`` (Manhattan distance,
    ties by ``(y, x)``), as state indices sorted ascending (the order a text picture gives)."""
    bx, by = base
    if not (0 <= bx < width and 0 <= by < height):
        raise MapError(f"distribution: base {base} is off the {width}x{height} grid")
    ys, xs = np.divmod(np.arange(width * height, dtype=np.int64), width)
    d = np.abs(xs - bx) + np.abs(ys - by)
    order = np.lexsort((xs, ys, d))  # last key is primary
    return np.sort(order[:n_starts]).astype(np.int64)


@dataclass(frozen=True)
class EnvDistribution:
    """A family of rescue maps; see the module docstring for every placement rule."""

    width: int = 20
    height: int = 20
    n_obstacles: int = 100
    n_patients: int = 3
    n_starts: int = 5
    base: tuple[int, int] = (1, 1)
    dynamic: bool = False
    move_prob: float = DEFAULT_MOVE_PROB
    min_reachable: float = 0.5
    max_tries: int = 1000
    name: str = "paper"

    def __post_init__(self) -> None:
        src = "distribution"
        if self.width < 1 or self.height < 1:
            raise MapError(f"{src}: grid must be at least 1x1, got {self.width}x{self.height}")
        n = self.width * self.height
        if self.n_starts < 1:
            raise MapError(f"{src}: need at least one start cell, got n_starts={self.n_starts}")
        if self.n_patients < 0 or self.n_obstacles < 0:
            raise MapError(f"{src}: n_patients and n_obstacles must be >= 0")
        if self.n_starts + self.n_obstacles + self.n_patients > n:
            raise MapError(
                f"{src}: {self.n_starts} starts + {self.n_obstacles} obstacles + "
                f"{self.n_patients} patients do not fit in {n} cells"
            )
        if not 0.0 <= self.move_prob <= 1.0:
            raise MapError(f"{src}: move_prob must be in [0, 1], got {self.move_prob}")
        if not 0.0 <= self.min_reachable <= 1.0:
            raise MapError(f"{src}: min_reachable must be in [0, 1], got {self.min_reachable}")
        object.__setattr__(self, "base", (int(self.base[0]), int(self.base[1])))
        base_cells(self.width, self.height, self.n_starts, self.base)  # validates base

    @property
    def starts(self) -> np.ndarray:
        """The base's start cells (state indices), identical for every map of the distribution."""
        return base_cells(self.width, self.height, self.n_starts, self.base)

    def sample(self, rng: np.ndarray, name: str = "") -> GridMap:
        """One map drawn from the ``sim.rng`` state ``rng`` (advanced in place)."""
        w, h = self.width, self.height
        n = w * h
        starts = self.starts
        is_start = np.zeros(n, dtype=bool)
        is_start[starts] = True
        non_start = np.flatnonzero(~is_start).astype(np.int64)
        for _ in range(self.max_tries):
            obst = np.zeros(n, dtype=np.uint8)
            obst[_choose(rng, non_start, self.n_obstacles)] = 1
            dist = bfs_distances(obst, w, h, starts)
            n_free = n - self.n_obstacles
            if int((dist >= 0).sum()) < self.min_reachable * n_free:
                continue
            cand = np.flatnonzero((dist > 0) & ~is_start).astype(np.int64)
            if cand.shape[0] < self.n_patients:
                continue
            if self.n_patients:
                threshold = np.sort(dist[cand])[cand.shape[0] // 2]
                far = cand[dist[cand] >= threshold]
                # sorted: patient ids follow state order, as when parsed from a text picture
                patients = np.sort(_choose(rng, far, self.n_patients))
            else:
                patients = np.zeros(0, dtype=np.int64)
            return GridMap(
                width=w,
                height=h,
                obstacles=obst,
                starts=starts,
                patients=patients,
                dynamic=self.dynamic,
                move_prob=self.move_prob if self.dynamic else 0.0,
                name=name,
            )
        raise MapError(
            f"distribution {self.name!r}: no usable layout in {self.max_tries} tries "
            f"({self.n_obstacles} obstacles on {w}x{h} wall in the base); use fewer obstacles"
        )

    def sample_seeded(self, seed: int, index: int) -> GridMap:
        """Environment ``index`` of a run seeded ``seed`` (stream ``spawn(seed, 1, index)``)."""
        return self.sample(spawn(seed, MAP_STREAM, index), name=f"{self.name}-s{seed}-e{index}")

    def with_(self, **overrides: object) -> EnvDistribution:
        """A copy with some fields changed (validated again)."""
        return replace(self, **overrides)


def paper_distribution(**overrides: object) -> EnvDistribution:
    """The paper's distribution: 20x20, 100 obstacles, 3 patients, 5 base start cells.

    ``dynamic=True`` alone gives the paper's dynamic setting of 50 moving obstacles.
    """
    if overrides.get("dynamic") and "n_obstacles" not in overrides:
        overrides["n_obstacles"] = 50
    if overrides.get("dynamic") and "name" not in overrides:
        overrides["name"] = "paper-dynamic"
    return EnvDistribution(**overrides)  # type: ignore[arg-type]


def map_hash(m: GridMap) -> str:
    """A stable sha256 hex digest of a map's layout and dynamics (not its name), for provenance:
    the same map drawn again, or dumped to text and loaded back, hashes the same."""
    h = hashlib.sha256()
    h.update(b"quake-planner-map-v1\0")
    h.update(np.array([m.width, m.height], dtype="<i8").tobytes())
    h.update(np.ascontiguousarray(m.obstacles, dtype=np.uint8).tobytes())
    for arr in (m.starts, m.patients):
        h.update(np.array([len(arr)], dtype="<i8").tobytes())
        h.update(np.ascontiguousarray(arr, dtype="<i8").tobytes())
    h.update(b"dynamic" if m.dynamic else b"static")
    h.update(np.array([m.move_prob if m.dynamic else 0.0], dtype="<f8").tobytes())
    return h.hexdigest()
