"""Compiled transition kernels of the rescue grid world.

These numba functions are the one transition model of the project: the Gymnasium env, the
compiled learner loops, the classical searchers and the grid SITL mock all step through them.

World arrays (built by :func:`world_arrays` from a :class:`sim.grid.GridMap`):

- ``obst``: ``uint8[S]``, 1 where a cell is blocked now (mutated when obstacles move);
- ``patient_of``: ``int64[S]``, the patient index at a cell or -1;
- ``found``: ``uint8[P]``, patients already rescued in this episode (``mission`` protocol);
- ``dyn_pos``: ``int64[K]``, cells of the obstacles that move (empty for static maps);
- ``no_go``: ``uint8[S]``, cells a moving obstacle may never enter (start cells, patients).

Episode protocols (DESIGN.md):

- ``PAPER`` (0): reaching a patient pays +2 every time; the transition ends a *segment*: the
  learner treats it as terminal (no bootstrap) and the drone goes back to the episode's start
  cell; the episode runs on to its step limit. This reproduces the paper's "average reward".
- ``MISSION`` (1): each patient pays +2 once and is then rescued; the episode terminates when all
  are found.

Dynamic obstacles (our rule; the paper gives none): after each drone step (and after a
``paper`` segment end has taken the drone back to its start cell; :func:`step_world` does
both), every moving obstacle independently, with probability ``move_prob``, picks one of the 4
directions uniformly and moves there if that cell is on the grid, free, not the drone's cell
and not a start or patient cell. So the obstacle count never changes and start cells, patients
and the drone's cell stay free.
"""

from __future__ import annotations

import numpy as np

from sim.grid import GridMap
from sim.jit import njit
from sim.rng import randint, uniform

PAPER = 0
MISSION = 1
PROTOCOLS = {"paper": PAPER, "mission": MISSION}

R_PATIENT = 2.0  # R_max of the paper

# Event bits returned by env_step.
EV_FOUND = 1  # a patient paid a reward on this transition
EV_SEGMENT_END = 2  # paper protocol: the drone is taken back to the start cell
EV_TERMINATED = 4  # mission protocol: every patient has been found

_DX = np.array([0, 0, -1, 1], dtype=np.int64)
_DY = np.array([1, -1, 0, 0], dtype=np.int64)


@njit(inline="always")
def move(s: int, a: int, w: int, h: int, obst: np.ndarray) -> int:
    """The paper's transition: off-grid or into an obstacle leaves the drone where it is."""
    x = s % w + _DX[a]
    y = s // w + _DY[a]
    if x < 0 or x >= w or y < 0 or y >= h:
        return s
    ns = y * w + x
    if obst[ns]:
        return s
    return ns


@njit
def env_step(
    s: int,
    a: int,
    w: int,
    h: int,
    obst: np.ndarray,
    patient_of: np.ndarray,
    found: np.ndarray,
    protocol: int,
) -> tuple[int, float, int]:
    """One environment transition: returns ``(s_next, reward, events)``."""
    s2 = move(s, a, w, h, obst)
    p = patient_of[s2]
    if p < 0:
        return s2, 0.0, 0
    if protocol == PAPER:
        return s2, R_PATIENT, EV_FOUND | EV_SEGMENT_END
    if found[p]:
        return s2, 0.0, 0
    found[p] = 1
    ev = EV_FOUND
    done = True
    for i in range(found.shape[0]):
        if not found[i]:
            done = False
            break
    if done:
        ev |= EV_TERMINATED
    return s2, R_PATIENT, ev


@njit
def move_obstacles(
    obst: np.ndarray,
    dyn_pos: np.ndarray,
    no_go: np.ndarray,
    drone: int,
    move_prob: float,
    w: int,
    h: int,
    rng: np.ndarray,
) -> None:
    """Move each dynamic obstacle by the documented rule (in place)."""
    for i in range(dyn_pos.shape[0]):
        if uniform(rng) >= move_prob:
            continue
        c = dyn_pos[i]
        a = randint(rng, 4)
        x = c % w + _DX[a]
        y = c // w + _DY[a]
        if x < 0 or x >= w or y < 0 or y >= h:
            continue
        n = y * w + x
        if obst[n] or no_go[n] or n == drone:
            continue
        obst[c] = 0
        obst[n] = 1
        dyn_pos[i] = n


@njit
def step_world(
    s: int,
    a: int,
    start: int,
    w: int,
    h: int,
    obst: np.ndarray,
    patient_of: np.ndarray,
    found: np.ndarray,
    protocol: int,
    dyn_pos: np.ndarray,
    no_go: np.ndarray,
    move_prob: float,
    rng: np.ndarray,
) -> tuple[int, int, float, int]:
    """One whole world step in the project's one order: the drone moves (:func:`env_step`);
    on a ``paper`` segment end it is taken back to ``start``; then the moving obstacles move
    (:func:`move_obstacles`, never into the drone's cell). Returns
    ``(s_reached, s_now, reward, events)``: ``s_reached`` is the cell the move reached (the
    learner's ``s'``), ``s_now`` where the drone is after the step. Static maps (empty
    ``dyn_pos``) draw nothing from ``rng``. Same world as calling :func:`env_step` then
    :func:`move_obstacles` with ``drone=s_reached`` (patient and start cells are no-go either
    way), which is what loops stepping the two kernels themselves do."""
    s2, r, ev = env_step(s, a, w, h, obst, patient_of, found, protocol)
    s_now = start if ev & EV_SEGMENT_END else s2
    move_obstacles(obst, dyn_pos, no_go, s_now, move_prob, w, h, rng)
    return s2, s_now, r, ev


def world_arrays(m: GridMap) -> dict[str, np.ndarray]:
    """Fresh, mutable world arrays for one episode (or one whole run) on map ``m``."""
    n = m.n_states
    patient_of = np.full(n, -1, dtype=np.int64)
    for i, p in enumerate(m.patients):
        patient_of[p] = i
    no_go = np.zeros(n, dtype=np.uint8)
    no_go[m.starts] = 1
    no_go[m.patients] = 1
    dyn = np.flatnonzero(m.obstacles).astype(np.int64) if m.dynamic else np.zeros(0, np.int64)
    return {
        "obst": m.obstacles.copy(),
        "patient_of": patient_of,
        "found": np.zeros(len(m.patients), dtype=np.uint8),
        "dyn_pos": dyn,
        "no_go": no_go,
    }
