"""Figures of the studies (PNG, matplotlib's Agg backend: no display needed): curves with 95%
confidence bands over seeds, as the paper's Figures 5-10, and grouped bars with error bars."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from planner.experiments.stats import band, mean_ci  # noqa: E402

# (title, label -> (seeds, points) array[, label -> published value drawn as a dashed line])
Panel = tuple


def curves(
    path: Path, panels: Sequence[Panel], xlabel: str, ylabel: str, suptitle: str = "", x0: int = 1
) -> Path:
    """One subplot per panel; each label's mean over seeds with its 95% t-band, and the paper's
    value for that label, when the panel gives one, as a dashed line of the same colour."""
    n = len(panels)
    cols = min(n, 2)
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(6.2 * cols, 3.6 * rows + 0.5), squeeze=False)
    for ax, panel in zip(axes.flat, panels, strict=False):
        title, series = panel[0], panel[1]
        refs = panel[2] if len(panel) > 2 and panel[2] else {}
        for label, arr in series.items():
            a = np.atleast_2d(np.asarray(arr, dtype=np.float64))
            if a.shape[1] == 0:
                continue
            m, lo, hi = band(a)
            x = np.arange(x0, x0 + a.shape[1])
            (line,) = ax.plot(x, m, label=label, lw=1.3)
            ax.fill_between(x, lo, hi, color=line.get_color(), alpha=0.2, lw=0)
            if refs.get(label) is not None:
                ax.axhline(
                    refs[label],
                    color=line.get_color(),
                    ls="--",
                    lw=1.0,
                    label=f"{label}: paper's mean",
                )
        ax.set_title(title, fontsize=10)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        # a fixed place: matplotlib's "best" search over filled bands is slow
        ax.legend(fontsize=7, loc="upper left")
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    if suptitle:
        fig.suptitle(suptitle, fontsize=11)
    # fixed margins (in inches) instead of tight_layout, which draws the figure an extra time
    w, h = fig.get_size_inches()
    fig.subplots_adjust(
        left=0.75 / w, right=1 - 0.2 / w, bottom=0.55 / h, top=1 - 0.75 / h, hspace=0.5, wspace=0.25
    )
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def grouped_bars(
    path: Path,
    groups: Sequence[str],
    series: dict[str, list[np.ndarray]],
    ylabel: str,
    title: str = "",
    paper: dict[str, list[float | None]] | None = None,
    log: bool = False,
) -> Path:
    """Bars per group for each series (mean over seeds, 95% error bars); published values, when
    given, as black markers on the matching bar."""
    fig, ax = plt.subplots(figsize=(max(8.0, 0.6 * len(groups) * max(1, len(series)) + 3), 4.0))
    k = len(series)
    width = 0.8 / max(k, 1)
    x = np.arange(len(groups))
    shown = False
    for i, (label, per_group) in enumerate(series.items()):
        ivs = [mean_ci(v) for v in per_group]
        means = np.array([iv.mean for iv in ivs])
        err = np.array([0.0 if not np.isfinite(iv.half) else iv.half for iv in ivs])
        pos = x - 0.4 + width * (i + 0.5)
        ax.bar(pos, means, width, yerr=err, capsize=3, label=label)
        if paper and label in paper:
            pv = [np.nan if v is None else v for v in paper[label]]
            ax.plot(pos, pv, "k_", ms=14, mew=2, label=None if shown else "paper")
            shown = True
    ax.set_xticks(x, groups)
    ax.set_ylabel(ylabel)
    if log:
        ax.set_yscale("log")
    if title:
        ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.01, 0.5))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
