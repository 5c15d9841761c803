"""The compiled episode loop: whole episodes with the environment inside numba.

:func:`run_episodes` steps :func:`sim.kernels.env_step` (and :func:`sim.kernels.move_obstacles`
on dynamic maps) and the learner's :func:`~planner.learners.dispatch.begin` /
:func:`~planner.learners.dispatch.step`, the same kernels the one-step interface calls.

Per episode it writes the metrics (environment return, shaped return, steps, steps to the first
patient, distinct patients found, steps spent before the episode) and keeps the best trajectory
so far (highest environment return, ties to the shorter). A trajectory is recorded up to its last
rewarded step: later steps add no return, and this makes "ties to the shorter" meaningful in the
``paper`` protocol, whose episodes all run to the step limit.

Segments (``paper`` protocol): a terminal transition sends the drone back to the episode's start
cell and :func:`begin` starts a new segment (traces reset), within the same episode.
"""

from __future__ import annotations

import numpy as np

from planner.learners.dispatch import begin, step
from planner.learners.jit import helper, loop_kernel
from sim.kernels import EV_FOUND, EV_SEGMENT_END, EV_TERMINATED, env_step, move_obstacles

# columns of the metric arrays
MF_ENV_RETURN, MF_SHAPED_RETURN = 0, 1
MI_STEPS, MI_FIRST_FIND, MI_PATIENTS, MI_BEFORE = 0, 1, 2, 3
# best_info
BI_RETURN, BI_LENGTH, BI_EPISODE = 0, 1, 2


# The per-episode bookkeeping, shared with the explorer's own loop
# (planner.learners.explorer.run_explorer_episodes) so both write the same metrics.
@helper
def count_patient(pid: int, seen: np.ndarray, found_any: np.ndarray) -> int:
    """Mark patient ``pid`` found this episode and ever; 1 if it is new this episode."""
    if seen[pid] == 0:
        seen[pid] = 1
        found_any[pid] = 1
        return 1
    return 0


@helper
def record_episode(
    ep: int, env_ret: float, shaped: float, t: int, first: int, n_found: int, spent: int,
    last_reward: int, mf: np.ndarray, mi: np.ndarray, cur: np.ndarray, best: np.ndarray,
    best_info: np.ndarray,
) -> None:  # fmt: skip
    """Write episode ``ep``'s metrics; keep its trajectory if it is the best so far (highest
    environment return, ties to the shorter)."""
    mf[ep, MF_ENV_RETURN] = env_ret
    mf[ep, MF_SHAPED_RETURN] = shaped
    mi[ep, MI_STEPS] = t
    mi[ep, MI_FIRST_FIND] = first
    mi[ep, MI_PATIENTS] = n_found
    mi[ep, MI_BEFORE] = spent
    if env_ret > best_info[BI_RETURN] or (
        env_ret == best_info[BI_RETURN] and last_reward < best_info[BI_LENGTH]
    ):
        best_info[BI_RETURN] = env_ret
        best_info[BI_LENGTH] = last_reward
        best_info[BI_EPISODE] = ep
        for k in range(last_reward):
            best[0, k] = cur[0, k]
            best[1, k] = cur[1, k]
            best[2, k] = cur[2, k]


@loop_kernel
def run_episodes(
    st,
    w: int,
    h: int,
    obst: np.ndarray,
    patient_of: np.ndarray,
    found: np.ndarray,
    dyn_pos: np.ndarray,
    no_go: np.ndarray,
    move_prob: float,
    world_rng: np.ndarray,
    start: int,
    protocol: int,
    n_episodes: int,
    max_steps: int,
    step_budget: int,
    learn: bool,
    mf: np.ndarray,
    mi: np.ndarray,
    cur: np.ndarray,
    best: np.ndarray,
    best_info: np.ndarray,
    found_any: np.ndarray,
    seen: np.ndarray,
) -> int:
    """Run up to ``n_episodes`` episodes of at most ``max_steps`` steps, stopping early once
    ``step_budget`` steps are spent in total (``step_budget < 0``: no budget). Returns the number
    of episodes run. ``mf``/``mi`` receive the metrics, ``best`` (``int64[3, max_steps]``:
    states, actions, next states) and ``best_info`` the best trajectory; ``seen`` (``uint8[P]``)
    is scratch. Compiled without reference counting (see :mod:`planner.learners.jit`), so it
    allocates nothing: every array comes from the caller."""
    # unpacked once: arrays, not the namedtuple, go into the inlined kernels (see dispatch.py)
    (q, rng, p, ip, iv, fv, dec, hh, tr_sa, tr_e, tr_pos, m_s2, m_r, m_term, m_seen,
     nb_s, nb_a, nb_r) = st  # fmt: skip
    dynamic = dyn_pos.shape[0] > 0
    spent = 0
    ep = 0
    while ep < n_episodes:
        limit = max_steps
        if step_budget >= 0:
            if spent >= step_budget:
                break
            limit = min(limit, step_budget - spent)
        found[:] = 0
        seen[:] = 0
        env_ret = 0.0
        shaped = 0.0
        first = -1
        n_found = 0
        last_reward = 0
        s = start
        a = begin(q, rng, p, ip, iv, fv, dec, hh, tr_sa, tr_e, tr_pos, m_s2, m_r, m_term,
                      m_seen, nb_s, nb_a, nb_r, s, learn)  # fmt: skip
        t = 0
        while t < limit:
            s2, r, ev = env_step(s, a, w, h, obst, patient_of, found, protocol)
            if dynamic:
                move_obstacles(obst, dyn_pos, no_go, s2, move_prob, w, h, world_rng)
            terminal = (ev & (EV_SEGMENT_END | EV_TERMINATED)) != 0
            a2, rn = step(q, rng, p, ip, iv, fv, dec, hh, tr_sa, tr_e, tr_pos, m_s2, m_r, m_term,
                          m_seen, nb_s, nb_a, nb_r, r, s2, terminal, learn)  # fmt: skip
            cur[0, t] = s
            cur[1, t] = a
            cur[2, t] = s2
            t += 1
            env_ret += r
            shaped += rn
            if ev & EV_FOUND:
                last_reward = t
                if first < 0:
                    first = t
                n_found += count_patient(patient_of[s2], seen, found_any)
            if ev & EV_TERMINATED:
                break
            if ev & EV_SEGMENT_END:
                s = start
                a = begin(q, rng, p, ip, iv, fv, dec, hh, tr_sa, tr_e, tr_pos, m_s2, m_r, m_term,
                      m_seen, nb_s, nb_a, nb_r, s, learn)  # fmt: skip
            else:
                s = s2
                a = a2
        record_episode(ep, env_ret, shaped, t, first, n_found, spent, last_reward, mf, mi, cur,
                       best, best_info)  # fmt: skip
        spent += t
        ep += 1
    return ep
