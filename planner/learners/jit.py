"""The numba decorators of every learner kernel.

``kernel = njit(_nrt=False)`` with :func:`sim.jit.njit`, which caches on disk:

- Cached: compiled code is kept on disk, so only the very first run pays for the JIT
  (measured by ``planner bench``: about 6 s of CPU for the loop, every kernel and sim's kernels).
  The cache directory is keyed on the source of every kernel module (see :mod:`sim.jit`), so an
  edit to a callee in another file (``sim/kernels.py``, ``planner/sr.py``, ...) or a package
  upgrade recompiles everything instead of loading stale machine code.
- ``_nrt=False``: no reference counting of arrays. The kernels never allocate; their arrays
  are owned by the caller for the whole call. With reference counting on, numba emitted an
  ``NRT_incref``/``NRT_decref`` pair (an atomic operation each) per array argument of every
  kernel call, about 250 ns a step with the 18 state arrays: 5 to 15 times the cost of the step
  itself (measured while building this, with a copy of the loop compiled both ways).
- Kernels are not inlined at numba IR level (``inline="always"`` on all of them made the loop
  40 % faster on 20x20 but doubled the cold compile to 13 s); LLVM still inlines small ones.
  Small leaf helpers are (``helper``): fewer compile units, a shorter cold start.

A new module with kernels must be added to :data:`sim.jit.KERNEL_SOURCES` (a test checks).
"""

from __future__ import annotations

from sim.jit import njit

kernel = njit(_nrt=False)
# Small helpers, inlined into their callers at numba IR level: fewer compile units, less JIT.
helper = njit(inline="always", _nrt=False)
# The compiled loop itself (the same flags; a separate name for readers).
loop_kernel = njit(_nrt=False)
