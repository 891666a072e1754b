"""The segmenter service's record of the current trial, and its checkpoint file.

A :class:`TrialRecord` keeps every sample fed to the segmenter in the current trial, compactly
(stamps as int64, the nine float fields as float64, the switch as a byte: 81 bytes per sample,
240 KB per minute), with what the service knows about the trial: its index, whether it was
seen from its first sample (``from_start``), the losses inside it (``gaps``,
``missing``) and the last stamp and ``seq`` of the stream.

``save(path)`` writes it atomically (a temporary file renamed over ``path``) as ``.npz`` with
numeric arrays only; ``load(path)`` reads it with ``allow_pickle=False``, so a checkpoint is
data, never code. A restarted segmenter re-feeds ``samples()`` to a fresh Segmenter and Refiner
(same objects, same order: the same estimates as before the restart) and then continues.
"""

from __future__ import annotations

import json
import math
import os
from array import array
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from propid.core.errors import MessageError
from propid.core.stream.sample import FLOAT_FIELDS, Sample

_VERSION = 1


class TrialRecord:
    """Samples of one trial plus its bookkeeping (see the module docstring)."""

    def __init__(self, trial: int = -1, from_start: bool = True) -> None:
        self.trial = trial
        self.from_start = from_start
        self.gaps = 0
        self.missing = 0
        self.last_stamp = -1
        self.last_seq = -1
        self.resumed = False
        #: The learned compliance the trial started from ([common]'s keys; {} none) and the
        #: trials it was learned from: a resumed segmenter starts from it again.
        self.rig_prior: dict[str, float] = {}
        self.learned_trials = 0
        self._stamps = array("q")
        self._values = array("d")
        self._switch = array("b")

    def __len__(self) -> int:
        return len(self._stamps)

    def add(self, s: Sample) -> None:
        self._stamps.append(s.stamp_ns)
        self._values.extend(getattr(s, f) for f in FLOAT_FIELDS)
        self._switch.append(1 if s.switch else 0)

    def samples(self) -> Iterator[Sample]:
        k = len(FLOAT_FIELDS)
        v = self._values
        for i, stamp in enumerate(self._stamps):
            values = dict(zip(FLOAT_FIELDS, v[i * k : (i + 1) * k], strict=True))
            yield Sample(stamp_ns=stamp, switch=bool(self._switch[i]), **values)

    @property
    def complete(self) -> bool:
        """Seen from its first sample with nothing missing."""
        return self.from_start and self.gaps == 0

    def _meta(self) -> dict[str, Any]:
        return {
            "rig_prior": dict(self.rig_prior),
            "learned_trials": self.learned_trials,
            "version": _VERSION,
            "trial": self.trial,
            "from_start": self.from_start,
            "gaps": self.gaps,
            "missing": self.missing,
            "last_stamp": self.last_stamp,
            "last_seq": self.last_seq,
        }

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write atomically to ``path`` (``.npz``, numeric arrays only)."""
        p = Path(path)
        tmp = p.with_name(p.name + ".tmp")
        meta = np.frombuffer(json.dumps(self._meta()).encode(), dtype=np.uint8)
        with open(tmp, "wb") as f:
            np.savez(
                f,
                meta=meta,
                stamps=np.frombuffer(self._stamps, dtype=np.int64),
                values=np.frombuffer(self._values, dtype=np.float64),
                switch=np.frombuffer(self._switch, dtype=np.int8),
            )
        os.replace(tmp, p)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> TrialRecord:
        """Read a checkpoint; MessageError with the reason when it is not a valid one."""
        try:
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(bytes(z["meta"].astype(np.uint8)).decode())
                stamps, values, switch = z["stamps"], z["values"], z["switch"]
        except (OSError, ValueError, KeyError) as e:
            raise MessageError(f"checkpoint {path}: unreadable ({e})") from None
        k = len(FLOAT_FIELDS)
        ok = (
            isinstance(meta, dict)
            and meta.get("version") == _VERSION
            and stamps.dtype == np.int64
            and values.dtype == np.float64
            and values.size == k * stamps.size
            and switch.size == stamps.size
            and bool(np.isfinite(values).all())
        )
        if not ok:
            raise MessageError(f"checkpoint {path}: not a version-{_VERSION} trial record")
        rec = cls(int(meta["trial"]), bool(meta["from_start"]))
        rec.gaps, rec.missing = int(meta["gaps"]), int(meta["missing"])
        rec.last_stamp, rec.last_seq = int(meta["last_stamp"]), int(meta["last_seq"])
        prior = meta.get("rig_prior", {})  # absent in records written before it was kept
        if not (
            isinstance(prior, dict)
            and all(isinstance(v, int | float) and math.isfinite(v) for v in prior.values())
        ):
            raise MessageError(f"checkpoint {path}: rig_prior {prior!r} is not numbers by key")
        rec.rig_prior = {str(k): float(v) for k, v in prior.items()}
        rec.learned_trials = int(meta.get("learned_trials", 0))
        rec._stamps = array("q", stamps.tolist())
        rec._values = array("d", values.tolist())
        rec._switch = array("b", switch.tolist())
        return rec
