"""The bridge on its own: connect, take off, fly a few cells, land.

    .venv/bin/python examples/bridge_example.py                      # against the built-in mock
    .venv/bin/python examples/bridge_example.py --connect udpin:127.0.0.1:14550 --arm

Against a real vehicle (SITL or hardware) pass its URL and ``--arm``. The area is a 10 x 10 grid
of 10 m cells whose cell (0, 0) is ``--origin LAT,LON`` (default: PX4 SITL's home; ArduPilot
SITL's default home is -35.363261,149.165230); the vehicle must stand inside it.
"""

from __future__ import annotations

import argparse
import math

from bridge import BridgeError, BridgeSettings, GeoFrame, SafetyLimits, connect_vehicle


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--connect", help="MAVLink URL (default: start the grid SITL mock)")
    ap.add_argument("--autopilot", choices=["px4", "ardupilot"])
    ap.add_argument("--arm", action="store_true", help="arm the vehicle (real vehicles)")
    ap.add_argument("--alt", type=float, default=10.0)
    ap.add_argument("--origin", default="47.397742,8.545594")
    a = ap.parse_args()
    lat, lon = (float(v) for v in a.origin.split(","))
    geo = GeoFrame(lat, lon, 488.0, 10.0, 10, 10)
    mock = None
    url, arm, settings = a.connect, a.arm, BridgeSettings()
    if url is None:
        import numpy as np

        from sim.grid import GridMap
        from sim.sitl.server import MockAutopilot

        obst = np.zeros(100, dtype=np.uint8)
        obst[2 * 10 + 1] = 1  # an obstacle at (1, 2)
        mock = MockAutopilot(
            GridMap(10, 10, obst, starts=[0], patients=[3 * 10 + 0]),
            geo,
            flavour=a.autopilot or "px4",
            instant=True,
        )
        mock.start_in_thread()
        url, arm, settings = mock.url, True, BridgeSettings(speed_mps=math.inf)
    try:
        with connect_vehicle(
            url,
            geo,
            SafetyLimits(max_alt_m=50.0),
            flavour=a.autopilot,
            tlog="bridge_example.tlog",
            arm=arm,
            settings=settings,
        ) as v:
            print(f"connected: {v.flavour_name}, system {v.sysid}, mode {v.mode}")
            v.prepare(a.alt)
            print(f"at altitude in cell {v.cell}, mode {v.mode}")
            for cell in [(0, 1), (1, 1), (1, 2), (0, 2), (0, 3)]:
                o = v.goto_cell(*cell)
                what = "moved" if o.moved else f"bump ({o.reason})"
                print(
                    f"goto {cell}: {what}, now {o.cell}, blocked neighbours "
                    f"{o.neighbours_blocked}, patients {o.detections}, "
                    f"{o.elapsed_s * 1e3:.1f} ms"
                )
            v.finish("land")
            print("landing; counters:", v.counters)
    except BridgeError as e:
        print(f"bridge: error: {e}")
        return 2
    finally:
        if mock is not None:
            mock.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
