"""Figure 6: SR Sarsa(λ) against the same update rules without the SR term."""

from __future__ import annotations

from planner.experiments.lifelong_study import Group, LifelongStudy
from planner.experiments.paper_values import (
    SR_IMPACT_NON_SR_BELOW,
    SR_IMPACT_SR_SARSA,
    TEXT_VALUES,
)
from planner.experiments.study import Results


class SRImpactStudy(LifelongStudy):
    name = "sr-impact"
    title = "Figure 6: impact of the SR heuristic (SR Sarsa(λ) vs Sarsa(λ), Dyna-Q, MS Sarsa)"
    figname = "Figure 6"
    default_rows = ("sr_sarsa_lambda", "sarsa_lambda", "dyna_q", "ms_sarsa")
    groups = [Group("paper", "20x20, 100 obstacles, 3 patients")]

    def paper_cell(self, group: str, rid: str) -> float | None:
        return SR_IMPACT_SR_SARSA if rid == "sr_sarsa_lambda" else None

    def paper_text(self, rid: str) -> str:
        if rid == "sr_sarsa_lambda":
            return f"≈ {SR_IMPACT_SR_SARSA}"
        return f"< {SR_IMPACT_NON_SR_BELOW:g} in every episode"

    def notes(self, res: Results) -> str:
        return f"Published (no table; read from the text): {TEXT_VALUES['sr-impact']}\n"


STUDY = SRImpactStudy()
