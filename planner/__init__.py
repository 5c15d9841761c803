"""quake-planner: learners (SR Sarsa(lambda) and baselines), the SR knowledge base, classical
searchers, experiments, the flight loop and the CLI."""

__version__ = "0.1.0"
