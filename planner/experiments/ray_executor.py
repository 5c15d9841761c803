"""Independent runs on a Ray cluster (issue 7): ``planner experiment ... --executor ray``.

Ray is an optional extra (``pip install "quake-planner[cluster]"``); nothing here imports it
until a :class:`RayExecutor` is made, so the local pool never needs it.

Design:

- **Determinism.** A run is a pure function of its item (seed, configuration), so the node it
  lands on does not change its numbers. What could is different code: each task reports its
  worker's versions (quake-planner, Python, numpy, numba, machine) and a hash of its source;
  the driver refuses results from a worker that does not match it (:class:`WorkerMismatch`).
- **The driver writes the results.** An item that names its output file (a dataclass with a
  ``path`` field, as the runner's ``RunSpec``) runs on the worker with ``path`` pointed at a
  worker-local temporary file; the task returns the file's bytes and the driver writes them
  atomically to the item's own ``path``. Nodes need no shared file system, and a file exists on
  the driver's disk only for a run that finished and reached the driver.
- **Lost workers.** A task whose worker process or node dies is resubmitted by Ray
  (``max_retries``). Exceptions raised *by* a run are not retried: a run is deterministic, so a
  retry would fail the same way; it is raised here, as on the local pool.
- **Resume.** The runner skips runs whose file exists; since files are written as results
  arrive, a sweep interrupted and restarted redoes only the runs that had not reached the
  driver.
"""

from __future__ import annotations

import dataclasses
import os
import platform
import socket
import sys
import tempfile
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any, TypeVar

from planner.errors import UserError, user_error

T = TypeVar("T")
R = TypeVar("R")

INSTALL_HINT = 'Ray is not installed; install it with: pip install "quake-planner[cluster]"'
DEFAULT_MAX_RETRIES = 3  # resubmissions of a task whose worker died (Ray's own default too)


class WorkerMismatch(UserError):
    """A worker runs other code or library versions than the driver: its numbers could differ."""


class RunLost(UserError):
    """A run's worker died more often than ``max_retries`` allows, or Ray itself went away.
    A UserError so the CLI prints one line: the fix is to rerun (resume) or give more memory."""


RESUME = "the runs already on disk are kept: run the same command again to resume"


def _label(item: Any) -> str:
    if hasattr(item, "config") and hasattr(item, "seed"):
        return f"{item.config} seed {item.seed}"
    return repr(item)


def _first_line(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {text[0].rstrip('.')}" if text else type(err).__name__


def import_ray(loopback: bool = False) -> Any:
    """``ray``, or a :class:`UserError` with the install line. ``loopback``: a Ray started by
    this process binds 127.0.0.1 only."""
    if loopback:
        # On Linux Ray resolves "local" to the machine's outward address and listens on every
        # interface; a head started for one sweep should not be reachable from the network.
        # This flag (read when ray is imported) makes it use the loopback address instead.
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    try:
        import ray
    except ImportError:
        raise UserError(f"--executor ray: {INSTALL_HINT}") from None
    if loopback:
        consts = getattr(getattr(ray, "_private", None), "ray_constants", None)
        if consts is not None and hasattr(consts, "ENABLE_RAY_CLUSTER"):
            consts.ENABLE_RAY_CLUSTER = False  # ray was imported before the flag was set
    return ray


_FINGERPRINT: dict[str, Any] | None = None
# what a worker must share with the driver (keys of fingerprint())
CHECKED: tuple[str, ...] = ("quake-planner", "source", "python", "numpy", "numba", "machine")


def fingerprint() -> dict[str, Any]:
    """What must be equal on driver and workers for bit-equal results (cached per process)."""
    global _FINGERPRINT
    if _FINGERPRINT is None:
        import numba
        import numpy

        from planner import __version__

        _FINGERPRINT = {
            "quake-planner": __version__,
            "source": source_hash(),
            "python": sys.version.split()[0],
            "numpy": numpy.__version__,
            "numba": numba.__version__,
            "machine": platform.machine(),
        }
    return _FINGERPRINT


def source_hash() -> str:
    """sha256 of the run code's files (packages ``planner`` and ``sim``): catches a node with
    other code under the same version number (a git commit would not: checkouts may be dirty,
    wheels have none)."""
    import hashlib

    import planner
    import sim

    h = hashlib.sha256()
    for pkg in (planner, sim):
        root = Path(pkg.__file__).parent
        for f in sorted(root.rglob("*.py")):
            h.update(f.relative_to(root.parent).as_posix().encode() + b"\0" + f.read_bytes())
    return h.hexdigest()[:16]


def _output_path(item: Any) -> str | None:
    if dataclasses.is_dataclass(item) and not isinstance(item, type):
        path = getattr(item, "path", None)
        if isinstance(path, str):
            return path
    return None


def run_task(fn: Callable[[Any], Any], item: Any) -> tuple[Any, bytes | None, dict[str, Any]]:
    """The body of every Ray task: ``(fn(item), bytes of the item's output file, fingerprint)``."""
    path = _output_path(item)
    if path is None:
        return fn(item), None, fingerprint()
    with tempfile.TemporaryDirectory(prefix="quake-planner-run-") as tmp:
        local = Path(tmp) / Path(path).name
        result = fn(dataclasses.replace(item, path=str(local)))
        blob = local.read_bytes() if local.exists() else None
    return result, blob, fingerprint()


def write_atomic(path: Path, blob: bytes) -> None:
    """Temp file in the same folder + rename: an interrupted write leaves no file to skip."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(blob)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _check_reachable(address: str) -> None:
    """Fail in a second with a clear message instead of Ray's minute of retries."""
    if address in ("auto", "local") or address.startswith("ray://"):
        return
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise user_error("--address", address, "expected HOST:PORT (e.g. 10.0.0.5:6379) or auto")
    try:
        socket.create_connection((host, int(port)), timeout=3).close()
    except OSError as exc:
        raise user_error("--address", address, f"no Ray head answers there ({exc})") from None


class RayExecutor:
    """Runs on Ray: a local Ray of ``jobs`` CPUs (default: the machine's), or the cluster at
    ``address`` (``jobs`` then caps how many runs are in flight). An already initialised Ray
    (``ray.init`` by the caller) is used as it is and left running by :meth:`close`."""

    name = "ray"

    def __init__(
        self,
        jobs: int | None = None,
        address: str | None = None,
        max_retries: int = DEFAULT_MAX_RETRIES,
    ) -> None:
        if jobs is not None and jobs < 1:
            raise user_error("--jobs", str(jobs), "must be >= 1")
        self._ray = ray = import_ray(loopback=address is None)
        self.max_retries = max_retries
        self._owns = False
        self._in_flight: int | None = None
        if not ray.is_initialized():
            if address is None:
                ray.init(
                    address="local",
                    num_cpus=jobs or os.cpu_count() or 1,
                    include_dashboard=False,
                    logging_level="WARNING",
                )
            else:
                _check_reachable(address)
                try:
                    ray.init(address=address, logging_level="WARNING")
                except (ConnectionError, ray.exceptions.RayError) as err:
                    # the port answered (checked above): most likely a missing or wrong token
                    raise user_error(
                        "--address",
                        address,
                        f"{_first_line(err)} (with token authentication this machine needs the "
                        "cluster's token; the same Ray version everywhere; see docs/CLUSTER.md)",
                    ) from None
                self._in_flight = jobs
            self._owns = True
        cpus = int(ray.cluster_resources().get("CPU", 0)) or (jobs or 1)
        self.jobs = min(cpus, self._in_flight) if self._in_flight else cpus  # runs at once
        self._expected = fingerprint()

    def map_unordered(self, fn: Callable[[T], R], items: Sequence[T]) -> Iterator[tuple[T, R]]:
        ray = self._ray
        task = ray.remote(run_task).options(
            num_cpus=1, max_retries=self.max_retries, retry_exceptions=False
        )
        queue = list(items)
        limit = self._in_flight or len(queue)
        pending: dict[Any, T] = {}
        nxt = 0
        try:
            while nxt < len(queue) or pending:
                while nxt < len(queue) and len(pending) < limit:
                    pending[task.remote(fn, queue[nxt])] = queue[nxt]
                    nxt += 1
                try:
                    ready, _ = ray.wait(list(pending), num_returns=1)
                except ray.exceptions.RayError as err:
                    raise RunLost(f"--executor ray: {_first_line(err)}; {RESUME}") from err
                for ref in ready:
                    item = pending.pop(ref)
                    result, blob, fp = self._get(ref, item)
                    self._check(fp, item)
                    path = _output_path(item)
                    if path is not None and blob is not None:
                        write_atomic(Path(path), blob)
                    yield item, result
        finally:
            for ref in pending:  # not started yet, or started and abandoned
                try:
                    ray.cancel(ref)
                except Exception:  # Ray already shut down (Ctrl-C): nothing left to cancel
                    break

    def _get(self, ref: Any, item: Any) -> tuple[Any, bytes | None, dict[str, Any]]:
        ex = self._ray.exceptions
        try:
            return self._ray.get(ref)
        except ex.RayTaskError as err:
            cause = getattr(err, "cause", None)
            if isinstance(cause, BaseException):
                raise cause from err  # the run's own exception, as the local pool raises it
            raise
        except (ex.WorkerCrashedError, ex.NodeDiedError, ex.ObjectLostError) as err:
            raise RunLost(
                f"--executor ray: run {_label(item)} lost its worker {self.max_retries + 1} "
                f"times ({type(err).__name__}); {RESUME}"
            ) from err
        except ex.RayError as err:  # Ray itself went away (this node's raylet, the head)
            raise RunLost(f"--executor ray: {_first_line(err)}; {RESUME}") from err

    def _check(self, fp: dict[str, Any], item: Any) -> None:
        diff = {
            k: (fp.get(k), self._expected.get(k))
            for k in CHECKED
            if fp.get(k) != self._expected.get(k)
        }
        if diff:
            what = ", ".join(f"{k} {w} (driver {d})" for k, (w, d) in diff.items())
            hint = "Install the same code and versions on every node"
            if "source" in diff:  # a worker started after an edit imports the edited files
                hint += " (on one machine: the code changed on disk since the sweep began)"
            raise WorkerMismatch(
                f"--executor ray: a worker runs {what}; its results could differ from a local "
                f"run. {hint}."
            )

    def close(self) -> None:
        if self._owns and self._ray.is_initialized():
            self._ray.shutdown()
        self._owns = False
