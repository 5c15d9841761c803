"""Pictures of a rescue map with the drone: ANSI text for terminals, RGB arrays for videos.

Both put the north row (highest ``y``) on top, like :mod:`sim.textmap`. Text symbols::

    #  obstacle        S  start cell       .  free
    P  patient         p  patient found    *  visited cell     D  the drone

``obst`` (a ``uint8[S]`` array) overrides the map's obstacles, to show moving obstacles where
they are now; ``visited`` is a ``bool[S]`` array (or the visited state indices) and ``found``
a ``bool[P]`` array (or the found patient indices).
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from sim.grid import GridMap

# ANSI SGR codes; colour is for people, the symbols alone carry the information.
_ANSI = {
    "#": "\x1b[90m",  # grey
    "S": "\x1b[36m",  # cyan
    "P": "\x1b[1;31m",  # bold red
    "p": "\x1b[32m",  # green
    "*": "\x1b[34m",  # blue
    "D": "\x1b[1;33m",  # bold yellow
}
_RESET = "\x1b[0m"

COLOURS = {
    "free": (240, 240, 235),
    "obstacle": (70, 70, 75),
    "start": (150, 200, 240),
    "visited": (250, 225, 150),
    "patient": (220, 40, 40),
    "found": (40, 170, 70),
    "drone": (30, 60, 200),
}


def _mask(n: int, cells: np.ndarray | Iterable[int] | None) -> np.ndarray:
    """A ``bool[n]`` mask from a mask or a list of indices."""
    out = np.zeros(n, dtype=bool)
    if cells is None:
        return out
    arr = np.asarray(list(cells) if not isinstance(cells, np.ndarray) else cells)
    if arr.dtype == bool and arr.shape == (n,):
        return arr.copy()
    if arr.size:
        out[arr.astype(np.int64).reshape(-1)] = True
    return out


def _state(m: GridMap, drone: int | tuple[int, int] | None) -> int | None:
    if drone is None:
        return None
    if isinstance(drone, tuple):
        return m.state(*drone)
    return int(drone)


def _symbols(
    m: GridMap,
    drone: int | tuple[int, int] | None,
    visited: np.ndarray | Iterable[int] | None,
    found: np.ndarray | Iterable[int] | None,
    obst: np.ndarray | None,
) -> np.ndarray:
    """``(H, W)`` array of symbols, row 0 = north row."""
    n = m.n_states
    flat = np.full(n, ".", dtype="<U1")
    flat[_mask(n, visited)] = "*"
    flat[m.starts] = "S"
    blocked = np.asarray(m.obstacles if obst is None else obst).astype(bool)
    flat[blocked] = "#"
    f = _mask(len(m.patients), found)
    flat[m.patients] = np.where(f, "p", "P")
    d = _state(m, drone)
    if d is not None:
        flat[d] = "D"
    return flat.reshape(m.height, m.width)[::-1]


def render_ansi(
    m: GridMap,
    drone: int | tuple[int, int] | None = None,
    visited: np.ndarray | Iterable[int] | None = None,
    found: np.ndarray | Iterable[int] | None = None,
    obst: np.ndarray | None = None,
    color: bool = False,
) -> str:
    """The map as text, one line per row (north first), with ANSI colours if ``color``."""
    rows = _symbols(m, drone, visited, found, obst)
    if not color:
        return "".join("".join(r) + "\n" for r in rows)
    out = []
    for r in rows:
        out.append("".join(f"{_ANSI[c]}{c}{_RESET}" if c in _ANSI else c for c in r) + "\n")
    return "".join(out)


def render_rgb(
    m: GridMap,
    drone: int | tuple[int, int] | None = None,
    visited: np.ndarray | Iterable[int] | None = None,
    found: np.ndarray | Iterable[int] | None = None,
    obst: np.ndarray | None = None,
    cell_px: int = 16,
) -> np.ndarray:
    """The map as a ``uint8`` image of shape ``(H * cell_px, W * cell_px, 3)``, north on top.

    The drone is an inset square, so the cell under it stays visible.
    """
    k = int(cell_px)
    if k < 1:
        raise ValueError(f"cell_px must be >= 1, got {cell_px}")
    sym = _symbols(m, None, visited, found, obst)
    img = np.empty(sym.shape + (3,), dtype=np.uint8)
    for ch, name in (
        (".", "free"),
        ("*", "visited"),
        ("S", "start"),
        ("#", "obstacle"),
        ("P", "patient"),
        ("p", "found"),
    ):
        img[sym == ch] = COLOURS[name]
    big = np.repeat(np.repeat(img, k, axis=0), k, axis=1)
    if k >= 4:  # thin cell borders make the grid readable when cells are large enough
        big[::k, :, :] = (big[::k, :, :] * 0.8).astype(np.uint8)
        big[:, ::k, :] = (big[:, ::k, :] * 0.8).astype(np.uint8)
    d = _state(m, drone)
    if d is not None:
        x, y = d % m.width, d // m.width
        row = (m.height - 1 - y) * k
        col = x * k
        inset = k // 4 if k >= 4 else 0
        big[row + inset : row + k - inset, col + inset : col + k - inset] = COLOURS["drone"]
    return big
