"""Acceptance: over a batch of seeds the truth labels pass through the seven subtasks in order.

The acceptance batch is 40 randomised-geometry trials (about a minute of CPU, ≈1.2 s a trial),
run by default; it prints the count (needs ≥ 38 of 40). ``PROPID_SIM_SEEDS=N`` runs another
batch size (the need scales as N − N // 20).
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from propid.core.sim.trial import SimulatedTrial, TrialConfig
from propid.core.sim.truth import subtasks_in_order

pytestmark = pytest.mark.slow

N_SEEDS = int(os.environ.get("PROPID_SIM_SEEDS", "40"))


def _labels(seed: int) -> np.ndarray:
    trial = SimulatedTrial(TrialConfig(seed=seed, randomise=True))
    parts = []
    while not trial.done:
        parts.append(trial.run_block(2000)[1].subtask)
    return np.concatenate(parts)


def test_batch_of_trials_in_order() -> None:
    ok = [seed for seed in range(N_SEEDS) if subtasks_in_order(_labels(seed))]
    need = N_SEEDS - N_SEEDS // 20  # 38 of 40
    print(f"\n{len(ok)}/{N_SEEDS} trials pass through subtasks 1..7 in order (need {need})")
    assert len(ok) >= need, sorted(set(range(N_SEEDS)) - set(ok))
