"""Figure 7: SR Sarsa(λ) with accumulating against replacing eligibility traces."""

from __future__ import annotations

from planner.experiments.lifelong_study import Group, LifelongStudy
from planner.experiments.paper_values import TEXT_VALUES
from planner.experiments.study import Results


class TracesStudy(LifelongStudy):
    name = "traces"
    title = "Figure 7: accumulating vs replacing traces (SR Sarsa(λ))"
    figname = "Figure 7"
    default_rows = ("sr_sarsa_lambda_acc", "sr_sarsa_lambda_rep")
    groups = [Group("paper", "20x20, 100 obstacles, 3 patients")]

    def paper_text(self, rid: str) -> str:
        return {
            "sr_sarsa_lambda_acc": "higher, keeps improving",
            "sr_sarsa_lambda_rep": "drops, does not recover",
        }.get(rid, "—")

    def notes(self, res: Results) -> str:
        return f"Published (no numbers): {TEXT_VALUES['traces']}\n"


STUDY = TracesStudy()
