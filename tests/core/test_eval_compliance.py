"""core/eval/compliance.py: the compliance the poses contain, from the true geometry and
contact labels, recovered from exact deflected data to 1e-9 (relative)."""

from __future__ import annotations

import numpy as np
from test_refine import GEOMETRY  # tests/core/test_refine.py
from test_refine_compliance import CT, C, _deflected

from propid.core.eval.compliance import data_compliance
from propid.core.stream.raw import CONTACT_BITS


def _labelled(varying: bool) -> tuple[np.ndarray, np.ndarray]:
    data = _deflected(varying)
    rows = np.concatenate([d[:, :8] for d in data.values()])
    masks = np.concatenate([np.full(len(d), CONTACT_BITS[c]) for c, d in data.items()])
    return rows, masks


def test_exact_deflected_poses_give_the_compliance_to_1e9() -> None:
    rows, masks = _labelled(True)
    got = data_compliance(rows, masks, GEOMETRY.as_properties(), smoothing=0)
    assert got is not None
    assert abs(got[0] / C - 1.0) < 1e-9 and abs(got[1] / CT - 1.0) < 1e-9


def test_the_wrong_geometry_gives_another_compliance() -> None:
    rows, masks = _labelled(True)
    p = dict(GEOMETRY.as_properties())
    p["peg_width"] += 1e-3
    got = data_compliance(rows, masks, p, smoothing=0)
    assert got is not None and abs(got[0] - C) + abs(got[1] - CT) > 1e-6


def test_no_labelled_contact_gives_none() -> None:
    rows, masks = _labelled(True)
    assert data_compliance(rows[:5], masks[:5], GEOMETRY.as_properties()) is None
