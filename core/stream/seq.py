"""Per-publisher ``seq`` bookkeeping that a forged or stray value cannot inflate.

Every message carries ``seq`` (docs/design.md 'Conventions'): the publisher's counter, +1 per
message. :class:`SeqTracker` is stepped with each received ``seq``:

* ``seq == last + 1``: in order.
* ``last - reorder < seq <= last``: a duplicate or late message (``backwards``); the
  reference does not move.
* anything else is a *jump*, held pending until the next message decides it:
  - the next continues the jump (``jump + 1``): a real discontinuity. A forward jump of at most
    ``max_jump`` counts ``jump − last − 1`` ``missing`` messages (one ``gap``); a larger jump,
    or a backward one, is a ``reset`` (the publisher restarted or its counter is unrelated),
    which counts no missing messages;
  - the next continues the old reference (``last + 1``): the jump was a stray or forged value
    (``outliers``), nothing is missing;
  - otherwise the jump is an outlier and the new value is the next candidate.

So one forged ``seq`` of 10^18 costs one outlier, not 10^18 missing messages, and a restarted
publisher costs one reset. A real gap is counted one message late (when it is confirmed).
"""

from __future__ import annotations

from propid.core.errors import ConfigError

#: Default largest forward jump counted as missing messages (100 s of 100 Hz blocks).
DEFAULT_MAX_JUMP = 10_000


class SeqTracker:
    """Stepped: ``update(seq) -> int`` (messages newly counted missing). Counters:
    ``missing``, ``gaps``, ``resets``, ``backwards``, ``outliers``."""

    def __init__(self, max_jump: int = DEFAULT_MAX_JUMP, reorder: int = 16) -> None:
        if not isinstance(max_jump, int) or isinstance(max_jump, bool) or max_jump < 1:
            raise ConfigError("seq.max_jump", "an integer >= 1 (messages)", max_jump)
        if not isinstance(reorder, int) or isinstance(reorder, bool) or reorder < 0:
            raise ConfigError("seq.reorder", "an integer >= 0 (messages)", reorder)
        self.max_jump = max_jump
        self.reorder = reorder
        self.reset()

    def reset(self) -> None:
        self.last: int | None = None
        self._pending: int | None = None
        self.missing = 0
        self.gaps = 0
        self.resets = 0
        self.backwards = 0
        self.outliers = 0

    def update(self, seq: int) -> int:
        last = self.last
        if last is None:
            self.last = seq
            return 0
        pending = self._pending
        if pending is not None:
            self._pending = None
            if seq == pending + 1:
                self.last = seq
                d = pending - last
                if 0 < d <= self.max_jump:
                    self.missing += d - 1
                    self.gaps += 1
                    return d - 1
                self.resets += 1
                return 0
            self.outliers += 1
            if seq == last + 1:
                self.last = seq
                return 0
        d = seq - last
        if d == 1:
            self.last = seq
        elif -self.reorder < d <= 0:
            self.backwards += 1
        else:
            self._pending = seq
        return 0

    def counts(self, prefix: str = "seq_") -> dict[str, int]:
        """The counters as ``{prefix}missing``, ``{prefix}gaps``, ... for health."""
        return {
            f"{prefix}missing": self.missing,
            f"{prefix}gaps": self.gaps,
            f"{prefix}resets": self.resets,
            f"{prefix}backwards": self.backwards,
            f"{prefix}outliers": self.outliers,
        }
