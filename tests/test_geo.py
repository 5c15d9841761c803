"""GeoFrame: cell <-> NED <-> global round trips, heading rotation, known numbers."""

import math

import pytest

from bridge.geo import GeoFrame


def test_cell_to_ned_heading_zero():
    g = GeoFrame(45.0, 7.0, 300.0, 10.0, 20, 20)
    assert g.cell_to_ned(0, 0, 30.0) == (0.0, 0.0, -30.0)
    n, e, d = g.cell_to_ned(3, 5, 25.0)
    assert (n, e, d) == pytest.approx((50.0, 30.0, -25.0))
    assert g.ned_to_cell(50.0, 30.0) == (3, 5)


def test_heading_rotation():
    # heading 90: grid +y points east, grid +x points south
    g = GeoFrame(45.0, 7.0, 0.0, 10.0, 20, 20, heading_deg=90.0)
    n, e, _ = g.cell_to_ned(0, 1, 10.0)
    assert (n, e) == pytest.approx((0.0, 10.0), abs=1e-9)
    n, e, _ = g.cell_to_ned(1, 0, 10.0)
    assert (n, e) == pytest.approx((-10.0, 0.0), abs=1e-9)
    g30 = GeoFrame(45.0, 7.0, 0.0, 4.0, 10, 10, heading_deg=30.0)
    n, e, _ = g30.cell_to_ned(0, 1, 5.0)
    assert (n, e) == pytest.approx((4 * math.cos(math.radians(30)), 4 * math.sin(math.radians(30))))
    assert g30.yaw_rad == pytest.approx(math.radians(30))


@pytest.mark.parametrize("heading", [0.0, 17.0, 90.0, 135.0, 200.0, 359.0])
def test_round_trips(heading):
    g = GeoFrame(-33.9, 151.2, 50.0, 7.5, 30, 12, heading_deg=heading)
    for x in range(30):
        for y in range(12):
            n, e, _ = g.cell_to_ned(x, y, 20.0)
            assert g.ned_to_cell(n, e) == (x, y)
            lat, lon = g.cell_to_global(x, y)
            assert g.global_to_cell(lat, lon) == (x, y)
            n2, e2, d2 = g.global_to_ned(*g.ned_to_global(n, e, -20.0))
            assert (n2, e2, d2) == pytest.approx((n, e, -20.0), abs=1e-6)


def test_nearest_cell_rounding():
    g = GeoFrame(0.0, 0.0, 0.0, 10.0, 5, 5)
    assert g.ned_to_cell(14.9, 4.9) == (0, 1)
    assert g.ned_to_cell(15.0, 5.0) == (1, 2)  # ties go up, not to even
    assert g.ned_to_cell(-4.9, -4.9) == (0, 0)
    assert g.ned_to_cell(-5.1, 0.0) == (0, -1)  # off the grid: still a cell, in_grid says no
    assert not g.in_grid(0, -1)


def test_known_numbers_wgs84():
    # 1 degree of latitude at 45 N is 111132.95 m (meridional arc), of longitude 78846.8 m
    g = GeoFrame(45.0, 0.0, 0.0, 1.0, 1, 1)
    lat, _, _ = g.ned_to_global(111132.95, 0.0)
    assert lat == pytest.approx(46.0, abs=1e-4)
    _, lon, _ = g.ned_to_global(0.0, 78846.8)
    assert lon == pytest.approx(1.0, abs=1e-4)
    eq = GeoFrame(0.0, 0.0, 0.0, 1.0, 1, 1)
    _, lon, _ = eq.ned_to_global(0.0, 111319.49)
    assert lon == pytest.approx(1.0, abs=1e-5)
    assert g.ned_to_global(0.0, 0.0, -12.5)[2] == pytest.approx(12.5)


def test_antimeridian():
    g = GeoFrame(10.0, 179.9999, 0.0, 10.0, 5, 5)
    lat, lon = g.cell_to_global(4, 0)
    if lon > 180:
        lon -= 360
    assert g.global_to_cell(lat, lon) == (4, 0)


def test_in_area_margin():
    g = GeoFrame(45.0, 7.0, 0.0, 10.0, 4, 3)
    assert g.in_area(0.0, 0.0)
    assert g.in_area(-5.0, -5.0)  # the outer edge of cell (0, 0)
    assert not g.in_area(-5.1, 0.0)
    assert g.in_area(-7.0, 0.0, margin_m=2.0)
    assert not g.in_area(-7.1, 0.0, margin_m=2.0)
    assert g.in_area(25.0, 35.0) and not g.in_area(25.0, 35.1)


@pytest.mark.parametrize(
    "bad",
    [
        dict(lat0=95.0),
        dict(cell_m=0.0),
        dict(cell_m=-1.0),
        dict(width=0),
        dict(height=-2),
        dict(lon0=float("nan")),
        dict(heading_deg=float("inf")),
    ],
)
def test_validation(bad):
    args = dict(lat0=45.0, lon0=7.0, alt0_m=0.0, cell_m=10.0, width=5, height=5)
    args.update(bad)
    with pytest.raises(ValueError):
        GeoFrame(**args)
