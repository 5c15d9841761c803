"""Table 3 and Figure 9: the four SR learners with 1, 2 and 3 trapped people."""

from __future__ import annotations

from planner.experiments.lifelong_study import Group, LifelongStudy
from planner.experiments.paper_values import TABLE3_PATIENTS
from planner.experiments.rows import PAPER_SR_ROWS


class PatientsStudy(LifelongStudy):
    name = "patients"
    title = "Table 3: average reward by number of trapped people"
    figname = "Figure 9"
    group_head = "trapped count"
    default_rows = PAPER_SR_ROWS
    groups = [Group(f"pat{n}", str(n), {"n_patients": n}) for n in TABLE3_PATIENTS]

    def paper_cell(self, group: str, rid: str) -> float | None:
        return TABLE3_PATIENTS[int(group.removeprefix("pat"))].get(rid)


STUDY = PatientsStudy()
