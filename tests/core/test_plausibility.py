"""The plausibility gate (core/ident/plausibility.py): implausible transitions are refused."""

from __future__ import annotations

import dataclasses

from propid.core.ident.config import SegmenterConfig
from propid.core.ident.plausibility import implausible
from propid.core.ident.segmenter import Segmenter
from propid.core.model.properties import REFERENCE_GEOMETRY
from propid.core.sim.kinematic import KinematicConfig, kinematic_trial

G = REFERENCE_GEOMETRY.as_properties()
TABLE = {k: G[k] for k in ("table_slope", "table_offset", "peg_width", "peg_length")}


def test_each_rule_refuses_what_contradicts_the_known_and_skips_the_unknown() -> None:
    corner = {"hole_corner_x": G["hole_corner_x"], "hole_corner_y": G["hole_corner_y"]}
    assert implausible(corner, TABLE, 0.003) is None
    off = {**corner, "hole_corner_y": corner["hole_corner_y"] + 0.004}
    assert implausible(off, TABLE, 0.003) == "hole corner off the table line"
    assert implausible(off, TABLE, 0.005) is None
    assert implausible(off, {}, 0.003) is None  # the table not known yet: no check
    known = {**TABLE, **corner}
    narrow = {"hole_right_wall": G["hole_corner_x"] + 0.5 * G["peg_width"]}
    assert implausible(narrow, known, 0.003) == "hole narrower than the peg"
    assert implausible({"hole_right_wall": G["hole_right_wall"]}, known, 0.003) is None
    for depth, ok in ((G["hole_depth"], True), (-0.001, False), (G["peg_length"] + 0.01, False)):
        got = implausible({"hole_depth": depth}, known, 0.003)
        assert (got is None) == ok and (ok or got == "depth not within the peg's length")


def test_a_corner_far_off_the_table_is_refused_and_the_refusals_are_counted() -> None:
    """The 1-contact insertion's data shifted 30 mm up: its window fits put the hole corner
    30 mm above the table. With the gate the transition is refused while they do (counted
    in the state) and taken on the later, plausible windows, so the corner is estimated on
    the table; without it the corner comes out far off."""
    tr = kinematic_trial(KinematicConfig(seed=3, noise=False))
    shifted = [
        dataclasses.replace(s, y=s.y + 0.03) if lab == 3 else s
        for s, lab in zip(tr.samples, tr.subtask, strict=True)
    ]
    runs = {}
    for on in (True, False):
        seg = Segmenter(None, SegmenterConfig(plausibility=on), details=False)
        for s in shifted:
            seg.step(s)
        beta = seg.estimates().properties["hole_corner_y"].value
        runs[on] = (abs(beta - G["hole_corner_y"]), dict(seg.refusals))
    assert runs[True][0] < 1e-3 < 0.01 < runs[False][0]
    assert set(runs[True][1]) == {"hole corner off the table line"}
    assert runs[True][1]["hole corner off the table line"] > 0
    assert runs[False][1] == {}
    seg = Segmenter(details=False)
    states = [seg.update(s) for s in shifted]
    assert states[-1].to_dict()["refused_transitions"] == runs[True][1]
