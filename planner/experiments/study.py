"""What a study is: a list of configurations, a function that does one run (one seed x one
configuration) and a report over all runs. The runner does the rest (fan-out, resume, files)."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from planner.experiments.sizes import Size

RunData = dict[str, np.ndarray]


@dataclass(frozen=True)
class Config:
    """One configuration of a study; ``params`` (JSON-able) is all its run function needs."""

    id: str  # unique within the study and safe as a folder name
    params: dict[str, Any]
    cost: float = 1.0  # relative run time, to start the longest runs first


@dataclass
class Results:
    """Everything a report needs: the runs' data by configuration, in seed order."""

    study: Study
    out: Path
    size: Size
    protocol: str
    seeds: list[int]
    configs: list[Config]
    data: dict[str, list[RunData]] = field(default_factory=dict)

    def config(self, cid: str) -> Config:
        return next(c for c in self.configs if c.id == cid)


def write_report(res: Results, md: list[str], figs: list[str]) -> None:
    """``res.out/report.md``: the sections in ``md``, then the figures (every study's report
    ends the same way)."""
    md.append("\n## Figures\n\n" + "".join(f"![{f}]({f})\n\n" for f in figs))
    (res.out / "report.md").write_text("".join(md))


class Study(ABC):
    name: str
    title: str
    # Episode protocols this study accepts; the first is its default. One entry = fixed.
    protocols: tuple[str, ...] = ("paper", "mission")
    # Learner rows of the study (ids in planner.experiments.rows); --rows replaces them.
    default_rows: tuple[str, ...] = ()

    @abstractmethod
    def configs(self, size: Size, protocol: str, rows: tuple[str, ...]) -> list[Config]:
        """The configurations to run (each with every seed)."""

    @abstractmethod
    def run(self, params: dict[str, Any], seed: int, size: Size, protocol: str) -> RunData:
        """One run; must depend only on its arguments (streams derive from ``seed``)."""

    @abstractmethod
    def report(self, res: Results) -> dict[str, Any]:
        """Write CSVs, report.md and figures into ``res.out``; return the JSON summary."""
