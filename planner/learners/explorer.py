"""SR Sarsa(lambda) + directed exploration: the searching learner (issue 8, docs/EXPLORER.md).

The core is the paper's SR Sarsa(lambda), unchanged: ``r_new = r + H(s, a, s')``, the on-policy
target ``r_new + gamma * Q(s', a')``, accumulating (or replacing) traces, the same sparse trace
kernels (:mod:`planner.learners.traces`) and the same :class:`~planner.learners.state.LearnerState`.
What changes is only *which action the drone takes* (the behaviour policy, whose choice ``a'`` is
also the Sarsa target's, so the update stays on-policy):

``a = argmax over moves not known blocked of  Q(s, a) + kappa * X(s, a)``   (random ties)

with ``kappa = inf`` by default, i.e. lexicographic: the best exploration moves first, Q (the
SR Sarsa(lambda) values) choosing among them, then a uniform random tie-break.

- ``X(s, a)``, the exploration value, is computed each step on the drone's *known map* (what it
  has sensed: its 4 neighbours after every step, as the classical searchers and the flight bridge
  sense; cells never sensed count as passable, the optimistic assumption):
  ``X(s, a) = max over target cells c of  g(c) * gamma_x ** (1 + d(n_a, c))``, ``n_a`` the
  neighbour ``a`` leads to and ``d`` the BFS distance over cells not believed blocked. It is an
  exact planning sweep of a count-based bonus (one per cell not yet visited in this flight) over
  the known map, in the same shaping spirit as ``H``. Targets are the cells not visited in this
  flight and never sensed blocked (obstacles never enter a patient's cell, so a cell that held
  an obstacle holds no one).
- ``g(c)``, the bonus of a target, is the **people prior** from earlier searches: the cells where
  the knowledge base's best trajectories end (the patients they reached; in ``D*`` these are the
  sinks of the expert flow, recovered from the SR table itself), smoothed by an edge-corrected
  Gaussian of ``prior_sigma`` cells, scaled to a maximum of 1 and floored at ``prior_floor`` (so
  every cell is searched eventually). With an empty knowledge base ``g = 1`` everywhere: the
  explorer is then a frontier explorer (random tie-breaks) with SR Sarsa(lambda) riding along.
- A move into a cell believed blocked is never chosen unless every neighbour is blocked (a
  forced bump). Dynamic maps (``dynamic=True``, the default; identical on static maps): sensed
  obstacles stay blocked in the plan until no target is reachable; then those sensed more than
  ``stale_after`` steps ago count as unknown, then all not sensed just now.
- ``epsilon`` (default 0): a random allowed move with that probability. The paper's undirected
  epsilon-greedy is what the directed bonus replaces (it costs ~8 steps to the first patient);
  it stays an option.

With ``explore=False`` the action choice is the paper's epsilon-greedy on Q alone, draw for draw,
so the learner *is* SR Sarsa(lambda) (tests/test_explorer.py checks Q bit for bit against
``sarsa_lambda``).

Order of calls (one-step interface, :class:`ExplorerLearner`): ``sense(s, blocked)`` folds what
the drone senses in cell ``s`` (its 4 neighbours UP DOWN LEFT RIGHT, off-grid = blocked);
``start(s)`` / ``observe(r, s2, terminal, blocked=...)`` as every learner
(docs/INTERFACES.md), ``blocked`` being the senses at ``s2`` (folded before the next action is
chosen). Without senses the explorer still works from bumps alone (a move that stays put marks
its target cell blocked). The compiled loop :func:`run_flight` calls exactly the same kernels.
"""

from __future__ import annotations

import math
from collections import namedtuple
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

# the grid neighbour and the senses' fold are the classical searchers' (one grid convention)
from planner.baselines._kernels import _nb, fold_observation
from planner.baselines._kernels import sense as sense_neighbours
from planner.learners.loop import count_patient, record_episode
from planner.learners.policy import egreedy
from planner.learners.sarsa_lambda import sarsa_lambda_update
from planner.learners.settings import (
    DEC_ACTION,
    DEC_EXPLORED,
    DEC_Q0,
    DEC_TIE,
    DEC_U,
    IP_USE_SR,
    IV_A,
    IV_S,
    P_EPS,
    SARSA_LAMBDA,
    LearnerSettings,
)
from planner.learners.state import STATE_FIELDS, LearnerState, new_state
from planner.learners.traces import trace_reset
from planner.sr import sr_value
from sim.jit import njit
from sim.kernels import (
    EV_FOUND,
    EV_SEGMENT_END,
    EV_TERMINATED,
    MISSION,
    env_step,
    move_obstacles,
    step_world,
)
from sim.rng import randint, seed_state, uniform

NAME = "explorer"
DISPLAY_NAMES = ("Sarsa(lambda)+explore", "SR Sarsa(lambda)+explore")

# xi: integer slots
XI_W, XI_H, XI_T, XI_EXPLORE, XI_DYNAMIC, XI_STALE, XI_FRESH, XI_FALLBACKS = range(8)
XI_STALE_FIRST = 8
N_XI = 9
# xp: float slots
XP_KAPPA, XP_GX, XP_EPS, XP_MASS, XP_LOCAL = range(5)
N_XP = 5

ExplorerState = namedtuple(
    "ExplorerState",
    [
        "xi",
        "xp",
        "known",
        "last_seen",
        "visits",
        "ever_blocked",
        "prior",
        "xval",
        "gpow",
        "dist",
        "queue",
    ],
)
EX_FIELDS = tuple(f for f in ExplorerState._fields if f not in ("gpow", "dist", "queue"))

_DX = np.array([0, 0, -1, 1], dtype=np.int64)
_DY = np.array([1, -1, 0, 0], dtype=np.int64)


@dataclass(frozen=True)
class ExplorerSettings:
    """What the explorer adds to SR Sarsa(lambda) (values chosen by the measurements in
    docs/EXPLORER.md).

    - ``explore``: off gives the paper's SR Sarsa(lambda) exactly.
    - ``kappa``: weight of the exploration value against Q (large: Q breaks ties among equally
      good exploration moves and steers once nothing is left to explore).
    - ``gamma_x``: discount per step of the exploration value (how much nearer beats likelier).
    - ``epsilon``: random allowed move probability (replaces the paper's epsilon for acting).
    - ``prior_sigma`` / ``prior_floor``: smoothing (cells) and floor of the people prior.
    - ``stale_after``: dynamic maps, steps after which a sensed obstacle counts as unknown
      (only once no target is reachable; ``stale_first`` forgets them at once: measured to
      livelock on static maps, kept as the ablation).
    - ``mass`` / ``local``: measured alternatives (the sum of every bonus; the unvisited prior
      around a target), off (docs/EXPLORER.md).
    """

    explore: bool = True
    kappa: float = math.inf
    gamma_x: float = 0.9
    epsilon: float = 0.0
    prior_sigma: float = 3.0
    prior_floor: float = 0.05
    stale_after: int = 50
    stale_first: bool = False
    mass: float = 0.0
    local: float = 0.0

    def __post_init__(self) -> None:
        if not self.kappa >= 0:
            raise ValueError(f"kappa must be >= 0 (inf: lexicographic), got {self.kappa!r}")
        if not 0.0 < self.gamma_x < 1.0:
            raise ValueError(f"gamma_x must be in (0, 1), got {self.gamma_x!r}")
        if not 0.0 <= self.epsilon <= 1.0:
            raise ValueError(f"epsilon must be in [0, 1], got {self.epsilon!r}")
        if not (self.prior_sigma >= 0 and 0.0 < self.prior_floor <= 1.0):
            raise ValueError("prior_sigma must be >= 0 and prior_floor in (0, 1]")
        if self.stale_after < 0:
            raise ValueError("stale_after must be >= 0")

    def to_dict(self) -> dict[str, object]:
        """JSON-safe (an infinite ``kappa`` is the string ``"inf"``); :meth:`from_dict` reads it."""
        d = asdict(self)
        if math.isinf(self.kappa):
            d["kappa"] = "inf"
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ExplorerSettings:
        d = dict(d)
        if "kappa" in d:
            d["kappa"] = float(d["kappa"])
        return cls(**d)


# --------------------------------------------------------------------------- people prior


def expert_sinks(sr: Any, width: int, height: int) -> np.ndarray:
    """Where the knowledge base's trajectories end: ``max(0, inflow - outflow)`` of the expert
    transitions per cell, recovered from the SR table (``counts = h * D(s) / R_max``). In the
    ``paper`` protocol every segment ends at a patient (the drone is then taken back to the
    start), so these are the patients the experts reached, counted per trip."""
    n = width * height
    out = np.zeros(n, dtype=np.float64)
    if sr is None:
        return out
    h = sr.h
    d_s = np.asarray(sr.d_s, dtype=np.float64)
    counts = np.rint(h * d_s[:, None, None] / sr.r_max)  # (S, 4, 2)
    outflow = counts[:, :, 1].sum(axis=1)
    inflow = np.zeros(n, dtype=np.float64)
    xs = np.arange(n) % width
    ys = np.arange(n) // width
    for a in range(4):
        nx, ny = xs + _DX[a], ys + _DY[a]
        ok = (nx >= 0) & (nx < width) & (ny >= 0) & (ny < height)
        np.add.at(inflow, (ny[ok] * width + nx[ok]), counts[ok, a, 1])
    return np.maximum(inflow - outflow, 0.0)


def _gauss_smooth(a: np.ndarray, sigma: float) -> np.ndarray:
    """Separable Gaussian smoothing of a 2-D array, zero outside the grid."""
    r = int(math.ceil(3 * sigma))
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    pad = np.pad(a, r)
    tmp = np.array([np.convolve(row, k, mode="valid") for row in pad])
    return np.array([np.convolve(col, k, mode="valid") for col in tmp.T]).T


def people_prior(
    sr: Any, width: int, height: int, sigma: float = 3.0, floor: float = 0.05
) -> np.ndarray:
    """The bonus ``g`` of each cell (``float64[W*H]``, max 1): the experts' end cells (weighted
    ``log(1 + trips)`` so one patient visited 20 times in an episode does not drown the rest),
    smoothed by a Gaussian of ``sigma`` cells with edge correction (divided by the kernel mass
    inside the grid, so cells by the border, where people often are, are not discounted),
    floored at ``floor``. All ones without SR (or with no end cell in it)."""
    n = width * height
    sinks = expert_sinks(sr, width, height)
    if not sinks.any():
        return np.ones(n, dtype=np.float64)
    wts = np.log1p(sinks).reshape(height, width)
    if sigma > 0:
        wts = _gauss_smooth(wts, sigma) / _gauss_smooth(np.ones_like(wts), sigma)
    g = wts.reshape(n) / wts.max()
    return np.maximum(g, floor)


# --------------------------------------------------------------------------- kernels


@njit
def ex_sense(ex, s: int, nb_blocked: np.ndarray) -> None:
    """Fold the senses in cell ``s`` (UP DOWN LEFT RIGHT, 1 = blocked) into the known map."""
    w, h, t = ex.xi[XI_W], ex.xi[XI_H], ex.xi[XI_T]
    fold_observation(ex.known, ex.last_seen, ex.visits, s, nb_blocked, t, w, h)
    for a in range(4):  # and what the searchers do not keep: cells ever seen blocked
        n = _nb(s, a, w, h)
        if n >= 0 and nb_blocked[a]:
            ex.ever_blocked[n] = 1
    ex.xi[XI_FRESH] = 1


@njit
def _arrive(ex, s: int, a: int, s2: int) -> None:
    """After a step without senses at ``s2``: mark it visited and, on a bump, the target cell
    blocked (senses, when given, already say so and are never overridden)."""
    if ex.xi[XI_FRESH] != 0:
        return
    w, h, t = ex.xi[XI_W], ex.xi[XI_H], ex.xi[XI_T]
    ex.known[s2] = 0
    ex.last_seen[s2] = t
    ex.visits[s2] += 1
    if s2 == s:
        n = _nb(s, a, w, h)
        if n >= 0:
            ex.known[n] = 1
            ex.last_seen[n] = t
            ex.ever_blocked[n] = 1


@njit(inline="always")
def _blocked(ex, c: int, horizon: int) -> bool:
    """Believed blocked: known blocked and, with ``horizon >= 0``, sensed so within the last
    ``horizon`` steps (older obstacles may have moved: unknown)."""
    if ex.known[c] != 1:
        return False
    return horizon < 0 or ex.xi[XI_T] - ex.last_seen[c] <= horizon


@njit
def _best_target(ex, src: int, horizon: int) -> float:
    """``max over unvisited c of g(c) * gamma_x ** d(src, c)`` by BFS over cells not believed
    blocked; stops once no farther cell can beat the best (``g <= 1``)."""
    w, h, now = ex.xi[XI_W], ex.xi[XI_H], ex.xi[XI_T]
    # arrays out of the tuple once: field access in the loop costs a reference count each time
    dist, queue, gp = ex.dist, ex.queue, ex.gpow
    known, last_seen, visits, ever, prior = (
        ex.known,
        ex.last_seen,
        ex.visits,
        ex.ever_blocked,
        ex.prior,
    )
    dist[src] = 0  # dist is -1 everywhere between calls (reset below: O(cells touched))
    queue[0] = src
    head, tail = 0, 1
    best = 0.0
    total = 0.0
    mass = ex.xp[XP_MASS]
    local = ex.xp[XP_LOCAL]
    bound = 1.0 + 8.0 * local  # the largest score a target can have (g <= 1)
    while head < tail:
        c = queue[head]
        head += 1
        d = dist[c]
        if mass == 0.0 and gp[d] * bound <= best:
            break
        if visits[c] == 0 and ever[c] == 0:
            sc = prior[c]
            if local > 0.0:
                # the unvisited prior mass around c too: prefer targets in unsearched patches
                cx, cy = c % w, c // w
                for dy in range(-1, 2):
                    for dx in range(-1, 2):
                        x2, y2 = cx + dx, cy + dy
                        if (dx == 0 and dy == 0) or x2 < 0 or x2 >= w or y2 < 0 or y2 >= h:
                            continue
                        c2 = y2 * w + x2
                        if visits[c2] == 0 and ever[c2] == 0:
                            sc += local * prior[c2]
            v = sc * gp[d]
            total += v
            if v > best:
                best = v
        for a in range(4):
            nb = _nb(c, a, w, h)
            if nb < 0 or dist[nb] >= 0:
                continue
            if known[nb] == 1 and (horizon < 0 or now - last_seen[nb] <= horizon):
                continue  # believed blocked (as _blocked)
            dist[nb] = d + 1
            queue[tail] = nb
            tail += 1
    for i in range(tail):
        dist[queue[i]] = -1
    return best + mass * total


@njit
def exploration_values(ex, s: int) -> int:
    """``X(s, a)`` into ``ex.xval`` (-1 for a neighbour believed blocked or off the grid);
    returns how many moves are allowed.

    Belief ladder (dynamic maps): every sensed obstacle stays blocked (unless ``XI_STALE_FIRST``);
    when no target is reachable, obstacles sensed more than ``stale_after`` steps ago count as
    unknown; when still none, every obstacle not sensed just now. Forgetting only when stuck
    keeps a static map from livelocking (a detour refreshes one stale wall while another goes
    stale), and obstacles that moved away are found again when needed."""
    w, h = ex.xi[XI_W], ex.xi[XI_H]
    if ex.xi[XI_DYNAMIC] == 0:
        levels = 1
        first = -1
    elif ex.xi[XI_STALE_FIRST] != 0:
        levels = 2
        first = ex.xi[XI_STALE]
    else:
        levels = 3
        first = -1
    horizon = first
    n_ok = 0
    for level in range(levels):
        n_ok = 0
        any_target = False
        # one BFS from s first: with no target reachable at all (the map is searched, the rest
        # walled off) the four BFS from the neighbours would find nothing either
        reachable = _best_target(ex, s, horizon) > 0.0
        for a in range(4):
            n = _nb(s, a, w, h)
            if n < 0 or _blocked(ex, n, horizon):
                ex.xval[a] = -1.0
                continue
            n_ok += 1
            v = _best_target(ex, n, horizon) * ex.gpow[1] if reachable else 0.0
            ex.xval[a] = v
            if v > 0.0:
                any_target = True
        if any_target or level == levels - 1:
            return n_ok
        # nothing left under this belief: forget older obstacles
        horizon = ex.xi[XI_STALE] if horizon < 0 else 0
        ex.xi[XI_FALLBACKS] += 1
    return n_ok


@njit
def ex_choose(st, ex, s: int, eps: float) -> int:
    """The behaviour policy at ``s``: argmax of ``Q + kappa * X`` over allowed moves (random
    ties), a random allowed move with probability ``eps``. Draws: one uniform always, then one
    randint (random move, or among tied maxima when more than one). With ``explore`` off it is
    the paper's epsilon-greedy on Q (:func:`planner.learners.policy.egreedy`)."""
    if ex.xi[XI_EXPLORE] == 0:
        return egreedy(st.q, s, eps, st.rng, st.dec)
    q, dec, xv = st.q, st.dec, ex.xval
    n_ok = exploration_values(ex, s)
    kappa = ex.xp[XP_KAPPA]
    sc = np.empty(4, dtype=np.float64)
    ok = np.empty(4, dtype=np.bool_)
    x_max = 0.0
    for a in range(4):
        ok[a] = xv[a] >= 0.0 or n_ok == 0  # boxed in: every move is a (forced) bump
        dec[DEC_Q0 + a] = q[s * 4 + a]
        if ok[a] and xv[a] > x_max:
            x_max = xv[a]
    m = -np.inf
    for a in range(4):
        if math.isinf(kappa):
            # lexicographic (kappa -> infinity): the best exploration moves, Q among them
            if ok[a] and max(xv[a], 0.0) < x_max:
                ok[a] = False
            sc[a] = q[s * 4 + a]
        else:
            sc[a] = q[s * 4 + a] + kappa * max(xv[a], 0.0)
        if ok[a] and sc[a] > m:
            m = sc[a]
    u = uniform(st.rng)
    dec[DEC_U] = u
    if u < eps:
        # a random move among all allowed ones (not only the best exploration moves)
        k_ok = 0
        for a in range(4):
            ok[a] = xv[a] >= 0.0 or n_ok == 0
            if ok[a]:
                k_ok += 1
        pick = np.int64(randint(st.rng, k_ok))
        dec[DEC_EXPLORED] = 1.0
        dec[DEC_TIE] = -1.0
        a_out = 0
        for a in range(4):
            if ok[a]:
                if pick == 0:
                    a_out = a
                    break
                pick -= 1
    else:
        dec[DEC_EXPLORED] = 0.0
        n_max = 0
        for a in range(4):
            if ok[a] and sc[a] == m:
                n_max += 1
        pick = np.int64(0)
        if n_max > 1:
            pick = np.int64(randint(st.rng, n_max))
            dec[DEC_TIE] = pick
        else:
            dec[DEC_TIE] = -1.0
        a_out = 0
        for a in range(4):
            if ok[a] and sc[a] == m:
                if pick == 0:
                    a_out = a
                    break
                pick -= 1
    dec[DEC_ACTION] = a_out
    return a_out


@njit
def ex_begin(st, ex, s: int, learn: bool) -> int:
    """A new flight segment at ``s`` (senses at ``s`` already folded): traces reset; the first
    action."""
    trace_reset(st.tr_sa, st.tr_pos, st.iv, st.fv)
    a = ex_choose(st, ex, s, ex.xp[XP_EPS] if learn else 0.0)
    ex.xi[XI_FRESH] = 0
    st.iv[IV_S] = s
    st.iv[IV_A] = a
    return a


@njit
def ex_step(st, ex, r: float, s2: int, terminal: bool, learn: bool) -> tuple[int, float]:
    """The outcome of the current action; the SR Sarsa(lambda) update of
    :mod:`planner.learners.sarsa_lambda` with ``a'`` from :func:`ex_choose`. Returns
    ``(a', shaped reward)``, ``a' = -1`` when terminal."""
    p = st.p
    s = st.iv[IV_S]
    a = st.iv[IV_A]
    _arrive(ex, s, a, s2)
    rn = r
    if st.ip[IP_USE_SR] != 0:
        rn += sr_value(st.h, s, a, s2)
    if ex.xi[XI_EXPLORE] == 0:
        eps = p[P_EPS] if learn else 0.0
    else:
        eps = ex.xp[XP_EPS] if learn else 0.0
    a2 = -1 if terminal else ex_choose(st, ex, s2, eps)
    sarsa_lambda_update(st.q, p, st.ip, st.iv, st.fv, st.tr_sa, st.tr_e, st.tr_pos, rn, s2, a2,
                        terminal, learn)  # fmt: skip
    ex.xi[XI_FRESH] = 0
    ex.xi[XI_T] += 1  # steps taken: the time stamp of the senses that come next
    return a2, rn


@njit
def run_flight(
    st,
    ex,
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
    budget: int,
    learn: bool,
    path: np.ndarray,
) -> tuple[int, int, int, int, int, float, float]:
    """One search flight, compiled, in the classical searchers' order of events
    (:func:`planner.baselines._kernels.run_loop`: decide, ``sim.kernels.step_world`` in the
    ``mission`` protocol, sense the 4 neighbours) until every patient is found or ``budget``
    steps. Returns ``(steps_to_first, found, steps_to_all, bumps, steps, env_return,
    shaped_return)``; ``path`` (length ``budget + 1`` or 0) receives the cells."""
    nb = np.empty(4, dtype=np.uint8)
    P = found.shape[0]
    record = path.shape[0] > 0
    s = start
    if record:
        path[0] = s
    first_t = -1
    all_t = -1
    n_found = 0
    bumps = 0
    steps = 0
    env_ret = 0.0
    shaped = 0.0
    pp = patient_of[s]
    if pp >= 0 and not found[pp]:
        found[pp] = 1
        n_found = 1
        first_t = 0
        if n_found == P:
            return 0, n_found, 0, 0, 0, 0.0, 0.0
    sense_neighbours(obst, s, w, h, nb)
    ex_sense(ex, s, nb)
    a = ex_begin(st, ex, s, learn)
    for t in range(1, budget + 1):
        s2, s_now, r, ev = step_world(
            s, a, start, w, h, obst, patient_of, found, MISSION, dyn_pos, no_go, move_prob,
            world_rng,
        )  # fmt: skip
        steps = t
        if s2 == s:
            bumps += 1
        if record:
            path[t] = s_now
        if ev & EV_FOUND:
            n_found += 1
            if n_found == 1:
                first_t = t
            if n_found == P:
                all_t = t
        terminal = (ev & EV_TERMINATED) != 0
        sense_neighbours(obst, s_now, w, h, nb)
        ex_sense(ex, s_now, nb)
        a2, rn = ex_step(st, ex, r, s2, terminal, learn)
        env_ret += r
        shaped += rn
        if terminal:
            break
        s = s_now
        a = a2
    return first_t, n_found, all_t, bumps, steps, env_ret, shaped


@njit
def run_explorer_episodes(
    st,
    ex,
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
    learn: bool,
    mf: np.ndarray,
    mi: np.ndarray,
    cur: np.ndarray,
    best: np.ndarray,
    best_info: np.ndarray,
    found_any: np.ndarray,
) -> int:
    """The explorer in :func:`planner.learners.loop.run_episodes`'s protocol and outputs (same
    metric columns, best trajectory, world stream: ``env_step`` then ``move_obstacles`` with the
    reached cell), plus sensing: after each step the 4 neighbours of the reached cell (and of
    the start cell after a ``paper`` segment end) are folded in. The known map and the visits
    persist across episodes (it is the same area): once nothing is left to explore, Q, the
    SR Sarsa(lambda) values, alone chooses."""
    n_pat = found.shape[0]
    seen = np.zeros(n_pat, dtype=np.uint8)
    nb = np.empty(4, dtype=np.uint8)
    dynamic = dyn_pos.shape[0] > 0
    spent = 0
    for ep in range(n_episodes):
        found[:] = 0
        seen[:] = 0
        env_ret = 0.0
        shaped = 0.0
        first = -1
        n_found = 0
        last_reward = 0
        s = start
        sense_neighbours(obst, s, w, h, nb)
        ex_sense(ex, s, nb)
        a = ex_begin(st, ex, s, learn)
        t = 0
        while t < max_steps:
            s2, r, ev = env_step(s, a, w, h, obst, patient_of, found, protocol)
            if dynamic:
                move_obstacles(obst, dyn_pos, no_go, s2, move_prob, w, h, world_rng)
            terminal = (ev & (EV_SEGMENT_END | EV_TERMINATED)) != 0
            sense_neighbours(obst, s2, w, h, nb)
            ex_sense(ex, s2, nb)
            a2, rn = ex_step(st, ex, r, s2, terminal, learn)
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
                sense_neighbours(obst, s, w, h, nb)
                ex_sense(ex, s, nb)
                a = ex_begin(st, ex, s, learn)
            else:
                s = s2
                a = a2
        record_episode(ep, env_ret, shaped, t, first, n_found, spent, last_reward, mf, mi, cur,
                       best, best_info)  # fmt: skip
        spent += t
    return n_episodes


# --------------------------------------------------------------------------- D* from a flight


def search_trajectory(
    known: np.ndarray, start: int, targets: list[int] | np.ndarray, width: int, height: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The best trajectory of a search for ``D*``, in the ``paper`` protocol's form: for each
    found patient (``targets``, in the order found) a shortest path from ``start`` over the cells
    the search knows free (``known == 0``), the drone taken back to ``start`` after each (a
    segment end), so the knowledge base's trajectories end at patients as the paper's do. The
    flight's own path wanders (it was searching); on the map it learned, these segments are the
    hindsight-best way to the same patients: the same environment return, shorter ("ties to
    the shorter", DESIGN.md). Returns ``(states, actions, next_states)``; a target the known
    map cannot reach is left out."""
    n = width * height
    states: list[int] = []
    actions: list[int] = []
    nexts: list[int] = []
    parent = np.full(n, -1, dtype=np.int64)
    for goal in targets:
        goal = int(goal)
        parent[:] = -1
        parent[start] = start
        queue = [start]
        head = 0
        while head < len(queue) and parent[goal] < 0:
            c = queue[head]
            head += 1
            for a in range(4):
                x, y = c % width + int(_DX[a]), c // width + int(_DY[a])
                if not (0 <= x < width and 0 <= y < height):
                    continue
                nb = y * width + x
                if parent[nb] >= 0 or (known[nb] != 0 and nb != goal):
                    continue
                parent[nb] = c
                queue.append(nb)
        if parent[goal] < 0 or goal == start:
            continue
        cells = [goal]
        while cells[-1] != start:
            cells.append(int(parent[cells[-1]]))
        cells.reverse()
        for c, c2 in zip(cells[:-1], cells[1:], strict=True):
            dx, dy = c2 % width - c % width, c2 // width - c // width
            states.append(c)
            actions.append({(0, 1): 0, (0, -1): 1, (-1, 0): 2, (1, 0): 3}[(dx, dy)])
            nexts.append(c2)
    return (np.array(states, dtype=np.int64), np.array(actions, dtype=np.int64),
            np.array(nexts, dtype=np.int64))  # fmt: skip


# --------------------------------------------------------------------------- Python side


def new_explorer_state(
    width: int, height: int, prior: np.ndarray, xs: ExplorerSettings, dynamic: bool
) -> ExplorerState:
    """Fresh explorer arrays: nothing known, nothing visited."""
    n = width * height
    xi = np.zeros(N_XI, dtype=np.int64)
    xi[XI_W], xi[XI_H] = width, height
    xi[XI_EXPLORE] = 1 if xs.explore else 0
    xi[XI_DYNAMIC] = 1 if dynamic else 0
    xi[XI_STALE] = xs.stale_after
    xi[XI_STALE_FIRST] = 1 if xs.stale_first else 0
    xp = np.zeros(N_XP, dtype=np.float64)
    xp[XP_KAPPA], xp[XP_GX], xp[XP_EPS] = xs.kappa, xs.gamma_x, xs.epsilon
    xp[XP_MASS] = xs.mass
    xp[XP_LOCAL] = xs.local
    prior = np.asarray(prior, dtype=np.float64)
    if prior.shape != (n,):
        raise ValueError(f"prior has shape {prior.shape}, expected ({n},)")
    return ExplorerState(
        xi=xi,
        xp=xp,
        known=np.full(n, -1, dtype=np.int8),
        last_seen=np.full(n, -1, dtype=np.int64),
        visits=np.zeros(n, dtype=np.int64),
        ever_blocked=np.zeros(n, dtype=np.uint8),
        prior=prior.copy(),
        xval=np.zeros(4, dtype=np.float64),
        gpow=xs.gamma_x ** np.arange(n + 2, dtype=np.float64),
        dist=np.full(n, -1, dtype=np.int64),
        queue=np.zeros(n, dtype=np.int64),
    )


class ExplorerLearner:
    """SR Sarsa(lambda) + directed exploration behind the one-step interface
    (docs/INTERFACES.md, "Learners"), plus :meth:`sense`.

    ``core`` is the SR Sarsa(lambda) :class:`LearnerState` (Q, traces, rng, SR table); ``ex`` the
    explorer's known map, visit counts and prior. It does not run in
    :func:`planner.learners.loop.run_episodes`: its compiled loop is :func:`run_flight`.
    """

    def __init__(
        self,
        width: int,
        height: int,
        settings: LearnerSettings | None = None,
        rng: np.ndarray | None = None,
        sr: Any = None,
        learn: bool = True,
        explore: ExplorerSettings | None = None,
        dynamic: bool = True,
        prior: np.ndarray | None = None,
    ) -> None:
        self.name = NAME
        self.width, self.height = int(width), int(height)
        self.n_states = self.width * self.height
        self.settings = settings or LearnerSettings()
        self.explore = explore or ExplorerSettings()
        self.sr = sr
        self.learn = bool(learn)
        self.dynamic = bool(dynamic)
        if rng is None:
            raise ValueError("ExplorerLearner needs an rng state (sim.rng)")
        h = None if sr is None else (sr.h if hasattr(sr, "h") else np.asarray(sr))
        if sr is not None and hasattr(sr, "width") and (sr.width, sr.height) != (width, height):
            raise ValueError(f"SR table is {sr.width}x{sr.height}, the grid {width}x{height}")
        self.core: LearnerState = new_state(SARSA_LAMBDA, self.n_states, self.settings, rng, h)
        if prior is None:
            prior = (
                people_prior(sr, width, height, self.explore.prior_sigma, self.explore.prior_floor)
                if sr is not None and hasattr(sr, "d_s")
                else np.ones(self.n_states)
            )
        self.ex = new_explorer_state(width, height, prior, self.explore, self.dynamic)
        self.env_return = 0.0
        self.shaped_return = 0.0

    @property
    def state(self) -> LearnerState:
        raise TypeError(
            "the explorer has its own compiled loop (planner.learners.explorer.run_flight, "
            "planner.explore_eval); it cannot run in planner.learners.loop.run_episodes"
        )

    # -- the one-step interface --------------------------------------------------------------
    def sense(self, s: int, neighbours_blocked: Any) -> None:
        """What the drone senses in cell ``s``: 4 bools, UP DOWN LEFT RIGHT (off-grid = True).
        Call it on arrival in a cell, before :meth:`start` or with :meth:`observe`."""
        self._check_state(s)
        nb = np.asarray(neighbours_blocked, dtype=np.uint8).reshape(-1)
        if nb.shape != (4,):
            raise ValueError("neighbours_blocked needs 4 values (UP DOWN LEFT RIGHT)")
        ex_sense(self.ex, int(s), nb)

    def know_blocked(self, cells: Any) -> None:
        """Cells known to be blocked before the flight (a mission's known map): never targets,
        planned around (forgotten only as a last resort, like sensed obstacles)."""
        c = np.asarray(cells, dtype=np.int64).reshape(-1)
        if c.size and (c.min() < 0 or c.max() >= self.n_states):
            raise ValueError("a known-blocked cell is off the grid")
        self.ex.known[c] = 1
        self.ex.ever_blocked[c] = 1
        self.ex.last_seen[c] = self.ex.xi[XI_T]

    def start(self, s: int) -> int:
        """A new flight (or segment) at ``s``: traces reset; the first action."""
        self._check_state(s)
        return int(ex_begin(self.core, self.ex, int(s), self.learn))

    def observe(self, r: float, s2: int, terminal: bool, blocked: Any = None) -> int:
        """Outcome of the last action (``r`` the environment reward; ``H`` is added here);
        ``blocked`` the senses at ``s2``. Updates; returns the next action (-1 if terminal)."""
        if self.core.iv[IV_A] < 0:
            raise RuntimeError("observe() without an action in flight: call start() first")
        self._check_state(s2)
        if blocked is not None:
            self.sense(s2, blocked)
        a2, rn = ex_step(self.core, self.ex, float(r), int(s2), bool(terminal), self.learn)
        self.env_return += float(r)
        self.shaped_return += float(rn)
        return int(a2)

    def reset_returns(self) -> None:
        self.env_return = 0.0
        self.shaped_return = 0.0

    def new_flight(self) -> None:
        """Forget the known map and visits (a new area or a new search); Q and the rng carry
        on."""
        fresh = new_explorer_state(self.width, self.height, self.ex.prior, self.explore,
                                   self.dynamic)  # fmt: skip
        for f in ExplorerState._fields:
            np.copyto(getattr(self.ex, f), getattr(fresh, f))

    # -- inspection --------------------------------------------------------------------------
    @property
    def q(self) -> np.ndarray:
        return self.core.q.reshape(self.n_states, 4)

    @property
    def current(self) -> tuple[int, int]:
        return int(self.core.iv[IV_S]), int(self.core.iv[IV_A])

    @property
    def last_decision(self) -> dict[str, Any]:
        """As :attr:`Learner.last_decision`, plus ``x`` (the 4 exploration values, -1 for a move
        into a cell believed blocked) and ``kappa``."""
        d = self.core.dec
        return {
            "q": [float(x) for x in d[DEC_Q0 : DEC_Q0 + 4]],
            "x": [float(x) for x in self.ex.xval],
            "kappa": float(self.ex.xp[XP_KAPPA]),
            "u_explore": float(d[DEC_U]),
            "explored": bool(d[DEC_EXPLORED]),
            "tie": int(d[DEC_TIE]),
            "action": int(d[DEC_ACTION]),
        }

    @property
    def known_map(self) -> np.ndarray:
        """``int8[S]``: -1 unknown, 0 free, 1 blocked (as last sensed)."""
        return self.ex.known

    def greedy_action(self, s: int) -> int:
        return int(np.argmax(self.q[s]))

    def trajectory(
        self, start: int, found_cells: list[int]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """This flight's best trajectory for ``D*`` (:func:`search_trajectory` on the map it
        learned): ``(states, actions, next_states)``, for a ``planner.knowledge.Trajectory``
        with ``env_return = 2 * len(found_cells)`` and ``protocol="paper"``."""
        return search_trajectory(self.known_map, start, found_cells, self.width, self.height)

    # -- checkpoints -------------------------------------------------------------------------
    def get_state(self) -> dict[str, Any]:
        """Everything needed to resume bit for bit (SR table excluded: rebuild from the KB)."""
        out: dict[str, Any] = {f: getattr(self.core, f).copy() for f in STATE_FIELDS}
        for f in EX_FIELDS:
            out["ex_" + f] = getattr(self.ex, f).copy()
        out["name"] = self.name
        out["settings"] = self.settings.to_dict()
        out["explore"] = self.explore.to_dict()
        out["env_return"] = self.env_return
        out["shaped_return"] = self.shaped_return
        out["learn"] = self.learn
        return out

    def set_state(self, d: dict[str, Any]) -> None:
        if d.get("name", self.name) != self.name:
            raise ValueError(f"state is for learner {d.get('name')!r}, not {self.name!r}")
        pairs = [(getattr(self.core, f), d[f], f) for f in STATE_FIELDS]
        pairs += [(getattr(self.ex, f), d["ex_" + f], "ex_" + f) for f in EX_FIELDS]
        for dst, src, f in pairs:
            src = np.asarray(src)
            if src.shape != dst.shape:
                raise ValueError(f"state field {f} has shape {src.shape}, expected {dst.shape}")
            np.copyto(dst, src.astype(dst.dtype, copy=False))
        self.env_return = float(d.get("env_return", 0.0))
        self.shaped_return = float(d.get("shaped_return", 0.0))
        self.learn = bool(d.get("learn", self.learn))

    def _check_state(self, s: int) -> None:
        if not 0 <= int(s) < self.n_states:
            raise ValueError(f"state {s} is outside 0..{self.n_states - 1}")

    def __repr__(self) -> str:
        return f"ExplorerLearner({self.width}x{self.height}, sr={self.sr is not None})"


def make_explorer(
    n_states: int | None = None,
    settings: LearnerSettings | None = None,
    seed: int | None = None,
    sr: Any = None,
    rng: np.ndarray | None = None,
    learn: bool = True,
    width: int | None = None,
    height: int | None = None,
    explore: ExplorerSettings | None = None,
    dynamic: bool = True,
    prior: np.ndarray | None = None,
) -> ExplorerLearner:
    """An :class:`ExplorerLearner` (``make_learner``'s arguments, plus the grid size: given, or
    the SR table's, or a square grid of ``n_states``)."""
    if width is None or height is None:
        if sr is not None and hasattr(sr, "width"):
            width, height = sr.width, sr.height
        elif n_states is not None and math.isqrt(n_states) ** 2 == n_states:
            width = height = math.isqrt(n_states)
        else:
            raise ValueError("the explorer needs the grid size: pass width= and height=")
    if n_states is not None and width * height != n_states:
        raise ValueError(f"{width}x{height} grid is not {n_states} states")
    if rng is None:
        if seed is None:
            raise ValueError("make_explorer needs a seed or an rng state")
        rng = seed_state(seed)
    return ExplorerLearner(width, height, settings, rng, sr=sr, learn=learn, explore=explore,
                           dynamic=dynamic, prior=prior)  # fmt: skip
