"""The rescue map: a W x H grid with obstacles, the rescuers' start cells and patients.

Conventions (shared by every part of the project, see README "Conventions"):
cell ``(x, y)`` with ``0 <= x < W``, ``0 <= y < H``; state index ``s = y * W + x``;
``+y`` is north, ``+x`` is east.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# Actions, as in the paper's transition model.
UP, DOWN, LEFT, RIGHT = 0, 1, 2, 3
N_ACTIONS = 4
ACTION_NAMES = ("up", "down", "left", "right")
DX = np.array([0, 0, -1, 1], dtype=np.int64)
DY = np.array([1, -1, 0, 0], dtype=np.int64)

# Default per-step move probability of each dynamic obstacle (the paper gives none; see
# sim.generator). Here, not in sim.generator, so the text-map loader need not import numba.
DEFAULT_MOVE_PROB = 0.1


@dataclass(frozen=True)
class GridMap:
    """One rescue environment.

    ``obstacles`` is a flat ``uint8`` array of length ``W * H`` indexed by state; ``starts`` and
    ``patients`` hold state indices. ``dynamic`` obstacles move during an episode (see
    :mod:`sim.kernels` for the rule); ``move_prob`` is the per-step probability that each one moves.
    """

    width: int
    height: int
    obstacles: np.ndarray
    starts: np.ndarray
    patients: np.ndarray
    dynamic: bool = False
    move_prob: float = 0.0
    name: str = field(default="")

    def __post_init__(self) -> None:
        n = self.width * self.height
        obs = np.ascontiguousarray(self.obstacles, dtype=np.uint8).reshape(-1)
        if obs.shape[0] != n:
            raise ValueError(f"obstacles has {obs.shape[0]} cells, expected {n}")
        object.__setattr__(self, "obstacles", obs)
        object.__setattr__(self, "starts", np.asarray(self.starts, dtype=np.int64).reshape(-1))
        object.__setattr__(self, "patients", np.asarray(self.patients, dtype=np.int64).reshape(-1))
        for what, cells in (("start", self.starts), ("patient", self.patients)):
            for s in cells:
                if not 0 <= s < n:
                    raise ValueError(
                        f"{what} cell index {int(s)} is off the {self.width}x{self.height} grid"
                    )
                if obs[s]:
                    raise ValueError(f"{what} cell {self.cell(int(s))} is an obstacle")
        if len(self.starts) == 0:
            raise ValueError("a map needs at least one start cell")

    @property
    def n_states(self) -> int:
        return self.width * self.height

    def state(self, x: int, y: int) -> int:
        return y * self.width + x

    def cell(self, s: int) -> tuple[int, int]:
        return s % self.width, s // self.width

    def in_bounds(self, x: int, y: int) -> bool:
        return 0 <= x < self.width and 0 <= y < self.height

    def is_obstacle(self, x: int, y: int) -> bool:
        return bool(self.obstacles[y * self.width + x])

    def obstacle_grid(self) -> np.ndarray:
        """Obstacles as an ``(H, W)`` bool array, row ``y``, column ``x``."""
        return self.obstacles.reshape(self.height, self.width).astype(bool)

    def move(self, s: int, a: int) -> int:
        """The paper's transition: a move into an obstacle or off the grid stays put."""
        x, y = s % self.width, s // self.width
        nx, ny = x + int(DX[a]), y + int(DY[a])
        if not self.in_bounds(nx, ny) or self.obstacles[ny * self.width + nx]:
            return s
        return ny * self.width + nx
