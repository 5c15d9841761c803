"""Mean and 95% Student-t confidence interval over seeds.

Why our own: scipy is not a dependency. Two-sided 97.5% t quantiles for 1..30 degrees of freedom
are tabulated (standard tables, 3 decimals); beyond 30 the Cornish-Fisher expansion around the
normal quantile is used (error below 1e-4 there).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

_T975 = (
    12.706,
    4.303,
    3.182,
    2.776,
    2.571,
    2.447,
    2.365,
    2.306,
    2.262,
    2.228,
    2.201,
    2.179,
    2.160,
    2.145,
    2.131,
    2.120,
    2.110,
    2.101,
    2.093,
    2.086,
    2.080,
    2.074,
    2.069,
    2.064,
    2.060,
    2.056,
    2.052,
    2.048,
    2.045,
    2.042,
)
_Z975 = 1.959963984540054


def t975(df: int) -> float:
    """The 0.975 quantile of Student's t with ``df`` degrees of freedom (df >= 1)."""
    if df < 1:
        raise ValueError(f"degrees of freedom must be >= 1, got {df}")
    if df <= len(_T975):
        return _T975[df - 1]
    z, v = _Z975, float(df)
    return (
        z
        + (z**3 + z) / (4 * v)
        + (5 * z**5 + 16 * z**3 + 3 * z) / (96 * v**2)
        + (3 * z**7 + 19 * z**5 + 17 * z**3 - 15 * z) / (384 * v**3)
    )


@dataclass(frozen=True)
class Interval:
    """Mean over seeds with the half-width of its 95% t-interval (``nan`` for one seed)."""

    mean: float
    half: float
    n: int

    @property
    def lo(self) -> float:
        return self.mean - self.half

    @property
    def hi(self) -> float:
        return self.mean + self.half

    def fmt(self, digits: int = 2) -> str:
        if not math.isfinite(self.mean):
            return "n/a"
        if not math.isfinite(self.half):
            return f"{self.mean:,.{digits}f}"
        return f"{self.mean:,.{digits}f} ± {self.half:,.{digits}f}"

    def as_dict(self) -> dict[str, float | int]:
        return {
            "mean": self.mean,
            "ci95_half": self.half,
            "lo": self.lo,
            "hi": self.hi,
            "n": self.n,
        }


def mean_ci(values: np.ndarray | list[float]) -> Interval:
    """Mean and 95% t-interval half-width of per-seed values (NaNs dropped)."""
    x = np.asarray(values, dtype=np.float64).reshape(-1)
    x = x[np.isfinite(x)]
    n = int(x.shape[0])
    if n == 0:
        return Interval(float("nan"), float("nan"), 0)
    m = float(x.mean())
    if n == 1:
        return Interval(m, float("nan"), 1)
    half = t975(n - 1) * float(x.std(ddof=1)) / math.sqrt(n)
    return Interval(m, half, n)


def band(per_seed: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Column-wise mean and 95% t-band of a ``(seeds, points)`` array, for curve plots."""
    a = np.asarray(per_seed, dtype=np.float64)
    mean = a.mean(axis=0)
    n = a.shape[0]
    if n < 2:
        return mean, mean, mean
    half = t975(n - 1) * a.std(axis=0, ddof=1) / math.sqrt(n)
    return mean, mean - half, mean + half
