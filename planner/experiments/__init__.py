"""The paper's studies (section 4 of Xu et al. 2025), their runner, reports and figures.

Each study is one module of :mod:`planner.experiments.studies` exposing ``STUDY``; the registry
below maps the command-line names to them (imported lazily: a worker process loads only the
study it runs). ``planner experiment NAME`` runs one, ``planner experiment all`` every one.
"""

from __future__ import annotations

import importlib

from planner.errors import user_error
from planner.experiments.study import Study

# command-line name -> module of planner.experiments.studies (the order of `all`)
STUDIES: dict[str, str] = {
    "main": "main",  # Figure 5
    "sr-impact": "sr_impact",  # Figure 6
    "traces": "traces",  # Figure 7
    "obstacles": "obstacles",  # Table 2, Figure 8
    "patients": "patients",  # Table 3, Figure 9
    "strategy": "strategy",  # Tables 4-5
    "dynamic": "dynamic",  # Tables 6-9, Figure 10
    "classical": "classical",  # Table 10
    "authors-code": "authors_code",  # side study: the authors' code settings, one at a time
}


def get_study(name: str) -> Study:
    """The study called ``name`` (a key of :data:`STUDIES`)."""
    if name not in STUDIES:
        raise user_error("experiment", name, f"unknown study; known: {', '.join(STUDIES)}, all")
    mod = importlib.import_module(f"planner.experiments.studies.{STUDIES[name]}")
    return mod.STUDY


__all__ = ["STUDIES", "Study", "get_study"]
