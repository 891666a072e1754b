"""Each named operator style (core/sim/styles.py) produces its expected subtask sequence in
the simulator's truth labels, and the segmenter's intervals follow it as far as a window
test can resolve it (``resolvable``); where today's segmenter does not, the case is a strict
xfail recording what it does (issue 9)."""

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
#: The resolvable sequence where it differs from the generator's: the retry's peg tips into
#: the hole for 0.36 s (under a window), then is lifted 5 mm for 1.4 s (carry: the
#: generator's label holds 3, the operator's intent) and slides again.
RESOLVABLE = {"retry": [1, 2, 1, 2, 3, 4, 5, 6, 7]}
#: What today's segmenter does where it misses.
TODAY: dict[str, list[int]] = {}


#: Control steps per 50 Hz sample, and the segmenter's resolution: a subtask shorter than
#: its window (30 samples) cannot pass a window test; no contact for its lift-off run
#: (25 samples) in a contact subtask is carry (docs/segmenter.md).
_STEPS = 200
_WINDOW_STEPS = 30 * _STEPS
_LIFTOFF_STEPS = 25 * _STEPS


def _sequence(lab: np.ndarray) -> list[int]:
    return [int(lab[0])] + [int(b) for a, b in zip(lab[:-1], lab[1:], strict=True) if a != b]


def _runs(lab: np.ndarray) -> list[tuple[int, int, int]]:
    """(label, start, end) runs of a per-step label array."""
    cut = np.flatnonzero(np.diff(lab)) + 1
    starts = np.concatenate(([0], cut))
    ends = np.concatenate((cut, [lab.size]))
    return [(int(lab[a]), int(a), int(b)) for a, b in zip(starts, ends, strict=True)]


def resolvable(lab: np.ndarray, contacts: np.ndarray) -> list[int]:
    """The generator's sequence as a window test can resolve it: a free flight of at least
    the lift-off run inside a contact subtask (no contact at all, not released) is carry,
    and a run shorter than the window is taken by the run before it."""
    lab = lab.copy()
    for value, a, b in _runs((contacts == 0).astype(np.int64)):
        if value and b - a >= _LIFTOFF_STEPS and 1 < lab[a] < 7 and lab[b - 1] < 7:
            lab[a:b] = 1
    out: list[int] = []
    for value, a, b in _runs(lab):
        if out and (b - a < _WINDOW_STEPS and value != 7):
            continue
        if not out or out[-1] != value:
            out.append(value)
    return out


def _run(name: str) -> tuple[list[int], list[int], list[int]]:
    dec = Decimator()
    samples, labels, contacts = [], [], []
    for raw, truth in run_trial(style_trial(name)):
        samples.extend(dec.update(raw))
        labels.append(truth.subtask)
        contacts.append(truth.contacts)
    lab, con = np.concatenate(labels), np.concatenate(contacts)
    seg = [iv.subtask for iv in identify(samples).intervals]
    return _sequence(lab), resolvable(lab, con), seg


@pytest.fixture(scope="module")
def runs() -> dict[str, tuple[list[int], list[int]]]:
    return {name: _run(name) for name in STYLE_NAMES}


@pytest.mark.parametrize("name", STYLE_NAMES)
def test_generator_produces_the_style_sequence(name: str, runs: dict) -> None:
    assert runs[name][0] == EXPECTED[name]
    assert runs[name][1] == RESOLVABLE.get(name, EXPECTED[name])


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
    _generated, truth, seg = runs[name]
    if name in TODAY:
        assert seg == TODAY[name]  # recorded; the xfail below says it is not yet right
        pytest.fail(f"segmenter {seg} against the truth {truth}")
    assert seg == truth


def test_unknown_style_names_the_known_ones() -> None:
    with pytest.raises(KeyError, match="slide_seat"):
        style_trial("wobble")


def test_resolvable_takes_short_runs_and_free_flight_as_a_window_test_sees_them() -> None:
    s = _STEPS
    lab = np.repeat([1, 2, 3, 3, 2, 3, 7], [40 * s, 60 * s, 10 * s, 40 * s, 60 * s, 50 * s, 5 * s])
    contacts = np.ones_like(lab)
    contacts[: 40 * s] = 0  # carry
    contacts[110 * s : 150 * s] = 0  # lifted for 40 samples inside insert_one
    contacts[-5 * s :] = 0  # released
    assert _sequence(lab) == [1, 2, 3, 2, 3, 7]
    assert resolvable(lab, contacts) == [1, 2, 1, 2, 3, 7]  # 10 samples of 3: under a window
    contacts[110 * s : 120 * s] = 1  # a 30-sample flight is still carry, 20 would not be
    assert resolvable(lab, contacts) == [1, 2, 1, 2, 3, 7]
    contacts[110 * s : 130 * s] = 1
    assert resolvable(lab, contacts) == [1, 2, 3, 2, 3, 7]
