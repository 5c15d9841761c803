"""Learner rows of the studies: one registry entry per line of a table or curve of a figure.

Adding a learner to the studies (e.g. issue 8's exploring learner) is one entry here plus its id
in a study's row tuple (or ``--rows`` on the command line). ``learner`` is a name in
``planner.learners.LEARNERS``; ``settings`` overrides fields of ``LearnerSettings`` (the paper's
hyperparameters are its defaults: alpha 0.05, epsilon 0.1, gamma 0.9, lambda 0.9, n 5).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from planner.errors import user_error


@dataclass(frozen=True)
class Row:
    id: str
    label: str
    learner: str
    use_sr: bool
    settings: dict[str, Any] = field(default_factory=dict)
    # Scale of the SR term: H = sr_r_max * D(s,a,s')/D(s). None: the package's R_max (2), i.e.
    # eq. (7) with V_max = R_max / (1 - gamma). The side study scales it down.
    sr_r_max: float | None = None
    # Who flies the test searches (Tables 4-10): None = the row's learner; "explorer" = issue
    # 8's SR Sarsa(λ) + directed exploration (planner.explore_eval.fly_explorer), pre-trained by
    # its own search flights (planner.explore_eval.lifelong_explorer, docs/EXPLORER.md).
    flyer: str | None = None


Q0VMAX = {"q_init": 20.0}  # V_max = R_max / (1 - gamma) = 2 / 0.1
# The authors' scripts (JiangshanXu/SR_LLRL, rescue_main_*.py): gamma 0.95, alpha 0.1, and V_max
# taken from value iteration on the maps, about R_max = 2 when a patient ends the episode; Q
# starts at that V_max and H = (1 - gamma) V_max D/D(s) <= 0.1.
CODE = {"gamma": 0.95, "alpha": 0.1, "q_init": 2.0}

ROWS: dict[str, Row] = {
    r.id: r
    for r in (
        # The paper's lifelong learners (all with the SR shaping term).
        Row("sr_sarsa_lambda", "SR Sarsa(λ)", "sarsa_lambda", True),
        Row("sr_dyna_q", "SR Dyna-Q", "dyna_q", True),
        Row("sr_ms_sarsa", "SR MS Sarsa", "nstep_sarsa", True),
        Row("sr_llrl", "SR-LLRL", "q_learning", True),
        # The same update rules without SR (Figure 6).
        Row("sarsa_lambda", "Sarsa(λ)", "sarsa_lambda", False),
        Row("dyna_q", "Dyna-Q", "dyna_q", False),
        Row("ms_sarsa", "MS Sarsa", "nstep_sarsa", False),
        Row("q_learning", "Q-learning", "q_learning", False),
        # Issue 8's searching learner: explorer pre-training flights and test flights.
        Row(
            "explorer",
            "Explorer (SR Sarsa(λ) + directed exploration)",
            "sarsa_lambda",
            True,
            flyer="explorer",
        ),
        # Trace ablation (Figure 7).
        Row(
            "sr_sarsa_lambda_acc",
            "SR Sarsa(λ), accumulating",
            "sarsa_lambda",
            True,
            {"traces": "accumulating"},
        ),
        Row(
            "sr_sarsa_lambda_rep",
            "SR Sarsa(λ), replacing",
            "sarsa_lambda",
            True,
            {"traces": "replacing"},
        ),
        # Side study q0-vmax: the authors' code starts Q at V_max = R_max / (1 - gamma) = 20.
        Row("sr_sarsa_lambda_q0vmax", "SR Sarsa(λ), Q0 = V_max", "sarsa_lambda", True, Q0VMAX),
        Row("sarsa_lambda_q0vmax", "Sarsa(λ), Q0 = V_max", "sarsa_lambda", False, Q0VMAX),
        Row("dyna_q_q0vmax", "Dyna-Q, Q0 = V_max", "dyna_q", False, Q0VMAX),
        Row("ms_sarsa_q0vmax", "MS Sarsa, Q0 = V_max", "nstep_sarsa", False, Q0VMAX),
        Row("sr_sarsa_lambda_h001", "SR Sarsa(λ), H x 0.01", "sarsa_lambda", True, sr_r_max=0.02),
        Row(
            "sr_sarsa_lambda_code",
            "SR Sarsa(λ), authors' script settings",
            "sarsa_lambda",
            True,
            CODE,
            sr_r_max=0.1,
        ),
        Row("sarsa_lambda_code", "Sarsa(λ), authors' script settings", "sarsa_lambda", False, CODE),
    )
}

# The four learners of Figure 5 and Tables 2-3, in the paper's column order.
PAPER_SR_ROWS: tuple[str, ...] = ("sr_sarsa_lambda", "sr_dyna_q", "sr_ms_sarsa", "sr_llrl")

# Relative cost per environment step, for scheduling the longest runs first (Dyna-Q does
# ``planning_steps`` model updates per real step).
COST: dict[str, float] = {"dyna_q": 4.0}


def get_row(row_id: str) -> Row:
    try:
        return ROWS[row_id]
    except KeyError:
        raise user_error(
            "--rows", row_id, f"unknown learner row; known: {', '.join(ROWS)}"
        ) from None


def available_learners() -> set[str] | None:
    """Names in ``planner.learners.LEARNERS``, or None when the learners are not importable."""
    try:
        from planner.learners import LEARNERS
    except ImportError:
        return None
    return set(LEARNERS)


def learner_settings(row: Row) -> Any:
    """The ``LearnerSettings`` of a row: the package defaults (the paper's) plus its overrides."""
    from planner.learners import LearnerSettings

    return LearnerSettings(**row.settings)
