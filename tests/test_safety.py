"""SafetyLimits validation and the pure setpoint gate."""

import numpy as np
import pytest

from bridge.geo import GeoFrame
from bridge.safety import (
    ABOVE_MAX_ALT,
    KNOWN_BLOCKED,
    NOT_ADJACENT,
    OFF_GRID,
    SENSED_BLOCKED,
    SafetyLimits,
    check_setpoint,
)

G = GeoFrame(45.0, 7.0, 100.0, 10.0, 5, 4)
L = SafetyLimits(geofence_margin_m=5.0, max_alt_m=50.0)


def test_allowed_and_refused():
    assert check_setpoint(G, L, 2, 2, 30.0).allowed
    assert check_setpoint(G, L, np.int64(2), np.int64(3), 30.0)  # learner's numpy ints
    assert check_setpoint(G, L, -1, 0, 30.0).reason == OFF_GRID
    assert check_setpoint(G, L, 5, 0, 30.0).reason == OFF_GRID
    assert check_setpoint(G, L, 0, 4, 30.0).reason == OFF_GRID
    assert check_setpoint(G, L, 1.5, 0, 30.0).reason == OFF_GRID
    assert check_setpoint(G, L, 1, 1, 50.1).reason == ABOVE_MAX_ALT
    assert check_setpoint(G, L, 1, 1, float("nan")).reason == ABOVE_MAX_ALT
    assert check_setpoint(G, L, 1, 1, 30.0, known_blocked={(1, 1)}).reason == KNOWN_BLOCKED
    assert check_setpoint(G, L, 1, 1, 30.0, sensed_blocked={(1, 1)}).reason == SENSED_BLOCKED
    assert check_setpoint(G, L, 3, 3, 30.0, current=(1, 1), adjacent_only=True).reason == \
        NOT_ADJACENT
    assert check_setpoint(G, L, 1, 2, 30.0, current=(1, 1), adjacent_only=True)


def test_gate_is_pure():
    args = (G, L, 1, 1, 30.0, {(0, 0)}, {(2, 2)})
    assert check_setpoint(*args) == check_setpoint(*args)


@pytest.mark.parametrize("bad", [
    dict(geofence_margin_m=-1.0), dict(max_alt_m=float("nan")), dict(link_loss_action="panic"),
    dict(battery_reserve_pct=101.0), dict(link_timeout_s=0.0), dict(min_alt_m=200.0),
])
def test_limits_validation(bad):
    with pytest.raises(ValueError):
        SafetyLimits(**bad)


def test_limits_defaults():
    s = SafetyLimits()
    assert s.link_loss_action == "rtl" and s.max_alt_m > 0
