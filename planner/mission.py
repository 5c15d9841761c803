"""Mission files: schema, validation and loading.

A mission file is YAML. Every section and field is described in ``docs/MISSIONS.md``; the
dataclasses below are the same tree in code (one dataclass per section, defaults as documented).
:func:`load_mission` reads a file, rejects unknown keys, checks every value and its range, and on
the first mistake raises :class:`planner.errors.UserError` with one line that names the file, the
field path (``flight.altitude_m``, ``truth.starts[1]``) and the bad value. The CLI prints that line
and exits with code 2.

Accessors other parts use (docs/INTERFACES.md, "Missions"):

- ``mission.truth_map() -> sim.grid.GridMap``: the mock's ground truth; ``starts[0]`` is the
  takeoff cell (``mission.truth.start``), the other start cells follow in state order.
- ``mission.known_obstacles() -> uint8[W*H]``: obstacles known before the flight.
- ``mission.geo_frame() -> bridge.GeoFrame`` and ``mission.area`` (origin, cell size, grid size,
  heading).
- ``mission.kb_path``: the knowledge base file (``None``: fly without one).

Paths in a mission file (``truth.file``, ``knowledge_base.path``) are relative to the directory
of the mission file, so a mission and its files move together; absolute paths are kept.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from planner.errors import UserError, user_error

FORMAT_VERSION = 1

PROTOCOLS = ("mission", "paper")
STRATEGIES = ("depth_first", "breadth_first")
FLAVOURS = ("px4", "ardupilot")
MOCK_MODES = ("instant", "speed")
TRACES = ("accumulating", "replacing")
LINK_LOSS_ACTIONS = ("hold", "rtl", "land")
END_ACTIONS = ("rtl", "land")
GCS_FAILSAFES = ("rtl", "land", "hold")  # sitl.gcs_failsafe: the mock's GCS-loss action
BACKENDS = ("pymavlink", "mavsdk")  # bridge backends (docs/BACKENDS.md)
# Mirrors planner.learners.LEARNERS + EXPLORERS (docs/INTERFACES.md); they win when importable.
LEARNER_NAMES = ("sarsa_lambda", "q_learning", "dyna_q", "nstep_sarsa", "explorer")
PICTURE_CHARS = "#SP."
MAX_CELLS = 1_000_000  # a 1000 x 1000 grid; the Q-table alone is then 32 MB


# ----------------------------------------------------------------------------------------------
# The schema (one dataclass per section)


@dataclass(frozen=True)
class Area:
    """The search area: the grid and where it lies. Cell ``(0, 0)``'s centre is the origin;
    ``+x`` east, ``+y`` north, both rotated clockwise by ``heading_deg``."""

    lat: float
    lon: float
    alt_m: float  # origin altitude above mean sea level (the takeoff ground)
    cell_m: float
    width: int
    height: int
    heading_deg: float = 0.0

    @property
    def n_cells(self) -> int:
        return self.width * self.height


@dataclass(frozen=True)
class Flight:
    """How the vehicle flies from cell to cell."""

    altitude_m: float = 10.0  # above the origin
    speed_mps: float = 5.0
    acceptance_m: float = 1.0  # arrival radius around a cell centre
    arrival_timeout_factor: float = 3.0  # timeout = factor * (cells * cell_m / speed) + slack
    dwell_s: float = 0.0  # hover at each cell (camera); 0 for the instant mock
    system_id: int = 1  # the vehicle's MAVLink system id
    backend: str = "pymavlink"  # bridge backend: pymavlink or mavsdk (docs/BACKENDS.md)

    def arrival_timeout_s(self, cell_m: float, cells: float = 1.0) -> float:
        """How long to wait for arrival after a setpoint ``cells`` cells away: the nominal
        flight time times the factor, plus the dwell and a fixed 0.5 s for link latency, so the
        same mission works on the instant mock and on a copter needing seconds per cell."""
        nominal = max(cells, 1.0) * cell_m / self.speed_mps
        return self.arrival_timeout_factor * nominal + self.dwell_s + 0.5


@dataclass(frozen=True)
class KnownMap:
    """Obstacles known before the flight (state indices), from a list and/or a picture."""

    obstacles: tuple[int, ...] = ()


@dataclass(frozen=True)
class Generate:
    """A truth map drawn by :class:`sim.generator.EnvDistribution`."""

    seed: int = 0
    index: int = 0  # environment index k of the seed's stream
    obstacles: int = 100
    patients: int = 3
    starts: int = 5
    base: tuple[int, int] = (1, 1)
    dynamic: bool = False
    move_prob: float = 0.1


@dataclass(frozen=True)
class Truth:
    """The ground truth the built-in mock flies in (ignored by a real vehicle)."""

    picture: str | None = None  # normalised rows, top row = north (largest y)
    file: str | None = None  # resolved path of a picture file, if given that way
    generate: Generate | None = None
    starts: tuple[int, ...] = ()  # explicit start cells (state indices); empty: the map's own
    start: int | None = None  # takeoff cell (state index); None: the first start cell
    dynamic: bool = False  # picture/file maps only (generate has its own)
    move_prob: float = 0.1
    flavour: str = "px4"
    mode: str = "instant"
    seed: int = 0  # the mock's dynamic-obstacle stream


@dataclass(frozen=True)
class LearnerConfig:
    # the explorer by default: the paper's SR Sarsa(lambda) with a non-empty knowledge base
    # found nobody in our flights (docs/MISSIONS.md, "learner"); it is one key away
    name: str = "explorer"
    alpha: float = 0.05
    epsilon: float = 0.1
    gamma: float = 0.9
    lam: float = 0.9  # "lambda" in the file
    traces: str = "accumulating"
    n: int = 5  # n-step Sarsa only
    planning_steps: int = 5  # Dyna-Q only
    q_init: float = 0.0
    use_sr: bool = True  # shape rewards with the SR heuristic from the knowledge base
    seed: int = 0


@dataclass(frozen=True)
class KnowledgeBaseConfig:
    path: str | None = None  # resolved; None: no knowledge base (plain learner, nothing saved)
    update: bool = True  # the flight's best trajectory joins the file afterwards


@dataclass(frozen=True)
class Search:
    protocol: str = "mission"
    step_budget: int = 10_000
    strategy: str = "depth_first"
    leg_steps: int = 200  # breadth-first only
    expected_patients: int | None = None  # None: the truth's count (or search the whole budget)


@dataclass(frozen=True)
class Safety:
    geofence_margin_m: float = 5.0
    max_alt_m: float = 120.0  # above the origin
    link_loss_action: str = "rtl"
    link_timeout_s: float = 5.0
    battery_reserve_pct: float = 25.0
    end_action: str = "rtl"
    # a pilot/GCS/failsafe took the vehicle out of the setpoint mode: how long the paused flight
    # waits for it to be handed back before it ends (0: end at once)
    takeover_wait_s: float = 120.0


@dataclass(frozen=True)
class SitlConfig:
    """Settings of the built-in mock beyond the truth map (ignored by a real vehicle):
    link faults, a draining battery, MAVLink 2 signing. ``faults`` and ``battery`` are
    :class:`sim.sitl.faults.FaultSettings` / :class:`sim.sitl.battery.BatterySettings` (None:
    a perfect link, a battery that never drains)."""

    faults: Any = None
    battery: Any = None
    signing_key_file: str | None = None  # resolved path; the key never sits in the mission
    signing_key_env: str | None = None  # or the name of an environment variable holding it
    signing_setup: bool = True  # the mock accepts SETUP_SIGNING (key rotation)
    # the mock's own GCS-loss failsafe (ArduPilot FS_GCS_ENABLE style): None = off
    gcs_failsafe: str | None = None
    gcs_timeout_s: float = 5.0

    @property
    def signing(self) -> bool:
        return self.signing_key_file is not None or self.signing_key_env is not None

    def signing_key(self, source: str = "mission") -> bytes | None:
        """The 32-byte key (file or environment variable), or None without signing."""
        if not self.signing:
            return None
        from sim.sitl.signing import load_key

        try:
            return load_key(self.signing_key_file, env=self.signing_key_env)
        except (OSError, ValueError) as exc:
            raise user_error(source, "sitl.signing", str(exc)) from None


@dataclass(frozen=True)
class Mission:
    """A validated mission. Build with :func:`load_mission` or :func:`parse_mission`."""

    name: str
    source: str  # the file it came from (as given), used in every message
    area: Area
    flight: Flight = field(default_factory=Flight)
    known_map: KnownMap = field(default_factory=KnownMap)
    truth: Truth | None = None
    learner: LearnerConfig = field(default_factory=LearnerConfig)
    knowledge_base: KnowledgeBaseConfig = field(default_factory=KnowledgeBaseConfig)
    search: Search = field(default_factory=Search)
    safety: Safety = field(default_factory=Safety)
    sitl: SitlConfig = field(default_factory=SitlConfig)
    description: str = ""
    text: str = field(default="", repr=False, compare=False)  # the file as read
    # truth_map() result; init=False so replace() starts a fresh cache for changed sections
    _cache: dict[str, Any] = field(default_factory=dict, init=False, repr=False, compare=False)

    # -- accessors -----------------------------------------------------------------------------

    @property
    def width(self) -> int:
        return self.area.width

    @property
    def height(self) -> int:
        return self.area.height

    @property
    def kb_path(self) -> Path | None:
        p = self.knowledge_base.path
        return None if p is None else Path(p)

    def cell(self, s: int) -> tuple[int, int]:
        return s % self.area.width, s // self.area.width

    def state(self, x: int, y: int) -> int:
        return y * self.area.width + x

    def truth_map(self) -> Any:
        """The mock's ground truth as a :class:`sim.grid.GridMap` (``starts[0]`` = takeoff)."""
        if self.truth is None:
            raise user_error(
                self.source, "truth", "this mission has no truth section (needed by the mock)"
            )
        if "truth" not in self._cache:
            self._cache["truth"] = _build_truth(self)
        return self._cache["truth"]

    def known_obstacles(self) -> np.ndarray:
        """``uint8[W*H]``: 1 where an obstacle is known before the flight."""
        out = np.zeros(self.area.n_cells, dtype=np.uint8)
        out[list(self.known_map.obstacles)] = 1
        return out

    def start_state(self) -> int:
        """The takeoff cell's state index per the truth (the flight itself trusts the vehicle's
        reported position)."""
        return int(self.truth_map().starts[0])

    def expected_patients(self) -> int | None:
        """How many patients the search looks for (ends early when all are found)."""
        if self.search.expected_patients is not None:
            return self.search.expected_patients
        if self.truth is not None:
            return len(self.truth_map().patients)
        return None

    def geo_frame(self) -> Any:
        """The mission's :class:`bridge.GeoFrame` (cell <-> local NED <-> global)."""
        from bridge import GeoFrame

        a = self.area
        return GeoFrame(
            a.lat, a.lon, a.alt_m, a.cell_m, a.width, a.height, heading_deg=a.heading_deg
        )

    def replace(self, **sections: Any) -> Mission:
        """A copy with whole sections or top-level fields replaced (used for CLI overrides)."""
        return dataclasses.replace(self, **sections)

    def to_dict(self) -> dict[str, Any]:
        """Plain, JSON-safe form of every resolved value (for ``settings.json``)."""
        d = dataclasses.asdict(self)
        d.pop("text", None)
        d.pop("_cache", None)
        return _jsonable(d)


def _jsonable(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    return v


# ----------------------------------------------------------------------------------------------
# Loading


class _UniqueKeyLoader(yaml.SafeLoader):
    """SafeLoader that rejects duplicate keys (PyYAML silently keeps the last one: a typo trap)."""


@dataclass(frozen=True)
class _OddKey:
    """Stands in for a key YAML allows and a dict cannot hold (``? {a: 1}``: a mapping or a
    list as a key), so the parser can name where it is (``keys must be text``)."""

    kind: str  # "a mapping", "a list", ...
    line: int
    column: int

    def __repr__(self) -> str:
        return f"<{self.kind} at line {self.line}>"


def _key(loader: _UniqueKeyLoader, key_node: yaml.Node, deep: bool) -> Any:
    key = loader.construct_object(key_node, deep=deep)
    try:
        hash(key)
    except TypeError:
        kind = {dict: "a mapping", list: "a list"}.get(type(key), f"a {type(key).__name__}")
        mark = key_node.start_mark
        return _OddKey(kind, mark.line + 1, mark.column + 1)
    return key


def _construct_mapping(
    loader: _UniqueKeyLoader, node: yaml.MappingNode, deep: bool = False
) -> dict:
    if not isinstance(node, yaml.MappingNode):  # what SafeLoader.construct_mapping says
        return yaml.SafeLoader.construct_mapping(loader, node, deep=deep)
    seen: dict[Any, Any] = {}
    for key_node, _ in node.value:  # before merges (<<): the keys written in this mapping
        key = _key(loader, key_node, deep)
        if key in seen:
            mark = key_node.start_mark
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key {key!r} (line {mark.line + 1})", mark
            )
        seen[key] = True
    loader.flatten_mapping(node)
    mapping: dict[Any, Any] = {}
    for key_node, value_node in node.value:
        mapping[_key(loader, key_node, deep)] = loader.construct_object(value_node, deep=deep)
    return mapping


_UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)


def load_mission(path: str | os.PathLike[str]) -> Mission:
    """Read and validate a mission file; :class:`UserError` (one line) on any mistake."""
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise user_error(source, "file", "no such file") from None
    except IsADirectoryError:
        raise user_error(source, "file", "is a directory, expected a mission YAML file") from None
    except UnicodeDecodeError as exc:
        raise user_error(
            source, "file", f"not UTF-8 text ({exc.reason} at byte {exc.start})"
        ) from None
    except OSError as exc:
        raise user_error(source, "file", f"cannot read: {exc.strerror}") from None
    return parse_mission(text, source=source, base_dir=Path(path).resolve().parent)


def parse_mission(
    text: str, source: str = "<mission>", base_dir: str | os.PathLike[str] | None = None
) -> Mission:
    """Validate mission YAML text; relative paths resolve against ``base_dir`` (default cwd)."""
    try:
        doc = yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "yaml"
        problem = " ".join(str(exc.problem or exc.context or "invalid YAML").split())
        raise user_error(source, where, f"invalid YAML: {problem}") from None
    except yaml.YAMLError as exc:
        raise user_error(source, "yaml", f"invalid YAML: {' '.join(str(exc).split())}") from None
    if doc is None:
        raise user_error(source, "file", "is empty, expected a mission (see docs/MISSIONS.md)")
    _check_keys(doc, source)
    base = Path(base_dir) if base_dir is not None else Path.cwd()
    return _Parser(source, base).mission(doc, text)


def _field(path: str, key: Any) -> str:
    """``path.key``, with a key holding a newline or other control characters (or empty, or
    with spaces around it) shown as its repr, so a message naming it stays one line."""
    k = str(key)
    k = k if k.isprintable() and k.strip() == k != "" else repr(k)
    return f"{path}.{k}" if path else k


def _check_keys(doc: Any, source: str) -> None:
    """Every key of every mapping is text: ``? {a: 1}``, ``1:`` or ``yes:`` (a boolean in YAML
    1.1) as a key is one line naming where, not a traceback or a puzzling "unknown key"."""
    todo: list[tuple[Any, str]] = [(doc, "")]
    while todo:
        v, path = todo.pop()
        if isinstance(v, dict):
            for k, x in v.items():
                if not isinstance(k, str):
                    got = (
                        f"{k.kind} (line {k.line})"
                        if isinstance(k, _OddKey)
                        else f"{_show(k)} (quote it)"
                    )
                    raise user_error(source, path or "mission", f"keys must be text, got {got}")
                todo.append((x, _field(path, k)))
        elif isinstance(v, list):
            todo.extend((x, f"{path}[{i}]") for i, x in enumerate(v))


# ----------------------------------------------------------------------------------------------
# Validation


def _one_line(text: str) -> str:
    return text if text.isprintable() else repr(text)[1:-1]


def _show(v: Any) -> str:
    s = repr(v)
    return s if len(s) <= 60 else s[:57] + "..."


class _Section:
    """Reads one mapping: typed, range-checked getters; ``done()`` rejects unknown keys."""

    def __init__(self, parser: _Parser, path: str, value: Any) -> None:
        self.p = parser
        self.path = path
        if value is None:
            value = {}
        if not isinstance(value, dict):
            raise self.p.err(
                path or "mission", f"must be a mapping of keys to values, got {_show(value)}"
            )
        self.d: dict[Any, Any] = value
        self.used: set[str] = set()

    def f(self, key: str) -> str:
        return _field(self.path, key)

    def has(self, key: str) -> bool:
        return key in self.d and self.d[key] is not None

    def raw(self, key: str, default: Any = None) -> Any:
        self.used.add(key)
        v = self.d.get(key)
        return default if v is None else v

    def err(self, key: str, problem: str) -> UserError:
        return self.p.err(self.f(key), problem)

    def number(
        self,
        key: str,
        default: float | None = None,
        *,
        lo: float | None = None,
        hi: float | None = None,
        lo_open: bool = False,
        hi_open: bool = False,
        required: bool = False,
    ) -> float:
        v = self.raw(key)
        if v is None:
            if required or default is None:
                raise self.err(key, "is required (a number)")
            return default
        return self.p.check_number(self.f(key), v, lo, hi, lo_open, hi_open)

    def integer(
        self,
        key: str,
        default: int | None = None,
        *,
        lo: int | None = None,
        hi: int | None = None,
        required: bool = False,
        optional: bool = False,
    ) -> Any:
        v = self.raw(key)
        if v is None:
            if optional:
                return None
            if required or default is None:
                raise self.err(key, "is required (an integer)")
            return default
        return self.p.check_int(self.f(key), v, lo, hi)

    def choice(self, key: str, default: str, choices: tuple[str, ...]) -> str:
        v = self.raw(key)
        if v is None:
            return default
        if not isinstance(v, str) or v not in choices:
            raise self.err(key, f"must be one of {', '.join(choices)}, got {_show(v)}")
        return v

    def boolean(self, key: str, default: bool) -> bool:
        v = self.raw(key)
        if v is None:
            return default
        if not isinstance(v, bool):
            raise self.err(key, f"must be true or false, got {_show(v)}")
        return v

    def string(self, key: str, default: str | None = None) -> str | None:
        v = self.raw(key)
        if v is None:
            return default
        if not isinstance(v, str) or not v.strip():
            raise self.err(key, f"must be a non-empty string, got {_show(v)}")
        return v

    def done(self) -> None:
        for k in self.d:
            if k in self.used:
                continue
            known = sorted(self.used)
            hint = difflib.get_close_matches(str(k), known, n=1)
            extra = f" (did you mean {hint[0]!r}?)" if hint else f" (known: {', '.join(known)})"
            raise self.p.err(self.f(k), f"unknown key {str(k)!r}{extra}")


class _Parser:
    def __init__(self, source: str, base_dir: Path) -> None:
        self.source = source
        self.base = base_dir
        self.w = 0
        self.h = 0

    def err(self, field_path: str, problem: str) -> UserError:
        # a last guard: every message is one line (values are shown with repr already)
        return user_error(self.source, _one_line(field_path), _one_line(problem))

    # -- scalar checks -------------------------------------------------------------------------

    def check_number(
        self,
        path: str,
        v: Any,
        lo: float | None,
        hi: float | None,
        lo_open: bool = False,
        hi_open: bool = False,
    ) -> float:
        # bool is an int in Python: "yes" must not pass as 1.
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.err(path, f"must be a number, got {_show(v)}")
        x = float(v)
        if not math.isfinite(x):
            raise self.err(path, f"must be a finite number, got {_show(v)}")
        if (
            lo is not None
            and (x < lo or (lo_open and x == lo))
            or hi is not None
            and (x > hi or (hi_open and x == hi))
        ):
            lb = "" if lo is None else ("(" if lo_open else "[") + f"{lo:g}"
            ub = "" if hi is None else f"{hi:g}" + (")" if hi_open else "]")
            if lo is None:
                rng = f"<{'' if hi_open else '='} {hi:g}"
            elif hi is None:
                rng = f">{'' if lo_open else '='} {lo:g}"
            else:
                rng = f"in {lb}, {ub}"
            raise self.err(path, f"must be {rng}, got {_show(v)}")
        return x

    def check_int(self, path: str, v: Any, lo: int | None, hi: int | None) -> int:
        if isinstance(v, bool) or not isinstance(v, int):
            if isinstance(v, float) and v.is_integer():
                v = int(v)
            else:
                raise self.err(path, f"must be an integer, got {_show(v)}")
        if lo is not None and v < lo or hi is not None and v > hi:
            if hi is None:
                rng = f">= {lo}"
            elif lo is None:
                rng = f"<= {hi}"
            else:
                rng = f"in [{lo}, {hi}]"
            raise self.err(path, f"must be an integer {rng}, got {_show(v)}")
        return int(v)

    def cell(self, path: str, v: Any) -> int:
        """``[x, y]`` on the grid -> state index."""
        if not isinstance(v, (list, tuple)) or len(v) != 2:
            raise self.err(path, f"must be a cell [x, y], got {_show(v)}")
        x = self.check_int(path, v[0], None, None)
        y = self.check_int(path, v[1], None, None)
        if not (0 <= x < self.w and 0 <= y < self.h):
            raise self.err(
                path,
                f"cell {[x, y]} is off the {self.w}x{self.h} grid "
                f"(x in [0, {self.w - 1}], y in [0, {self.h - 1}])",
            )
        return y * self.w + x

    def cells(self, path: str, v: Any) -> list[int]:
        if not isinstance(v, list):
            raise self.err(path, f"must be a list of cells [[x, y], ...], got {_show(v)}")
        return [self.cell(f"{path}[{i}]", c) for i, c in enumerate(v)]

    def path_value(self, path: str, v: Any) -> Path:
        if not isinstance(v, str) or not v.strip():
            raise self.err(path, f"must be a file path, got {_show(v)}")
        p = Path(os.path.expanduser(v))
        return p if p.is_absolute() else self.base / p

    def picture(
        self, path: str, text: Any, allowed: str = PICTURE_CHARS, origin: str = ""
    ) -> list[str]:
        """Validate a text picture (rows top = north); returns the rows without spaces."""
        where = f"{origin} " if origin else ""
        if not isinstance(text, str):
            raise self.err(
                path,
                f"must be a text picture (a YAML block string with rows of "
                f"{' '.join(PICTURE_CHARS)}), got {_show(text)}",
            )
        rows = [ln.replace(" ", "").replace("\t", "") for ln in text.splitlines()]
        rows = [r for r in rows if r]
        if len(rows) != self.h:
            raise self.err(path, f"{where}has {len(rows)} rows, the area is {self.h} cells high")
        for i, r in enumerate(rows):
            if len(r) != self.w:
                raise self.err(
                    path, f"{where}row {i + 1} has {len(r)} cells, the area is {self.w} wide"
                )
            for j, ch in enumerate(r):
                if ch not in allowed:
                    raise self.err(
                        path,
                        f"{where}row {i + 1}, column {j + 1}: character {ch!r} "
                        f"is not one of {' '.join(allowed)}",
                    )
        return rows

    def picture_cells(self, rows: list[str], ch: str) -> list[int]:
        """State indices holding ``ch``, ascending (row 0 of the picture is y = H - 1)."""
        out = []
        for i, r in enumerate(rows):
            y = self.h - 1 - i
            out.extend(y * self.w + x for x, c in enumerate(r) if c == ch)
        return sorted(out)

    # -- sections ------------------------------------------------------------------------------

    def mission(self, doc: Any, text: str) -> Mission:
        top = _Section(self, "", doc)
        version = top.integer("version", FORMAT_VERSION, lo=1, hi=FORMAT_VERSION)
        del version
        name = top.string("name") or Path(self.source).stem
        description = top.string("description", "") or ""
        if not top.has("area"):
            raise self.err("area", "is required (origin, cell_m, width, height)")
        area = self.area(_Section(self, "area", top.raw("area")))
        flight = self.flight(_Section(self, "flight", top.raw("flight")), area)
        known = self.known_map(_Section(self, "known_map", top.raw("known_map")))
        truth = self.truth(_Section(self, "truth", top.raw("truth"))) if top.has("truth") else None
        learner = self.learner(_Section(self, "learner", top.raw("learner")))
        kb = self.knowledge_base(top)
        search = self.search(_Section(self, "search", top.raw("search")))
        safety = self.safety(_Section(self, "safety", top.raw("safety")), flight)
        sitl = self.sitl(_Section(self, "sitl", top.raw("sitl")))
        top.done()
        m = Mission(
            name=name,
            source=self.source,
            area=area,
            flight=flight,
            known_map=known,
            truth=truth,
            learner=learner,
            knowledge_base=kb,
            search=search,
            safety=safety,
            sitl=sitl,
            description=description,
            text=text,
        )
        self.cross_checks(m)
        return m

    def area(self, s: _Section) -> Area:
        o = _Section(self, "area.origin", s.raw("origin"))
        if not s.has("origin"):
            raise s.err("origin", "is required: {lat, lon, alt_m}")
        lat = o.number("lat", lo=-89, hi=89, required=True)  # GeoFrame: tangent plane
        lon = o.number("lon", lo=-180, hi=180, required=True)
        alt = o.number("alt_m", 0.0, lo=-500, hi=9000)
        o.done()
        cell_m = s.number("cell_m", lo=0, hi=1000, lo_open=True, required=True)
        w = s.integer("width", lo=1, hi=1000, required=True)
        h = s.integer("height", lo=1, hi=1000, required=True)
        if w * h > MAX_CELLS:
            raise s.err("height", f"a {w}x{h} grid has more than {MAX_CELLS} cells")
        if w * h < 2:
            raise s.err("width", "the grid needs at least 2 cells")
        heading = s.number("heading_deg", 0.0, lo=-360, hi=360)
        s.done()
        self.w, self.h = w, h
        return Area(
            lat=lat, lon=lon, alt_m=alt, cell_m=cell_m, width=w, height=h, heading_deg=heading
        )

    def flight(self, s: _Section, area: Area) -> Flight:
        d = Flight()
        alt = s.number("altitude_m", d.altitude_m, lo=0, hi=1000, lo_open=True)
        speed = s.number("speed_mps", d.speed_mps, lo=0, hi=50, lo_open=True)
        acc = s.number(
            "acceptance_m",
            min(d.acceptance_m, area.cell_m / 4),
            lo=0,
            lo_open=True,
            hi=area.cell_m / 2,
            hi_open=True,
        )
        factor = s.number("arrival_timeout_factor", d.arrival_timeout_factor, lo=1, hi=100)
        dwell = s.number("dwell_s", d.dwell_s, lo=0, hi=600)
        sysid = s.integer("system_id", d.system_id, lo=1, hi=254)
        if sysid == 245:
            raise s.err("system_id", "245 is MAVSDK's own id, pick another (1..254)")
        backend = s.choice("backend", d.backend, BACKENDS)
        s.done()
        return Flight(alt, speed, acc, factor, dwell, sysid, backend)

    def known_map(self, s: _Section) -> KnownMap:
        cells: set[int] = set()
        if s.has("obstacles"):
            cells.update(self.cells(s.f("obstacles"), s.raw("obstacles")))
        else:
            s.used.add("obstacles")
        if s.has("picture"):
            # Patients are never known beforehand; 'S' is allowed so a truth picture can be copied.
            rows = self.picture(s.f("picture"), s.raw("picture"), allowed="#S.")
            cells.update(self.picture_cells(rows, "#"))
        else:
            s.used.add("picture")
        s.done()
        return KnownMap(tuple(sorted(cells)))

    def truth(self, s: _Section) -> Truth:
        given = [k for k in ("picture", "file", "generate") if s.has(k)]
        if len(given) != 1:
            what = "none" if not given else " and ".join(given)
            raise self.err("truth", f"needs exactly one of picture, file, generate; got {what}")
        picture = file = None
        gen = None
        map_starts: list[int] = []
        if s.has("picture"):
            rows = self.picture(s.f("picture"), s.raw("picture"))
        elif s.has("file"):
            p = self.path_value(s.f("file"), s.raw("file"))
            try:
                txt = p.read_text(encoding="utf-8")
            except (OSError, UnicodeDecodeError) as exc:
                why = (
                    "no such file" if isinstance(exc, FileNotFoundError) else f"cannot read ({exc})"
                )
                raise s.err("file", f"{why}: {p}") from None
            rows = self.picture(s.f("file"), txt, origin=str(p))
            file = str(p)
        else:
            rows = []
            gen = self.generate(_Section(self, "truth.generate", s.raw("generate")))
        if rows:
            picture = "\n".join(rows)
            map_starts = self.picture_cells(rows, "S")
            obst = set(self.picture_cells(rows, "#"))
        else:
            obst = set()
        starts: list[int] = []
        if s.has("starts"):
            starts = self.cells(s.f("starts"), s.raw("starts"))
            if not starts:
                raise s.err("starts", "must list at least one cell")
            for i, c in enumerate(starts):
                if c in obst:
                    raise s.err(
                        f"starts[{i}]", f"cell {list(self.xy(c))} is an obstacle in the truth"
                    )
        else:
            s.used.add("starts")
        if rows and not starts and not map_starts:
            raise s.err(
                "picture" if picture and not file else "file",
                "has no start cell 'S' (or give truth.starts)",
            )
        start = None
        if s.has("start"):
            start = self.cell(s.f("start"), s.raw("start"))
            pool = starts or map_starts
            if gen is None and start not in pool:
                raise s.err(
                    "start",
                    f"cell {list(self.xy(start))} is not a start cell "
                    f"({', '.join(str(list(self.xy(c))) for c in pool)})",
                )
        else:
            s.used.add("start")
        if gen is not None and s.has("dynamic"):
            raise s.err("dynamic", "with truth.generate, set truth.generate.dynamic instead")
        if gen is not None and s.has("move_prob"):
            raise s.err("move_prob", "with truth.generate, set truth.generate.move_prob instead")
        dynamic = s.boolean("dynamic", False)
        move_prob = s.number("move_prob", 0.1, lo=0, hi=1)
        flavour = s.choice("flavour", "px4", FLAVOURS)
        mode = s.choice("mode", "instant", MOCK_MODES)
        seed = s.integer("seed", 0, lo=0, hi=2**63 - 1)
        s.done()
        return Truth(
            picture=picture,
            file=file,
            generate=gen,
            starts=tuple(starts),
            start=start,
            dynamic=dynamic,
            move_prob=move_prob,
            flavour=flavour,
            mode=mode,
            seed=seed,
        )

    def xy(self, s: int) -> tuple[int, int]:
        return s % self.w, s // self.w

    def generate(self, s: _Section) -> Generate:
        d = Generate()
        seed = s.integer("seed", d.seed, lo=0, hi=2**63 - 1)
        index = s.integer("index", d.index, lo=0, hi=2**31)
        n = self.w * self.h
        obst = s.integer("obstacles", d.obstacles, lo=0, hi=n - 1)
        patients = s.integer("patients", d.patients, lo=0, hi=n - 1)
        starts = s.integer("starts", d.starts, lo=1, hi=n)
        if s.has("base"):
            base = self.xy(self.cell(s.f("base"), s.raw("base")))
        else:
            s.used.add("base")
            base = (min(d.base[0], self.w - 1), min(d.base[1], self.h - 1))
        dynamic = s.boolean("dynamic", d.dynamic)
        move_prob = s.number("move_prob", d.move_prob, lo=0, hi=1)
        s.done()
        if starts + obst + patients > n:
            raise self.err(
                "truth.generate.obstacles",
                f"{starts} starts + {obst} obstacles + {patients} patients do not fit "
                f"in the {self.w}x{self.h} grid ({n} cells)",
            )
        return Generate(seed, index, obst, patients, starts, base, dynamic, move_prob)

    def learner(self, s: _Section) -> LearnerConfig:
        d = LearnerConfig()
        names = LEARNER_NAMES
        try:  # the learner registry is the authority once it exists
            from planner.learners import EXPLORERS, LEARNERS

            names = (*LEARNERS, *EXPLORERS)
        except Exception:  # noqa: BLE001 - fall back to the documented names
            pass
        name = s.choice("name", d.name, names)
        cfg = LearnerConfig(
            name=name,
            alpha=s.number("alpha", d.alpha, lo=0, hi=1, lo_open=True),
            epsilon=s.number("epsilon", d.epsilon, lo=0, hi=1),
            gamma=s.number("gamma", d.gamma, lo=0, hi=1, hi_open=True),
            lam=s.number("lambda", d.lam, lo=0, hi=1),
            traces=s.choice("traces", d.traces, TRACES),
            n=s.integer("n", d.n, lo=1, hi=1000),
            planning_steps=s.integer("planning_steps", d.planning_steps, lo=0, hi=1000),
            q_init=s.number("q_init", d.q_init, lo=-1e6, hi=1e6),
            use_sr=s.boolean("use_sr", d.use_sr),
            seed=s.integer("seed", d.seed, lo=0, hi=2**63 - 1),
        )
        s.done()
        return cfg

    def knowledge_base(self, top: _Section) -> KnowledgeBaseConfig:
        v = top.raw("knowledge_base")
        if v is None:
            return KnowledgeBaseConfig()
        if isinstance(v, str):  # shorthand: knowledge_base: kb/quake.npz
            return KnowledgeBaseConfig(path=str(self.path_value("knowledge_base", v)))
        s = _Section(self, "knowledge_base", v)
        path = None
        if s.has("path"):
            path = str(self.path_value(s.f("path"), s.raw("path")))
        else:
            s.used.add("path")
        update = s.boolean("update", True)
        s.done()
        return KnowledgeBaseConfig(path=path, update=update)

    def search(self, s: _Section) -> Search:
        d = Search()
        protocol = s.choice("protocol", d.protocol, PROTOCOLS)
        budget = s.integer("step_budget", d.step_budget, lo=1, hi=100_000_000)
        strategy = s.choice("strategy", d.strategy, STRATEGIES)
        leg = s.integer("leg_steps", d.leg_steps, lo=1, hi=100_000_000)
        if strategy == "breadth_first" and leg > budget:
            raise s.err(
                "leg_steps", f"a leg of {leg} steps is longer than the step_budget {budget}"
            )
        expected = s.integer("expected_patients", lo=0, hi=MAX_CELLS, optional=True)
        s.done()
        return Search(protocol, budget, strategy, leg, expected)

    def safety(self, s: _Section, flight: Flight) -> Safety:
        d = Safety()
        margin = s.number("geofence_margin_m", d.geofence_margin_m, lo=0, hi=10_000)
        max_alt = s.number("max_alt_m", d.max_alt_m, lo=0, hi=10_000, lo_open=True)
        if flight.altitude_m > max_alt:
            raise s.err(
                "max_alt_m", f"is below flight.altitude_m ({flight.altitude_m:g}), got {max_alt:g}"
            )
        loss = s.choice("link_loss_action", d.link_loss_action, LINK_LOSS_ACTIONS)
        timeout = s.number("link_timeout_s", d.link_timeout_s, lo=0, hi=600, lo_open=True)
        reserve = s.number("battery_reserve_pct", d.battery_reserve_pct, lo=0, hi=100, hi_open=True)
        end = s.choice("end_action", d.end_action, END_ACTIONS)
        takeover = s.number("takeover_wait_s", d.takeover_wait_s, lo=0, hi=86_400)
        s.done()
        return Safety(margin, max_alt, loss, timeout, reserve, end, takeover)

    def sitl(self, s: _Section) -> SitlConfig:
        """``sitl:`` -> faults / battery (the mock's own dataclasses validate the values) and
        signing (where the key is, never the key)."""
        faults = battery = None
        if s.has("faults"):
            from sim.sitl.faults import FaultSettings

            faults = self._settings(s, "faults", FaultSettings)
        else:
            s.used.add("faults")
        if s.has("battery"):
            from sim.sitl.battery import BatterySettings

            battery = self._settings(s, "battery", BatterySettings)
        else:
            s.used.add("battery")
        key_file = key_env = None
        setup = True
        if s.has("signing"):
            g = _Section(self, "sitl.signing", s.raw("signing"))
            if g.has("key_file"):
                key_file = str(self.path_value(g.f("key_file"), g.raw("key_file")))
            else:
                g.used.add("key_file")
            key_env = g.string("key_env")
            setup = g.boolean("setup", True)
            for bad in ("key", "passphrase", "secret"):
                if bad in g.d:
                    raise g.err(
                        bad,
                        "the key never goes in a mission file (it gets copied to the logs); "
                        "use key_file or key_env",
                    )
            g.done()
            if key_file is None and key_env is None:
                raise g.err("key_file", "is required (or key_env): where the signing key is")
        else:
            s.used.add("signing")
        gcs = s.choice("gcs_failsafe", "", GCS_FAILSAFES) or None  # absent: off
        gcs_timeout = s.number("gcs_timeout_s", 5.0, lo=0, hi=3600, lo_open=True)
        s.done()
        return SitlConfig(faults, battery, key_file, key_env, setup, gcs, gcs_timeout)

    def _settings(self, s: _Section, key: str, cls: Any) -> Any:
        v = s.raw(key)
        path = s.f(key)
        if not isinstance(v, dict):
            raise self.err(path, f"must be a mapping of keys to values, got {_show(v)}")
        fields_ = cls.__dataclass_fields__
        for k, x in v.items():
            # the dataclasses check ranges; the types are checked here, from the annotations
            # (yes/no is not a number, "0.2" is not a probability)
            f = fields_.get(k)
            if f is None or x is None:
                continue  # unknown keys: from_dict names them
            kind = str(f.type).replace(" ", "")
            where = _field(path, k)
            if kind.startswith(("float", "int")):
                self.check_number(where, x, None, None)
            elif kind == "bool" and not isinstance(x, bool):
                raise self.err(where, f"must be true or false, got {_show(x)}")
            elif kind == "str" and not isinstance(x, str):
                raise self.err(where, f"must be a string, got {_show(x)}")
            elif kind.startswith("tuple") and not isinstance(x, list):
                raise self.err(where, f"must be a list, got {_show(x)}")
        try:
            return cls.from_dict(v)
        except (ValueError, TypeError) as exc:
            msg = str(exc)
            name, sep, problem = msg.partition(": ")
            if sep and name.isidentifier():
                if "unknown" in problem:
                    known = sorted(f for f in cls.__dataclass_fields__)
                    hint = difflib.get_close_matches(name, known, n=1)
                    extra = f" (did you mean {hint[0]!r}?)" if hint else ""
                    raise self.err(f"{path}.{name}", f"unknown key {name!r}{extra}") from None
                got = f", got {_show(v[name])}" if name in v and "got" not in problem else ""
                raise self.err(f"{path}.{name}", problem + got) from None
            raise self.err(path, msg) from None

    def cross_checks(self, m: Mission) -> None:
        if m.truth is None:
            return
        known = set(m.known_map.obstacles)
        t = m.truth
        if t.picture is not None:
            rows = t.picture.splitlines()
            pats = set(self.picture_cells(rows, "P"))
            for c in sorted(known & pats):
                raise self.err(
                    "known_map",
                    f"cell {list(self.xy(c))} is a known obstacle but the "
                    f"truth has a patient there",
                )
        starts = list(t.starts)
        if t.picture is not None and not starts:
            starts = self.picture_cells(t.picture.splitlines(), "S")
        for c in starts:
            if c in known:
                raise self.err(
                    "known_map",
                    f"cell {list(self.xy(c))} is a known obstacle but it "
                    f"is a start cell of the truth",
                )


# ----------------------------------------------------------------------------------------------
# Truth maps


def _build_truth(m: Mission) -> Any:
    from sim.errors import MapError
    from sim.grid import GridMap

    t = m.truth
    assert t is not None
    a = m.area
    w, h = a.width, a.height
    if t.generate is not None:
        from sim.generator import EnvDistribution

        g = t.generate
        try:
            dist = EnvDistribution(
                width=w,
                height=h,
                n_obstacles=g.obstacles,
                n_patients=g.patients,
                n_starts=g.starts,
                base=g.base,
                dynamic=g.dynamic,
                move_prob=g.move_prob,
                name=m.name,
            )
            gm = dist.sample_seeded(g.seed, g.index)
        except MapError as exc:
            raise user_error(m.source, "truth.generate", str(exc)) from None
        obst, starts, patients = gm.obstacles.copy(), list(gm.starts), list(gm.patients)
        dynamic, move_prob = g.dynamic, (g.move_prob if g.dynamic else 0.0)
        if t.starts:
            starts = list(t.starts)
        for what, cells in (
            ("truth.starts", t.starts),
            ("truth.start", [t.start] if t.start is not None else []),
        ):
            for c in cells:
                if obst[c] or c in patients:
                    raise user_error(
                        m.source,
                        what,
                        f"cell {list(m.cell(c))} is an obstacle or a patient in the generated map",
                    )
        if t.start is not None and t.start not in starts:
            starts.append(t.start)
    else:
        rows = (t.picture or "").splitlines()
        p = _Parser(m.source, Path.cwd())
        p.w, p.h = w, h
        obst = np.zeros(w * h, dtype=np.uint8)
        obst[p.picture_cells(rows, "#")] = 1
        starts = list(t.starts) or p.picture_cells(rows, "S")
        patients = p.picture_cells(rows, "P")
        dynamic, move_prob = t.dynamic, (t.move_prob if t.dynamic else 0.0)
    start = t.start if t.start is not None else starts[0]
    starts = [start] + [c for c in starts if c != start]
    try:
        return GridMap(
            width=w,
            height=h,
            obstacles=obst,
            starts=np.array(starts, dtype=np.int64),
            patients=np.array(patients, dtype=np.int64),
            dynamic=dynamic,
            move_prob=move_prob,
            name=m.name,
        )
    except ValueError as exc:
        raise user_error(m.source, "truth", str(exc)) from None
