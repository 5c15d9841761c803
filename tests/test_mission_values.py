"""Every field of a mission file x every kind of wrong value -> one line naming the file, the
field path and the value (issue 5, item 6: "mission files with every kind of wrong value give
one clear line")."""

from __future__ import annotations

import math

import pytest
import yaml
from test_mission import BASE, _with

from planner.cli import main
from planner.errors import UserError
from planner.mission import parse_mission

# field path -> kind
FIELDS = {
    "area.origin.lat": "number",
    "area.origin.lon": "number",
    "area.origin.alt_m": "number",
    "area.cell_m": "number",
    "area.width": "int",
    "area.height": "int",
    "area.heading_deg": "number",
    "flight.altitude_m": "number",
    "flight.speed_mps": "number",
    "flight.acceptance_m": "number",
    "flight.arrival_timeout_factor": "number",
    "flight.dwell_s": "number",
    "flight.system_id": "int",
    "truth.dynamic": "bool",
    "truth.move_prob": "number",
    "truth.flavour": "choice",
    "truth.mode": "choice",
    "truth.seed": "int",
    "truth.start": "cell",
    "learner.name": "choice",
    "learner.alpha": "number",
    "learner.epsilon": "number",
    "learner.gamma": "number",
    "learner.lambda": "number",
    "learner.traces": "choice",
    "learner.n": "int",
    "learner.planning_steps": "int",
    "learner.q_init": "number",
    "learner.use_sr": "bool",
    "learner.seed": "int",
    "knowledge_base.update": "bool",
    "search.protocol": "choice",
    "search.step_budget": "int",
    "search.strategy": "choice",
    "search.leg_steps": "int",
    "search.expected_patients": "int",
    "safety.geofence_margin_m": "number",
    "safety.max_alt_m": "number",
    "safety.link_loss_action": "choice",
    "safety.link_timeout_s": "number",
    "safety.battery_reserve_pct": "number",
    "safety.end_action": "choice",
    "safety.takeover_wait_s": "number",
    "sitl.faults.loss": "number",
    "sitl.faults.latency_ms": "number",
    "sitl.faults.jitter_ms": "number",
    "sitl.faults.duplicate": "number",
    "sitl.faults.reorder": "number",
    "sitl.faults.drop_len_s": "number",
    "sitl.faults.keep_order": "bool",
    "sitl.faults.directions": "choice",
    "sitl.faults.drops": "pairs",
    "sitl.battery.capacity_m": "number",
    "sitl.battery.hover_s": "number",
    "sitl.battery.start_pct": "number",
    "sitl.battery.failsafe_pct": "number",
    "sitl.signing.setup": "bool",
}

WRONG = {
    "number": ["5 m", True, [1], {"a": 1}, math.nan, math.inf, -1e12],
    "int": ["3", True, 2.5, [1], {"a": 1}, -5, 10**20],
    "bool": ["yes", 1, [True], {"a": 1}],
    "choice": ["nope", 5, True, ["x"]],
    "cell": [[1], "1,1", [1.5, 1], [99, 0], {"x": 1}],
    "pairs": [5, "20,5", [[1]], [[-1, 5]], [[1, 0]]],
}

CASES = [(f, k, v) for f, k in FIELDS.items() for v in WRONG[k]]


def _doc(field: str, value: object) -> dict:
    if field.startswith("knowledge_base."):
        doc = _with("knowledge_base", {"path": "kb.npz"})
        doc["knowledge_base"]["update"] = value
        return doc
    if field.startswith("sitl.signing."):
        doc = _with("sitl.signing", {"key_env": "QUAKE_TEST_KEY"})
        doc["sitl"]["signing"][field.rsplit(".", 1)[1]] = value
        return doc
    return _with(field, value)


@pytest.mark.parametrize("field,kind,value", CASES, ids=[f"{f}={v!r}"[:60] for f, _k, v in CASES])
def test_every_wrong_value_is_one_line(field: str, kind: str, value: object) -> None:
    text = yaml.safe_dump(_doc(field, value), sort_keys=False)
    with pytest.raises(UserError) as ei:
        parse_mission(text, source="site.yaml")
    msg = str(ei.value)
    assert "\n" not in msg
    assert msg.startswith(f"site.yaml: {field}"), msg
    assert len(msg) < 300


def test_the_base_mission_is_fine() -> None:
    # the table above only means something if the unchanged mission is valid
    m = parse_mission(yaml.safe_dump(BASE, sort_keys=False), source="site.yaml")
    assert m.learner.name == "explorer"  # the flights' default learner (issue 8)


def test_sitl_section_reaches_the_mock_settings() -> None:
    doc = _with(
        "sitl",
        {
            "faults": {"loss": 0.2, "latency_ms": 50, "jitter_ms": 30, "drops": [[20, 5]]},
            "battery": {"capacity_m": 2000, "failsafe_pct": 10},
            "signing": {"key_env": "QUAKE_TEST_KEY"},
        },
    )
    m = parse_mission(yaml.safe_dump(doc, sort_keys=False), source="site.yaml")
    assert m.sitl.faults.loss == 0.2 and m.sitl.faults.drops == ((20.0, 5.0),)
    assert m.sitl.battery.capacity_m == 2000 and m.sitl.signing
    for key in ("key", "passphrase"):
        bad = _with("sitl.signing", {key: "hunter2"})
        with pytest.raises(UserError, match="never goes in a mission"):
            parse_mission(yaml.safe_dump(bad), source="site.yaml")


@pytest.mark.parametrize(
    "field,value",
    [("flight.speed_mps", "fast"), ("sitl.faults.loss", 2), ("learner.name", "sarsa")],
)
def test_cli_prints_one_line(tmp_path, capsys: pytest.CaptureFixture[str], field, value) -> None:
    p = tmp_path / "m.yaml"
    p.write_text(yaml.safe_dump(_doc(field, value), sort_keys=False))
    assert main(["fly", "--mission", str(p), "--quiet"]) == 2
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"planner: error: {p}: {field}: "), lines
