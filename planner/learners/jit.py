"""The numba decorator of every learner kernel.

``kernel = njit(cache=True, inline="always", _nrt=False)``:

- ``cache=True``: compiled code is cached on disk, so only the very first run pays for the JIT.
- ``inline="always"``: kernels are inlined into the compiled loop at numba IR level, so the loop
  is one function with no calls in the hot path.
- ``_nrt=False``: no reference counting of arrays. The kernels never allocate; their arrays
  are owned by the caller for the whole call. With reference counting on, numba emitted an
  ``NRT_incref``/``NRT_decref`` pair (an atomic operation each) per array argument of every
  inlined kernel, about 250 ns a step with the 18 state arrays, 5 to 15 times the cost of the
  step itself (measured; see ``benchmarks/``).
"""

from __future__ import annotations

from numba import njit

kernel = njit(cache=True, inline="always", _nrt=False)
# The compiled loop itself: same, but not inlined into anything.
loop_kernel = njit(cache=True, _nrt=False)
