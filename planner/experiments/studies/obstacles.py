"""Table 2 and Figure 8: the four SR learners on maps with 100, 80, 60, 40 and 20 obstacles."""

from __future__ import annotations

from planner.experiments.lifelong_study import Group, LifelongStudy
from planner.experiments.paper_values import TABLE2_OBSTACLES
from planner.experiments.rows import PAPER_SR_ROWS


class ObstaclesStudy(LifelongStudy):
    name = "obstacles"
    title = "Table 2: average reward by number of obstacles"
    figname = "Figure 8"
    group_head = "obstacles"
    default_rows = PAPER_SR_ROWS
    groups = [Group(f"obst{n}", str(n), {"n_obstacles": n}) for n in TABLE2_OBSTACLES]

    def paper_cell(self, group: str, rid: str) -> float | None:
        return TABLE2_OBSTACLES[int(group.removeprefix("obst"))].get(rid)


STUDY = ObstaclesStudy()
