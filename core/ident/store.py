"""The segmenter's estimators: one accumulator per (subtask, fitted contact, attempt).

Each attempt at a subtask gets its own accumulators (core/ident/estimator.py). At each
subtask exit its attempts are pooled: those statistically consistent with the latest
*excited* attempt are merged, inconsistent ones dropped and counted — two attempts are never
averaged blindly. The store gives the property values for substitution (paper §III-A step 6;
fast, no uncertainty, cached until a commit or a pooling changes them) and the combined
estimates with uncertainty.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from propid.core.ident.commit import Accumulators
from propid.core.ident.config import SegmenterConfig
from propid.core.ident.estimator import (
    Estimates,
    LSAccumulator,
    combine,
    combined_values,
    pool,
)
from propid.core.ident.valley import Valley
from propid.core.model.properties import Contact
from propid.core.model.regressors import MODELS
from propid.core.model.task import SubtaskSpec, TaskDecomposition


class EstimateStore:
    """Accumulators of every subtask, attempt and cycle since reset."""

    def __init__(self, task: TaskDecomposition, config: SegmenterConfig) -> None:
        self.task = task
        self.config = config
        self.accumulators: dict[tuple[int, Contact], list[LSAccumulator]] = {}
        self._memo: dict[Any, Any] = {}  # combined_values' per-accumulator memo
        self._known: tuple[tuple[int, int], dict[str, float]] | None = None
        self._last_known: dict[str, float] = {}
        #: Attempts dropped by pooling as inconsistent.
        self.dropped = 0
        #: Values substituted in place of the chained ones (core/ident/anchor.py).
        self.anchored: dict[str, float] = {}
        #: The current subtask's refitted values, for the next subtask's tests only.
        self.ahead: dict[str, float] = {}
        #: Slide attempts completed by the insertion (core/ident/valley.py): the
        #: accumulator and the (s, σ_s) its reported estimate is pinned at.
        self.completions: dict[tuple[int, Contact], tuple[LSAccumulator, Valley, float, float]]
        self.completions = {}

    def open_attempt(self, spec: SubtaskSpec, known: dict[str, float]) -> Accumulators:
        """New accumulators for an attempt at ``spec``, at the substituted values ``known``."""
        out = []
        for cc in spec.fitted:
            m = MODELS[cc]
            acc = LSAccumulator(m.n_params, tuple(known[q] for q in m.needs))
            self.accumulators.setdefault((spec.index, cc), []).append(acc)
            out.append((m, acc))
        return out

    def earlier_samples(self, spec: SubtaskSpec) -> int:
        """Samples committed to ``spec`` by earlier attempts (the fewest over its contacts)."""
        return min(
            (sum(a.n for a in self.accumulators[(spec.index, cc)][:-1]) for cc in spec.fitted),
            default=0,
        )

    def anchor(self, values: dict[str, float], ahead: dict[str, float] | None = None) -> None:
        """Substitute ``values`` (SI) for the chained ones from now on ({} : none), and
        ``ahead`` for the current subtask's in the next subtask's tests."""
        self.anchored = dict(values)
        self.ahead = dict(ahead or {})
        self.invalidate()

    def ahead_of(self, known: dict[str, float]) -> dict[str, float]:
        """``known`` (what :meth:`known` gave) with :attr:`ahead` in place: the values for
        the next subtask's tests."""
        return {**known, **self.ahead} if self.ahead else known

    def invalidate(self) -> None:
        """Samples were committed: the values for substitution must be recomputed."""
        self._known = None

    def known(self, key: tuple[int, int], upto: int) -> dict[str, float]:
        """Property values of subtasks 1 … ``upto`` for substitution, cached under ``key``
        (the current subtask and attempt) until :meth:`invalidate`."""
        if self._known is None or self._known[0] != key:
            cfg = self.config
            values = combined_values(
                self.task,
                self.accumulators,
                self._memo,
                cfg.attempt_max_cond,
                upto=upto,
                anchored=self.anchored,
            )
            self._known = (key, values)
            self._last_known = values
        return self._known[1]

    def last_known(self) -> dict[str, float]:
        """The values :meth:`known` last gave, without computing anything: reading the
        accumulators folds their queued rows, which would move the block boundaries of
        their factorisation (the same least squares, other rounding). With
        :attr:`ahead` in place (they are for the next subtask's tests)."""
        return self.ahead_of(self._last_known)

    def pool_attempts(self, spec: SubtaskSpec, known: Callable[[], dict[str, float]]) -> None:
        """At a subtask exit: pool its attempts' accumulators into one (module docstring),
        so the history stays O(1). ``known`` gives the substituted values (called only if
        some contact has several attempts)."""
        cfg = self.config
        values: dict[str, float] | None = None
        for cc in spec.fitted:
            key = (spec.index, cc)
            accs = self.accumulators.get(key, [])
            if len(accs) < 2:
                continue
            if values is None:
                values = known()
            m = MODELS[cc]
            if any(k not in values for k in m.needs):
                continue
            q = tuple(values[k] for k in m.needs)
            pooled, _used, dropped = pool(accs, q, cfg.consistency_prob, cfg.attempt_max_cond)
            self.dropped += dropped
            if pooled is not None:
                self.accumulators[key] = [pooled]
                self.invalidate()

    def complete(self, key: tuple[int, Contact], vl: Valley, s: float, s_std: float) -> None:
        """The latest attempt of the slide ``key``, whose rows leave the valley ``vl``
        undetermined, is reported at its point s ± σ_s (the insertion's fit)."""
        accs = self.accumulators.get(key)
        if accs:
            self.completions[key] = (accs[-1], vl, s, s_std)

    def estimates(self) -> Estimates:
        """The combined estimates (SI) with std over every accepted sample; a completed
        slide's (:meth:`complete`) with the pseudo-row that pins its valley at s, weighted
        by its residual std over σ_s, so σ_s enters every estimate substituted from it."""
        cfg = self.config
        # on copies: reading an accumulator folds its pending rows, and a fold schedule
        # that depended on when the estimates were asked for (a service publishing them,
        # an offline run not) would change the later bits of every decision
        accs = {k: [a.copy() for a in v] for k, v in self.accumulators.items()}
        for key, (acc, vl, s, s_std) in self.completions.items():
            held = self.accumulators.get(key, [])
            if not held or held[-1] is not acc or not 0.0 < s_std < math.inf:
                continue  # pooled since, or no std to weigh it by
            last = accs[key][-1]
            if last.n <= last.p:
                continue
            noise = math.sqrt(last.rss / (last.n - last.p))
            phi, tau = vl.pseudo_row(s, max(noise, 1e-12) / s_std)
            last.add(phi, tau)
        est = combine(self.task, accs, cfg.consistency_prob, cfg.attempt_max_cond)
        est.dropped_attempts += self.dropped
        return est
