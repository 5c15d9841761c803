"""The one transition model (sim.kernels): bumps, both protocols, the dynamic-obstacle rule."""

from __future__ import annotations

import numpy as np
import pytest

from sim.generator import paper_distribution
from sim.grid import DOWN, LEFT, RIGHT, UP
from sim.kernels import (
    EV_FOUND,
    EV_SEGMENT_END,
    EV_TERMINATED,
    MISSION,
    PAPER,
    env_step,
    move,
    move_obstacles,
    step_world,
    world_arrays,
)
from sim.rng import randint, spawn
from sim.textmap import parse_map

# (0,0) is S; patients at (2,0) and (0,2); obstacle at (1,1).
TINY = """
P..
.#.
S.P
"""


@pytest.fixture()
def tiny():
    m = parse_map(TINY)
    return m, world_arrays(m)


def step(m, w, s, a, protocol):
    return env_step(s, a, m.width, m.height, w["obst"], w["patient_of"], w["found"], protocol)


def test_moves_follow_actions(tiny):
    m, w = tiny
    s = m.state(1, 0)
    assert move(s, UP, 3, 3, w["obst"]) == s  # (1,1) is an obstacle: stay
    assert move(s, LEFT, 3, 3, w["obst"]) == m.state(0, 0)
    assert move(s, RIGHT, 3, 3, w["obst"]) == m.state(2, 0)
    assert move(m.state(0, 1), UP, 3, 3, w["obst"]) == m.state(0, 2)


@pytest.mark.parametrize(
    ("cell", "a"),
    [((0, 0), DOWN), ((0, 0), LEFT), ((2, 2), UP), ((2, 2), RIGHT), ((0, 1), RIGHT)],
)
def test_off_grid_and_obstacle_bumps_stay(tiny, cell, a):
    m, w = tiny
    s = m.state(*cell)
    s2, r, ev = step(m, w, s, a, MISSION)
    assert (s2, r, ev) == (s, 0.0, 0)
    assert m.move(s, a) == s  # GridMap.move agrees with the kernel


def test_gridmap_move_agrees_with_kernel_everywhere():
    m = paper_distribution().sample_seeded(0, 0)
    w = world_arrays(m)
    for s in range(m.n_states):
        for a in range(4):
            assert m.move(s, a) == move(s, a, m.width, m.height, w["obst"])


def test_paper_protocol_pays_every_time(tiny):
    m, w = tiny
    s = m.state(1, 0)
    for _ in range(3):
        s2, r, ev = step(m, w, s, RIGHT, PAPER)
        assert s2 == m.state(2, 0) and r == 2.0
        assert ev == EV_FOUND | EV_SEGMENT_END
    assert not w["found"].any()  # paper protocol keeps no rescued set


def test_mission_protocol_pays_once_then_terminates(tiny):
    m, w = tiny
    s2, r, ev = step(m, w, m.state(1, 0), RIGHT, MISSION)
    assert (r, ev) == (2.0, EV_FOUND)
    s2, r, ev = step(m, w, m.state(1, 0), RIGHT, MISSION)
    assert (r, ev) == (0.0, 0)  # rescued: pays no more
    s2, r, ev = step(m, w, m.state(0, 1), UP, MISSION)
    assert (r, ev) == (2.0, EV_FOUND | EV_TERMINATED)
    assert w["found"].all()


def test_step_world_paper_returns_to_start(tiny):
    m, w = tiny
    rng = spawn(0, 3, 0)
    start = int(m.starts[0])
    args = (m.width, m.height, w["obst"], w["patient_of"], w["found"])
    reached, now, r, ev = step_world(
        m.state(1, 0), RIGHT, start, *args, PAPER, w["dyn_pos"], w["no_go"], 0.0, rng
    )
    assert reached == m.state(2, 0) and now == start and r == 2.0 and ev & EV_SEGMENT_END
    reached, now, r, ev = step_world(
        m.state(1, 0), RIGHT, start, *args, MISSION, w["dyn_pos"], w["no_go"], 0.0, rng
    )
    assert reached == now == m.state(2, 0)


def test_static_map_draws_nothing(tiny):
    m, w = tiny
    rng = spawn(1, 3, 0)
    before = rng.copy()
    move_obstacles(w["obst"], w["dyn_pos"], w["no_go"], 0, 0.5, 3, 3, rng)
    np.testing.assert_array_equal(rng, before)


def run_dynamic(seed: int, steps: int = 400):
    m = paper_distribution(dynamic=True, move_prob=0.5).sample_seeded(seed, 0)
    w = world_arrays(m)
    rng = spawn(seed, 3, 0)
    act = spawn(seed, 9, 0)
    start = int(m.starts[0])
    s = start
    layouts = []

    for _ in range(steps):
        _, s, _, _ = step_world(
            s,
            randint(act, 4),
            start,
            m.width,
            m.height,
            w["obst"],
            w["patient_of"],
            w["found"],
            PAPER,
            w["dyn_pos"],
            w["no_go"],
            m.move_prob,
            rng,
        )
        layouts.append((s, w["obst"].copy()))
    return m, w, layouts


def test_dynamic_rule_invariants():
    m, w, layouts = run_dynamic(5)
    n_obst = int(m.obstacles.sum())
    changed = False
    for s, obst in layouts:
        assert int(obst.sum()) == n_obst
        assert not obst[m.starts].any()
        assert not obst[m.patients].any()
        assert not obst[s]  # the drone's cell is never taken
        changed |= not np.array_equal(obst, m.obstacles)
    assert changed
    # dyn_pos tracks exactly the blocked cells
    np.testing.assert_array_equal(np.sort(w["dyn_pos"]), np.flatnonzero(w["obst"]))


def test_dynamic_deterministic_by_seed():
    _, _, a = run_dynamic(3, 200)
    _, _, b = run_dynamic(3, 200)
    _, _, c = run_dynamic(4, 200)
    assert all(sa == sb and np.array_equal(oa, ob) for (sa, oa), (sb, ob) in zip(a, b, strict=True))
    assert any(not np.array_equal(oa, oc) for (_, oa), (_, oc) in zip(a, c, strict=False))


def test_world_arrays_are_fresh_copies():
    m = paper_distribution(dynamic=True).sample_seeded(0, 0)
    w = world_arrays(m)
    w["obst"][:] = 0
    assert int(m.obstacles.sum()) == 50
    assert len(w["dyn_pos"]) == 50
    assert len(world_arrays(paper_distribution().sample_seeded(0, 0))["dyn_pos"]) == 0


def test_step_world_equals_env_step_then_move_obstacles():
    """Callers that step the two kernels themselves (drone = reached cell) see the same world."""
    m = paper_distribution(dynamic=True, move_prob=0.4).sample_seeded(2, 0)
    wa, wb = world_arrays(m), world_arrays(m)
    ra, rb = spawn(2, 3, 0), spawn(2, 3, 0)
    act = spawn(2, 9, 0)
    start = int(m.starts[0])
    sa = sb = start
    for _ in range(2000):
        a = randint(act, 4)
        _, sa, r1, e1 = step_world(
            sa, a, start, m.width, m.height, wa["obst"], wa["patient_of"], wa["found"], PAPER,
            wa["dyn_pos"], wa["no_go"], m.move_prob, ra,
        )  # fmt: skip
        s2, r2, e2 = env_step(
            sb, a, m.width, m.height, wb["obst"], wb["patient_of"], wb["found"], PAPER
        )
        move_obstacles(wb["obst"], wb["dyn_pos"], wb["no_go"], s2, m.move_prob, 20, 20, rb)
        sb = start if e2 & EV_SEGMENT_END else s2
        assert (sa, r1, e1) == (sb, r2, e2)
        np.testing.assert_array_equal(wa["obst"], wb["obst"])
