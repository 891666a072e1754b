"""Each named operator style (core/sim/styles.py) produces its expected subtask sequence in
the simulator's truth labels, and the segmenter's intervals follow it; where today's
segmenter does not, the case is a strict xfail recording what it does (issue 9)."""

from __future__ import annotations

import numpy as np
import pytest

from propid.core.ident.identify import identify
from propid.core.sim.styles import STYLE_NAMES, style_trial
from propid.core.sim.trial import run_trial
from propid.core.stream.decimate import Decimator

pytestmark = pytest.mark.slow

ALL = [1, 2, 3, 4, 5, 6, 7]
#: Style → the generator's expected subtask sequence (a retry slides again: 2, 3 twice).
EXPECTED = {name: ALL for name in STYLE_NAMES} | {"retry": [1, 2, 3, 2, 3, 4, 5, 6, 7]}
#: What today's segmenter does where it misses (the lead works on the segmenter).
TODAY = {
    # 1–2° of rocking leaves w and L undetermined by the slide alone (−b cos θ is nearly the
    # intercept): the slide's estimate is never excited enough to substitute, so it stays.
    "weak_rocking": [1, 2],
    # the peg lifted 5 mm for 1.4 s after 0.36 s tipped into the hole (shorter than a
    # window): the segmenter sees carry, then a second approach; the generator's label holds 3
    "retry": [1, 2, 1, 2, 3, 4, 5, 6, 7],
}


def _run(name: str) -> tuple[list[int], list[int]]:
    dec = Decimator()
    samples, labels = [], []
    for raw, truth in run_trial(style_trial(name)):
        samples.extend(dec.update(raw))
        labels.append(truth.subtask)
    lab = np.concatenate(labels)
    seq = [int(lab[0])] + [int(b) for a, b in zip(lab[:-1], lab[1:], strict=True) if a != b]
    return seq, [iv.subtask for iv in identify(samples).intervals]


@pytest.fixture(scope="module")
def runs() -> dict[str, tuple[list[int], list[int]]]:
    return {name: _run(name) for name in STYLE_NAMES}


@pytest.mark.parametrize("name", STYLE_NAMES)
def test_generator_produces_the_style_sequence(name: str, runs: dict) -> None:
    assert runs[name][0] == EXPECTED[name]


@pytest.mark.parametrize(
    "name",
    [
        pytest.param(n, marks=pytest.mark.xfail(strict=True, reason=f"today: {TODAY[n]}"))
        if n in TODAY
        else n
        for n in STYLE_NAMES
    ],
)
def test_segmenter_follows_the_style(name: str, runs: dict) -> None:
    truth, seg = runs[name]
    if name in TODAY:
        assert seg == TODAY[name]  # recorded; the xfail below says it is not yet right
        pytest.fail(f"segmenter {seg} against the truth {truth}")
    assert seg == truth


def test_unknown_style_names_the_known_ones() -> None:
    with pytest.raises(KeyError, match="slide_seat"):
        style_trial("wobble")
