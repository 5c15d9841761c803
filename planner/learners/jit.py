"""The numba decorator of every learner kernel.

``kernel = njit(cache=True, _nrt=False)``:

- ``cache=True``: compiled code is cached on disk, so only the very first run pays for the JIT
  (measured by ``planner bench``: about 6 s of CPU for the loop, every kernel and sim's kernels).
- ``_nrt=False``: no reference counting of arrays. The kernels never allocate; their arrays
  are owned by the caller for the whole call. With reference counting on, numba emitted an
  ``NRT_incref``/``NRT_decref`` pair (an atomic operation each) per array argument of every
  kernel call, about 250 ns a step with the 18 state arrays: 5 to 15 times the cost of the step
  itself (measured while building this, with a copy of the loop compiled both ways).
- Kernels are not inlined at numba IR level (``inline="always"`` on all of them made the loop
  40 % faster on 20x20 but doubled the cold compile to 13 s); LLVM still inlines small ones.
  Small leaf helpers are (``helper``): fewer compile units, a shorter cold start.

Caveat for developers: numba's cache does not track callees in other files, so after editing
a kernel delete the ``__pycache__/*.nbi``/``*.nbc`` files of the modules that call it.
"""

from __future__ import annotations

from numba import njit

kernel = njit(cache=True, _nrt=False)
# Small helpers, inlined into their callers at numba IR level: fewer compile units, less JIT.
helper = njit(cache=True, inline="always", _nrt=False)
# The compiled loop itself (the same flags; a separate name for readers).
loop_kernel = njit(cache=True, _nrt=False)
