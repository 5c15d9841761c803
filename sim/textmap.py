"""Maps as plain text pictures, so a user can draw one in any editor.

::

    ....P
    .##..
    .#...
    S....

One character per cell: ``#`` obstacle, ``S`` start cell (the rescuers' base; at least one),
``P`` patient, ``.`` free. Every row has the same length. The **top line is the north row**
(highest ``y``) and the left column is ``x = 0``, so the picture looks like a map: the ``S``
above is cell ``(0, 0)`` and the ``P`` is ``(4, 3)``. Blank lines before and after the picture
and trailing spaces are ignored. Start cells and patients are numbered in state order
(``s = y * W + x``), which is also the order :mod:`sim.generator` uses, so dumping a map and
loading it back gives the same map (and the same :func:`sim.generator.map_hash`).

Dynamics (moving obstacles) are not part of the picture; pass ``dynamic=True`` (every ``#``
then moves, with ``move_prob`` defaulting to :data:`sim.grid.DEFAULT_MOVE_PROB`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sim.errors import MapError
from sim.grid import DEFAULT_MOVE_PROB, GridMap

OBSTACLE, START, PATIENT, FREE, DRONE = "#", "S", "P", ".", "D"
_ALLOWED = OBSTACLE + START + PATIENT + FREE


def parse_map(
    text: str,
    source: str = "<string>",
    *,
    dynamic: bool = False,
    move_prob: float = DEFAULT_MOVE_PROB,
    name: str | None = None,
) -> GridMap:
    """Parse a text picture; raise :class:`MapError` naming ``source``, line and column."""
    lines = text.splitlines()
    numbered = [(i + 1, ln.rstrip()) for i, ln in enumerate(lines)]
    while numbered and not numbered[0][1]:
        numbered.pop(0)
    while numbered and not numbered[-1][1]:
        numbered.pop()
    if not numbered:
        raise MapError(f"{source}: empty map (draw rows of '#', 'S', 'P', '.')")
    width = len(numbered[0][1])
    first_line = numbered[0][0]
    for lineno, row in numbered:
        if not row:
            raise MapError(f"{source}:{lineno}: blank line inside the map")
        for col, ch in enumerate(row, start=1):
            if ch not in _ALLOWED:
                hint = " (the drone is not part of a map)" if ch == DRONE else ""
                raise MapError(
                    f"{source}:{lineno}:{col}: unexpected character {ch!r}{hint}; "
                    f"use '#' obstacle, 'S' start, 'P' patient, '.' free"
                )
        if len(row) != width:
            raise MapError(
                f"{source}:{lineno}: row has {len(row)} cells, expected {width} "
                f"(as on line {first_line}); every row must have the same length"
            )
    height = len(numbered)
    # Top printed row is the north row: picture row i is y = height - 1 - i.
    if not 0.0 <= move_prob <= 1.0:
        raise MapError(f"{source}: move_prob must be in [0, 1], got {move_prob}")
    grid = np.array([list(row) for _, row in reversed(numbered)])
    flat = grid.reshape(-1)
    starts = np.flatnonzero(flat == START)
    if len(starts) == 0:
        raise MapError(f"{source}: no start cell 'S' (mark the rescuers' base with at least one)")
    try:
        return GridMap(
            width=width,
            height=height,
            obstacles=(flat == OBSTACLE).astype(np.uint8),
            starts=starts,
            patients=np.flatnonzero(flat == PATIENT),
            dynamic=dynamic,
            move_prob=move_prob if dynamic else 0.0,
            name=name if name is not None else source,
        )
    except ValueError as exc:  # cannot happen for a well-formed picture; keep it a MapError
        raise MapError(f"{source}: {exc}") from exc


def load_map(
    path: str | Path,
    *,
    dynamic: bool = False,
    move_prob: float = DEFAULT_MOVE_PROB,
    name: str | None = None,
) -> GridMap:
    """Load a text picture from ``path`` (UTF-8); errors name the file, line and column."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise MapError(f"{p}: cannot read map file: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise MapError(f"{p}: not a UTF-8 text file ({exc.reason})") from exc
    return parse_map(
        text, str(p), dynamic=dynamic, move_prob=move_prob, name=name if name else p.stem
    )


def format_map(m: GridMap, drone: int | tuple[int, int] | None = None) -> str:
    """The text picture of ``m`` (north row first), ending with a newline.

    ``drone`` (state index or ``(x, y)``) is drawn as ``D`` over its cell; such a picture is
    for display and does not parse back.
    """
    flat = np.full(m.n_states, FREE, dtype="<U1")
    flat[m.obstacles.astype(bool)] = OBSTACLE
    flat[m.starts] = START
    flat[m.patients] = PATIENT
    if drone is not None:
        s = drone if isinstance(drone, int | np.integer) else m.state(*drone)
        flat[int(s)] = DRONE
    rows = flat.reshape(m.height, m.width)[::-1]
    return "".join("".join(r) + "\n" for r in rows)


def save_map(m: GridMap, path: str | Path) -> None:
    """Write ``m`` as a text picture."""
    Path(path).write_text(format_map(m), encoding="utf-8")
