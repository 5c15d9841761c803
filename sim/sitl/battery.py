"""The mock's battery: drains with distance flown and, a little, with time in the air.

``BatterySettings(capacity_m=3000, hover_s=1800, start_pct=100, failsafe_pct=0)``:

- ``capacity_m``: metres of flight (horizontal plus vertical) that take a full battery to empty;
- ``hover_s``: seconds of hovering that take a full battery to empty (drain while armed and in
  the air, on top of the distance drain; wall-clock time, also in instant mode);
- ``start_pct``: charge at start-up;
- ``failsafe_pct``: at or below this charge in the air the mock does what an autopilot's
  critical-battery failsafe does (ArduPilot ``BATT_FS_CRT_ACT`` = Land, PX4
  ``COM_LOW_BAT_ACT`` at the emergency level): STATUSTEXT (CRITICAL) "Battery failsafe: land",
  LAND where it is, disarm on touchdown; counted in ``failsafes`` and ``battery_failsafes``.
  After that the setpoint mode, take-off and arming are refused while the charge is at or
  below the threshold.

SYS_STATUS ``battery_remaining`` / ``voltage_battery`` and BATTERY_STATUS
``battery_remaining`` / ``voltages[0]`` report the charge (4S pack: 14.0 V empty, 16.8 V
full). Without settings the mock's battery stays at 100 % (the old behaviour). The bridge's own
return at the mission's ``battery_reserve_pct`` is expected to act long before the failsafe.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any


@dataclass(frozen=True)
class BatterySettings:
    capacity_m: float = 3000.0
    hover_s: float = 1800.0
    start_pct: float = 100.0
    failsafe_pct: float = 0.0

    def __post_init__(self) -> None:
        for name in ("capacity_m", "hover_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and v > 0 and not math.isnan(v)):
                raise ValueError(f"{name}: must be > 0 (inf: no drain of that kind), got {v!r}")
        for name in ("start_pct", "failsafe_pct"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and 0.0 <= v <= 100.0):
                raise ValueError(f"{name}: must be 0..100 %, got {v!r}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> BatterySettings:
        """From a mission section / JSON; unknown keys and bad values raise ``ValueError``."""
        known = {f.name for f in fields(cls)}
        extra = sorted(set(d) - known)
        if extra:
            raise ValueError(
                f"{extra[0]}: unknown battery setting (known: {', '.join(sorted(known))})"
            )
        return cls(**dict(d))


class Battery:
    """Charge bookkeeping; the autopilot calls :meth:`flown` and :meth:`hover`."""

    def __init__(self, settings: BatterySettings) -> None:
        self.settings = settings
        self.pct = float(settings.start_pct)
        self.distance_m = 0.0
        self.air_s = 0.0

    def flown(self, metres: float) -> None:
        if metres > 0 and math.isfinite(metres):
            self.distance_m += metres
            self.pct = max(0.0, self.pct - 100.0 * metres / self.settings.capacity_m)

    def hover(self, seconds: float) -> None:
        if seconds > 0 and math.isfinite(seconds):
            self.air_s += seconds
            self.pct = max(0.0, self.pct - 100.0 * seconds / self.settings.hover_s)

    @property
    def empty(self) -> bool:
        """At or below the failsafe threshold."""
        return self.pct <= self.settings.failsafe_pct
