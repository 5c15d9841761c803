"""The numba decorator of every kernel in the project, and where its on-disk cache lives.

Every kernel (``sim``'s and ``planner``'s) is decorated with :func:`njit` from here, never with
``numba.njit(cache=True)`` directly, because numba's own cache cannot be trusted across edits:
it keys each function's cache entry on that function's own source file (and its own bytecode),
not on the callees or the global constants it compiled in from other files. After an edit to
``sim/kernels.py`` the callers in ``planner/learners/*.py`` would keep loading the old machine
code, silently. So all kernels share one cache directory keyed on everything they are compiled
from::

    <root>/<key>/      key = sha256(Python, numba, numpy versions; KERNEL_SOURCES contents)[:16]

Any edit to any file in :data:`KERNEL_SOURCES` (or an upgrade of the package, Python, numba or
numpy) gives a new, empty directory; nothing stale is ever loaded. ``<root>`` is, in order:

1. ``$NUMBA_CACHE_DIR/quake-planner`` when the user set numba's own knob (the environment
   variable or ``.numba_config.yaml``): their location is respected, only keyed underneath;
   numba's ``CACHE_DIR`` itself is never changed for other code.
2. ``$QUAKE_PLANNER_CACHE`` (this project's kernels only).
3. ``$XDG_CACHE_HOME/quake-planner/numba``, else ``~/.cache/quake-planner/numba``.
4. If that is not writable (a read-only home): ``<tmp>/quake-planner-<uid>/numba``; if nothing
   is writable, kernels are compiled in every process (a warning says so), never cached in-tree.

A read-only site-packages does not matter: nothing is written next to the sources.

How it is wired: numba picks a function's cache directory once, when the decorator runs
(``njit(cache=True)`` -> ``Dispatcher.enable_caching()`` -> ``FunctionCache`` -> the first
locator of ``numba.core.caching`` that accepts it; ``UserProvidedCacheLocator`` comes first and
takes ``config.CACHE_DIR`` if set). :func:`njit` sets ``config.CACHE_DIR`` to the keyed directory
just for the duration of the decoration and restores it, so only our kernels are affected, and
the key is computed from a fixed file list, so it is the same whichever module (``sim`` without
``planner``, or ``planner``) is imported first. A user's ``NUMBA_CACHE_LOCATOR_CLASSES`` overrides
numba's locator list and therefore this too (their explicit choice).

Old key directories: when a new one is created, siblings beyond the :data:`KEEP` most recently
used ones (each import touches its directory) are deleted if unused for :data:`PRUNE_AFTER_S`
(a day: a process still running an older version keeps its directory). About 4 MB each.

:data:`KERNEL_SOURCES` must list every module with a kernel plus every project module they
import (constants are compiled in); ``tests/test_jit_cache.py`` checks it against the imports.
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import sys
import tempfile
import threading
import time
import warnings
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numba
import numpy
from numba.core import config as _numba_config

# Relative to the directory holding the ``sim`` and ``planner`` packages (one distribution).
KERNEL_SOURCES: tuple[str, ...] = (
    "sim/jit.py",
    "sim/errors.py",
    "sim/grid.py",
    "sim/rng.py",
    "sim/kernels.py",
    "sim/generator.py",
    "planner/errors.py",
    "planner/sr.py",
    "planner/baselines/_kernels.py",
    "planner/learners/jit.py",
    "planner/learners/settings.py",
    "planner/learners/state.py",
    "planner/learners/policy.py",
    "planner/learners/traces.py",
    "planner/learners/q_learning.py",
    "planner/learners/sarsa_lambda.py",
    "planner/learners/nstep_sarsa.py",
    "planner/learners/dyna_q.py",
    "planner/learners/dispatch.py",
    "planner/learners/loop.py",
    "planner/learners/explorer.py",
)
KEEP = 3
PRUNE_AFTER_S = 86_400.0
SOURCE_ROOT = Path(__file__).resolve().parent.parent

_KEY_RE = re.compile(r"[0-9a-f]{16}")
_swap_lock = threading.Lock()


def source_key(root: Path = SOURCE_ROOT, sources: tuple[str, ...] = KERNEL_SOURCES) -> str:
    """16 hex digits of a hash of the toolchain versions and every kernel source file."""
    h = hashlib.sha256()
    h.update(f"{sys.version}|{numba.__version__}|{numpy.__version__}".encode())
    for rel in sources:
        try:
            data = (root / rel).read_bytes()
        except OSError:
            data = b"<missing>"  # e.g. only part of the tree present: still a distinct key
        # Length-prefixed so that moving bytes between files cannot give the same hash.
        h.update(f"\0{rel}\0{len(data)}\0".encode())
        h.update(data)
    return h.hexdigest()[:16]


def cache_root(environ: Mapping[str, str] = os.environ, numba_dir: str | None = None) -> Path:
    """The directory the key directories live in (see the module docstring for the order)."""
    numba_dir = _numba_config.CACHE_DIR if numba_dir is None else numba_dir
    if numba_dir:
        return Path(os.path.abspath(os.path.expanduser(numba_dir))) / "quake-planner"
    if own := environ.get("QUAKE_PLANNER_CACHE"):
        return Path(os.path.abspath(os.path.expanduser(own)))
    base = environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(os.path.abspath(base)) / "quake-planner" / "numba"


def prune(root: Path, keep: int = KEEP, older_than_s: float = PRUNE_AFTER_S) -> list[Path]:
    """Delete key directories under ``root`` beyond the ``keep`` most recently used that were
    not used for ``older_than_s``; returns what was deleted."""
    entries = []
    for p in root.iterdir():
        if _KEY_RE.fullmatch(p.name) and p.is_dir():
            try:
                entries.append((p.stat().st_mtime, p))
            except OSError:
                continue  # pruned meanwhile by another process
    entries.sort(reverse=True)
    now = time.time()
    gone = [p for mtime, p in entries[keep:] if now - mtime > older_than_s]
    for p in gone:
        shutil.rmtree(p, ignore_errors=True)
    return gone


def _prepare(d: Path) -> bool:
    """Create ``d`` if needed and check it is writable (numba would otherwise silently fall
    back to the in-tree ``__pycache__``, which is the staleness this module exists to avoid)."""
    try:
        new = not d.is_dir()
        d.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=d).close()
        if new:
            prune(d.parent)
        else:
            os.utime(d)  # "last used", for pruning
    except OSError:
        return False
    return True


def _setup() -> Path | None:
    key = source_key()
    roots = [cache_root()]
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    roots.append(Path(tempfile.gettempdir()) / f"quake-planner-{uid}" / "numba")
    for root in roots:
        if _prepare(root / key):
            return root / key
    warnings.warn(
        f"no writable numba cache directory (tried {', '.join(map(str, roots))}): every "
        "process compiles the kernels again (set QUAKE_PLANNER_CACHE to a writable directory)",
        RuntimeWarning,
        stacklevel=2,
    )
    return None


# Computed once per process, at the first import of any kernel module.
CACHE_DIR: Path | None = _setup()


def njit(func: Callable[..., Any] | None = None, /, *, cache: bool = True,
         **flags: Any) -> Any:  # fmt: skip
    """``numba.njit`` with the keyed cache: ``@njit`` or ``@njit(inline="always", ...)``."""

    def decorate(f: Callable[..., Any]) -> Any:
        if not cache or CACHE_DIR is None:
            return numba.njit(**flags)(f)
        # numba reads config.CACHE_DIR only here, while the decorator picks the locator.
        with _swap_lock:
            saved = _numba_config.CACHE_DIR
            _numba_config.CACHE_DIR = str(CACHE_DIR)
            try:
                return numba.njit(cache=True, **flags)(f)
            finally:
                _numba_config.CACHE_DIR = saved

    return decorate if func is None else decorate(func)
