"""``propid identify --jobs N``: trials identified in worker processes give the serial answers."""

from __future__ import annotations

from dataclasses import replace
from functools import partial
from pathlib import Path
from typing import Any

import pytest

from propid.core.errors import ConfigError
from propid.core.ident.identify import identify
from propid.core.sim.kinematic import KinematicConfig, kinematic_trial
from propid.core.stream.messages import encode_sample
from propid.core.stream.trials import split_trials
from propid.services import cli
from propid.services.identify_cmd import Config, run_identify
from propid.services.parallel import map_trials
from propid.services.recorder import ArchiveWriter

pytestmark = pytest.mark.processes  # a process pool

RIG = "rigA"


@pytest.fixture(scope="module")
def samples() -> list[Any]:
    """Three kinematic trials (one with a retry), 2 s apart: three trials to the splitter."""
    out: list[Any] = []
    for seed in range(3):
        tr = kinematic_trial(KinematicConfig(seed=seed, retry=seed == 1))
        shift = out[-1].stamp_ns + 2_000_000_000 - tr.samples[0].stamp_ns if out else 0
        out.extend(replace(s, stamp_ns=s.stamp_ns + shift) for s in tr.samples)
    return out


def _chained(chunk: list[Any]) -> dict[str, Any]:
    return identify(chunk).to_dict()


def test_pool_gives_the_serial_results_in_trial_order(samples: list[Any]) -> None:
    serial = map_trials(_chained, split_trials(samples), jobs=1)
    assert len(serial) == 3
    assert [r["n_samples"] for r in serial] == [len(t) for t in split_trials(samples)]
    assert map_trials(_chained, split_trials(samples), jobs=2) == serial
    assert map_trials(partial(_chained), list(split_trials(samples)), jobs=3) == serial


def test_jobs_must_be_a_positive_integer() -> None:
    for bad in (0, -1, 1.5, True, "2"):
        with pytest.raises(ConfigError):
            map_trials(_chained, [], jobs=bad)  # type: ignore[arg-type]
        with pytest.raises(ConfigError):
            Config(jobs=bad)  # type: ignore[arg-type]


def test_identify_jobs_flag_equals_serial_run(
    samples: list[Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "three.mcap"
    with ArchiveWriter(path, RIG, start_ns=0) as w:
        for i, s in enumerate(samples):
            w.write(f"propid/{RIG}/teleop/sample", encode_sample(s, i), s.stamp_ns)
    serial = run_identify([path])
    assert serial["n_trials"] == 3
    assert run_identify([path], jobs=2) == serial
    assert cli.main(["identify", str(path), "--json", "--progress", "off", "--jobs", "2"]) == 0
    assert '"n_trials": 3' in capsys.readouterr().out
