"""Trial splitting: one stream of 50 Hz samples → one trial after another.

The controller leaves at least 1 s of source time between trials (services/controller.py)
while its ``seq`` keeps counting, so a trial boundary is a stamp jump of more than ``gap_ns``
that the sample ``seq`` does not follow. Loss looks different: the decimator advances its
``seq`` over source time it did not see (services/decimator.py), so a stamp jump that the
``seq`` jump agrees with is data missing inside the trial, not a new trial; and a ``seq`` that
went back with a stamp a little later (at most ``restart_gap_ns``) is the decimator restarted
mid-trial, also the same trial.

A jump (forward by more than ``gap_ns``, or back by more than ``gap_ns``: a restarted source
clock) is never acted on at once: the sample is held as a candidate, and only ``confirm``
samples in a row that continue one another (stamps forward by at most ``gap_ns``, ``seq`` + 1
to + 5) decide it. A sample continuing the current stream meanwhile discards the candidates as
stray (``outliers``: forged or misrouted samples), so ``confirm − 1`` forged samples, in a burst
or interleaved, never split a trial or move the reference. Held samples are handed back in
order (``Split.feed``) once decided, so nothing is lost by the wait.

A stamp not later than the last one by at most ``gap_ns`` (out of order, duplicated) is fed as
is: the segmenter rejects it as bad input. The first sample starts trial 0. The live segmenter
service and ``propid identify`` split with the same :class:`TrialSplitter`.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

from propid.core.errors import ConfigError

#: Default gap (ns) that separates trials: half the controller's minimum pause of 1 s.
DEFAULT_GAP_NS = 500_000_000
#: Sample period (ns) of the 50 Hz stream.
SAMPLE_PERIOD_NS = 20_000_000


@dataclass
class Split:
    """What to do with the stream after one sample: ``new_trial`` (reset before feeding),
    ``feed`` (samples to feed now, in order), ``missing`` (samples missing inside the trial just
    before ``feed``), ``outliers`` (held samples discarded as stray), ``reason`` (why)."""

    new_trial: bool = False
    feed: list[Any] = field(default_factory=list)
    missing: int = 0
    outliers: int = 0
    reason: str = ""


def _positive_int(key: str, v: Any, what: str) -> int:
    if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
        raise ConfigError(key, what, v)
    return v


class TrialSplitter:
    """Stepped: ``step(sample, seq=None) -> Split``. ``trial`` is the index (0-based) of the
    current trial, -1 before any sample; ``held`` the number of candidate samples waiting."""

    def __init__(
        self,
        gap_ns: int = DEFAULT_GAP_NS,
        confirm: int = 25,
        *,
        period_ns: int = SAMPLE_PERIOD_NS,
        restart_gap_ns: int = 30_000_000_000,
    ) -> None:
        self.gap_ns = _positive_int("trial_gap", gap_ns, "a positive integer (ns)")
        self.confirm = _positive_int("trial_confirm", confirm, "an integer >= 1 (samples)")
        self.period_ns = _positive_int("trial_period", period_ns, "a positive integer (ns)")
        self.restart_gap_ns = _positive_int(
            "trial_restart_gap", restart_gap_ns, "a positive integer (ns)"
        )
        self.reset()

    def reset(self) -> None:
        self.trial = -1
        self._last: int | None = None
        self._last_seq: int | None = None
        self._cand: list[tuple[Any, int, int | None]] = []  # (sample, stamp, seq)

    @property
    def held(self) -> int:
        return len(self._cand)

    @property
    def last(self) -> tuple[int | None, int | None]:
        """(stamp_ns, seq) of the latest sample of the current stream."""
        return self._last, self._last_seq

    def resume(self, trial: int, last_stamp: int, last_seq: int | None) -> None:
        """Continue trial ``trial`` whose latest sample had ``last_stamp`` and ``last_seq``
        (a restarted consumer resuming from a checkpoint)."""
        self.reset()
        self.trial, self._last, self._last_seq = trial, last_stamp, last_seq

    def _missing(self, d_ns: int, seq: int | None) -> int:
        """Samples missing between the reference and a sample ``d_ns`` later: by ``seq`` when
        it agrees with the stamps (within 2 samples), else by the stamps."""
        by_stamp = max(0, round(d_ns / self.period_ns) - 1)
        if seq is not None and self._last_seq is not None:
            by_seq = seq - self._last_seq - 1
            if abs(by_seq - by_stamp) <= 2:
                return max(0, by_seq)
        return by_stamp

    def _continues_candidates(self, stamp: int, seq: int | None) -> bool:
        _, s0, q0 = self._cand[-1]
        if not 0 < stamp - s0 <= self.gap_ns:
            return False
        return seq is None or q0 is None or 0 < seq - q0 <= 5

    def step(self, sample: Any, seq: int | None = None) -> Split:
        stamp = getattr(sample, "stamp_ns", None)
        if not isinstance(stamp, int) or isinstance(stamp, bool):
            return Split(feed=[sample])  # bad input: the segmenter counts it
        last = self._last
        if last is None:
            self.trial += 1
            self._last, self._last_seq = stamp, seq
            return Split(new_trial=True, feed=[sample], reason="first sample")
        d = stamp - last
        if 0 < d <= self.gap_ns:
            out = Split(feed=[sample], missing=self._missing(d, seq), outliers=len(self._cand))
            self._cand = []
            self._last, self._last_seq = stamp, seq
            return out
        if -self.gap_ns <= d <= 0:
            return Split(feed=[sample])  # out of order or duplicated: rejected downstream
        outliers = 0
        if self._cand and self._continues_candidates(stamp, seq):
            self._cand.append((sample, stamp, seq))
        else:
            outliers = len(self._cand)
            self._cand = [(sample, stamp, seq)]
        if len(self._cand) < self.confirm:
            return Split(outliers=outliers)
        out = self._decide()
        out.outliers = outliers
        return out

    def settle(self) -> Split:
        """The stream stopped with candidates held (fewer than ``confirm``: nothing more
        will decide them): a jump the ``seq`` agrees with is a loss inside the trial and
        its samples are fed; anything else cannot be confirmed as a new trial by fewer
        than ``confirm`` samples, and they are discarded as stray (``outliers``)."""
        if not self._cand:
            return Split()
        assert self._last is not None
        _, first, q = self._cand[0]
        if self._seq_agrees(first - self._last, q):
            return self._decide()
        out = Split(outliers=len(self._cand), reason="held samples the stream did not confirm")
        self._cand = []
        return out

    def _seq_agrees(self, jump: int, q: int | None) -> bool:
        """A forward stamp jump that the first candidate's ``seq`` jump matches."""
        lq = self._last_seq
        if not (jump > 0 and q is not None and lq is not None):
            return False
        dq = q - lq
        return dq > 0 and abs(dq * self.period_ns - jump) <= max(2 * self.period_ns, jump // 100)

    def _decide(self) -> Split:
        """``confirm`` candidates agree: a loss inside the trial, or a new trial."""
        assert self._last is not None
        _, first, q = self._cand[0]
        jump = first - self._last
        feed = [c[0] for c in self._cand]
        lq = self._last_seq
        agrees = self._seq_agrees(jump, q)
        self._last, self._last_seq = self._cand[-1][1], self._cand[-1][2]
        self._cand = []
        if jump > 0 and q is not None and lq is not None:
            dq = q - lq
            if agrees:
                return Split(
                    feed=feed, missing=dq - 1, reason=f"{dq - 1} samples lost (seq agrees)"
                )
            if dq <= 0 and jump <= self.restart_gap_ns:
                missing = max(0, round(jump / self.period_ns) - 1)
                return Split(
                    feed=feed, missing=missing, reason="publisher restarted (seq went back)"
                )
        self.trial += 1
        why = f"source paused {jump * 1e-9:.3f} s" if jump > 0 else "source clock restarted"
        return Split(new_trial=True, feed=feed, reason=why)


def split_trials(
    samples: Iterable[Any],
    gap_ns: int = DEFAULT_GAP_NS,
    seqs: Iterable[int | None] | None = None,
) -> Iterator[list[Any]]:
    """The samples grouped by trial (lists, in order), split as :class:`TrialSplitter` does
    (``seqs``: the samples' ``seq``, if known). Stray samples are left out, and so are
    samples after a jump at the end that the seq does not agree with
    (:meth:`TrialSplitter.settle`); a sample with an unusable stamp stays in the current
    trial (or the first)."""
    splitter = TrialSplitter(gap_ns)
    current: list[Any] = []
    seq_iter = iter(seqs) if seqs is not None else None
    for s in samples:
        q = next(seq_iter, None) if seq_iter is not None else None
        sp = splitter.step(s, q)
        if sp.new_trial and current:
            yield current
            current = []
        current.extend(sp.feed)
    current.extend(splitter.settle().feed)  # a loss near the end: its samples are the trial's
    if current:
        yield current
