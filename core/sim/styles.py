"""Named, seeded operator styles of the simulator (issue 9): each a TrialConfig.

``slide_seat`` (the lowest corner slides along the bottom while the peg straightens,
docs/model.md's seat), ``pivot_seat`` (turning about the bottom corner), ``slow_seat``,
``paused_seat``, ``varying_push`` (20–50 % at 0.2–0.8 Hz), ``weak_rocking`` (1–2° on the
slide), ``retry`` (a slip and a second slide), ``coulomb_slide`` (μ 0.35 on the slide),
``fast_operator`` (insertions and seat in 1.0–1.2 s, complete held 1 s: each phase under the
two windows a subtask's estimate used to need before the next was tested).
"""

from __future__ import annotations

from dataclasses import replace

from propid.core.sim.contact import ContactConfig
from propid.core.sim.operator import OperatorConfig
from propid.core.sim.trial import TrialConfig

_NO_SLIP = OperatorConfig(slip_probability=0.0)
_FAST = replace(
    _NO_SLIP,
    insert_one_s=(1.0, 1.2),
    insert_two_s=(1.0, 1.2),
    seat_s=(1.0, 1.2),
    complete_s=(1.0, 1.0),
)

#: Style name → (seed, operator, contact).
_STYLES: dict[str, tuple[int, OperatorConfig, ContactConfig]] = {
    "slide_seat": (3, _NO_SLIP, ContactConfig()),
    "pivot_seat": (4, replace(_NO_SLIP, seat_style="pivot"), ContactConfig()),
    "slow_seat": (5, replace(_NO_SLIP, seat_style="slow"), ContactConfig()),
    "paused_seat": (6, replace(_NO_SLIP, seat_style="pauses"), ContactConfig()),
    "varying_push": (7, replace(_NO_SLIP, push_variation=(0.2, 0.5)), ContactConfig()),
    "weak_rocking": (8, replace(_NO_SLIP, rock_amplitude_deg=(1.0, 2.0)), ContactConfig()),
    "retry": (9, replace(_NO_SLIP, slip_probability=1.0), ContactConfig()),
    "coulomb_slide": (10, _NO_SLIP, ContactConfig(friction=0.35)),
    "fast_operator": (15, _FAST, ContactConfig()),
}

STYLE_NAMES: tuple[str, ...] = tuple(_STYLES)


def style_trial(name: str) -> TrialConfig:
    """The named style's trial (KeyError naming the styles for an unknown name)."""
    if name not in _STYLES:
        raise KeyError(f"operator style {name!r}: expected one of {STYLE_NAMES}")
    seed, op, contact = _STYLES[name]
    return TrialConfig(seed=seed, randomise=True, operator=op, contact=contact)
