"""Flight-loop speed: a long search against the mock over UDP loopback, instant mode.

``flight_benchmark(steps=10000)`` flies the whole planner path (learner one-step API, safety
gate, MAVLink setpoint, arrival, senses, decision log, ``.tlog``) against the built-in mock,
by default in a child process (two interpreters, as two programs would be; ``mock="thread"``
runs it in this process) and returns:

- ``steps_per_s``: cell-steps per second of the loop (every step counts: setpoints and the bumps
  decided without traffic, as in a flight);
- ``setpoints_per_s``: steps that sent a setpoint, per second;
- ``arrival_ms``: setpoint-to-arrival latency (``CellOutcome.elapsed_s``) over the steps that
  sent one: ``p50``, ``p90``, ``p99``, ``max`` in milliseconds.

The search never ends early: ``expected_patients`` is set above the map's count, so the whole
budget is flown (the mission protocol still pays each patient once).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from planner.flight.connect import connect, start_mock
from planner.flight.decision_log import DecisionLog
from planner.flight.loop import FlyOptions, flight_config, run_steps, vehicle_senses
from planner.flight.state import FlightState, make_flight_learner
from planner.mission import load_mission

ROOT = Path(__file__).resolve().parents[2]


def flight_benchmark(
    steps: int = 10_000,
    mission: str | Path | None = None,
    flavour: str = "px4",
    mock: str = "process",
    log: bool = True,
    seed: int = 7,
) -> dict[str, Any]:
    """Fly ``steps`` cell-steps against the instant mock; see the module docstring."""
    m = load_mission(mission or ROOT / "missions" / "quake_a.yaml")
    m = m.replace(
        search=type(m.search)(
            protocol="mission",
            step_budget=steps,
            strategy="depth_first",
            leg_steps=steps,
            expected_patients=10**6,
        )
    )
    opts = FlyOptions(no_kb=True, seed=seed, mock_mode="instant", flavour=flavour)
    cfg = flight_config(m, opts)
    state = FlightState(cfg, make_flight_learner(cfg))
    with tempfile.TemporaryDirectory(prefix="flight-bench-") as tmp:
        mk, url = start_mock(m, flavour=flavour, mode="instant", in_process=(mock == "process"))
        try:
            v = connect(
                m,
                url,
                tlog=Path(tmp) / "b.tlog" if log else None,
                mock=True,
                opts=opts,
                instant_mock=True,
            )
            try:
                t_prep = time.perf_counter()
                v.prepare(m.flight.altitude_m)
                prep_s = time.perf_counter() - t_prep
                (x, y), nb = vehicle_senses(v)
                state.begin(state.state_of(x, y), nb)
                dlog = DecisionLog(Path(tmp) / "d.jsonl") if log else None
                lat: list[float] = []
                t0 = time.perf_counter()
                _run_collect(state, v, dlog, lat)
                wall = time.perf_counter() - t0
                if dlog is not None:
                    dlog.close()
                counters = v.counters
                v.finish("land")
            finally:
                v.close()
        finally:
            mk.stop()
    ms = np.array(lat) * 1e3
    pct = (lambda q: float(np.percentile(ms, q))) if len(ms) else (lambda q: float("nan"))
    return {
        "steps": state.step,
        "wall_s": wall,
        "steps_per_s": state.step / wall,
        "setpoints": int(len(ms)),
        "setpoints_per_s": len(ms) / wall,
        "bumps_without_traffic": state.step - int(len(ms)),
        "arrival_ms": {
            "p50": pct(50),
            "p90": pct(90),
            "p99": pct(99),
            "max": float(ms.max()) if len(ms) else float("nan"),
        },
        "retries": counters.get("retries", 0),
        "prepare_s": prep_s,
        "patients_found": len(state.found),
        "mock": mock,
        "flavour": flavour,
        "logging": log,
        "mission": m.name,
    }


def _run_collect(
    state: FlightState, vehicle: Any, dlog: DecisionLog | None, lat: list[float]
) -> None:
    """:func:`run_steps` with the arrival latencies collected (the same loop body)."""

    class _Tap:
        def goto_cell(self, x: int, y: int) -> Any:
            out = vehicle.goto_cell(x, y)
            if getattr(out, "sent", True):
                lat.append(out.elapsed_s)
            return out

    run_steps(state, _Tap(), dlog)


def format_benchmark(r: dict[str, Any]) -> str:
    a = r["arrival_ms"]
    return (
        f"flight loop vs the {r['flavour']} mock ({r['mock']}, instant, UDP loopback, "
        f"{'with' if r['logging'] else 'without'} logs), mission {r['mission']}:\n"
        f"  {r['steps']} cell-steps in {r['wall_s']:.2f} s = {r['steps_per_s']:,.0f} steps/s "
        f"({r['setpoints']} setpoints = {r['setpoints_per_s']:,.0f}/s, "
        f"{r['bumps_without_traffic']} bumps without traffic)\n"
        f"  setpoint-to-arrival: p50 {a['p50']:.3f} ms, p90 {a['p90']:.3f} ms, "
        f"p99 {a['p99']:.3f} ms, max {a['max']:.3f} ms; retries {r['retries']}"
    )
