"""The learners: hand-worked updates, learning the optimal path, the one-step interface against
the compiled loop (bit for bit), determinism, checkpoints."""

from __future__ import annotations

import numpy as np
import pytest

from planner.errors import UserError
from planner.learners import LEARNERS, LearnerSettings, make_learner
from planner.lifelong import run_environment
from planner.sr import SRHeuristic
from sim.generator import EnvDistribution
from sim.grid import DOWN, LEFT, RIGHT, UP, GridMap
from sim.kernels import (
    EV_FOUND,
    EV_SEGMENT_END,
    EV_TERMINATED,
    PROTOCOLS,
    env_step,
    move_obstacles,
    world_arrays,
)
from sim.rng import seed_state, spawn

EXACT = dict(trace_cutoff=0.0)


def corridor(n: int = 5) -> GridMap:
    """``S . . . P`` in one row: start at x = 0, the patient at x = n - 1."""
    return GridMap(n, 1, np.zeros(n, np.uint8), starts=[0], patients=[n - 1])


# -- hand-worked updates --------------------------------------------------------------------


@pytest.mark.parametrize(
    "traces, q_left",
    [
        # e(0,L): 1 -> 1.72 -> 2.2384 over three bumps (accumulating), decayed to 1.611648 when
        # the terminal TD error 1.54 arrives: Q(0,L) = 0.41159812 + 0.5 * 1.54 * 1.611648
        ("accumulating", 1.65256708),
        # e(0,L) = 1 at each visit, 0.72 at the end: Q(0,L) = 0.432625 + 0.5 * 1.54 * 0.72
        ("replacing", 0.987025),
    ],
)
def test_sarsa_lambda_update_hand_worked(traces: str, q_left: float) -> None:
    """alpha 0.5, gamma 0.9, lambda 0.8 (gamma*lambda 0.72), epsilon 0, exact traces.

    Q(0, LEFT) = 0.5, Q(0, RIGHT) = 0.46; the drone bumps LEFT three times, then goes RIGHT
    into the patient (r = 2, terminal). Step by step (accumulating):
      1. a' = L: delta = 0.9*0.5 - 0.5 = -0.05;     e = 1;      Q(0,L) = 0.475
      2. a' = L: delta = 0.9*0.475 - 0.475 = -0.0475; e = 1.72;  Q(0,L) = 0.43415
      3. a' = R (0.43415 < 0.46): delta = 0.9*0.46 - 0.43415 = -0.02015; e = 2.2384;
         Q(0,L) = 0.41159812
      4. terminal: delta = 2 - 0.46 = 1.54; e(0,R) = 1, e(0,L) = 1.611648;
         Q(0,R) = 0.46 + 0.77 = 1.23
    Replacing: Q(0,L) = 0.475, 0.45125, 0.432625, then + 0.5*1.54*0.72.
    """
    s = LearnerSettings(alpha=0.5, gamma=0.9, lam=0.8, epsilon=0.0, traces=traces, **EXACT)
    learner = make_learner("sarsa_lambda", 2, s, seed=0)
    learner.q[0, LEFT] = 0.5
    learner.q[0, RIGHT] = 0.46
    learner.q[1, :] = 7.0  # the patient's cell: a terminal transition must not bootstrap on it
    actions = [learner.start(0)]
    actions += [learner.observe(0.0, 0, False) for _ in range(3)]
    actions.append(learner.observe(2.0, 1, True))
    assert actions == [LEFT, LEFT, LEFT, RIGHT, -1]
    assert learner.q[0, RIGHT] == pytest.approx(1.23, abs=1e-12)
    assert learner.q[0, LEFT] == pytest.approx(q_left, abs=1e-12)
    assert learner.q[0, UP] == 0.0 and np.all(learner.q[1] == 7.0)


def test_sarsa_lambda_traces_reset_at_start() -> None:
    """After start() the old pair's trace is gone: a TD error touches only the new pair."""
    s = LearnerSettings(alpha=0.5, gamma=0.9, lam=0.8, epsilon=0.0, **EXACT)
    learner = make_learner("sarsa_lambda", 2, s, seed=0)
    learner.q[0, LEFT] = 0.5
    learner.start(0)
    learner.observe(0.0, 0, False)  # e(0, L) = 0.72 now
    learner.q[0, RIGHT] = 1.0  # make RIGHT greedy
    learner.start(0)  # new segment: traces reset
    q_left = learner.q[0, LEFT]
    learner.observe(2.0, 1, True)  # delta = 2 - 1 = 1 on (0, R) only
    assert learner.q[0, LEFT] == q_left
    assert learner.q[0, RIGHT] == pytest.approx(1.5)


def test_q_learning_update_hand_worked() -> None:
    """Q(0,R) += 0.5 * (0 + 0.9 * max Q(1, .) - Q(0,R)) = 0.5 * 0.9 * 0.8 = 0.36; the terminal
    update does not bootstrap: Q(1,R) += 0.5 * (2 - 0.8) = 1.4."""
    s = LearnerSettings(alpha=0.5, gamma=0.9, epsilon=0.0)
    learner = make_learner("q_learning", 3, s, seed=0)
    learner.q[0, RIGHT] = 0.1  # greedy RIGHT at 0
    learner.q[1, RIGHT] = 0.8
    learner.q[2, :] = 100.0  # must not be bootstrapped from
    assert learner.start(0) == RIGHT
    assert learner.observe(0.0, 1, False) == RIGHT
    assert learner.q[0, RIGHT] == pytest.approx(0.1 + 0.5 * (0.72 - 0.1))
    learner.observe(2.0, 2, True)
    assert learner.q[1, RIGHT] == pytest.approx(1.4)


def test_nstep_sarsa_update_hand_worked() -> None:
    """n = 2, alpha 1, gamma 0.5: after two steps Q(s0,a0) = r1 + 0.5 r2 + 0.25 Q(s2,a2);
    at the terminal the rest is flushed without bootstrap."""
    s = LearnerSettings(alpha=1.0, gamma=0.5, epsilon=0.0, n=2)
    learner = make_learner("nstep_sarsa", 4, s, seed=0)
    learner.q[:3, RIGHT] = [0.01, 0.02, 0.4]  # greedy RIGHT everywhere
    learner.q[3, :] = 50.0  # terminal: never bootstrapped from
    assert learner.start(0) == RIGHT
    learner.observe(1.0, 1, False)  # buffer: (0,R,1)
    assert learner.q[0, RIGHT] == 0.01  # not updated yet
    learner.observe(0.0, 2, False)  # (0,R) <- 1 + 0.5*0 + 0.25*Q(2,R) = 1.1
    assert learner.q[0, RIGHT] == pytest.approx(1.1)
    learner.observe(2.0, 3, True)  # flush: (1,R) <- 0 + 0.5*2 = 1.0; (2,R) <- 2
    assert learner.q[1, RIGHT] == pytest.approx(1.0)
    assert learner.q[2, RIGHT] == pytest.approx(2.0)


def test_nstep_sarsa_flushes_cut_episode_with_bootstrap() -> None:
    """An episode cut by its step limit flushes at the next start(), bootstrapping on the last
    chosen pair: Q(0,R) <- 0 + 0.5 * Q(1,R) = 0.5 * 0.6."""
    s = LearnerSettings(alpha=1.0, gamma=0.5, epsilon=0.0, n=5)
    learner = make_learner("nstep_sarsa", 3, s, seed=0)
    learner.q[0, RIGHT] = 0.01
    learner.q[1, RIGHT] = 0.6
    learner.start(0)
    learner.observe(0.0, 1, False)
    learner.start(0)  # new episode
    assert learner.q[0, RIGHT] == pytest.approx(0.3)


def test_dyna_q_planning_replays_the_model() -> None:
    """One real terminal transition (r = 2) and 3 planning steps that can only sample that pair:
    Q = 2 * (1 - (1 - alpha)^4) with alpha 0.5."""
    s = LearnerSettings(alpha=0.5, epsilon=0.0, planning_steps=3)
    learner = make_learner("dyna_q", 2, s, seed=0)
    learner.q[0, RIGHT] = 1e-9
    learner.q[1, :] = 3.0  # terminal: never bootstrapped from, in planning either
    learner.start(0)
    learner.observe(2.0, 1, True)
    assert learner.q[0, RIGHT] == pytest.approx(2.0 * (1.0 - 0.5**4), abs=1e-8)


def test_epsilon_greedy_breaks_ties_uniformly() -> None:
    """With Q = 0 the first action is uniform over the 4 actions (argmax-first would always be
    UP)."""
    counts = np.zeros(4, int)
    for seed in range(2000):
        counts[make_learner("sarsa_lambda", 4, seed=seed).start(0)] += 1
    assert counts.min() > 400, counts
    learner = make_learner("q_learning", 4, LearnerSettings(epsilon=0.0), seed=1)
    learner.q[0, DOWN] = 0.1
    assert {learner.start(0) for _ in range(50)} == {DOWN}
    d = learner.last_decision
    assert d["action"] == DOWN and d["tie"] == -1 and not d["explored"]
    assert d["q"] == pytest.approx([0.0, 0.1, 0.0, 0.0])


# -- learning ---------------------------------------------------------------------------------


def optimal_path(m: GridMap) -> tuple[list[int], list[int], list[int]]:
    if m.width == 5:
        return [0, 1, 2, 3], [RIGHT] * 4, [1, 2, 3, 4]
    return [0, 1, 2, 3, 7, 11], [RIGHT] * 3 + [UP] * 3, [1, 2, 3, 7, 11, 15]


def greedy_path_length(m: GridMap, learner, max_steps: int = 50) -> int:
    """Steps the frozen greedy policy needs from the start to the first patient (-1: never)."""
    res = run_environment(m, learner, n_episodes=1, max_steps=max_steps, learn=False,
                          start=int(m.starts[0]))  # fmt: skip
    return int(res.metrics["first_find_step"][0])


def small_maze() -> GridMap:
    """4x4, start (0,0), patient (3,3), a wall at x = 1..2, y = 1: shortest path 6 steps."""
    obst = np.zeros(16, np.uint8)
    obst[1 * 4 + 1] = obst[1 * 4 + 2] = 1
    return GridMap(4, 4, obst, starts=[0], patients=[15])


@pytest.mark.parametrize("name", sorted(LEARNERS))
@pytest.mark.parametrize(
    "m, optimal, use_sr",
    [(corridor(5), 4, False), (small_maze(), 6, False), (corridor(5), 4, True)],
)
def test_every_learner_learns_the_optimal_path(name, m, optimal, use_sr) -> None:
    sr = None
    if use_sr:
        # D* = the optimal path, R_max scaled down to 0.05: eq. (7) is not potential-based, and
        # with R_max = 2 stepping back and forth along the path pays more than the patient (see
        # test_sr_term_can_be_farmed_with_r_max_2); on the 4x4 maze even 0.05 traps some seeds
        # in such a loop before the patient is found (a property of the method, reported)
        sr = SRHeuristic.from_trajectories([optimal_path(m)], m.width, m.height, r_max=0.05)
    res = run_environment(m, name, sr=sr, seed=3, n_episodes=300, max_steps=60,
                          start=int(m.starts[0]))  # fmt: skip
    assert res.metrics["env_return"][-20:].mean() > 0
    assert greedy_path_length(m, res.learner) == optimal
    assert res.best.length >= optimal


def test_sr_term_can_be_farmed_with_r_max_2() -> None:
    """The paper's H is not potential-based: on the corridor with D* = the optimal path
    (H = 2 on every step right), going back and forth between x = 2 and 3 earns 2 every two
    steps, worth 2 / (1 - 0.81) = 10.5 from x = 2, more than the patient's 2 + 2 = 4 (a
    terminal transition, no bootstrap). Documented behaviour, not a bug of ours."""
    m = corridor(5)
    sr = SRHeuristic.from_trajectories([optimal_path(m)], 5, 1)
    res = run_environment(m, "q_learning", sr=sr, seed=3, n_episodes=300, max_steps=60, start=0)
    assert res.q[3, LEFT] > res.q[3, RIGHT] == pytest.approx(4.0, abs=0.1)
    assert greedy_path_length(m, res.learner) == -1


# -- one step at a time == the compiled loop --------------------------------------------------


def drive_one_step(
    m: GridMap, learner, start: int, n_episodes: int, max_steps: int, protocol: str,
    world_rng: np.ndarray,
) -> tuple[list[float], list[int]]:  # fmt: skip
    """The loop's protocol in plain Python over sim.kernels.env_step, one observe() a step."""
    wa = world_arrays(m)
    code = PROTOCOLS[protocol]
    returns, actions = [], []
    for _ in range(n_episodes):
        wa["found"][:] = 0
        s = start
        a = learner.start(s)
        ret = 0.0
        for _t in range(max_steps):
            actions.append(a)
            s2, r, ev = env_step(s, a, m.width, m.height, wa["obst"], wa["patient_of"],
                                 wa["found"], code)  # fmt: skip
            if len(wa["dyn_pos"]):
                move_obstacles(wa["obst"], wa["dyn_pos"], wa["no_go"], s2, m.move_prob,
                               m.width, m.height, world_rng)  # fmt: skip
            a2 = learner.observe(r, s2, bool(ev & (EV_SEGMENT_END | EV_TERMINATED)))
            ret += r
            if ev & EV_TERMINATED:
                break
            if ev & EV_SEGMENT_END:
                s = start
                a = learner.start(s)
            else:
                s, a = s2, a2
        returns.append(ret)
    return returns, actions


CASES = [
    (p, n, sr, False)
    for p in ("paper", "mission")
    for n in sorted(LEARNERS)
    for sr in (False, True)
] + [("paper", "sarsa_lambda", True, True)]  # and on a map with moving obstacles


@pytest.mark.parametrize("protocol, name, use_sr, dynamic", CASES)
def test_one_step_interface_matches_compiled_loop(protocol, name, use_sr, dynamic) -> None:
    dist = EnvDistribution(width=8, height=8, n_obstacles=10, n_patients=2, dynamic=dynamic,
                           move_prob=0.2)  # fmt: skip
    m = dist.sample_seeded(0, 0)
    sr = None
    if use_sr:
        sr = SRHeuristic.from_trajectories(
            [([9, 10, 11, 11], [RIGHT, RIGHT, UP, DOWN], [10, 11, 19, 3])], 8, 8
        )
    start = int(m.starts[0])
    res = run_environment(m, name, sr=sr, seed=3, n_episodes=30, max_steps=60,
                          protocol=protocol, start=start)  # fmt: skip
    one = make_learner(name, m.n_states, rng=spawn(3, 2, 0), sr=sr)
    returns, _ = drive_one_step(m, one, start, 30, 60, protocol, spawn(3, 3, 0))
    assert returns == list(res.metrics["env_return"])
    assert np.array_equal(one.q, res.q)  # bit for bit
    assert np.array_equal(one.state.rng, res.learner.state.rng)  # the same number of draws
    assert res.metrics["shaped_return"].sum() > 0  # the comparison saw rewards


@pytest.mark.parametrize("protocol", ["paper", "mission"])
@pytest.mark.parametrize("name", sorted(LEARNERS))
def test_one_step_interface_takes_the_same_actions(protocol, name) -> None:
    """Episode by episode through the compiled loop (continuing one learner) against observe()
    one step at a time: the same action at every step, the same Q bits."""
    m = EnvDistribution(width=8, height=8, n_obstacles=10, n_patients=2).sample_seeded(0, 0)
    sr = SRHeuristic.from_trajectories([([9, 10], [RIGHT, RIGHT], [10, 11])], 8, 8)
    start = int(m.starts[0])
    fast = make_learner(name, m.n_states, seed=11, sr=sr)
    loop_actions: list[int] = []
    for _ in range(25):
        res = run_environment(m, fast, n_episodes=1, max_steps=60, protocol=protocol,
                              start=start)  # fmt: skip
        loop_actions += [int(a) for a in res.last_episode[1]]
    one = make_learner(name, m.n_states, seed=11, sr=sr)
    _, actions = drive_one_step(m, one, start, 25, 60, protocol, seed_state(0))
    assert actions == loop_actions and len(set(actions)) == 4
    assert np.array_equal(one.q, fast.q)


def test_same_seed_same_bits_different_seed_differs() -> None:
    m = EnvDistribution().sample_seeded(0, 0)
    runs = [run_environment(m, "sarsa_lambda", seed=s, n_episodes=200) for s in (1, 1, 2)]
    assert runs[0].metrics["env_return"].sum() > 0
    assert runs[0].q.tobytes() == runs[1].q.tobytes()
    assert runs[0].metrics.tobytes() == runs[1].metrics.tobytes()
    assert np.array_equal(runs[0].best.actions, runs[1].best.actions)
    assert runs[0].q.tobytes() != runs[2].q.tobytes()


def test_checkpoint_resumes_bit_for_bit() -> None:
    m = EnvDistribution(width=8, height=8, n_obstacles=10).sample_seeded(0, 0)
    start = int(m.starts[0])
    for name in sorted(LEARNERS):
        a = make_learner(name, m.n_states, seed=5)
        drive_one_step(m, a, start, 5, 40, "paper", seed_state(0))
        snap = a.get_state()
        b = make_learner(name, m.n_states, seed=99)
        b.set_state(snap)
        ra, _ = drive_one_step(m, a, start, 5, 40, "paper", seed_state(0))
        rb, _ = drive_one_step(m, b, start, 5, 40, "paper", seed_state(0))
        assert ra == rb and np.array_equal(a.q, b.q), name


def test_learn_false_freezes_q_and_acts_greedily() -> None:
    m = corridor(5)
    trained = run_environment(m, "sarsa_lambda", seed=0, n_episodes=100, max_steps=40).learner
    q = trained.q.copy()
    res = run_environment(m, trained, n_episodes=3, max_steps=40, learn=False, start=0)
    assert np.array_equal(trained.q, q)
    assert list(res.metrics["env_return"]) == [20.0, 20.0, 20.0]  # 10 trips of 4 steps


def test_found_events_and_metrics() -> None:
    """mission: each patient pays once, the episode ends when all are found."""
    m = GridMap(5, 1, np.zeros(5, np.uint8), starts=[2], patients=[0, 4])
    walk = LearnerSettings(epsilon=1.0)  # a random walk finds both within 100 steps
    res = run_environment(m, "q_learning", walk, seed=0, n_episodes=50, max_steps=100,
                          protocol="mission")  # fmt: skip
    done = res.metrics["patients_found"] == 2
    assert done.any()
    assert np.all(res.metrics["env_return"][done] == 4.0)
    assert np.all(res.metrics["steps"][done] < 100)
    assert np.all(res.metrics["first_find_step"][done] >= 2)
    before = np.concatenate([[0], np.cumsum(res.metrics["steps"])[:-1]])
    assert np.array_equal(res.metrics["total_steps_before"], before)
    assert EV_FOUND  # the event bit the loop counts


def test_unknown_learner_and_bad_settings_are_user_errors() -> None:
    with pytest.raises(UserError, match="unknown learner"):
        make_learner("sarsa", 4, seed=0)
    with pytest.raises(UserError, match="alpha"):
        LearnerSettings(alpha=0.0)
    with pytest.raises(UserError, match="traces"):
        LearnerSettings(traces="dutch")
