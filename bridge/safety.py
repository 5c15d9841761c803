"""Safety limits and the setpoint gate: the last check below the learner before anything flies.

``check_setpoint`` is pure (no I/O, no state): the same inputs give the same answer, so it can
be property-tested with random learner output and random missions. The bridge calls it before
every setpoint and sends nothing when it says no (the step counts as a bump).
"""

from __future__ import annotations

import math
import operator
from collections.abc import Collection
from dataclasses import dataclass

from bridge.geo import GeoFrame

LINK_LOSS_ACTIONS = ("hold", "rtl", "land")

# reasons a setpoint is refused (stable strings: counted in flight summaries)
OFF_GRID = "off_grid"
OUTSIDE_FENCE = "outside_fence"
ABOVE_MAX_ALT = "above_max_alt"
BELOW_MIN_ALT = "below_min_alt"
KNOWN_BLOCKED = "known_blocked"
SENSED_BLOCKED = "sensed_blocked"
NOT_ADJACENT = "not_adjacent"


@dataclass(frozen=True)
class SafetyLimits:
    """Mission safety limits.

    * ``geofence_margin_m``: how far beyond the area's outer cell edges the vehicle may be;
    * ``max_alt_m``: highest allowed setpoint altitude above the origin;
    * ``link_loss_action``: what to command when the link is silent longer than
      ``link_timeout_s`` (``hold``, ``rtl`` or ``land``);
    * ``battery_reserve_pct``: remaining charge at which the flight returns home;
    * ``min_alt_m``: lowest allowed setpoint altitude while searching (0 = no floor).
    """

    geofence_margin_m: float = 0.0
    max_alt_m: float = 120.0
    link_loss_action: str = "rtl"
    battery_reserve_pct: float = 20.0
    link_timeout_s: float = 5.0
    min_alt_m: float = 0.0

    def __post_init__(self) -> None:
        def finite(name: str, v: float, lo: float, hi: float = math.inf) -> None:
            if not (isinstance(v, int | float) and math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"{name} = {v!r} must be a number in [{lo}, {hi}]")

        finite("geofence_margin_m", self.geofence_margin_m, 0.0)
        finite("max_alt_m", self.max_alt_m, 0.0)
        finite("min_alt_m", self.min_alt_m, 0.0, self.max_alt_m)
        finite("battery_reserve_pct", self.battery_reserve_pct, 0.0, 100.0)
        if not (isinstance(self.link_timeout_s, int | float) and self.link_timeout_s > 0):
            raise ValueError(f"link_timeout_s = {self.link_timeout_s!r} must be positive")
        if self.link_loss_action not in LINK_LOSS_ACTIONS:
            raise ValueError(
                f"link_loss_action = {self.link_loss_action!r} must be one of "
                + ", ".join(LINK_LOSS_ACTIONS)
            )


@dataclass(frozen=True)
class GateResult:
    allowed: bool
    reason: str = ""  # one of the reason constants above; "" when allowed

    def __bool__(self) -> bool:
        return self.allowed


ALLOWED = GateResult(True)


def check_setpoint(
    geo: GeoFrame,
    limits: SafetyLimits,
    x: int,
    y: int,
    alt_m: float,
    known_blocked: Collection[tuple[int, int]] = (),
    sensed_blocked: Collection[tuple[int, int]] = (),
    current: tuple[int, int] | None = None,
    adjacent_only: bool = False,
) -> GateResult:
    """May the vehicle be sent to the centre of cell ``(x, y)`` at ``alt_m``?

    Refused, in this order: a cell off the grid, a centre outside the area plus the fence
    margin, an altitude above ``max_alt_m`` (or below ``min_alt_m``, or not a finite number), a
    cell known blocked (mission map), a cell sensed blocked, and, with ``adjacent_only``, a cell
    that is not ``current`` or one of its four neighbours.
    """
    try:  # numpy integers from a learner are fine; floats and junk are not cells
        x, y = operator.index(x), operator.index(y)
    except TypeError:
        return GateResult(False, OFF_GRID)
    if not geo.in_grid(x, y):
        return GateResult(False, OFF_GRID)
    n, e, _ = geo.cell_to_ned(x, y, alt_m)
    if not geo.in_area(n, e, limits.geofence_margin_m):
        return GateResult(False, OUTSIDE_FENCE)  # unreachable for in-grid cells; belt and braces
    if not math.isfinite(alt_m) or alt_m > limits.max_alt_m:
        return GateResult(False, ABOVE_MAX_ALT)
    if alt_m < limits.min_alt_m:
        return GateResult(False, BELOW_MIN_ALT)
    c = (x, y)
    if c in known_blocked:
        return GateResult(False, KNOWN_BLOCKED)
    if c in sensed_blocked:
        return GateResult(False, SENSED_BLOCKED)
    if adjacent_only and current is not None and abs(x - current[0]) + abs(y - current[1]) > 1:
        return GateResult(False, NOT_ADJACENT)
    return ALLOWED
