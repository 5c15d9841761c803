"""How big a study run is: the paper's size and the ``--quick`` smoke-test size."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any


@dataclass(frozen=True)
class Size:
    n_envs: int = 40  # lifelong environments per run (the paper's 40)
    n_episodes: int = 200  # episodes per environment
    max_steps: int = 200  # steps per episode
    t_values: tuple[int, ...] = (0, 10, 20, 30, 40)  # pre-training environments (Tables 4-9)
    budget: int = 10_000  # search budget in steps (Tables 4-10)
    leg_steps: int = 200  # breadth-first: steps per leg before going back to the base
    n_test: int = 10  # test maps per seed in the search studies

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["t_values"] = list(self.t_values)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Size:
        d = dict(d)
        d["t_values"] = tuple(d["t_values"])
        return cls(**d)


PAPER = Size()
# Seconds per study: a few tiny environments, enough to exercise every code path.
QUICK = Size(
    n_envs=3, n_episodes=4, max_steps=30, t_values=(0, 1, 2), budget=300, leg_steps=30, n_test=2
)
QUICK_SEEDS = 2
