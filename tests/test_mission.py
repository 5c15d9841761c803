"""Mission files: every shipped mission loads; every kind of mistake gives one line naming the
file, the field and the bad value, and exit code 2 through the CLI."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from planner.cli import main
from planner.errors import UserError
from planner.mission import load_mission, parse_mission

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = sorted((ROOT / "missions").glob("*.yaml"))

PICTURE = """\
....P
.##..
.#...
S...."""

BASE = {
    "name": "tiny",
    "area": {
        "origin": {"lat": 36.2, "lon": 36.16, "alt_m": 90},
        "cell_m": 10,
        "width": 5,
        "height": 4,
    },
    "flight": {"altitude_m": 15, "speed_mps": 5},
    "truth": {"picture": PICTURE},
    "learner": {"seed": 3},
    "search": {"step_budget": 100},
    "safety": {"max_alt_m": 60},
}


def _write(tmp_path: Path, doc: object, name: str = "m.yaml") -> Path:
    p = tmp_path / name
    p.write_text(doc if isinstance(doc, str) else yaml.safe_dump(doc, sort_keys=False))
    return p


def _with(path: str, value: object) -> dict:
    """A deep copy of BASE with ``path`` (dotted) set to ``value`` (``DEL`` removes it)."""
    doc = yaml.safe_load(yaml.safe_dump(BASE))
    *head, last = path.split(".")
    d = doc
    for k in head:
        d = d.setdefault(k, {})
    if value is DEL:
        d.pop(last, None)
    else:
        d[last] = value
    return doc


DEL = object()


@pytest.mark.parametrize("path", MISSIONS, ids=lambda p: p.name)
def test_shipped_missions_load(path: Path) -> None:
    m = load_mission(path)
    g = m.truth_map()
    assert (g.width, g.height) == (m.area.width, m.area.height)
    assert len(g.patients) >= 1 and len(g.starts) >= 1
    assert m.expected_patients() == len(g.patients)
    assert m.kb_path is not None and m.kb_path.is_absolute()
    assert m.kb_path.parent == path.parent / "kb"  # relative to the mission file
    ko = m.known_obstacles().astype(bool)
    assert g.obstacles[ko].all()  # what is known is true
    assert not g.obstacles[g.starts[0]]
    assert m.to_dict()["area"]["width"] == m.area.width


def test_quake_a_is_the_paper_setting() -> None:
    m = load_mission(ROOT / "missions" / "quake_a.yaml")
    g = m.truth_map()
    assert (g.width, g.height, int(g.obstacles.sum()), len(g.patients)) == (20, 20, 100, 3)
    assert g.cell(int(g.starts[0])) == (1, 1)
    assert m.truth is not None and m.truth.picture is not None  # frozen picture inline
    assert m.search.protocol == "mission" and m.search.strategy == "depth_first"


def test_dynamic_and_large() -> None:
    d = load_mission(ROOT / "missions" / "quake_dynamic.yaml").truth_map()
    assert d.dynamic and int(d.obstacles.sum()) == 50 and d.move_prob > 0
    big = load_mission(ROOT / "missions" / "quake_large.yaml")
    assert big.area.width * big.area.height >= 3600


def test_picture_orientation_and_defaults(tmp_path: Path) -> None:
    m = load_mission(_write(tmp_path, BASE))
    g = m.truth_map()
    assert g.cell(int(g.starts[0])) == (0, 0)  # bottom-left 'S'
    assert [g.cell(int(p)) for p in g.patients] == [(4, 3)]  # top-right 'P'
    assert g.is_obstacle(1, 2) and g.is_obstacle(2, 2) and g.is_obstacle(1, 1)
    assert m.search.protocol == "mission" and m.safety.end_action == "rtl"
    assert m.safety.takeover_wait_s == 120.0
    assert m.learner.alpha == 0.05 and m.learner.lam == 0.9
    assert m.flight.arrival_timeout_s(m.area.cell_m) == pytest.approx(3 * 10 / 5 + 0.5)
    assert m.kb_path is None


def test_truth_file_relative_to_mission(tmp_path: Path) -> None:
    (tmp_path / "maps").mkdir()
    (tmp_path / "maps" / "t.txt").write_text(PICTURE + "\n")
    doc = _with("truth", {"file": "maps/t.txt", "start": [0, 0]})
    doc["knowledge_base"] = "kb.npz"
    m = load_mission(_write(tmp_path, doc))
    assert m.truth_map().cell(int(m.truth_map().patients[0])) == (4, 3)
    assert m.kb_path == tmp_path / "kb.npz"


def test_generate_and_known_picture(tmp_path: Path) -> None:
    doc = _with("area.width", 20)
    doc["area"]["height"] = 20
    doc["truth"] = {
        "generate": {"seed": 1, "obstacles": 40, "patients": 2, "dynamic": True, "move_prob": 0.2},
        "start": [1, 2],
    }
    doc["known_map"] = {"obstacles": [[19, 19]]}
    m = load_mission(_write(tmp_path, doc))
    g = m.truth_map()
    assert g.dynamic and g.move_prob == 0.2 and len(g.patients) == 2
    assert g.cell(int(g.starts[0])) == (1, 2)
    assert m.known_obstacles()[19 * 20 + 19] == 1
    again = load_mission(_write(tmp_path, doc, "again.yaml")).truth_map()
    assert np.array_equal(g.obstacles, again.obstacles)  # seeded: the same map


BAD = [
    # (description, mutation path, value, expected field, expected fragment of the value/problem)
    ("typo at top", "fligth", {"altitude_m": 3}, "fligth", "did you mean 'flight'"),
    ("typo in section", "flight.altitud_m", 12, "flight.altitud_m", "did you mean 'altitude_m'"),
    ("negative altitude", "flight.altitude_m", -3, "flight.altitude_m", "-3"),
    ("zero speed", "flight.speed_mps", 0, "flight.speed_mps", "got 0"),
    ("string number", "flight.speed_mps", "5 m/s", "flight.speed_mps", "'5 m/s'"),
    ("bool number", "flight.dwell_s", True, "flight.dwell_s", "True"),
    ("nan", "flight.dwell_s", float("nan"), "flight.dwell_s", "nan"),
    ("acceptance too big", "flight.acceptance_m", 6, "flight.acceptance_m", "got 6"),
    (
        "timeout factor",
        "flight.arrival_timeout_factor",
        0.5,
        "flight.arrival_timeout_factor",
        "0.5",
    ),
    ("system id", "flight.system_id", 0, "flight.system_id", "got 0"),
    ("lat", "area.origin.lat", 91, "area.origin.lat", "got 91"),
    ("lon", "area.origin.lon", -181.5, "area.origin.lon", "-181.5"),
    ("missing lat", "area.origin.lat", DEL, "area.origin.lat", "required"),
    ("cell size", "area.cell_m", 0, "area.cell_m", "got 0"),
    ("width float", "area.width", 5.5, "area.width", "5.5"),
    ("heading", "area.heading_deg", 400, "area.heading_deg", "400"),
    ("no area", "area", DEL, "area", "required"),
    ("alpha", "learner.alpha", 1.5, "learner.alpha", "1.5"),
    ("epsilon", "learner.epsilon", -0.1, "learner.epsilon", "-0.1"),
    ("gamma", "learner.gamma", 1.0, "learner.gamma", "got 1.0"),
    ("lambda", "learner.lambda", 2, "learner.lambda", "got 2"),
    ("learner name", "learner.name", "sarsa", "learner.name", "'sarsa'"),
    ("traces", "learner.traces", "dutch", "learner.traces", "'dutch'"),
    ("seed", "learner.seed", -1, "learner.seed", "-1"),
    ("protocol", "search.protocol", "rescue", "search.protocol", "'rescue'"),
    ("strategy", "search.strategy", "random", "search.strategy", "'random'"),
    ("budget", "search.step_budget", 0, "search.step_budget", "got 0"),
    ("link loss", "safety.link_loss_action", "panic", "safety.link_loss_action", "'panic'"),
    ("end action", "safety.end_action", "hold", "safety.end_action", "'hold'"),
    ("reserve", "safety.battery_reserve_pct", 100, "safety.battery_reserve_pct", "got 100"),
    ("max alt below altitude", "safety.max_alt_m", 10, "safety.max_alt_m", "got 10"),
    ("link timeout", "safety.link_timeout_s", 0, "safety.link_timeout_s", "got 0"),
    ("takeover wait", "safety.takeover_wait_s", -5, "safety.takeover_wait_s", "got -5"),
    ("takeover wait text", "safety.takeover_wait_s", "2 min", "safety.takeover_wait_s", "2 min"),
    ("margin", "safety.geofence_margin_m", -1, "safety.geofence_margin_m", "-1"),
    ("flavour", "truth.flavour", "inav", "truth.flavour", "'inav'"),
    ("mode", "truth.mode", "fast", "truth.mode", "'fast'"),
    ("start off grid", "truth.start", [9, 0], "truth.start", "[9, 0]"),
    ("start not a start", "truth.start", [2, 0], "truth.start", "[2, 0]"),
    ("start not a pair", "truth.start", [1], "truth.start", "[1]"),
    ("start in obstacle", "truth.starts", [[1, 1]], "truth.starts[0]", "[1, 1]"),
    ("bad picture char", "truth.picture", PICTURE.replace("P", "X"), "truth.picture", "'X'"),
    (
        "short picture row",
        "truth.picture",
        PICTURE.replace("S....", "S..."),
        "truth.picture",
        "row 4 has 4",
    ),
    ("picture no start", "truth.picture", PICTURE.replace("S", "."), "truth.picture", "'S'"),
    ("two truths", "truth.generate", {"seed": 1}, "truth", "picture and generate"),
    ("missing file", "truth", {"file": "nope.txt"}, "truth.file", "nope.txt"),
    (
        "generate too dense",
        "truth",
        {"generate": {"obstacles": 19}},
        "truth.generate.obstacles",
        "do not fit",
    ),
    (
        "known obstacle off grid",
        "known_map.obstacles",
        [[0, 9]],
        "known_map.obstacles[0]",
        "[0, 9]",
    ),
    ("known patient", "known_map.picture", PICTURE, "known_map.picture", "'P'"),
    ("known on start", "known_map.obstacles", [[0, 0]], "known_map", "[0, 0]"),
    ("kb not a path", "knowledge_base", 5, "knowledge_base", "5"),
    ("kb typo", "knowledge_base.pth", "x.npz", "knowledge_base.pth", "did you mean 'path'"),
    ("section not a mapping", "safety", [1, 2], "safety", "[1, 2]"),
    (
        "leg longer than budget",
        "search",
        {"strategy": "breadth_first", "leg_steps": 500, "step_budget": 100},
        "search.leg_steps",
        "500",
    ),
    ("version", "version", 2, "version", "got 2"),
]


def _run_cli(path: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, list[str]]:
    rc = main(["fly", "--mission", str(path), "--quiet"])
    err = capsys.readouterr().err
    return rc, [ln for ln in err.splitlines() if ln.strip()]


@pytest.mark.parametrize("case", BAD, ids=[c[0] for c in BAD])
def test_bad_mission_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str], case) -> None:
    _, path_, value, field, fragment = case
    f = _write(tmp_path, _with(path_, value))
    rc, lines = _run_cli(f, capsys)
    assert rc == 2
    assert len(lines) == 1, lines
    line = lines[0]
    assert line.startswith(f"planner: error: {f}: {field}: "), line
    assert fragment in line, line


@pytest.mark.parametrize(
    "text, where",
    [
        ("area: [1, 2\n", "line"),  # broken YAML: the position is the field
        ("flight:\n  altitude_m: 5\n  altitude_m: 6\n", "duplicate key 'altitude_m'"),
        ("", "empty"),
        ("- 1\n- 2\n", "mapping"),
        (
            "area: {origin: {lat: 1, lon: 2}, cell_m: 1, width: 2, height: 1}\n"
            "truth: {picture: 'S.'}\nlearner: {alpha: .nan}\n",
            "learner.alpha",
        ),
    ],
)
def test_bad_yaml_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, where: str
) -> None:
    f = _write(tmp_path, text)
    rc, lines = _run_cli(f, capsys)
    assert rc == 2 and len(lines) == 1, lines
    assert str(f) in lines[0] and where in lines[0], lines[0]


# fuzz/crashes reproducers (found by the fuzzer, fixed): odd keys are one line naming where
ODD_KEYS = [
    ("? {a: 1}\n: 2\n", "mission: keys must be text, got a mapping (line 1)"),
    (  # fuzzed: `? ` in front of a section makes the section a key
        "?           # what the built-in mock flies in\n  picture: |\n    #..#\n    ...*..#\n",
        "mission: keys must be text, got a mapping (line 2)",
    ),
    ("area:\n  ? [1, 2]\n  : 3\n", "area: keys must be text, got a list (line 2)"),
    (
        "area:\n  origin: {lat: 1, lon: 2, 7: 3}\n",
        "area.origin: keys must be text, got 7 (quote it)",
    ),
    ("yes: 1\n", "mission: keys must be text, got True (quote it)"),
    (
        'area:\n  origin: {lat: 36.2, lon: 36.1, "alt\\nm": 90}\n',
        r"area.origin.'alt\nm': unknown key 'alt\nm' (did you mean 'alt_m'?)",
    ),
    (  # fuzzed: a plain multi-line flow key folds to a key with a newline
        "area:\n  origin: {lat: 36.2040, lon: 35.1630, akt_m:s st legs.\n\nare 92.0}\n",
        r"area.origin.'akt_m:s st legs.\nare 92.0': unknown key",
    ),
    ('area:\n  origin: {lat: 1, lon: 2, "al\\tt\\u0007": 3}\n', r"area.origin.'al\tt\x07'"),
    (
        "area: {origin: {lat: 1, lon: 2}, cell_m: 1, width: 2, height: 1}\n"
        "truth: {picture: 'S.'}\nlearner: {\"al\\npha\": 0.1}\n",
        r"learner.'al\npha'",
    ),
]


@pytest.mark.parametrize("text, want", ODD_KEYS, ids=[f"odd-key-{i}" for i in range(len(ODD_KEYS))])
def test_odd_keys_are_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, want: str
) -> None:
    f = _write(tmp_path, text)
    rc, lines = _run_cli(f, capsys)
    assert rc == 2 and len(lines) == 1, lines
    assert lines[0].startswith(f"planner: error: {f}: "), lines[0]
    assert want in lines[0], lines[0]
    with pytest.raises(UserError) as ei:  # the same through the API, no traceback
        parse_mission(text, source="m.yaml")
    assert "\n" not in str(ei.value) and str(ei.value).startswith("m.yaml: ")


def test_missing_mission_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc, lines = _run_cli(tmp_path / "none.yaml", capsys)
    assert rc == 2 and len(lines) == 1 and "none.yaml" in lines[0] and "no such file" in lines[0]


def test_parse_mission_api() -> None:
    with pytest.raises(UserError, match=r"^<m>: search\.step_budget: "):
        parse_mission(yaml.safe_dump(_with("search.step_budget", -5)), source="<m>")
