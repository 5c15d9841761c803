"""Side study (not in the paper): Figure 6's learners with Q starting at V_max = 20, as in the
authors' public code (DESIGN.md, "Their code is not the spec"), to see how much of the gap
between our Figure 6 and theirs that one difference explains. Compare with ``sr-impact``
(same maps and seeds, Q starting at 0 as the paper's Algorithm 1 states)."""

from __future__ import annotations

from planner.experiments.lifelong_study import Group, LifelongStudy
from planner.experiments.paper_values import SR_IMPACT_NON_SR_BELOW, SR_IMPACT_SR_SARSA
from planner.experiments.study import Results


class Q0VmaxStudy(LifelongStudy):
    name = "q0-vmax"
    title = "Side study: Figure 6 with Q starting at V_max (the authors' code)"
    figname = "Figure 6, Q0 = V_max"
    default_rows = ("sr_sarsa_lambda_q0vmax", "sarsa_lambda_q0vmax", "dyna_q_q0vmax",
                    "ms_sarsa_q0vmax")  # fmt: skip
    groups = [Group("paper", "20x20, 100 obstacles, 3 patients")]

    def paper_cell(self, group: str, rid: str) -> float | None:
        return SR_IMPACT_SR_SARSA if rid == "sr_sarsa_lambda_q0vmax" else None

    def paper_text(self, rid: str) -> str:
        if rid == "sr_sarsa_lambda_q0vmax":
            return f"≈ {SR_IMPACT_SR_SARSA} (Figure 6)"
        return f"< {SR_IMPACT_NON_SR_BELOW:g} in every episode (Figure 6)"

    def notes(self, res: Results) -> str:
        return (
            "Not a study of the paper: the paper's Algorithm 1 starts Q at 0. The authors' code "
            "starts it at V_max; this study changes only that, so its difference from "
            "`sr-impact` (same seeds, same maps) is the effect of that one choice.\n"
        )


STUDY = Q0VmaxStudy()
