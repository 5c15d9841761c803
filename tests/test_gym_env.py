"""The Gymnasium env: checker, protocols, terminated vs truncated, rendering, seeding."""

from __future__ import annotations

import subprocess
import sys
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import sim
from sim.generator import map_hash, paper_distribution
from sim.grid import DOWN, LEFT, RIGHT, UP
from sim.gym_env import CellObservation, QuakeSearchEnv, SensedObservation
from sim.textmap import parse_map

# Start (0,0); patients at (2,0) and (0,2).
TINY = """
P..
...
S.P
"""


def tiny_env(**kw) -> QuakeSearchEnv:
    return QuakeSearchEnv(gridmap=parse_map(TINY), **kw)


@pytest.mark.parametrize("render_mode", [None, "ansi", "rgb_array"])
@pytest.mark.parametrize("protocol", ["mission", "paper"])
def test_check_env(render_mode, protocol):
    # through make() so the checker can also try the other render modes from the spec
    env = gymnasium.make("QuakeSearch-v0", render_mode=render_mode, protocol=protocol).unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the checker's warnings count as failures
        check_env(env, skip_render_check=render_mode is None)


def test_check_env_dynamic():
    env = gymnasium.make(
        "QuakeSearch-v0", distribution=paper_distribution(dynamic=True), render_mode="rgb_array"
    ).unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env)


def test_registered_and_make():
    env = gymnasium.make("QuakeSearch-v0", protocol="paper", max_steps=50)
    assert isinstance(env.unwrapped, QuakeSearchEnv)
    assert env.observation_space == gymnasium.spaces.Discrete(400)
    assert env.action_space == gymnasium.spaces.Discrete(4)
    obs, info = env.reset(seed=3)
    assert obs in set(env.unwrapped.gridmap.starts.tolist())
    assert gymnasium.spec("QuakeSearch-v0").entry_point == sim.ENTRY_POINT


@pytest.mark.parametrize("first", ["sim", "gymnasium"])
def test_import_sim_is_cheap_and_registers_either_order(first):
    other = "gymnasium" if first == "sim" else "sim"
    code = (
        f"import sys; import {first}\n"
        "assert 'numba' not in sys.modules and 'sim.gym_env' not in sys.modules\n"
        + (
            "assert 'gymnasium' not in sys.modules and 'numpy' not in sys.modules\n"
            if first == "sim"
            else ""
        )
        + f"import {other}; import gymnasium\n"
        "assert 'QuakeSearch-v0' in gymnasium.registry\n"
        "assert 'sim.gym_env' not in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_mission_terminates_when_all_found():
    env = tiny_env(protocol="mission")
    s, _ = env.reset(seed=0)
    assert env.unwrapped.gridmap.cell(s) == (0, 0)
    s, r, term, trunc, info = env.step(RIGHT)
    assert (r, term, trunc) == (0.0, False, False)
    s, r, term, trunc, info = env.step(RIGHT)
    assert (r, term, info["patient"], info["patients_found"]) == (2.0, False, 0, 1)
    s, r, term, trunc, info = env.step(LEFT)
    s, r, term, trunc, info = env.step(RIGHT)  # back on the rescued patient: no pay
    assert r == 0.0 and not term
    for a in (UP, UP, LEFT, LEFT):
        s, r, term, trunc, info = env.step(a)
    assert r == 2.0 and term and not trunc and info["patients_found"] == 2
    assert info["env_return"] == 4.0


def test_paper_pays_again_and_returns_to_start_never_terminates():
    env = tiny_env(protocol="paper", max_steps=7)
    s0, _ = env.reset(seed=0)
    total = 0.0
    for k in range(3):
        env.step(RIGHT)
        s, r, term, trunc, info = env.step(RIGHT)
        assert r == 2.0 and info["segment_end"] and not term
        assert s == s0 and info["reached"] == env.unwrapped.gridmap.state(2, 0)
        total += r
        if k < 2:
            assert not trunc
    assert total == 6.0
    s, r, term, trunc, info = env.step(UP)  # step 7: the limit
    assert trunc and not term and info["step"] == 7


def test_truncated_at_step_limit_and_bumps():
    env = tiny_env(max_steps=5)
    env.reset(seed=0)
    for t in range(5):
        s, r, term, trunc, info = env.step(DOWN)  # off the south edge: bump
        assert info["blocked"] and s == env.unwrapped.gridmap.state(0, 0)
        assert trunc == (t == 4) and not term
    env = tiny_env(max_steps=None)
    env.reset(seed=0)
    for _ in range(500):
        assert not env.step(DOWN)[3]


def test_rendering_shapes_and_content():
    env = tiny_env(render_mode="rgb_array", cell_px=8)
    env.reset(seed=0)
    img = env.render()
    assert img.shape == (24, 24, 3) and img.dtype == np.uint8
    env = tiny_env(render_mode="ansi")
    env.reset(seed=0)
    env.step(RIGHT)
    env.step(RIGHT)
    text = env.render()
    assert text.splitlines() == ["P..", "...", "S*D"]
    big = QuakeSearchEnv(render_mode="rgb_array", cell_px=5)
    big.reset(seed=0)
    assert big.render().shape == (100, 100, 3)


def test_render_found_patient_symbol():
    env = tiny_env(render_mode="ansi", protocol="mission")
    env.reset(seed=0)
    env.step(RIGHT)
    env.step(RIGHT)
    env.step(UP)
    assert env.render().splitlines()[-1] == "S*p"


def rollout(env, seed, n=300, options=None):
    obs, info = env.reset(seed=seed, options=options)
    act = np.random.default_rng(seed)
    out = [(obs, info["map_hash"])]
    for _ in range(n):
        obs, r, term, trunc, info = env.step(int(act.integers(4)))
        out.append((obs, r, term, trunc, env.unwrapped.obstacles_now.tobytes()))
        if term or trunc:
            obs, info = env.reset()
            out.append((obs, info["map_hash"]))
    return out


def test_seeding_reproducible():
    d = paper_distribution(dynamic=True, move_prob=0.3)
    a = rollout(QuakeSearchEnv(distribution=d, protocol="paper"), 11)
    b = rollout(QuakeSearchEnv(distribution=d, protocol="paper"), 11)
    c = rollout(QuakeSearchEnv(distribution=d, protocol="paper"), 12)
    assert a == b
    assert a != c


def test_reset_options_maps():
    env = QuakeSearchEnv(map_seed=5)
    _, info0 = env.reset(seed=1)
    assert info0["map_hash"] == map_hash(paper_distribution().sample_seeded(5, 0))
    _, info = env.reset(options={"map_index": 2})
    assert info["map_hash"] == map_hash(paper_distribution().sample_seeded(5, 2))
    _, i1 = env.reset(seed=4, options={"new_map": True})
    _, i2 = env.reset(options={"new_map": True})
    _, j1 = QuakeSearchEnv().reset(seed=4, options={"new_map": True})
    assert i1["map_hash"] != i2["map_hash"] and i1["map_hash"] == j1["map_hash"]
    m = paper_distribution().sample_seeded(9, 9)
    _, info = env.reset(options={"map": m, "start": tuple(m.cell(int(m.starts[2])))})
    assert info["map_hash"] == map_hash(m) and info["start"] == int(m.starts[2])
    with pytest.raises(ValueError, match="same size|make a new env"):
        env.reset(options={"map": parse_map(TINY)})
    with pytest.raises(ValueError, match="not one of the map's start cells"):
        env.reset(options={"start": 399})
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(options={"mapp": m})


def test_bad_constructor_args():
    with pytest.raises(ValueError, match="protocol"):
        QuakeSearchEnv(protocol="fast")
    with pytest.raises(ValueError, match="render_mode"):
        QuakeSearchEnv(render_mode="human")


def test_map_path_option(tmp_path):
    p = tmp_path / "t.txt"
    p.write_text(TINY)
    env = gymnasium.make("QuakeSearch-v0", gridmap=str(p))
    assert env.observation_space.n == 9


def test_wrappers():
    env = CellObservation(tiny_env())
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs) and obs.tolist() == [0, 0]
    obs, *_ = env.step(UP)
    assert obs.tolist() == [0, 1]
    env = SensedObservation(tiny_env())
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert obs["blocked"].tolist() == [0, 1, 1, 0]  # up free, down/left off grid, right free


def test_render_functions_directly():
    from sim.render import COLOURS, render_ansi, render_rgb

    m = parse_map(TINY)
    img = render_rgb(m, drone=(1, 2), cell_px=8)
    assert img.shape == (24, 24, 3)
    # north row on top: the patient at (0, 2) is the top-left cell, start (0, 0) bottom-left
    assert tuple(img[4, 4]) == COLOURS["patient"]
    assert tuple(img[20, 4]) == COLOURS["start"]
    assert tuple(img[4, 12]) == COLOURS["drone"]  # inset square in the middle of (1, 2)
    assert tuple(img[1, 9]) != COLOURS["drone"]  # the cell's own colour shows around it
    assert render_rgb(m, cell_px=1).shape == (3, 3, 3)
    text = render_ansi(m, drone=0, visited=[1, 4], found=[0])  # patient 0 is (2, 0)
    assert text.splitlines() == ["P..", ".*.", "D*p"]
    coloured = render_ansi(m, drone=0, color=True)
    assert "\x1b[" in coloured and coloured.replace("\x1b[0m", "").count("D") == 1
    obst = m.obstacles.copy()
    obst[4] = 1
    assert render_ansi(m, obst=obst).splitlines()[1] == ".#."


def test_dynamic_override_moves_obstacles_of_a_drawn_map():
    env = gymnasium.make("QuakeSearch-v0", gridmap=sim_maps() / "rubble_20.txt", dynamic=True)
    m = env.unwrapped.gridmap
    assert m.dynamic and m.move_prob == 0.1
    env.reset(seed=0)
    for k in range(30):
        env.step(k % 4)
    now = env.unwrapped.obstacles_now
    assert int(now.sum()) == int(m.obstacles.sum()) and not np.array_equal(now, m.obstacles)
    env.reset()  # every episode starts from the map's layout
    np.testing.assert_array_equal(env.unwrapped.obstacles_now, m.obstacles)
    static = QuakeSearchEnv(distribution=paper_distribution(dynamic=True), dynamic=False)
    assert not static.gridmap.dynamic and static.gridmap.move_prob == 0.0


def sim_maps():
    from pathlib import Path

    return Path(__file__).resolve().parent.parent / "missions" / "maps"
