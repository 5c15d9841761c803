"""Sparse eligibility traces for Sarsa(lambda) (numba).

The textbook update decays a dense ``|S| x |A|`` trace array every step, a cost that grows with
the map. Here only the *active* pairs are kept, in a list ``tr_sa`` (pair index ``s*4 + a``) with
their values ``tr_e``; ``tr_pos[sa]`` is the pair's slot or -1, so a visit finds its trace in
O(1) and an episode reset costs O(active), not O(|S|).

- **Lazy decay.** The true trace is ``tr_e[i] * scale``. Decaying every trace by ``gamma*lambda``
  is one multiply of ``scale``; the list is only walked when the TD error is non-zero (the Q
  update needs every active trace then anyway). In sparse-reward maps most TD errors are exactly
  zero early on, so those steps cost O(1).
- **Cut-off.** A trace whose true value is below ``cutoff`` counts as zero: it is dropped when
  next met (in a sweep, a prune or a revisit). That is exactly "drop traces below the cut-off
  after each decay". With ``gamma*lambda = 0.81`` and the default ``1e-4`` (see
  :data:`~planner.learners.settings.DEFAULT_TRACE_CUTOFF` for how it was chosen) a trace lives
  44 (replacing) to 53 (accumulating) steps after its last visit, so about that many are alive.
  The dropped tail of a trace sums to at most ``cutoff / (1 - gamma*lambda)``; measured on
  identical transitions, the relative Q error against exact Sarsa(lambda) is about
  ``0.1 * cutoff`` (``tests/test_learners_reference.py``, ``benchmarks/bench_trace_cutoff.py``).
  ``cutoff = 0`` keeps every trace until the episode ends (exact Sarsa(lambda)).
- **Renormalise.** When ``scale`` gets tiny (long runs of zero TD error) or the list is full,
  the list is pruned and values rescaled to ``scale = 1``.
"""

from __future__ import annotations

import numpy as np

from planner.learners.jit import helper, kernel
from planner.learners.settings import FV_SCALE, IV_NTR

_TINY_SCALE = 1e-150  # renormalise well before 1/scale could overflow


@kernel
def trace_reset(tr_sa: np.ndarray, tr_pos: np.ndarray, iv: np.ndarray, fv: np.ndarray) -> None:
    """Clear all traces: O(active)."""
    for i in range(iv[IV_NTR]):
        tr_pos[tr_sa[i]] = -1
    iv[IV_NTR] = 0
    fv[FV_SCALE] = 1.0


@helper
def _drop(i: int, tr_sa: np.ndarray, tr_e: np.ndarray, tr_pos: np.ndarray, iv: np.ndarray) -> None:
    """Remove slot ``i`` (the last slot moves into it)."""
    last = iv[IV_NTR] - 1
    tr_pos[tr_sa[i]] = -1
    if i != last:
        tr_sa[i] = tr_sa[last]
        tr_e[i] = tr_e[last]
        tr_pos[tr_sa[i]] = i
    iv[IV_NTR] = last


@helper
def trace_prune(
    tr_sa: np.ndarray, tr_e: np.ndarray, tr_pos: np.ndarray, iv: np.ndarray, fv: np.ndarray,
    cutoff: float,
) -> None:  # fmt: skip
    """Drop traces below the cut-off and fold ``scale`` into the values."""
    scale = fv[FV_SCALE]
    i = 0
    while i < iv[IV_NTR]:
        e = tr_e[i] * scale
        if e < cutoff or e == 0.0:
            _drop(i, tr_sa, tr_e, tr_pos, iv)
        else:
            tr_e[i] = e
            i += 1
    fv[FV_SCALE] = 1.0


@kernel
def trace_visit(
    sa: int, tr_sa: np.ndarray, tr_e: np.ndarray, tr_pos: np.ndarray, iv: np.ndarray,
    fv: np.ndarray, replacing: bool, cutoff: float,
) -> None:  # fmt: skip
    """The visited pair's trace: ``e <- e + 1`` (accumulating) or ``e <- 1`` (replacing); ``e``
    here is already decayed by the previous step, so accumulating is ``gamma*lambda*e + 1``."""
    scale = fv[FV_SCALE]
    i = tr_pos[sa]
    if i < 0:
        if iv[IV_NTR] == tr_sa.shape[0]:
            trace_prune(tr_sa, tr_e, tr_pos, iv, fv, cutoff)
            scale = 1.0
        i = iv[IV_NTR]
        iv[IV_NTR] = i + 1
        tr_sa[i] = sa
        tr_pos[sa] = i
        tr_e[i] = 1.0 / scale
        return
    if replacing:
        tr_e[i] = 1.0 / scale
        return
    e = tr_e[i] * scale
    if e < cutoff:  # below the cut-off it already counts as zero
        e = 0.0
    tr_e[i] = (e + 1.0) / scale


@kernel
def trace_sweep(
    q: np.ndarray, step: float, tr_sa: np.ndarray, tr_e: np.ndarray, tr_pos: np.ndarray,
    iv: np.ndarray, fv: np.ndarray, cutoff: float,
) -> None:  # fmt: skip
    """``Q(s,a) += step * e(s,a)`` for every active trace (``step = alpha * delta``); drops the
    traces below the cut-off on the way and folds ``scale`` into the values."""
    scale = fv[FV_SCALE]
    i = 0
    while i < iv[IV_NTR]:
        e = tr_e[i] * scale
        if e < cutoff or e == 0.0:
            _drop(i, tr_sa, tr_e, tr_pos, iv)
            continue
        q[tr_sa[i]] += step * e
        tr_e[i] = e
        i += 1
    fv[FV_SCALE] = 1.0


@helper
def trace_decay(
    gl: float, tr_sa: np.ndarray, tr_e: np.ndarray, tr_pos: np.ndarray, iv: np.ndarray,
    fv: np.ndarray, cutoff: float,
) -> None:  # fmt: skip
    """``e <- gamma*lambda*e`` for every trace, in O(1) (see the module docstring)."""
    fv[FV_SCALE] *= gl
    if fv[FV_SCALE] < _TINY_SCALE:
        trace_prune(tr_sa, tr_e, tr_pos, iv, fv, cutoff)


def active_traces(tr_sa: np.ndarray, tr_e: np.ndarray, iv: np.ndarray, fv: np.ndarray,
                  cutoff: float) -> dict[int, float]:  # fmt: skip
    """The live traces as ``{s*4 + a: value}`` (for tests and inspection)."""
    out = {}
    for i in range(int(iv[IV_NTR])):
        e = float(tr_e[i] * fv[FV_SCALE])
        if e >= cutoff and e != 0.0:
            out[int(tr_sa[i])] = e
    return out
