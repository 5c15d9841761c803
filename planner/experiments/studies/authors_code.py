"""Side study (not in the paper): Figure 6's learners under the settings of the authors' public
scripts (JiangshanXu/SR_LLRL; DESIGN.md, "Their code is not the spec"), one change at a time,
to see which difference explains the gap between our Figures 5-6 and theirs. Same maps and
seeds as ``main`` and ``sr-impact``.

- Q starting at V_max = R_max / (1 - gamma) = 20 (their agents start at V_max), with and
  without SR: does it explain the paper's "< 1 for every learner without SR"?
- H scaled by 0.01: does the size of the shaping term matter, or only its sign?
- Their scripts' settings: gamma 0.95, alpha 0.1, V_max from value iteration on the maps
  (about R_max = 2 when a patient ends the episode), Q starting there, H <= (1 - gamma) V_max.
"""

from __future__ import annotations

from planner.experiments.lifelong_study import Group, LifelongStudy
from planner.experiments.paper_values import SR_IMPACT_NON_SR_BELOW, SR_IMPACT_SR_SARSA
from planner.experiments.study import Results

SR_ROWS = (
    "sr_sarsa_lambda",
    "sr_sarsa_lambda_q0vmax",
    "sr_sarsa_lambda_h001",
    "sr_sarsa_lambda_code",
)


class AuthorsCodeStudy(LifelongStudy):
    name = "authors-code"
    title = "Side study: the authors' code settings, one change at a time (Figures 5-6)"
    figname = "Side study"
    default_rows = (
        "sr_sarsa_lambda",  # the reference: the paper's equations as we read them (sr-impact)
        "sr_sarsa_lambda_q0vmax",
        "sarsa_lambda_q0vmax",
        "dyna_q_q0vmax",
        "ms_sarsa_q0vmax",
        "sr_sarsa_lambda_h001",
        "sr_sarsa_lambda_code",
        "sarsa_lambda_code",
    )
    groups = [Group("paper", "20x20, 100 obstacles, 3 patients")]

    def paper_cell(self, group: str, rid: str) -> float | None:
        return SR_IMPACT_SR_SARSA if rid in SR_ROWS else None

    def paper_text(self, rid: str) -> str:
        if rid in SR_ROWS:
            return f"≈ {SR_IMPACT_SR_SARSA} (SR Sarsa(λ), Figure 6)"
        return f"< {SR_IMPACT_NON_SR_BELOW:g} in every episode (Figure 6)"

    def notes(self, res: Results) -> str:
        return (
            "Not a study of the paper. Each row changes one thing against the first (SR "
            "Sarsa(λ) as in `sr-impact`; same seeds, same maps): Q0 = V_max = 20; H x 0.01; or "
            "the authors' script settings "
            "(gamma 0.95, alpha 0.1, Q0 = 2, H <= 0.1). The rows' exact settings are in "
            "`settings.json`.\n"
        )


STUDY = AuthorsCodeStudy()
