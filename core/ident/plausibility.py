"""Physical plausibility of a transition: the new subtask's window estimates must not
contradict what is already known (issue 9).

A window can pass its test with parameters no rig has — a weakly rocked slide fitted as the
1-contact insertion put the hole corner 30 mm off the table — so before a transition is
taken, the new subtask's window fits (SI) are checked against the estimates known so far:

- the hole's top corner lies on the table line: |β − (M α + B)| / √(1+M²) ≤ ``table_tol``;
- the hole is wider than the peg: W_h = (ρ − α − M β)/√(1+M²) > w;
- the depth is positive and less than the peg's length: 0 < D < L.

A check whose inputs are not all known yet is skipped.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence

from propid.core.ident.config import SegmenterConfig
from propid.core.ident.hypothesis import Hypothesis
from propid.core.model.regressors import hole_width

#: (reason, check) pairs; a check returns True (plausible) or None (inputs not known).
_Check = Callable[[Mapping[str, float], float], bool | None]


def _corner_on_table(v: Mapping[str, float], tol: float) -> bool | None:
    try:
        m, b, a, beta = v["table_slope"], v["table_offset"], v["hole_corner_x"], v["hole_corner_y"]
    except KeyError:
        return None
    return abs(beta - (m * a + b)) / math.sqrt(1.0 + m * m) <= tol


def _hole_wider_than_peg(v: Mapping[str, float], tol: float) -> bool | None:
    try:
        wh = hole_width(
            v["hole_right_wall"], v["hole_corner_x"], v["hole_corner_y"], v["table_slope"]
        )
        return wh > v["peg_width"]
    except KeyError:
        return None


def _depth_within_peg(v: Mapping[str, float], tol: float) -> bool | None:
    try:
        return 0.0 < v["hole_depth"] < v["peg_length"]
    except KeyError:
        return None


#: (reason, the window values that trigger it, check), in order.
_CHECKS: tuple[tuple[str, frozenset[str], _Check], ...] = (
    ("hole corner off the table line", frozenset({"hole_corner_x", "hole_corner_y"}),
     _corner_on_table),
    ("hole narrower than the peg", frozenset({"hole_right_wall", "hole_width"}),
     _hole_wider_than_peg),
    ("depth not within the peg's length", frozenset({"hole_depth"}), _depth_within_peg),
)  # fmt: skip


def implausible(
    window: Mapping[str, float], known: Mapping[str, float], table_tol: float
) -> str | None:
    """The reason the new subtask's window estimates ``window`` contradict the ``known``
    estimates (SI), or None when they do not (or cannot be checked yet). Only the checks
    that involve a value of ``window`` are made; ``table_tol`` in m."""
    values = {**known, **window}
    for reason, inputs, check in _CHECKS:
        if not inputs.isdisjoint(window) and check(values, table_tol) is False:
            return reason
    return None


#: The reason of a hole corner off the table line (the one :func:`corner_on_table_line`
#: reconsiders).
OFF_TABLE = _CHECKS[0][0]


def refused(
    hyp: Hypothesis | None,
    known: Mapping[str, float],
    config: SegmenterConfig,
    counts: dict[str, int],
) -> str | None:
    """Why a passing next hypothesis is refused: its window estimates contradict ``known``
    (counted by reason in ``counts``); None when not, and always with
    ``config.plausibility`` off."""
    if hyp is None or not config.plausibility:
        return None
    why = implausible(hyp.window_estimates(), known, config.plausible_table_tol)
    if why is not None:
        counts[why] = counts.get(why, 0) + 1
    return why


def corner_on_table_line(
    points: Sequence[tuple[float, ...]], known: Mapping[str, float], tol: float
) -> float | None:
    """The hole corner's x (m) when the window's (x, y, θ) ``points`` fit the 1-contact
    insertion with the corner on the table line, β = M α + B (MODEL.md eq. 16 with one
    unknown: X cos θ + Y sin θ − w/2 − B sin θ = α (cos θ + M sin θ)) within an RMS of
    ``tol`` (m); None otherwise or when w, M, B are not known.

    The free fit of (α, β) is ill-conditioned along the peg's side when the peg turns by
    a degree or so over the window: its corner then wanders tens of millimetres along the
    side, off the table line, while the data fit a corner on it as well. A slide taken for
    the insertion does not: the point where the peg's side crosses the table line moves
    with the peg."""
    try:
        w, m, b = known["peg_width"], known["table_slope"], known["table_offset"]
    except KeyError:
        return None
    if len(points) < 3:
        return None
    zs, ps = [], []
    for x, y, th in points:
        c, s = math.cos(th), math.sin(th)
        zs.append(x * c + y * s - 0.5 * w - b * s)
        ps.append(c + m * s)
    pp = math.fsum(p * p for p in ps)
    if not pp > 0.0:
        return None
    alpha = math.fsum(p * z for p, z in zip(ps, zs, strict=True)) / pp
    ss = math.fsum((z - alpha * p) ** 2 for p, z in zip(ps, zs, strict=True))
    return alpha if ss <= len(points) * tol * tol else None
