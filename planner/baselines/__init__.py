"""Classical searchers on the same unknown-map search as the learners (docs in
:mod:`planner.baselines.searchers` and :mod:`planner.baselines.search`)."""

from planner.baselines.search import SearchResult, run_search, start_cell
from planner.baselines.searchers import (
    APF,
    RRT,
    SEARCHERS,
    Frontier,
    Knowledge,
    Lawnmower,
    Observation,
    Oracle,
    RandomWalk,
    Searcher,
    make_searcher,
)
from planner.baselines.table import CLASSICAL, classical_table

__all__ = [
    "APF",
    "CLASSICAL",
    "RRT",
    "SEARCHERS",
    "Frontier",
    "Knowledge",
    "Lawnmower",
    "Observation",
    "Oracle",
    "RandomWalk",
    "SearchResult",
    "Searcher",
    "classical_table",
    "make_searcher",
    "run_search",
    "start_cell",
]
