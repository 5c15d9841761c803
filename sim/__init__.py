"""The rescue grid world: maps, transitions, rewards, dynamic obstacles, a Gymnasium env and the
grid SITL mock (a MAVLink autopilot emulator).

``import sim`` is cheap (no numpy, numba or gymnasium): it only arranges that the Gymnasium id
``QuakeSearch-v0`` is registered, with a string entry point so nothing heavy loads before
``gymnasium.make``. If gymnasium is already imported the id is registered now, otherwise as soon
as gymnasium finishes importing. ``gymnasium.make("sim:QuakeSearch-v0")`` works too.
"""

from __future__ import annotations

import sys

ENV_ID = "QuakeSearch-v0"
ENTRY_POINT = "sim.gym_env:QuakeSearchEnv"


def register_envs() -> None:
    """Register ``QuakeSearch-v0`` with gymnasium (idempotent)."""
    from gymnasium.envs.registration import register, registry

    if ENV_ID not in registry:
        register(id=ENV_ID, entry_point=ENTRY_POINT)


class _RegisterAfterGymnasium:
    """Import hook: run :func:`register_envs` right after ``gymnasium`` itself is imported,
    so users need not care whether they imported ``sim`` or ``gymnasium`` first."""

    def find_spec(self, name: str, path: object = None, target: object = None) -> object:
        if name != "gymnasium":
            return None
        sys.meta_path.remove(self)  # one shot; also keeps the lookup below from recursing
        from importlib.util import find_spec

        spec = find_spec(name)
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return spec
        loader = spec.loader
        exec_module = loader.exec_module

        def exec_and_register(module: object) -> None:
            exec_module(module)
            register_envs()

        loader.exec_module = exec_and_register  # type: ignore[method-assign]
        return spec


if "gymnasium" in sys.modules:
    register_envs()
elif not any(isinstance(f, _RegisterAfterGymnasium) for f in sys.meta_path):
    sys.meta_path.insert(0, _RegisterAfterGymnasium())
