"""Text pictures: orientation, round trip, clear errors with line and column."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sim.errors import MapError
from sim.generator import map_hash, paper_distribution
from sim.textmap import format_map, load_map, parse_map, save_map

MAPS = Path(__file__).resolve().parent.parent / "missions" / "maps"

PICTURE = """
....P
.##..
.#...
S....
"""


def test_top_row_is_north():
    m = parse_map(PICTURE)
    assert (m.width, m.height) == (5, 4)
    assert [m.cell(int(s)) for s in m.starts] == [(0, 0)]
    assert [m.cell(int(s)) for s in m.patients] == [(4, 3)]
    assert m.is_obstacle(1, 2) and m.is_obstacle(2, 2) and m.is_obstacle(1, 1)
    assert not m.is_obstacle(2, 1)
    assert m.name == "<string>"


def test_round_trip_text():
    m = parse_map(PICTURE)
    assert format_map(m) == PICTURE.lstrip("\n")
    assert map_hash(parse_map(format_map(m))) == map_hash(m)


def test_round_trip_generated_map(tmp_path):
    m = paper_distribution().sample_seeded(11, 4)
    p = tmp_path / "m.txt"
    save_map(m, p)
    back = load_map(p)
    np.testing.assert_array_equal(back.obstacles, m.obstacles)
    np.testing.assert_array_equal(back.starts, m.starts)
    np.testing.assert_array_equal(back.patients, m.patients)
    assert map_hash(back) == map_hash(m)
    assert back.name == "m"


def test_drone_drawn_and_rejected_on_parse():
    m = parse_map(PICTURE)
    pic = format_map(m, drone=(2, 1))
    assert pic.splitlines()[2] == ".#D.."
    assert format_map(m, drone=m.state(2, 1)) == pic
    with pytest.raises(MapError, match="drone is not part of a map"):
        parse_map(pic)


def test_bad_character_names_source_line_column():
    with pytest.raises(MapError) as ei:
        parse_map("\n..S\n.x.\n", source="area.txt")
    assert str(ei.value).startswith("area.txt:3:2: unexpected character 'x'")


def test_ragged_rows():
    with pytest.raises(MapError, match=r"pic:3: row has 2 cells, expected 3 \(as on line 1\)"):
        parse_map("S..\n...\n..\n", source="pic")


def test_no_start_and_empty_and_blank_inside():
    with pytest.raises(MapError, match="no start cell"):
        parse_map("..P\n...\n")
    with pytest.raises(MapError, match="empty map"):
        parse_map("\n  \n")
    with pytest.raises(MapError, match=r"<string>:2: blank line inside"):
        parse_map("S..\n\n...\n")


def test_trailing_spaces_and_crlf_ok():
    m = parse_map("S.P  \r\n.#.\r\n")
    assert (m.width, m.height) == (3, 2)


def test_load_errors(tmp_path):
    with pytest.raises(MapError, match="cannot read map file"):
        load_map(tmp_path / "missing.txt")
    bad = tmp_path / "bad.txt"
    bad.write_bytes(b"S.\xff\n")
    with pytest.raises(MapError, match="not a UTF-8"):
        load_map(bad)


def test_dynamic_options():
    m = parse_map(PICTURE, dynamic=True, move_prob=0.3)
    assert m.dynamic and m.move_prob == 0.3


@pytest.mark.parametrize("name", ["small_demo.txt", "rubble_20.txt"])
def test_shipped_maps_load(name):
    m = load_map(MAPS / name)
    assert len(m.starts) == 5 and len(m.patients) >= 1
    assert format_map(m) == (MAPS / name).read_text()


def test_dynamic_default_move_prob_and_bad():
    assert parse_map(PICTURE, dynamic=True).move_prob == 0.1
    assert parse_map(PICTURE).move_prob == 0.0
    with pytest.raises(MapError, match="move_prob"):
        parse_map(PICTURE, dynamic=True, move_prob=2.0)
