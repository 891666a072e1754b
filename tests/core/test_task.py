"""Task decomposition files: the packaged one loads; malformed ones are refused by entry."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import pytest

from propid.core.errors import TaskFileError
from propid.core.model.properties import SUBTASKS, Contact
from propid.core.model.task import load_task

SCHEMA = Path(__file__).resolve().parents[2] / "schemas" / "task.schema.json"

GOOD = """
name = "t"
[[subtask]]
name = "carry"
contacts = []
estimates = []
[[subtask]]
name = "slide"
contacts = ["corner_on_table"]
estimates = ["table_slope", "table_offset", "peg_width", "peg_length"]
[[subtask]]
name = "insert_one"
contacts = ["hole_corner_on_peg_side"]
estimates = ["hole_corner_x", "hole_corner_y"]
"""


def test_packaged_task_matches_model_md() -> None:
    t = load_task(None)
    assert t.names() == SUBTASKS
    assert t.subtasks[1].fitted == (Contact.CORNER_ON_TABLE,)
    assert t.subtasks[3].fitted == (Contact.PEG_CORNER_ON_RIGHT_WALL,)
    assert t.subtasks[3].checked == (Contact.HOLE_CORNER_ON_PEG_SIDE,)
    assert t.subtasks[4].estimates == ("hole_depth",)
    assert t.subtasks[5].fitted == () and len(t.subtasks[5].checked) == 2
    d = t.to_dict()
    json.dumps(d)
    assert [s["index"] for s in d["subtask"]] == list(range(1, 8))


def test_task_to_dict_validates_against_schema() -> None:
    d = load_task(None).to_dict()
    for s in d["subtask"]:
        del s["index"]
    jsonschema.Draft202012Validator(json.loads(SCHEMA.read_text())).validate(d)


def test_another_task_loads(tmp_path: Path) -> None:
    p = tmp_path / "t.toml"
    p.write_text(GOOD)
    assert load_task(p).names() == ("carry", "slide", "insert_one")


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        (GOOD.replace('"corner_on_table"', '"corner_on_tabel"'), "subtask[1].contacts[0]"),
        (GOOD.replace('"peg_length"]', '"peg_lenght"]'), "subtask[1].estimates[3]"),
        (GOOD.replace('name = "t"\n', ""), "<top level>"),
        (GOOD.replace(', "peg_length"]', "]"), "also estimates ['peg_length']"),
        (GOOD.replace('name = "insert_one"', 'name = "slide"'), "duplicate subtask name"),
        (GOOD + "bogus = 1\n", "subtask[2]"),
        (
            GOOD.replace('[[subtask]]\nname = "slide"', '[[subtask]]\nname = "slide"\nx = 1'),
            "subtask[1]",
        ),  # fmt: skip
        (
            GOOD + '[[subtask]]\nname = "w"\ncontacts = []\nestimates = ["hole_depth"]\n',
            "without any contact",
        ),  # fmt: skip
        ("name = 3", "name"),
        ("this is [ not toml", "not valid TOML"),
    ],
)
def test_malformed_task_names_the_entry(tmp_path: Path, text: str, needle: str) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(TaskFileError) as err:
        load_task(p)
    assert needle in str(err.value)
    assert str(p) in str(err.value)


def test_needs_must_be_estimated_earlier(tmp_path: Path) -> None:
    swapped = GOOD.replace('"hole_corner_on_peg_side"', "PLACE").replace(
        '"corner_on_table"', '"hole_corner_on_peg_side"'
    )
    swapped = swapped.replace("PLACE", '"corner_on_table"')
    swapped = swapped.replace(
        'estimates = ["table_slope", "table_offset", "peg_width", "peg_length"]', "TMP"
    )
    swapped = swapped.replace('estimates = ["hole_corner_x", "hole_corner_y"]', "TMP2")
    swapped = swapped.replace("TMP2", 'estimates = ["table_slope", "table_offset", "peg_width",'
                              ' "peg_length"]')  # fmt: skip
    swapped = swapped.replace("TMP", 'estimates = ["hole_corner_x", "hole_corner_y"]')
    p = tmp_path / "order.toml"
    p.write_text(swapped)
    with pytest.raises(TaskFileError, match=r"subtask\[1\].*needs \['peg_width'\]"):
        load_task(p)


def test_checked_contact_needs_known_properties(tmp_path: Path) -> None:
    text = GOOD + (
        '[[subtask]]\nname = "seat"\ncontacts = ["peg_corner_on_bottom"]\nestimates = []\n'
    )
    p = tmp_path / "c.toml"
    p.write_text(text)
    with pytest.raises(TaskFileError, match=r"subtask\[3\].*hole_depth"):
        load_task(p)


def test_missing_file() -> None:
    with pytest.raises(TaskFileError, match="cannot read"):
        load_task("/nonexistent/task.toml")
