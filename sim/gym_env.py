"""The rescue grid world as a Gymnasium environment, id ``QuakeSearch-v0``.

::

    import gymnasium
    import sim  # registers QuakeSearch-v0 (or use the id "sim:QuakeSearch-v0")

    env = gymnasium.make("QuakeSearch-v0", protocol="paper", render_mode="ansi")
    obs, info = env.reset(seed=7)

- **Observation** ``Discrete(W * H)``: the drone's state index ``s = y * W + x`` (the paper's
  tabular state). **Actions** ``Discrete(4)``: ``0`` up (+y, north), ``1`` down, ``2`` left
  (-x, west), ``3`` right. A move off the grid or into an obstacle leaves the drone in place
  (``info["blocked"]``).
- **Reward** ``+2`` on reaching a patient's cell, else ``0``. Protocols (DESIGN.md):
  ``"mission"`` (default): each patient pays once; ``terminated`` when all are found.
  ``"paper"``: a patient pays every time it is reached; the transition ends a *segment*
  (``info["segment_end"] = True``, ``info["reached"]`` is the patient's cell) and the drone
  is taken back to the episode's start cell, which is the returned observation; never
  ``terminated``. A tabular learner reproducing the paper treats a segment end as terminal.
- **Step limit** ``max_steps`` (default 200, the paper's; ``None`` for none) gives
  ``truncated=True``; it is part of the env (not a ``TimeLimit`` wrapper) so a directly built env
  keeps the paper's episodes. ``terminated`` and ``truncated`` are never both true.
- **Map.** ``gridmap`` (a :class:`sim.grid.GridMap` or a text-picture path), else environment
  ``map_index`` of ``distribution`` (default: the paper's) for ``map_seed``. ``reset(options=)``
  may change it: ``{"map": GridMap | path}``, ``{"map_index": k}`` (environment ``k`` of the
  distribution for ``map_seed``) or ``{"new_map": True}`` (the next map of the env's own map
  stream); a new map must have the same size (the spaces are fixed). ``{"start": s | (x, y)}``
  picks the start cell, else it is drawn uniformly among the map's start cells.
- **Randomness.** ``reset(seed=n)`` seeds ``np_random`` and our :mod:`sim.rng` streams: the world
  stream ``spawn(n, 3, 0)`` (start-cell draws and moving obstacles) and the map stream
  ``spawn(n, 1, 0)`` (``new_map``). Same seed, same actions: same run, bit for bit.
- **Dynamic obstacles** (maps with ``dynamic=True``) move after every step by
  :func:`sim.kernels.move_obstacles`; every episode starts from the map's initial layout.
  ``dynamic=`` / ``move_prob=`` override the dynamics of every map the env uses (e.g. to make a
  drawn map's obstacles move; ``move_prob`` then defaults to 0.1).
- **Rendering** ``render_mode="ansi"`` (text, see :mod:`sim.render`) or ``"rgb_array"``.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sim.generator import EnvDistribution, map_hash, paper_distribution
from sim.grid import DEFAULT_MOVE_PROB, DX, DY, GridMap
from sim.kernels import EV_FOUND, EV_SEGMENT_END, EV_TERMINATED, PROTOCOLS, step_world, world_arrays
from sim.render import render_ansi, render_rgb
from sim.rng import randint, spawn
from sim.textmap import load_map

ENV_ID = "QuakeSearch-v0"
WORLD_STREAM = 3
MAP_STREAM = 1


def _as_map(m: GridMap | str | Path) -> GridMap:
    return m if isinstance(m, GridMap) else load_map(m)


class QuakeSearchEnv(gym.Env[int, int]):
    """Drone search for patients on a rescue grid; see the module docstring."""

    metadata = {"render_modes": ["ansi", "rgb_array"], "render_fps": 4}

    def __init__(
        self,
        render_mode: str | None = None,
        gridmap: GridMap | str | Path | None = None,
        distribution: EnvDistribution | None = None,
        map_seed: int = 0,
        map_index: int = 0,
        protocol: str = "mission",
        max_steps: int | None = 200,
        cell_px: int = 16,
        dynamic: bool | None = None,
        move_prob: float | None = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode {render_mode!r} not supported; use one of "
                f"{self.metadata['render_modes']} or None"
            )
        if protocol not in PROTOCOLS:
            raise ValueError(f"protocol {protocol!r} unknown; use one of {sorted(PROTOCOLS)}")
        if max_steps is not None and max_steps < 1:
            raise ValueError(f"max_steps must be >= 1 or None, got {max_steps}")
        self.render_mode = render_mode
        self.protocol = protocol
        self._protocol = PROTOCOLS[protocol]
        self.max_steps = max_steps
        self.cell_px = cell_px
        self._dynamic = dynamic
        self._move_prob = move_prob
        self.distribution = distribution if distribution is not None else paper_distribution()
        self.map_seed = map_seed
        if gridmap is None:
            gridmap = self.distribution.sample_seeded(map_seed, map_index)
        self._set_map(_as_map(gridmap), check_size=False)
        self.observation_space = spaces.Discrete(self.gridmap.n_states)
        self.action_space = spaces.Discrete(4)
        self._rng: np.ndarray | None = None
        self._map_rng: np.ndarray | None = None
        self._s = int(self.gridmap.starts[0])
        self._start = self._s
        self._t = 0
        self._begin_episode()

    # -- map and episode state -------------------------------------------------------------

    def _set_map(self, m: GridMap, check_size: bool = True) -> None:
        if check_size and (m.width, m.height) != (self.gridmap.width, self.gridmap.height):
            raise ValueError(
                f"map {m.name!r} is {m.width}x{m.height} but this env is "
                f"{self.gridmap.width}x{self.gridmap.height}; make a new env for another size"
            )
        if self._dynamic is not None or self._move_prob is not None:
            dyn = m.dynamic if self._dynamic is None else self._dynamic
            mp = (
                self._move_prob if self._move_prob is not None else m.move_prob or DEFAULT_MOVE_PROB
            )
            if not 0.0 <= mp <= 1.0:
                raise ValueError(f"move_prob must be in [0, 1], got {mp}")
            m = replace(m, dynamic=dyn, move_prob=mp if dyn else 0.0)
        self.gridmap = m
        self._map_hash = map_hash(m)

    def _begin_episode(self) -> None:
        self._world = world_arrays(self.gridmap)
        self._seen = np.zeros(len(self.gridmap.patients), dtype=bool)
        self._visited = np.zeros(self.gridmap.n_states, dtype=bool)
        self._return = 0.0

    @property
    def state(self) -> int:
        """The drone's current state index."""
        return self._s

    @property
    def obstacles_now(self) -> np.ndarray:
        """Blocked cells now (``uint8[S]``, a copy): differs from the map when obstacles move."""
        return self._world["obst"].copy()

    def neighbours_blocked(self) -> np.ndarray:
        """What the drone senses: ``bool[4]`` per action, True where that move would bump."""
        m = self.gridmap
        x, y = m.cell(self._s)
        out = np.zeros(4, dtype=bool)
        for a in range(4):
            nx, ny = x + int(DX[a]), y + int(DY[a])
            out[a] = not m.in_bounds(nx, ny) or bool(self._world["obst"][m.state(nx, ny)])
        return out

    # -- Gymnasium API ---------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[int, dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None:
            self._rng = spawn(seed, WORLD_STREAM, 0)
            self._map_rng = spawn(seed, MAP_STREAM, 0)
        elif self._rng is None:
            # Unseeded first reset: derive our streams from np_random (seeded from entropy).
            base = int(self.np_random.integers(0, 2**63))
            self._rng = spawn(base, WORLD_STREAM, 0)
            self._map_rng = spawn(base, MAP_STREAM, 0)
        options = dict(options or {})
        unknown = set(options) - {"map", "map_index", "new_map", "start"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}")
        if options.get("map") is not None:
            self._set_map(_as_map(options["map"]))
        elif options.get("map_index") is not None:
            self._set_map(self.distribution.sample_seeded(self.map_seed, int(options["map_index"])))
        elif options.get("new_map"):
            self._set_map(self.distribution.sample(self._map_rng))
        m = self.gridmap
        if options.get("start") is not None:
            st = options["start"]
            s0 = m.state(*st) if isinstance(st, tuple | list) else int(st)
            if s0 not in set(m.starts.tolist()):
                raise ValueError(f"start {st} is not one of the map's start cells")
        else:
            s0 = int(m.starts[randint(self._rng, len(m.starts))])
        self._begin_episode()
        self._start = s0
        self._s = s0
        self._t = 0
        self._visited[s0] = True
        info = {
            "cell": m.cell(s0),
            "start": s0,
            "map_name": m.name,
            "map_hash": self._map_hash,
            "n_patients": len(m.patients),
            "protocol": self.protocol,
        }
        return s0, info

    def step(self, action: int) -> tuple[int, SupportsFloat, bool, bool, dict[str, Any]]:
        if self._rng is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        if not self.action_space.contains(action):
            raise ValueError(f"action {action!r} not in {self.action_space}")
        m, w = self.gridmap, self._world
        s = self._s
        reached, s_now, r, ev = step_world(
            s,
            int(action),
            self._start,
            m.width,
            m.height,
            w["obst"],
            w["patient_of"],
            w["found"],
            self._protocol,
            w["dyn_pos"],
            w["no_go"],
            float(m.move_prob),
            self._rng,
        )
        self._s = int(s_now)
        self._t += 1
        self._visited[reached] = True
        patient = -1
        if ev & EV_FOUND:
            patient = int(w["patient_of"][reached])
            self._seen[patient] = True
        self._return += float(r)
        terminated = bool(ev & EV_TERMINATED)
        truncated = not terminated and self.max_steps is not None and self._t >= self.max_steps
        info = {
            "cell": m.cell(self._s),
            "reached": int(reached),
            "blocked": int(reached) == s,
            "segment_end": bool(ev & EV_SEGMENT_END),
            "patient": patient,
            "patients_found": int(self._seen.sum()),
            "step": self._t,
            "env_return": self._return,
        }
        return self._s, float(r), terminated, truncated, info

    def render(self) -> str | np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn(
                "render() called without a render_mode; pass render_mode='ansi' or 'rgb_array'"
            )
            return None
        kw = {
            "drone": self._s,
            "visited": self._visited,
            "found": self._seen,
            "obst": self._world["obst"],
        }
        if self.render_mode == "ansi":
            return render_ansi(self.gridmap, **kw)
        return render_rgb(self.gridmap, cell_px=self.cell_px, **kw)


# -- wrappers: extra views of the same world, Gymnasium style ------------------------------


class CellObservation(gym.ObservationWrapper):
    """Observation ``(x, y)`` as ``MultiDiscrete([W, H])`` instead of the state index."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        m = env.unwrapped.gridmap
        self._w = m.width
        self.observation_space = spaces.MultiDiscrete([m.width, m.height])

    def observation(self, observation: int) -> np.ndarray:
        return np.array([observation % self._w, observation // self._w], dtype=np.int64)


class SensedObservation(gym.ObservationWrapper):
    """Observation ``{"state": s, "blocked": 4 bits}``: the cell plus what the drone's proximity
    sensors report for its 4 neighbours (the same senses a real flight gives the planner)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        n = env.unwrapped.gridmap.n_states
        self.observation_space = spaces.Dict(
            {"state": spaces.Discrete(n), "blocked": spaces.MultiBinary(4)}
        )

    def observation(self, observation: int) -> dict[str, Any]:
        blocked = self.env.unwrapped.neighbours_blocked().astype(np.int8)
        return {"state": int(observation), "blocked": blocked}


__all__ = ["ENV_ID", "QuakeSearchEnv", "CellObservation", "SensedObservation"]
