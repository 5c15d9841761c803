"""SafetyLimits validation and the pure setpoint gate."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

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
    assert (
        check_setpoint(G, L, 3, 3, 30.0, current=(1, 1), adjacent_only=True).reason == NOT_ADJACENT
    )
    assert check_setpoint(G, L, 1, 2, 30.0, current=(1, 1), adjacent_only=True)


def test_gate_is_pure():
    args = (G, L, 1, 1, 30.0, {(0, 0)}, {(2, 2)})
    assert check_setpoint(*args) == check_setpoint(*args)


@pytest.mark.parametrize(
    "bad",
    [
        dict(geofence_margin_m=-1.0),
        dict(max_alt_m=float("nan")),
        dict(link_loss_action="panic"),
        dict(battery_reserve_pct=101.0),
        dict(link_timeout_s=0.0),
        dict(min_alt_m=200.0),
    ],
)
def test_limits_validation(bad):
    with pytest.raises(ValueError):
        SafetyLimits(**bad)


def test_limits_defaults():
    s = SafetyLimits()
    assert s.link_loss_action == "rtl" and s.max_alt_m > 0


_cells = st.tuples(st.integers(-3, 40), st.integers(-3, 40))


@settings(max_examples=300, deadline=None)
@given(
    w=st.integers(1, 30),
    h=st.integers(1, 30),
    cell=st.floats(0.5, 50.0),
    heading=st.floats(0.0, 360.0),
    margin=st.floats(0.0, 30.0),
    max_alt=st.floats(1.0, 150.0),
    x=st.one_of(st.integers(-(10**6), 10**6), st.floats(allow_nan=True), st.none(), st.text()),
    y=st.integers(-50, 50),
    alt=st.floats(allow_nan=True, allow_infinity=True),
    known=st.sets(_cells, max_size=20),
    sensed=st.sets(_cells, max_size=20),
)
def test_gate_property(w, h, cell, heading, margin, max_alt, x, y, alt, known, sensed):
    geo = GeoFrame(10.0, 20.0, 0.0, cell, w, h, heading_deg=heading)
    lim = SafetyLimits(geofence_margin_m=margin, max_alt_m=max_alt)
    r = check_setpoint(geo, lim, x, y, alt, known, sensed)
    if r.allowed:
        assert isinstance(x, int) and geo.in_grid(x, y)
        n, e, _ = geo.cell_to_ned(x, y, alt)
        assert geo.in_area(n, e, margin)
        assert alt == alt and alt <= max_alt
        assert (x, y) not in known and (x, y) not in sensed
    else:
        assert r.reason
