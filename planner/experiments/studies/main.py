"""Figure 5: the four lifelong learners with SR over 40 environments of the paper's map."""

from __future__ import annotations

from planner.experiments.lifelong_study import Group, LifelongStudy
from planner.experiments.paper_values import TEXT_VALUES
from planner.experiments.rows import PAPER_SR_ROWS
from planner.experiments.study import Results


class MainStudy(LifelongStudy):
    name = "main"
    title = "Figure 5: SR Sarsa(λ), SR Dyna-Q, SR MS Sarsa and SR-LLRL, lifelong"
    figname = "Figure 5"
    default_rows = PAPER_SR_ROWS
    groups = [Group("paper", "20x20, 100 obstacles, 3 patients")]

    def paper_text(self, rid: str) -> str:
        return {
            "sr_sarsa_lambda": "best; ≈ 2x SR Dyna-Q",
            "sr_dyna_q": "second",
            "sr_llrl": "worst",
        }.get(rid, "—")

    def notes(self, res: Results) -> str:
        return f"Published (no table; read from the text): {TEXT_VALUES['main']}\n"


STUDY = MainStudy()
