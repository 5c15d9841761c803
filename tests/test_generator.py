"""Generator invariants: counts, base, reachability, far-half placement, seed reproducibility."""

from __future__ import annotations

import numpy as np
import pytest

from sim.errors import MapError
from sim.generator import (
    EnvDistribution,
    base_cells,
    bfs_distances,
    map_hash,
    paper_distribution,
)
from sim.rng import randint, spawn

N_MAPS = 50


@pytest.fixture(scope="module")
def paper_maps():
    d = paper_distribution()
    return d, [d.sample_seeded(7, k) for k in range(N_MAPS)]


def test_paper_defaults():
    d = paper_distribution()
    assert (d.width, d.height, d.n_obstacles, d.n_patients, d.n_starts) == (20, 20, 100, 3, 5)
    assert not d.dynamic
    dyn = paper_distribution(dynamic=True)
    assert dyn.dynamic and dyn.n_obstacles == 50
    assert paper_distribution(dynamic=True, n_obstacles=70).n_obstacles == 70


def test_base_is_plus_pad_near_south_west():
    cells = {(int(s) % 20, int(s) // 20) for s in base_cells(20, 20, 5, (1, 1))}
    assert cells == {(1, 1), (1, 0), (0, 1), (2, 1), (1, 2)}


def test_counts_and_fixed_base(paper_maps):
    d, maps = paper_maps
    for m in maps:
        assert (m.width, m.height) == (20, 20)
        assert int(m.obstacles.sum()) == 100
        assert len(m.patients) == 3 and len(set(m.patients.tolist())) == 3
        np.testing.assert_array_equal(m.starts, d.starts)
        assert not m.obstacles[m.starts].any()
        assert not m.obstacles[m.patients].any()
        assert not set(m.patients.tolist()) & set(m.starts.tolist())


def test_every_patient_reachable_and_in_far_half(paper_maps):
    _, maps = paper_maps
    for m in maps:
        dist = bfs_distances(m.obstacles, m.width, m.height, m.starts)
        assert (dist[m.patients] > 0).all()
        cand = np.flatnonzero(dist > 0)
        median = np.sort(dist[cand])[len(cand) // 2]
        assert (dist[m.patients] >= median).all()
        # start cells are connected to each other
        assert (dist[m.starts] == 0).all()
        one = bfs_distances(m.obstacles, m.width, m.height, m.starts[:1])
        assert (one[m.starts] >= 0).all()


def test_seed_reproducible_and_distinct(paper_maps):
    d, maps = paper_maps
    again = d.sample_seeded(7, 3)
    assert map_hash(again) == map_hash(maps[3])
    np.testing.assert_array_equal(again.obstacles, maps[3].obstacles)
    np.testing.assert_array_equal(again.patients, maps[3].patients)
    assert len({map_hash(m) for m in maps}) == N_MAPS
    assert map_hash(d.sample_seeded(8, 3)) != map_hash(maps[3])
    # sample(rng) is the same stream as sample_seeded
    assert map_hash(d.sample(spawn(7, 1, 3))) == map_hash(maps[3])


def test_map_hash_ignores_name_but_not_layout(paper_maps):
    _, maps = paper_maps
    m = maps[0]
    from dataclasses import replace

    assert map_hash(replace(m, name="other")) == map_hash(m)
    obst = m.obstacles.copy()
    free = int(np.flatnonzero(obst == 0)[-1])
    if free in m.patients or free in m.starts:
        free = int(np.setdiff1d(np.flatnonzero(obst == 0), np.r_[m.patients, m.starts])[0])
    obst[free] = 1
    assert map_hash(replace(m, obstacles=obst)) != map_hash(m)


def test_dynamic_distribution_maps():
    d = paper_distribution(dynamic=True, move_prob=0.2)
    m = d.sample_seeded(1, 0)
    assert m.dynamic and m.move_prob == 0.2 and int(m.obstacles.sum()) == 50


def test_retries_are_deterministic_and_dense_fails():
    # dense enough that many layouts are rejected, still reproducible
    d = EnvDistribution(width=10, height=10, n_obstacles=38, n_patients=2)
    a = [map_hash(d.sample_seeded(3, k)) for k in range(10)]
    b = [map_hash(d.sample_seeded(3, k)) for k in range(10)]
    assert a == b
    with pytest.raises(MapError, match="no usable layout"):
        EnvDistribution(width=10, height=10, n_obstacles=60, min_reachable=1.0, max_tries=5).sample(
            spawn(0, 1, 0)
        )


@pytest.mark.parametrize(
    "kw",
    [
        {"n_obstacles": 400},
        {"n_starts": 0},
        {"move_prob": 1.5},
        {"base": (20, 0)},
        {"width": 0},
    ],
)
def test_bad_parameters(kw):
    with pytest.raises(MapError):
        EnvDistribution(**kw)


def test_large_grid_and_randint_range():
    # randint must stay in range and cover big n (obstacle draws on large maps)
    st = spawn(1, 9)
    vals = np.array([randint(st, 1_000_000) for _ in range(2000)])
    assert vals.min() >= 0 and vals.max() < 1_000_000 and vals.max() > 900_000
    m = EnvDistribution(width=200, height=150, n_obstacles=7500, n_patients=5).sample_seeded(0, 0)
    assert int(m.obstacles.sum()) == 7500
    dist = bfs_distances(m.obstacles, m.width, m.height, m.starts)
    assert (dist[m.patients] > 0).all()
