"""core/model/scene.py: the drawn geometry is the model's, exactly; the message validates."""

from __future__ import annotations

import math

import jsonschema
import pytest

from propid.core.model.scene import hole_outline, peg_outline, scene_update
from propid.schemas import load_schema

REF = {"peg_width": 0.0127, "peg_length": 0.0525, "table_slope": 0.0, "table_offset": -0.08,
       "hole_corner_x": 0.053, "hole_corner_y": -0.08, "hole_right_wall": 0.08,
       "hole_depth": 0.025}  # fmt: skip


def test_peg_outline_hangs_down_and_rotates_about_the_tip() -> None:
    assert peg_outline(0.01, 0.05, 1.0, 2.0, 0.0) == [
        (0.995, 2.0), (1.005, 2.0), (1.005, 1.95), (0.995, 1.95)
    ]  # fmt: skip
    # θ = 90°: the bottom swings to +x (docs/model.md: θ > 0 swings the bottom right)
    pts = peg_outline(0.01, 0.05, 0.0, 0.0, math.pi / 2)
    assert pts[2] == pytest.approx((0.05, 0.005), abs=1e-15)


def test_hole_outline_level_table() -> None:
    got = [c for point in hole_outline(REF) for c in point]
    want = [0.053, -0.08, 0.053, -0.105, 0.08, -0.105, 0.08, -0.08]
    assert got == pytest.approx(want, abs=1e-15)


def test_hole_outline_sloped_table_walls_perpendicular() -> None:
    p = dict(REF, table_slope=0.1, hole_corner_y=0.1 * 0.053 - 0.08)
    hl, hl_bottom, hr_bottom, hr = hole_outline(p)
    m = p["table_slope"]
    assert hr[1] == pytest.approx(m * hr[0] + p["table_offset"], abs=1e-15)  # H_r on the table
    assert hr[0] + m * hr[1] == pytest.approx(p["hole_right_wall"], abs=1e-15)  # on x + M y = ρ
    wall = (hl_bottom[0] - hl[0], hl_bottom[1] - hl[1])
    assert wall[0] * 1 + wall[1] * m == pytest.approx(0, abs=1e-15)  # ⟂ to the table
    assert math.hypot(*wall) == pytest.approx(p["hole_depth"], abs=1e-15)


def test_scene_validates_and_grows_with_the_estimates() -> None:
    v = jsonschema.Draft202012Validator(load_schema("foxglove.SceneUpdate"))
    empty = scene_update({}, None, 0)
    assert empty == {"deletions": [], "entities": []}
    tip_only = scene_update({}, (0.0, 0.0, 0.0), 1_500_000_001)
    v.validate(tip_only)
    assert [e["id"] for e in tip_only["entities"]] == ["peg"]
    assert tip_only["entities"][0]["lines"] == []
    assert tip_only["entities"][0]["timestamp"] == {"sec": 1, "nsec": 500_000_001}
    full = scene_update(REF, (0.06, -0.07, 0.0), 0)
    v.validate(full)
    ids = {e["id"]: e for e in full["entities"]}
    assert set(ids) == {"hole", "table", "peg"}
    table = ids["table"]["lines"]
    assert len(table) == 2  # the surface either side of the hole
    assert table[0]["points"][-1] == {"x": 0.053, "y": -0.08, "z": 0.0}
    peg = ids["peg"]["lines"][0]["points"]
    assert peg[2] == pytest.approx({"x": 0.06 + 0.0127 / 2, "y": -0.07 - 0.0525, "z": 0.0})
