"""Grid cell <-> local NED <-> global (WGS84) coordinates for one search area.

Conventions (DESIGN.md "Shared conventions"):

* cell ``(x, y)``; cell ``(0, 0)``'s centre is the mission origin ``(lat0, lon0, alt0_m)``;
* grid ``+y`` points along the mission heading (degrees clockwise from true north, 0 = north),
  grid ``+x`` is 90 degrees clockwise from it (east when the heading is 0);
* local NED is centred on the origin: with heading 0, ``north = y * cell_m``, ``east = x * cell_m``;
  ``down = -altitude_m`` (altitude above the origin);
* global coordinates use a local tangent plane at the origin. Metres per degree come from the
  WGS84 ellipsoid at ``lat0``: the meridional radius ``M = a(1-e^2)/(1-e^2 sin^2 lat0)^1.5`` for
  latitude and the prime-vertical radius ``N = a/sqrt(1-e^2 sin^2 lat0)`` times ``cos lat0`` for
  longitude. Conversions in both directions use the same scales, so round trips are exact; the
  absolute error against the true ellipsoid grows with the square of the distance (mostly the
  change of ``cos lat`` away from ``lat0``): about 0.15 m at 1 km and 15 m at 10 km from the
  origin at 45 degrees latitude. Keep search areas within a few kilometres of their origin.
  Altitudes are metres above mean sea level: ``alt_amsl = alt0_m - down``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

WGS84_A = 6378137.0  # semi-major axis, metres
WGS84_F = 1.0 / 298.257223563  # flattening
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)  # first eccentricity squared


@dataclass(frozen=True)
class GeoFrame:
    """The mapping between the search grid and the world for one mission area."""

    lat0: float
    lon0: float
    alt0_m: float
    cell_m: float
    width: int
    height: int
    heading_deg: float = 0.0
    _cos_h: float = field(init=False, repr=False, compare=False)
    _sin_h: float = field(init=False, repr=False, compare=False)
    _m_per_deg_lat: float = field(init=False, repr=False, compare=False)
    _m_per_deg_lon: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lat0) and -89.0 <= self.lat0 <= 89.0):
            # the tangent-plane longitude scale (cos lat) degenerates at the poles
            raise ValueError(f"origin latitude {self.lat0} must be within [-89, 89] degrees")
        if not (math.isfinite(self.lon0) and -180.0 <= self.lon0 <= 180.0):
            raise ValueError(f"origin longitude {self.lon0} must be within [-180, 180] degrees")
        if not math.isfinite(self.alt0_m):
            raise ValueError(f"origin altitude {self.alt0_m} must be a finite number")
        if not (math.isfinite(self.cell_m) and self.cell_m > 0):
            raise ValueError(f"cell size {self.cell_m} must be a positive number of metres")
        if int(self.width) != self.width or int(self.height) != self.height:
            raise ValueError("grid width and height must be whole numbers")
        if self.width < 1 or self.height < 1:
            raise ValueError(f"grid size {self.width}x{self.height} must be at least 1x1")
        if not math.isfinite(self.heading_deg):
            raise ValueError(f"heading {self.heading_deg} must be a finite number of degrees")
        h = math.radians(self.heading_deg)
        phi = math.radians(self.lat0)
        s2 = math.sin(phi) ** 2
        m_radius = WGS84_A * (1.0 - WGS84_E2) / (1.0 - WGS84_E2 * s2) ** 1.5
        n_radius = WGS84_A / math.sqrt(1.0 - WGS84_E2 * s2)
        object.__setattr__(self, "_cos_h", math.cos(h))
        object.__setattr__(self, "_sin_h", math.sin(h))
        object.__setattr__(self, "_m_per_deg_lat", math.radians(1.0) * m_radius)
        object.__setattr__(self, "_m_per_deg_lon", math.radians(1.0) * n_radius * math.cos(phi))

    # -- grid <-> local NED ------------------------------------------------------------------

    @property
    def yaw_rad(self) -> float:
        """Vehicle yaw (radians, clockwise from north) that makes "forward" grid ``+y``."""
        return math.radians(self.heading_deg)

    def grid_to_ne(self, gx: float, gy: float) -> tuple[float, float]:
        """Fractional grid coordinates (cells) -> (north, east) metres."""
        ax, ay = gx * self.cell_m, gy * self.cell_m
        # +y is the heading direction, +x is 90 degrees clockwise from it
        return (ay * self._cos_h - ax * self._sin_h, ay * self._sin_h + ax * self._cos_h)

    def ne_to_grid(self, north: float, east: float) -> tuple[float, float]:
        """(north, east) metres -> fractional grid coordinates (cells); inverse of grid_to_ne."""
        ax = -north * self._sin_h + east * self._cos_h
        ay = north * self._cos_h + east * self._sin_h
        return (ax / self.cell_m, ay / self.cell_m)

    def cell_to_ned(self, x: float, y: float, alt_m: float) -> tuple[float, float, float]:
        """Centre of cell ``(x, y)`` at ``alt_m`` above the origin -> (north, east, down) metres."""
        n, e = self.grid_to_ne(x, y)
        return (n, e, -alt_m)

    def ned_to_cell(self, north: float, east: float) -> tuple[int, int]:
        """Nearest cell to a local position (may lie off the grid: check with in_grid)."""
        gx, gy = self.ne_to_grid(north, east)
        return (_round_half_up(gx), _round_half_up(gy))

    def in_grid(self, x: int, y: int) -> bool:
        """Whether ``(x, y)`` is a cell of the grid."""
        return 0 <= x < self.width and 0 <= y < self.height

    def in_area(self, north: float, east: float, margin_m: float = 0.0) -> bool:
        """Whether a local position lies inside the area (the union of all cells: cell edges
        are half a cell from the centres) grown by ``margin_m`` on every side."""
        gx, gy = self.ne_to_grid(north, east)
        m = margin_m / self.cell_m
        inside_x = -0.5 - m <= gx <= self.width - 0.5 + m
        return inside_x and -0.5 - m <= gy <= self.height - 0.5 + m

    def distance_to_cell_m(self, x: float, y: float, north: float, east: float) -> float:
        """Horizontal distance from a local position to the centre of cell ``(x, y)``."""
        n, e = self.grid_to_ne(x, y)
        return math.hypot(north - n, east - e)

    # -- local NED <-> global ----------------------------------------------------------------

    def ned_to_global(
        self, north: float, east: float, down: float = 0.0
    ) -> tuple[float, float, float]:
        """Local NED -> (lat deg, lon deg, alt m AMSL)."""
        return (
            self.lat0 + north / self._m_per_deg_lat,
            self.lon0 + east / self._m_per_deg_lon,
            self.alt0_m - down,
        )

    def global_to_ned(
        self, lat: float, lon: float, alt_m: float | None = None
    ) -> tuple[float, float, float]:
        """(lat, lon[, alt AMSL]) -> local NED; down is 0 when no altitude is given."""
        dlon = (lon - self.lon0 + 180.0) % 360.0 - 180.0  # across the antimeridian
        north = (lat - self.lat0) * self._m_per_deg_lat
        east = dlon * self._m_per_deg_lon
        down = 0.0 if alt_m is None else self.alt0_m - alt_m
        return (north, east, down)

    def cell_to_global(self, x: float, y: float) -> tuple[float, float]:
        """Centre of cell ``(x, y)`` -> (lat, lon) degrees."""
        n, e = self.grid_to_ne(x, y)
        lat, lon, _ = self.ned_to_global(n, e)
        return (lat, lon)

    def global_to_cell(self, lat: float, lon: float) -> tuple[int, int]:
        """(lat, lon) degrees -> nearest cell (may lie off the grid)."""
        n, e, _ = self.global_to_ned(lat, lon)
        return self.ned_to_cell(n, e)


def _round_half_up(v: float) -> int:
    # Python's round() goes to even; a position exactly on an edge should not flip-flop by parity
    return math.floor(v + 0.5)
