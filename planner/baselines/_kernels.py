"""Compiled kernels of the classical searchers: knowledge folding, belief, the per-searcher
decision rules, and one compiled search loop.

Why one ``decide(kind, ...)`` switch instead of a function per searcher: the same numba
decision rule must serve the step-by-step ``act()`` interface (flights, custom drivers) and the
compiled loop that runs hundreds of maps at 10,000-step budgets, and numba caches a plain
switch reliably (functions passed as arguments are not cached). There is exactly one copy of
each rule.

Knowledge arrays (owned by a searcher, see :mod:`planner.baselines.searchers`):

- ``known``: ``int8[S]``: -1 unknown, 0 free, 1 blocked (as last sensed);
- ``last_seen``: ``int64[S]``: step at which the cell's status was last sensed;
- ``visits``: ``int64[S]``: observations made in the cell (``> 0``: visited, so no patient
  left there);
- ``bel``: ``int8[S]`` scratch: the belief a planner uses this step. In dynamic maps a cell
  sensed blocked more than ``stale_after`` steps ago counts as unknown (obstacles move).

State ``state`` (``int64[16]``) and parameters ``fp`` (``float64[8]``) use the slots below.
"""

from __future__ import annotations

import math

import numpy as np

from sim.jit import njit
from sim.kernels import EV_FOUND, MISSION, step_world
from sim.rng import randint, uniform

# Searcher kinds.
RANDOM_WALK = 0
APF = 1
RRT = 2
FRONTIER = 3
LAWNMOWER = 4
ORACLE = 5

# state slots
ST_DYNAMIC = 0  # 1 if the searcher was told obstacles move
ST_STALE = 1  # stale_after (steps)
ST_PLAN_LEN = 2  # RRT: cells in plan
ST_PLAN_IDX = 3  # RRT: index of the next plan cell
ST_GOAL = 4  # RRT: goal cell of the current tree (-1 none)
ST_PTR = 5  # lawnmower: index into the sweep order
ST_CORNER = 6  # lawnmower: bit 0 mirror x, bit 1 mirror y
ST_PASSES = 7  # lawnmower: completed passes
ST_OBJECTIVE = 8  # oracle: 0 first patient asap, 1 all patients asap
ST_MAX_ITER = 9  # RRT: tree growth iterations per plan
ST_LAST_ACTION = 10
ST_REPLANS = 11  # RRT: trees grown
ST_FALLBACKS = 12  # decisions made by the fallback (no target under the belief)
N_STATE = 16

# fp slots
FP_DTHRESH = 0  # APF repulsion threshold distance
FP_GOAL_BIAS = 1  # RRT: probability a sample is the goal
FP_FX = 4  # APF: last force (for inspection and tests)
FP_FY = 5
N_FP = 8

OBJ_FIRST = 0
OBJ_ALL = 1

MAX_EXACT = 6  # oracle: exact order (all permutations) up to this many remaining patients
_EPS = 1e-9  # force components closer than this are ties (sums of the same terms in another order)

_DX = np.array([0, 0, -1, 1], dtype=np.int64)
_DY = np.array([1, -1, 0, 0], dtype=np.int64)


@njit(inline="always")
def _rint(rng: np.ndarray, n: int) -> int:
    """``sim.rng.randint`` as int64 (numba would unify its uint64 with int64 to float)."""
    return np.int64(randint(rng, n))


@njit(inline="always")
def _nb(c: int, a: int, w: int, h: int) -> int:
    """Neighbour of ``c`` by action ``a``, -1 off the grid."""
    x = c % w + _DX[a]
    y = c // w + _DY[a]
    if x < 0 or x >= w or y < 0 or y >= h:
        return -1
    return y * w + x


@njit
def action_to(s: int, t: int, w: int) -> int:
    """The action from ``s`` to the 4-neighbour ``t`` (-1 if not adjacent)."""
    dx = t % w - s % w
    dy = t // w - s // w
    if dx == 0 and dy == 1:
        return 0
    if dx == 0 and dy == -1:
        return 1
    if dx == -1 and dy == 0:
        return 2
    if dx == 1 and dy == 0:
        return 3
    return -1


@njit
def sense(obst: np.ndarray, s: int, w: int, h: int, out: np.ndarray) -> None:
    """4-neighbour sensing (UP DOWN LEFT RIGHT): 1 where blocked; off the grid counts blocked,
    as the flight bridge's proximity sensors report the geofence."""
    for a in range(4):
        n = _nb(s, a, w, h)
        out[a] = 1 if (n < 0 or obst[n]) else 0


@njit
def fold_observation(
    known: np.ndarray,
    last_seen: np.ndarray,
    visits: np.ndarray,
    s: int,
    nb_blocked: np.ndarray,
    step: int,
    w: int,
    h: int,
) -> None:
    """Fold one observation (drone in ``s``, its 4 neighbours sensed) into the knowledge."""
    known[s] = 0
    last_seen[s] = step
    visits[s] += 1
    for a in range(4):
        n = _nb(s, a, w, h)
        if n >= 0:
            known[n] = 1 if nb_blocked[a] else 0
            last_seen[n] = step


@njit
def _belief(known: np.ndarray, last_seen: np.ndarray, step: int, horizon: int, bel: np.ndarray):
    """Belief for planning; ``horizon < 0``: blocked cells never go stale (static maps)."""
    for c in range(known.shape[0]):
        k = known[c]
        if k == 1 and horizon >= 0 and step - last_seen[c] > horizon:
            bel[c] = -1
        else:
            bel[c] = k


@njit
def _bfs(
    src: int,
    w: int,
    h: int,
    bel: np.ndarray,
    dist: np.ndarray,
    first: np.ndarray,
    queue: np.ndarray,
    stop_at: int,
) -> int:
    """BFS from ``src`` through cells not believed blocked (unknown cells are passable: the
    optimistic assumption; a path's next cell is always a sensed neighbour, so it is never
    entered blind). Fills ``dist`` (-1 unreached) and ``first`` (first action from ``src``);
    stops early once ``stop_at`` is reached. Returns the number of cells reached."""
    n = w * h
    for i in range(n):
        dist[i] = -1
    dist[src] = 0
    first[src] = -1
    head = 0
    tail = 1
    queue[0] = src
    while head < tail:
        c = queue[head]
        head += 1
        for a in range(4):
            nb = _nb(c, a, w, h)
            if nb < 0 or dist[nb] >= 0 or bel[nb] == 1:
                continue
            dist[nb] = dist[c] + 1
            first[nb] = a if c == src else first[c]
            queue[tail] = nb
            tail += 1
            if nb == stop_at:
                return tail
    return tail


@njit
def _fallback(s: int, w: int, h: int, bel: np.ndarray, rng: np.ndarray) -> int:
    """No target under the belief: a random move to a free neighbour (keeps sensing fresh in
    dynamic maps); if boxed in, a random action (a forced bump)."""
    cand = np.empty(4, dtype=np.int64)
    k = 0
    for a in range(4):
        n = _nb(s, a, w, h)
        if n >= 0 and bel[n] != 1:
            cand[k] = a
            k += 1
    if k == 0:
        return _rint(rng, 4)
    return cand[_rint(rng, k)]


# --------------------------------------------------------------------------- frontier


@njit
def _frontier(s: int, w: int, h: int, bel: np.ndarray, visits: np.ndarray, first, queue) -> int:
    """Yamauchi: first action toward the nearest unvisited cell not believed blocked, by BFS
    over known-free cells (ties: BFS order, neighbours UP DOWN LEFT RIGHT). -1 if none."""
    n = w * h
    for i in range(n):
        first[i] = -2
    first[s] = -1
    head = 0
    tail = 1
    queue[0] = s
    while head < tail:
        c = queue[head]
        head += 1
        for a in range(4):
            nb = _nb(c, a, w, h)
            if nb < 0 or first[nb] != -2 or bel[nb] == 1:
                continue
            fa = a if c == s else first[c]
            first[nb] = fa
            if visits[nb] == 0:
                return fa
            if bel[nb] == 0:
                queue[tail] = nb
                tail += 1
    return -1


# --------------------------------------------------------------------------- lawnmower


@njit
def sweep_cell(i: int, w: int, h: int, corner: int) -> int:
    """The ``i``-th cell of the boustrophedon order: rows along x, alternating direction,
    starting in the corner given by ``corner`` (bit 0 mirrors x, bit 1 mirrors y)."""
    r = i // w
    k = i % w
    x = k if r % 2 == 0 else w - 1 - k
    y = r
    if corner & 1:
        x = w - 1 - x
    if corner & 2:
        y = h - 1 - y
    return y * w + x


@njit
def _lawnmower(s, w, h, bel, visits, state, dist, first, queue) -> int:
    """Next sweep cell that is unvisited, not believed blocked and reachable (optimistic BFS);
    skipped cells are passed over for this pass; after the last cell a new pass starts."""
    n = w * h
    _bfs(s, w, h, bel, dist, first, queue, -1)
    for _ in range(2 * n):
        if state[ST_PTR] >= n:
            state[ST_PTR] = 0
            state[ST_PASSES] += 1
        c = sweep_cell(state[ST_PTR], w, h, state[ST_CORNER])
        if c != s and visits[c] == 0 and bel[c] != 1 and dist[c] > 0:
            return first[c]
        state[ST_PTR] += 1
    return -1


# --------------------------------------------------------------------------- RRT


@njit
def _grow_rrt(s, goal, w, h, bel, max_iter, goal_bias, parent, nodes, reachable, rng) -> int:
    """Grow an RRT on the grid from ``s`` toward ``goal``; return the tree node nearest to the
    goal (the goal itself once connected). Nodes are cells not believed blocked; an extension
    steps one cell from the nearest node (squared Euclidean) toward the sample along the axis
    of the larger offset (ties: x), or the other axis if that cell is blocked or in the tree."""
    n = w * h
    for i in range(n):
        parent[i] = -2
    parent[s] = -1
    nodes[0] = s
    count = 1
    gx = goal % w
    gy = goal // w
    for _ in range(max_iter):
        if count >= reachable:
            break
        if uniform(rng) < goal_bias:
            q = goal
        else:
            q = _rint(rng, n)
        qx = q % w
        qy = q // w
        best = -1
        bd = 1 << 62
        for i in range(count):
            c = nodes[i]
            dx = c % w - qx
            dy = c // w - qy
            d = dx * dx + dy * dy
            if d < bd:
                bd = d
                best = c
        bx = best % w
        by = best // w
        dx = qx - bx
        dy = qy - by
        if dx == 0 and dy == 0:
            continue
        new = -1
        for attempt in range(2):
            use_x = abs(dx) >= abs(dy)
            if attempt == 1:
                use_x = not use_x
            if use_x:
                if dx == 0:
                    continue
                cx = bx + (1 if dx > 0 else -1)
                cy = by
            else:
                if dy == 0:
                    continue
                cx = bx
                cy = by + (1 if dy > 0 else -1)
            if cx < 0 or cx >= w or cy < 0 or cy >= h:
                continue
            c = cy * w + cx
            if bel[c] == 1 or parent[c] != -2:
                continue
            new = c
            break
        if new < 0:
            continue
        parent[new] = best
        nodes[count] = new
        count += 1
        if new == goal:
            return goal
    best = s
    bd = 1 << 62
    for i in range(count):
        c = nodes[i]
        dx = c % w - gx
        dy = c // w - gy
        d = dx * dx + dy * dy
        if d < bd:
            bd = d
            best = c
    return best


@njit
def _rrt(s, w, h, bel, visits, state, fp, plan, qa, qb, qc, rng) -> int:
    """Follow the current tree branch; grow a new tree toward a fresh random goal when the
    branch is done, blocked under the belief, off track (a bump) or its goal got visited."""
    plen = state[ST_PLAN_LEN]
    pidx = state[ST_PLAN_IDX]
    goal = state[ST_GOAL]
    if pidx < plen and plan[pidx] == s:
        pidx += 1
    state[ST_PLAN_IDX] = pidx
    valid = goal >= 0 and pidx < plen and visits[goal] == 0 and bel[goal] != 1
    if valid:
        for i in range(pidx, plen):
            if bel[plan[i]] == 1:
                valid = False
                break
    if valid:
        a = action_to(s, plan[pidx], w)
        if a >= 0:
            return a
    # Goal: uniform among unvisited cells reachable under the (optimistic) belief.
    reach = _bfs(s, w, h, bel, qa, qb, qc, -1)
    k = 0
    for i in range(reach):
        c = qc[i]
        if visits[c] == 0:
            k += 1
    if k == 0:
        state[ST_PLAN_LEN] = 0
        state[ST_GOAL] = -1
        return -1
    for _attempt in range(4):
        j = _rint(rng, k)
        goal = -1
        for i in range(reach):
            c = qc[i]
            if visits[c] == 0:
                if j == 0:
                    goal = c
                    break
                j -= 1
        # The tree reuses qa (parent) and qb (node list); qc keeps the reachable cells.
        state[ST_REPLANS] += 1
        best = _grow_rrt(
            s, goal, w, h, bel, state[ST_MAX_ITER], fp[FP_GOAL_BIAS], qa, qb, reach, rng
        )
        if best == s:
            continue  # no branch toward this goal: draw another
        L = 0
        c = best
        while c != s:
            L += 1
            c = qa[c]
        c = best
        for i in range(L - 1, -1, -1):
            plan[i] = c
            c = qa[c]
        state[ST_PLAN_LEN] = L
        state[ST_PLAN_IDX] = 0
        state[ST_GOAL] = goal
        return action_to(s, plan[0], w)
    state[ST_PLAN_LEN] = 0
    state[ST_GOAL] = -1
    return -1


# --------------------------------------------------------------------------- APF


@njit
def apf_force(s: int, w: int, h: int, bel: np.ndarray, d_thresh: float) -> tuple[float, float]:
    """Appendix A: F = F_attr + F_rep on the drone's belief (unknown cells count as free;
    off-grid cells are not free neighbours and do not repel)."""
    x = s % w
    y = s // w
    fx = 0.0
    fy = 0.0
    nfree = 0
    for dy in range(-1, 2):
        for dx in range(-1, 2):
            if dx == 0 and dy == 0:
                continue
            cx = x + dx
            cy = y + dy
            if cx < 0 or cx >= w or cy < 0 or cy >= h:
                continue
            if bel[cy * w + cx] == 1:
                continue
            nfree += 1
            fx += dx
            fy += dy
    if nfree > 0:
        fx /= nfree
        fy /= nfree
    r = int(math.ceil(d_thresh)) - 1
    for oy in range(max(0, y - r), min(h, y + r + 1)):
        for ox in range(max(0, x - r), min(w, x + r + 1)):
            if (ox == x and oy == y) or bel[oy * w + ox] != 1:
                continue
            ddx = float(x - ox)
            ddy = float(y - oy)
            d = math.sqrt(ddx * ddx + ddy * ddy)
            if d < d_thresh:
                fx += ddx / (d * d * d)
                fy += ddy / (d * d * d)
    return fx, fy


@njit
def force_to_action(fx: float, fy: float, rng: np.ndarray) -> int:
    """Axis of the larger |component|, its sign; a tie (|fx| = |fy| within 1e-9) picks one of
    the two moves at random; a zero force picks one of the 4 moves at random."""
    ax = abs(fx)
    ay = abs(fy)
    if ax < _EPS and ay < _EPS:
        return _rint(rng, 4)
    mx = 3 if fx > 0 else 2
    my = 0 if fy > 0 else 1
    if ax > ay + _EPS:
        return mx
    if ay > ax + _EPS:
        return my
    return mx if _rint(rng, 2) == 0 else my


# --------------------------------------------------------------------------- oracle


@njit
def _oracle(s, w, h, bel, state, patients, found, dist, first, queue) -> int:
    """Full knowledge: shortest paths on the true map now; order of the remaining patients
    exact (all permutations) up to ``MAX_EXACT`` of them, greedy nearest beyond. Objective
    ``first``: the nearest patient first, then the order that finishes soonest; ``all``: the
    order that finishes soonest (ties: nearer first)."""
    n = w * h
    _bfs(s, w, h, bel, dist, first, queue, -1)
    P = patients.shape[0]
    rem = np.empty(P, dtype=np.int64)
    k = 0
    n_found = 0
    for i in range(P):
        if found[i]:
            n_found += 1
        elif dist[patients[i]] > 0:
            rem[k] = patients[i]
            k += 1
    if k == 0:
        return -1
    if k == 1:
        return first[rem[0]]
    if k > MAX_EXACT:
        best = rem[0]
        for i in range(1, k):
            if dist[rem[i]] < dist[best]:
                best = rem[i]
        return first[best]
    pd = np.zeros((k, k), dtype=np.int64)
    d2 = np.empty(n, dtype=np.int64)
    f2 = np.empty(n, dtype=np.int64)
    q2 = np.empty(n, dtype=np.int64)
    for i in range(k):
        _bfs(rem[i], w, h, bel, d2, f2, q2, -1)
        for j in range(k):
            dj = d2[rem[j]]
            pd[i, j] = dj if dj >= 0 else 1 << 40  # unreachable from each other right now
    first_obj = state[ST_OBJECTIVE] == OBJ_FIRST and n_found == 0
    perm = np.arange(k)
    c = np.zeros(k, dtype=np.int64)
    best_a = 1 << 62
    best_b = 1 << 62
    best_first = rem[0]
    # Heap's algorithm over all k! orders.
    i = 0
    evaluate = True
    while True:
        if evaluate:
            leg = dist[rem[perm[0]]]
            tot = leg
            for j in range(k - 1):
                tot += pd[perm[j], perm[j + 1]]
            a_key = leg if first_obj else tot
            b_key = tot if first_obj else leg
            if a_key < best_a or (a_key == best_a and b_key < best_b):
                best_a = a_key
                best_b = b_key
                best_first = rem[perm[0]]
        evaluate = False
        if i >= k:
            break
        if c[i] < i:
            if i % 2 == 0:
                t = perm[0]
                perm[0] = perm[i]
                perm[i] = t
            else:
                t = perm[c[i]]
                perm[c[i]] = perm[i]
                perm[i] = t
            c[i] += 1
            i = 0
            evaluate = True
        else:
            c[i] = 0
            i += 1
    return first[best_first]


# --------------------------------------------------------------------------- dispatch


@njit
def _dispatch(kind, s, w, h, bel, visits, state, fp, plan, qa, qb, qc, rng, patients, found):
    if kind == FRONTIER:
        return _frontier(s, w, h, bel, visits, qb, qc)
    if kind == LAWNMOWER:
        return _lawnmower(s, w, h, bel, visits, state, qa, qb, qc)
    if kind == RRT:
        return _rrt(s, w, h, bel, visits, state, fp, plan, qa, qb, qc, rng)
    if kind == APF:
        fx, fy = apf_force(s, w, h, bel, fp[FP_DTHRESH])
        fp[FP_FX] = fx
        fp[FP_FY] = fy
        return force_to_action(fx, fy, rng)
    if kind == ORACLE:
        return _oracle(s, w, h, bel, state, patients, found, qa, qb, qc)
    return _rint(rng, 4)


@njit
def decide(
    kind: int,
    s: int,
    w: int,
    h: int,
    step: int,
    known: np.ndarray,
    last_seen: np.ndarray,
    visits: np.ndarray,
    state: np.ndarray,
    fp: np.ndarray,
    plan: np.ndarray,
    qa: np.ndarray,
    qb: np.ndarray,
    qc: np.ndarray,
    bel: np.ndarray,
    rng: np.ndarray,
    truth: np.ndarray,
    patients: np.ndarray,
    found: np.ndarray,
) -> int:
    """One decision of searcher ``kind`` in cell ``s`` (knowledge already folded). ``truth``,
    ``patients`` and ``found`` are read by the oracle only."""
    if kind == RANDOM_WALK:
        a = _rint(rng, 4)
        state[ST_LAST_ACTION] = a
        return a
    if kind == ORACLE:
        for i in range(truth.shape[0]):
            bel[i] = truth[i]
        horizon = 0
    else:
        horizon = state[ST_STALE] if state[ST_DYNAMIC] else -1
        _belief(known, last_seen, step, horizon, bel)
    a = _dispatch(kind, s, w, h, bel, visits, state, fp, plan, qa, qb, qc, rng, patients, found)
    if a < 0 and kind != ORACLE and horizon != 0 and state[ST_DYNAMIC]:
        # Nothing to do under the belief: forget every blocked cell not sensed just now
        # (obstacles move) and try again.
        _belief(known, last_seen, step, 0, bel)
        a = _dispatch(kind, s, w, h, bel, visits, state, fp, plan, qa, qb, qc, rng, patients, found)
    if a < 0:
        state[ST_FALLBACKS] += 1
        a = _fallback(s, w, h, bel, rng)
    state[ST_LAST_ACTION] = a
    return a


@njit
def run_loop(
    kind: int,
    w: int,
    h: int,
    start: int,
    budget: int,
    obst: np.ndarray,
    dyn_pos: np.ndarray,
    no_go: np.ndarray,
    move_prob: float,
    patient_of: np.ndarray,
    patients: np.ndarray,
    found: np.ndarray,
    known: np.ndarray,
    last_seen: np.ndarray,
    visits: np.ndarray,
    state: np.ndarray,
    fp: np.ndarray,
    plan: np.ndarray,
    qa: np.ndarray,
    qb: np.ndarray,
    qc: np.ndarray,
    bel: np.ndarray,
    rng: np.ndarray,
    rng_obst: np.ndarray,
    path: np.ndarray,
) -> tuple[int, int, int, int, int, int]:
    """The search, compiled: the same order of events as the step-by-step driver in
    :mod:`planner.baselines.search` (decide, ``sim.kernels.step_world``, sense).
    Returns ``(steps_to_first, found, steps_to_all, bumps, steps, forced_bumps)``; ``path``
    (length ``budget + 1`` or 0) receives the cells from the start on."""
    nb = np.empty(4, dtype=np.uint8)
    P = patients.shape[0]
    s = start
    record = path.shape[0] > 0
    if record:
        path[0] = s
    first_t = -1
    all_t = -1
    n_found = 0
    bumps = 0
    forced = 0
    steps = 0
    p = patient_of[s]
    if p >= 0 and not found[p]:
        found[p] = 1
        n_found += 1
        first_t = 0
        if n_found == P:
            all_t = 0
    if P > 0 and n_found == P:
        return first_t, n_found, all_t, 0, 0, 0
    sense(obst, s, w, h, nb)
    fold_observation(known, last_seen, visits, s, nb, 0, w, h)
    for t in range(1, budget + 1):
        a = decide(
            kind,
            s,
            w,
            h,
            t - 1,
            known,
            last_seen,
            visits,
            state,
            fp,
            plan,
            qa,
            qb,
            qc,
            bel,
            rng,
            obst,
            patients,
            found,
        )
        # The learners' world step (mission protocol: each patient found once).
        s2, s_now, _r, ev = step_world(
            s, a, start, w, h, obst, patient_of, found, MISSION, dyn_pos, no_go, move_prob, rng_obst
        )
        steps = t
        if s2 == s:
            bumps += 1
            if nb[0] and nb[1] and nb[2] and nb[3]:
                forced += 1
        s = s_now
        if record:
            path[t] = s
        if ev & EV_FOUND:
            n_found += 1
            if n_found == 1:
                first_t = t
            if n_found == P:
                all_t = t
                break
        sense(obst, s, w, h, nb)
        fold_observation(known, last_seen, visits, s, nb, t, w, h)
    return first_t, n_found, all_t, bumps, steps, forced
