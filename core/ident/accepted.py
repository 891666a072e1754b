"""The samples the joint refinement fits: the one selector of accepted samples.

A state with ``accepted`` marks its whole window (the last ``window`` good samples) for its
subtask and attempt, clipped to the subtask's interval less ``guard`` good samples at each
end, as the segmenter commits them (core/ident/segmenter.py). The refinement over kept
states (core/ident/refine.py ``refine``) and the stepped recorder (core/ident/refiner.py
``Refiner``) both select through :func:`select_accepted` and build their rows through
:func:`contact_rows`, so they agree by construction.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Protocol

import numpy as np

from propid.core.ident.records import Interval
from propid.core.model.properties import Contact

#: Columns of the per-sample value array: x, y, θ, fx, fy, τ.
N_VALUES = 6


class StateLike(Protocol):
    """What the selector reads of a ``SegmenterState``."""

    stamp_ns: int
    subtask: int
    attempt: int
    accepted: bool
    skipped: bool


def data_end(iv: Interval) -> int | None:
    """Where an interval's own accepted samples end (``Interval.data_end_ns``, else its end;
    intervals archived before boundary location have no ``data_end_ns``)."""
    return iv.end_ns if iv.data_end_ns is None else iv.data_end_ns


def select_accepted(
    stamps: np.ndarray,
    meta: np.ndarray,
    intervals: Sequence[Interval],
    window: int,
    guard: int,
    clipped: bool = False,
) -> list[tuple[int, int, np.ndarray]]:
    """The accepted samples per (subtask, attempt).

    Parameters
    ----------
    stamps : (n,) int64 stamps (ns) of the good samples, increasing.
    meta : (n, 3) int rows (subtask, attempt, accepted 0/1) of the same samples.
    intervals : the segmenter's ``intervals()``.
    window, guard : the segmenter's window and boundary guard (samples).
    clipped : True when older samples were dropped: an interval that began before the
        first held sample starts there, without a guard.

    Returns
    -------
    (subtask, attempt, sorted positions into ``stamps``), ordered by each group's first
    marking state.
    """
    n = stamps.size
    bounds = _bounds(stamps, intervals, guard, clipped)
    acc = np.flatnonzero(meta[:, 2])
    if acc.size == 0:
        return []
    keys = meta[acc, 0] * (1 << 32) + meta[acc, 1]
    out: list[tuple[int, int, int, np.ndarray]] = []
    for key in np.unique(keys):
        sub, att = int(key >> 32), int(key & 0xFFFFFFFF)
        spans = _spans(acc[keys == key], bounds.get((sub, att), []), window, guard)
        if spans is None:
            continue
        first, a, b = spans
        diff = np.zeros(n + 1, np.int64)
        np.add.at(diff, a, 1)
        np.add.at(diff, b + 1, -1)
        out.append((first, sub, att, np.flatnonzero(np.cumsum(diff[:n]) > 0)))
    out.sort(key=lambda t: t[0])
    return [(sub, att, idx) for _, sub, att, idx in out]


def _bounds(
    stamps: np.ndarray, intervals: Sequence[Interval], guard: int, clipped: bool
) -> dict[tuple[int, int], list[tuple[int, int]]]:
    """(subtask, attempt) → [(first position, end position less guard)] of its intervals."""
    n = stamps.size
    bounds: dict[tuple[int, int], list[tuple[int, int]]] = {}
    for iv in intervals:
        end = data_end(iv)
        if clipped and iv.start_ns < stamps[0]:
            lo = 0
        else:
            lo = int(np.searchsorted(stamps, iv.start_ns, side="left")) + guard
        hi = int(np.searchsorted(stamps, end, side="left")) if end is not None else n
        bounds.setdefault((int(iv.subtask), int(iv.attempt)), []).append((lo, hi - guard))
    return bounds


def _spans(
    js: np.ndarray, bounds: list[tuple[int, int]], window: int, guard: int
) -> tuple[int, np.ndarray, np.ndarray] | None:
    """Each accepted position j's window [max(j − window + 1, lo), min(j, hi − 1)] in the
    first interval that holds j (lo ≤ j < hi + guard); (first such j, starts, ends)."""
    a_all, b_all, first = [], [], []
    free = np.ones(js.size, bool)
    for lo, hi in bounds:
        hit = free & (js >= lo) & (js < hi + guard)
        free &= ~hit
        j = js[hit]
        a, b = np.maximum(j - window + 1, lo), np.minimum(j, hi - 1)
        ok = b >= a
        a_all.append(a[ok])
        b_all.append(b[ok])
        first.append(j[ok])
    js_ok = np.concatenate(first) if first else np.empty(0, np.int64)
    if js_ok.size == 0:
        return None
    return int(js_ok.min()), np.concatenate(a_all), np.concatenate(b_all)


def contact_rows(
    values: np.ndarray,
    stamps: np.ndarray,
    marks: Sequence[tuple[int, int, np.ndarray]],
    contacts: Mapping[int, Sequence[Contact]],
) -> dict[Contact, np.ndarray]:
    """Rows [x, y, cos θ, sin θ, θ, fx, fy, τ, t] per active contact (t in s).

    Parameters
    ----------
    values : (n, 6) x, y, θ, fx, fy, τ of the good samples (SI).
    stamps : (n,) their stamps (ns); t counts from each group's first sample.
    marks : :func:`select_accepted`'s groups.
    contacts : subtask index → its active contacts.
    """
    parts: dict[Contact, list[np.ndarray]] = {}
    for sub, _att, idx in marks:
        active = contacts.get(sub)
        if not active:
            continue
        v = values[idx]
        th = v[:, 2]
        c = np.fromiter(map(math.cos, th.tolist()), float, th.size)
        s = np.fromiter(map(math.sin, th.tolist()), float, th.size)
        t = (stamps[idx] - stamps[idx[0]]) * 1e-9  # s from the group's first sample
        block = np.column_stack((v[:, 0], v[:, 1], c, s, th, v[:, 3], v[:, 4], v[:, 5], t))
        for cc in active:
            parts.setdefault(cc, []).append(block)
    return {cc: np.concatenate(b) for cc, b in parts.items()}


def state_arrays(states: Sequence[StateLike]) -> tuple[list[int], np.ndarray, np.ndarray]:
    """(indices of the good states, their stamps (n,), their meta (n, 3)) for
    :func:`select_accepted`."""
    good = [i for i, s in enumerate(states) if not s.skipped]
    stamps = np.array([states[i].stamp_ns for i in good], dtype=np.int64)
    meta = np.array(
        [(states[i].subtask, states[i].attempt, 1 if states[i].accepted else 0) for i in good],
        dtype=np.int64,
    ).reshape(-1, 3)
    return good, stamps, meta


def accepted_indices(
    states: Sequence[StateLike], intervals: Sequence[Interval], window: int, guard: int
) -> dict[tuple[int, int], list[int]]:
    """(subtask, attempt) → sorted indices (into ``states``) of the samples the segmenter
    accepted there (:func:`select_accepted` over the good states)."""
    good, stamps, meta = state_arrays(states)
    marks = select_accepted(stamps, meta, intervals, window, guard)
    return {(sub, att): [good[j] for j in idx.tolist()] for sub, att, idx in marks}
