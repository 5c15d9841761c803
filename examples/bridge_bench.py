"""Speed of the bridge against the instant grid SITL mock over UDP loopback.

    .venv/bin/python examples/bridge_bench.py [--steps 10000] [--flavour px4|ardupilot]

The mock runs in a child process (its own GIL, as in ``planner fly``); the bridge random-walks
over free cells with ``goto_cell`` and reports cell-steps per second and the setpoint-to-arrival
latency (median / p99 / max) of the steps that sent a setpoint. The .tlog is written as in a
real flight.
"""

from __future__ import annotations

import argparse
import math
import random
import tempfile
import time
from pathlib import Path

import numpy as np

from bridge import BridgeSettings, GeoFrame, SafetyLimits, connect_vehicle
from sim.generator import paper_distribution
from sim.sitl.server import MockAutopilot


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=10_000)
    ap.add_argument("--flavour", default="px4", choices=["px4", "ardupilot"])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--no-tlog", action="store_true")
    a = ap.parse_args()

    gm = paper_distribution().sample_seeded(a.seed, 0)  # 20x20, 100 obstacles
    geo = GeoFrame(47.4, 8.5, 400.0, 10.0, gm.width, gm.height)
    mock = MockAutopilot(gm, geo, flavour=a.flavour, instant=True)
    mock.start_in_process()
    rng = random.Random(a.seed)
    tlog = None if a.no_tlog else Path(tempfile.mkdtemp()) / "bench.tlog"
    v = connect_vehicle(
        mock.url,
        geo,
        SafetyLimits(),
        tlog=tlog,
        arm=True,
        heartbeat_timeout_s=10.0,
        settings=BridgeSettings(speed_mps=math.inf, arrival_base_s=0.5),
    )
    try:
        v.prepare(20.0)
        lat = []
        bumps = 0
        t0 = time.perf_counter()
        for _ in range(a.steps):
            x, y = v.cell
            dx, dy = rng.choice(((0, 1), (0, -1), (-1, 0), (1, 0)))
            o = v.goto_cell(x + dx, y + dy)
            if o.sent and o.moved:
                lat.append(o.elapsed_s)
            elif o.blocked:
                bumps += 1
        dt = time.perf_counter() - t0
        la = np.array(lat) * 1e3
        print(
            f"{a.flavour}: {a.steps} steps in {dt:.2f} s = {a.steps / dt:,.0f} cell-steps/s "
            f"({len(lat)} moves, {bumps} bumps, retries {v.retries}); "
            f"move latency ms: median {np.median(la):.3f} p99 {np.percentile(la, 99):.3f} "
            f"max {la.max():.3f}; msgs in {v.link.msgs_in} out {v.link.msgs_out}"
        )
        v.finish("land")
    finally:
        v.close()
        mock.stop()


if __name__ == "__main__":
    main()
