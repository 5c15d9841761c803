"""The mock's battery (sim.sitl.battery): drains with distance flown and time in the air, reported
in SYS_STATUS and BATTERY_STATUS, and lands the vehicle when empty (battery failsafe)."""

from __future__ import annotations

import pytest

from bridge.geo import GeoFrame
from sim.sitl.battery import BatterySettings
from sim.sitl.testing import Harness
from sim.textmap import parse_map

PICTURE = """
.........
.........
.........
S........
"""
CELL = 10.0


@pytest.fixture(scope="module")
def world():
    m = parse_map(PICTURE)
    return m, GeoFrame(47.0, 8.0, 400.0, CELL, m.width, m.height)


def guided_up(h: Harness, alt: float = 10.0) -> None:
    h.take_off(alt)
    assert h.ap.armed and h.ap.alt == alt
    h.take()


def goto(h: Harness, x: int, y: int, alt: float = 10.0) -> list:
    h.setpoint(y * CELL, x * CELL, -alt)
    return h.take()


def test_settings_validation():
    with pytest.raises(ValueError, match="capacity_m"):
        BatterySettings(capacity_m=0)
    with pytest.raises(ValueError, match="failsafe_pct"):
        BatterySettings(failsafe_pct=120)
    with pytest.raises(ValueError, match="capacity: unknown"):
        BatterySettings.from_dict({"capacity": 10})
    b = BatterySettings.from_dict({"capacity_m": 500, "hover_s": 60})
    assert BatterySettings.from_dict(b.to_dict()) == b


def test_no_battery_model_stays_full(world):
    h = Harness(*world, flavour="ardupilot")
    guided_up(h)
    for x in range(1, 8):
        goto(h, x, 0)
    assert h.ap.battery is None and h.ap.battery_pct == 100.0


def test_drains_with_distance_and_reports_it(world):
    inf = float("inf")
    h = Harness(
        *world, flavour="ardupilot", battery=BatterySettings(capacity_m=1000.0, hover_s=inf)
    )
    guided_up(h)  # 10 m climb: 1 %
    h.advance(0.05)
    assert h.ap.battery_pct == pytest.approx(99.0)
    for x in range(1, 8):  # 7 cells of 10 m: 7 %
        goto(h, x, 0)
    goto(h, 0, 0)  # back along 7 cells: 7 % more
    h.advance(1.0)
    assert h.ap.battery_pct == pytest.approx(85.0)
    assert h.ap.battery.distance_m == pytest.approx(150.0)
    h.take()
    h.advance(1.01)
    msgs = h.take()
    ss = h.of(msgs, "SYS_STATUS")[-1]
    bs = h.of(msgs, "BATTERY_STATUS")[-1]
    assert ss.battery_remaining == 85 and bs.battery_remaining == 85
    assert ss.voltage_battery == int(14000 + 2800 * 0.85)


def test_hover_drains_a_little_with_time(world):
    h = Harness(*world, flavour="ardupilot", battery=BatterySettings(capacity_m=1e9, hover_s=100))
    h.advance(10.0)  # on the ground, disarmed: no drain
    assert h.ap.battery_pct == 100.0
    guided_up(h)
    h.advance(10.0)
    assert h.ap.battery_pct == pytest.approx(90.0, abs=0.02)
    assert h.ap.battery.air_s == pytest.approx(10.0, abs=0.02)


@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_empty_battery_lands_and_refuses_to_fly_again(world, flavour):
    # 10 m climb + 7 cells of 10 m: empty at 80 m, one cell short of the last goal
    h = Harness(*world, flavour=flavour, battery=BatterySettings(capacity_m=80.0, hover_s=1e9))
    h.take_off(10.0)
    assert h.ap.alt == 10.0 and h.ap.armed
    h.advance(0.05)
    h.take()
    msgs = []
    for x in range(1, 9):
        msgs += goto(h, x, 0)
        if flavour == "px4":
            h.advance(0.1)  # keep the offboard stream alive
            msgs += h.take()
    msgs += h.take()
    assert h.ap.battery_pct <= 0.0
    texts = [m.text for m in h.of(msgs, "STATUSTEXT")]
    assert any(t.startswith("Battery failsafe: land") for t in texts), texts
    assert h.ap.mode == "LAND" and not h.ap.armed and h.ap.alt == 0.0
    assert h.ap.counters.battery_failsafes == 1 and h.ap.counters.failsafes >= 1
    landed_at = h.ap.cell()
    assert landed_at == (7, 0)  # it landed where the battery ran out, short of the goal
    # empty: no arming, no flying on
    h.command(176, 1, 4 if flavour == "ardupilot" else 6)
    h.command(400, 1)
    acks = {m.command: m.result for m in h.of(h.take(), "COMMAND_ACK")}
    assert acks[400] != 0 and not h.ap.armed
