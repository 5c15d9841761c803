"""The decision log: one JSON object per line, written and flushed as the flight goes.

Lines (each has ``type``):

- ``header``: format name and version, the flight's ``FlightConfig`` (``settings``), the
  take-off cell, the wall-clock start time.
- ``step``: ``step`` (1-based, every step counts: learner steps, bumps, steps home), ``phase``
  (``search`` | ``return``), ``cell`` before the step, ``action`` (0 up, 1 down, 2 left, 3 right),
  ``target`` cell, ``decision`` (the learner's choice: ``q`` the 4 Q values it saw,
  ``u_explore`` the exploration draw, ``explored``, ``tie`` the tie-break index, ``action``;
  ``null`` on the way home), ``outcome`` (``cell`` after, ``moved``, ``blocked``,
  ``detections``, ``neighbours_blocked``, ``elapsed_s`` setpoint to arrival, ``retries``,
  ``sent`` false for a bump decided without traffic), ``reward`` (environment reward),
  ``found`` (patients first detected on this step), ``terminal``, ``events`` (``leg_end``,
  ``segment_end``, ``home``, ``end``), ``t`` seconds since take-off.
- ``summary``: the end-of-flight summary (absent if the planner was killed).
- Issue 5 (replay and ``--verify`` skip them): ``link_lost`` / ``link_back`` (a lost link and
  its return: step, seconds, the failsafe action), ``reposition`` (a flight back to the step's
  start cell after the link returned: not a step), ``resume`` (``planner fly --resume``: after
  which step, from which checkpoint step, how many steps were re-applied from this log). A step
  whose outcome was settled after the fact (link loss, resume) has ``resolved``.

Floats are written with Python's ``repr``, which round-trips exactly, so ``--verify`` can compare
Q values bit for bit. A torn last line (a crash mid-write) is skipped by :func:`read_decision_log`.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from planner.errors import user_error

FORMAT = "quake-planner decision log"
VERSION = 1


class DecisionLog:
    """Append-only JSON-lines writer; every record is flushed (the log survives a crash)."""

    def __init__(self, path: str | os.PathLike[str], fsync: bool = False) -> None:
        self.path = Path(path)
        self._f = open(self.path, "a", encoding="utf-8")  # noqa: SIM115 - closed in close()
        self._fsync = fsync
        self.records = 0

    def write(self, record: dict[str, Any]) -> None:
        self._f.write(json.dumps(record, separators=(",", ":")) + "\n")
        self._f.flush()
        if self._fsync:
            os.fsync(self._f.fileno())
        self.records += 1

    def header(self, settings: dict[str, Any], start_cell: list[int], **extra: Any) -> None:
        self.write(
            {
                "type": "header",
                "format": FORMAT,
                "version": VERSION,
                "settings": settings,
                "start_cell": start_cell,
                **extra,
            }
        )

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()

    def __enter__(self) -> DecisionLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_decision_log(path: str | os.PathLike[str]) -> Iterator[dict[str, Any]]:
    """The records of a decision log; a torn final line is skipped, anything else unreadable
    is a :class:`UserError` naming the file and line."""
    src = str(path)
    try:
        lines = Path(path).read_text(encoding="utf-8").splitlines()
    except FileNotFoundError:
        raise user_error(src, "file", "no such decision log") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise user_error(src, "file", f"cannot read decision log ({exc})") from None
    for i, ln in enumerate(lines):
        if not ln.strip():
            continue
        try:
            rec = json.loads(ln)
        except json.JSONDecodeError as exc:
            if i == len(lines) - 1:
                return  # torn by a crash mid-write
            raise user_error(src, f"line {i + 1}", f"not JSON ({exc.msg})") from None
        if not isinstance(rec, dict) or "type" not in rec:
            raise user_error(src, f"line {i + 1}", "not a decision-log record")
        if rec["type"] == "header" and rec.get("format") != FORMAT:
            raise user_error(src, f"line {i + 1}", f"not a {FORMAT} (format {rec.get('format')!r})")
        yield rec
