"""The classical searchers' table (the paper's Table 10, extended) on the paper's distribution.

Every searcher runs on the same maps (``EnvDistribution.sample_seeded(seed, i)``) with the same
run seed per map, so the same start cell and the same obstacle stream: results pair by map.
A search that finds no patient within the budget scores ``budget`` steps to the first (the
paper's Table 10 reports APF that way, 10,000); likewise for steps to all.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np

from planner.baselines.search import run_search
from planner.baselines.searchers import make_searcher
from sim.grid import GridMap
from sim.rng import spawn

CLASSICAL: tuple[str, ...] = ("oracle", "frontier", "lawnmower", "rrt", "apf", "random_walk")
STREAM_RUN = 6  # spawn(seed, 6, i)[0]: the run seed of map i


def run_seed(seed: int, i: int) -> int:
    """The run seed used on map ``i`` of a table seeded ``seed``."""
    return int(spawn(seed, STREAM_RUN, i)[0])


def _stat(x: np.ndarray) -> dict[str, float]:
    n = int(x.shape[0])
    mean = float(x.mean()) if n else float("nan")
    sd = float(x.std(ddof=1)) if n > 1 else 0.0
    return {"mean": mean, "ci95": 1.96 * sd / np.sqrt(n) if n else float("nan"), "n": n}


def paper_maps(n_maps: int, seed: int = 0, dynamic: bool = False) -> list[GridMap]:
    """Maps ``0..n_maps-1`` of the paper's distribution (50 moving obstacles when dynamic)."""
    from sim.generator import paper_distribution

    dist = paper_distribution(dynamic=True) if dynamic else paper_distribution()
    return [dist.sample_seeded(seed, i) for i in range(n_maps)]


def classical_table(
    n_maps: int = 200,
    seed: int = 0,
    dynamic: bool = False,
    budget: int = 10000,
    searchers: Sequence[str] = CLASSICAL,
    maps: Sequence[GridMap] | None = None,
    progress: Callable[[str, int, int], None] | None = None,
) -> dict:
    """Mean steps to first / found fraction / steps to all (95% CI) per searcher.

    Returns ``{"settings": {...}, "searchers": {name: {"steps_to_first": {"mean", "ci95",
    "n"}, "found_fraction": ..., "steps_to_all": ..., "all_found_rate": ..., "first_found_rate":
    ..., "bumps": ..., "seconds": float, "maps_per_s": float}}, "per_map": {name: {"steps_to_first":
    [...], "found": [...], "steps_to_all": [...], "bumps": [...]}}}`` (per-map values raw:
    -1 where nothing was found). ``maps`` overrides the paper's maps.
    """
    if maps is None:
        maps = paper_maps(n_maps, seed, dynamic)
    maps = list(maps)
    seeds = [run_seed(seed, i) for i in range(len(maps))]
    out: dict = {
        "settings": {
            "n_maps": len(maps),
            "seed": seed,
            "dynamic": dynamic,
            "budget": budget,
            "searchers": list(searchers),
            "censoring": "not found within the budget counts as the budget",
        },
        "searchers": {},
        "per_map": {},
    }
    for name in searchers:
        searcher = make_searcher(name)
        first = np.empty(len(maps), dtype=np.int64)
        found = np.empty(len(maps), dtype=np.int64)
        allt = np.empty(len(maps), dtype=np.int64)
        bumps = np.empty(len(maps), dtype=np.int64)
        npat = np.empty(len(maps), dtype=np.int64)
        t0 = time.perf_counter()
        for i, (m, rs) in enumerate(zip(maps, seeds, strict=True)):
            r = run_search(searcher, m, budget=budget, seed=rs)
            first[i], found[i], allt[i], bumps[i] = (
                r.steps_to_first,
                r.found,
                r.steps_to_all,
                r.bumps,
            )
            npat[i] = r.n_patients
            if progress is not None:
                progress(name, i + 1, len(maps))
        secs = time.perf_counter() - t0
        cf = np.where(first >= 0, first, budget).astype(float)
        ca = np.where(allt >= 0, allt, budget).astype(float)
        frac = found / np.maximum(npat, 1)
        out["searchers"][name] = {
            "steps_to_first": _stat(cf),
            "found_fraction": _stat(frac.astype(float)),
            "steps_to_all": _stat(ca),
            "first_found_rate": _stat((first >= 0).astype(float)),
            "all_found_rate": _stat((allt >= 0).astype(float)),
            "bumps": _stat(bumps.astype(float)),
            "seconds": secs,
            "maps_per_s": len(maps) / secs if secs > 0 else float("inf"),
        }
        out["per_map"][name] = {
            "steps_to_first": first.tolist(),
            "found": found.tolist(),
            "steps_to_all": allt.tolist(),
            "bumps": bumps.tolist(),
        }
    return out


def format_table(table: dict) -> str:
    """A Markdown table of :func:`classical_table`'s result."""
    st = table["settings"]
    lines = [
        f"{st['n_maps']} maps, {'dynamic' if st['dynamic'] else 'static'}, budget {st['budget']}",
        "",
        "| searcher | steps to first | found | steps to all | maps/s |",
        "| --- | --- | --- | --- | --- |",
    ]
    for name, r in table["searchers"].items():
        f, fr, a = r["steps_to_first"], r["found_fraction"], r["steps_to_all"]
        lines.append(
            f"| {name} | {f['mean']:.1f} ± {f['ci95']:.1f} | {100 * fr['mean']:.1f}% | "
            f"{a['mean']:.1f} ± {a['ci95']:.1f} | {r['maps_per_s']:.0f} |"
        )
    return "\n".join(lines)
