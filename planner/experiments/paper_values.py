"""The paper's published numbers, as data, so every report can print them beside ours.

Source: Xu et al., Drones 2025, 9(6), 409 (``shared/paper/xu2025_sr_sarsa_lambda_drones.txt``).
Each constant cites its table (line numbers of that text file). Learner keys are the row ids of
:mod:`planner.experiments.rows`. Values are copied digit for digit; oddities of the source are
kept and noted rather than "fixed".
"""

from __future__ import annotations

# Pre-training environment counts T of Tables 4-9 (column heads).
T_VALUES: tuple[int, ...] = (0, 10, 20, 30, 40)

# Table 2 (lines 361-375): average reward per episode by number of obstacles.
TABLE2_OBSTACLES: dict[int, dict[str, float]] = {
    100: {"sr_sarsa_lambda": 7.56, "sr_dyna_q": 3.24, "sr_ms_sarsa": 1.32, "sr_llrl": 1.39},
    80: {"sr_sarsa_lambda": 6.28, "sr_dyna_q": 5.47, "sr_ms_sarsa": 2.98, "sr_llrl": 3.31},
    60: {"sr_sarsa_lambda": 9.12, "sr_dyna_q": 8.12, "sr_ms_sarsa": 4.62, "sr_llrl": 3.13},
    40: {"sr_sarsa_lambda": 10.87, "sr_dyna_q": 15.03, "sr_ms_sarsa": 8.36, "sr_llrl": 8.91},
    20: {"sr_sarsa_lambda": 13.12, "sr_dyna_q": 16.11, "sr_ms_sarsa": 15.94, "sr_llrl": 13.98},
}

# Table 3 (lines 376-388): average reward per episode by number of trapped people.
TABLE3_PATIENTS: dict[int, dict[str, float]] = {
    1: {"sr_sarsa_lambda": 4.52, "sr_dyna_q": 2.31, "sr_ms_sarsa": 2.17, "sr_llrl": 2.63},
    2: {"sr_sarsa_lambda": 9.54, "sr_dyna_q": 2.48, "sr_ms_sarsa": 4.37, "sr_llrl": 7.09},
    3: {"sr_sarsa_lambda": 7.62, "sr_dyna_q": 5.62, "sr_ms_sarsa": 3.98, "sr_llrl": 4.62},
}

# Tables 4-9 (lines 389-448): SR Sarsa(lambda) after T pre-training environments, 10,000-step
# budget. "first" = steps to the first patient, "found" = fraction of patients found.
# Table 5 prints 13,560.5 steps at T = 20, above the 10,000-step budget: kept as published.
SEARCH_TABLES: dict[str, dict[str, object]] = {
    "table4": {
        "title": "Table 4. Depth-first exploration (static)",
        "first": (2751.3, 2908.5, 1562.5, 1751.5, 1251.7),
        "found": (0.90, 0.97, 0.97, 1.0, 1.0),
    },
    "table5": {
        "title": "Table 5. Breadth-first exploration (static)",
        "first": (7180.2, 8195.5, 13560.5, 6453.3, 4830.9),
        "found": (0.63, 0.67, 0.60, 0.73, 0.67),
    },
    "table6": {
        "title": "Table 6. Pre-train dynamic, test dynamic",
        "first": (917.0, 1002.5, 1018.3, 878.0, 1304.0),
        "found": (0.97, 0.97, 0.97, 1.0, 0.93),
    },
    "table7": {
        "title": "Table 7. Pre-train dynamic, test static",
        "first": (2118.8, 2295.0, 2970.2, 2468.8, 2247.0),
        "found": (0.97, 0.93, 0.97, 1.0, 0.97),
    },
    "table8": {
        "title": "Table 8. Pre-train static, test dynamic (depth-first)",
        "first": (963.5, 1214.1, 975.5, 818.5, 874.9),
        "found": (1.0, 0.93, 0.97, 1.0, 0.97),
    },
    "table9": {
        "title": "Table 9. Pre-train static, test dynamic (breadth-first)",
        "first": (2966.5, 1690.1, 2358.3, 2422.7, 2413.1),
        "found": (1.0, 0.90, 0.93, 0.97, 0.97),
    },
}

# Table 10 (lines 449-460): steps to the first patient and patients' coverage (fraction) within
# 10,000 steps. APF's 10,000 means "never found within the budget".
TABLE10_CLASSICAL: dict[str, dict[str, dict[str, float]]] = {
    "static": {
        "rrt": {"first": 2621.0, "found": 0.6667},
        "apf": {"first": 10000.0, "found": 0.0},
        "sr_sarsa_lambda": {"first": 1251.7, "found": 1.0},
    },
    "dynamic": {
        "rrt": {"first": 842.0, "found": 1.0},
        "apf": {"first": 10000.0, "found": 0.0},
        "sr_sarsa_lambda": {"first": 818.5, "found": 1.0},
    },
}

# Numbers given only in the text (figures have no published data).
TEXT_VALUES: dict[str, str] = {
    "main": (
        "Section 4 (line 147): SR Sarsa(λ)'s average reward is 'almost twice' SR Dyna-Q's, "
        "the second best; SR-LLRL is the worst. Abstract (line 15): +46% average reward over "
        "baseline RL algorithms."
    ),
    "sr-impact": (
        "Section 4.1 (line 154): none of Dyna-Q, Sarsa(λ), MS Sarsa without SR reaches an "
        "average reward of 1 in any episode; SR Sarsa(λ) reaches about 8.6."
    ),
    "traces": (
        "Section 4.2.1: accumulating traces keep improving and end higher; replacing traces "
        "become unstable after some episodes and do not recover (no numbers given)."
    ),
    "dynamic": (
        "Section 4.3 (Figure 10): with 40 dynamic pre-training environments SR Dyna-Q and SR-LLRL "
        "have a better average return than SR Sarsa(λ) (no numbers given)."
    ),
}

# Section 4.1: SR Sarsa(lambda)'s average reward in Figure 6, and the ceiling of the others.
SR_IMPACT_SR_SARSA = 8.6
SR_IMPACT_NON_SR_BELOW = 1.0
