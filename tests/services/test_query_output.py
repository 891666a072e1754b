"""``propid query`` for people: a mm table by default, ``--json`` for machines, ``--watch``
follows the estimates as they change (issue 12, Build 4)."""

from __future__ import annotations

import json
import threading

import pytest

from propid.core.sim.trial import TrialConfig, run_trial
from propid.core.stream.decimate import Decimator
from propid.core.stream.messages import encode_sample
from propid.services.query import Config, format_estimates, format_reply, format_state
from propid.services.session import declare_publisher, key

REPLY = {
    "trial": 2,
    "subtask": 3,
    "refining": False,
    "estimates": {
        "peg_width": {"value": 0.0127004, "std": 0.0000201, "n": 47, "source": "refined"},
        "table_slope": {"value": -0.0461, "std": 0.00002, "n": 47, "source": "chained"},
    },
}


def test_the_table_is_in_mm_and_the_slope_as_is() -> None:
    lines = format_estimates(REPLY).splitlines()
    assert lines[0] == "trial 2, subtask 3"
    width = next(line for line in lines if line.startswith("peg_width")).split()
    assert width == ["peg_width", "12.700", "0.020", "mm", "47", "refined"]
    slope = next(line for line in lines if line.startswith("table_slope")).split()
    assert slope[:3] == ["table_slope", "-0.046", "0.000"]
    assert next(line for line in lines if line.startswith("hole_depth")).split() == [
        "hole_depth",
        "—",
    ]


def test_json_for_machines_and_the_state_line() -> None:
    assert json.loads(format_reply("estimates", REPLY, Config(json=True))) == REPLY
    one = format_reply("estimates", REPLY, Config(compact=True))
    assert "\n" not in one and json.loads(one) == REPLY
    state = {"trial": 0, "subtask": 2, "name": "slide", "attempt": 1, "in_contact": True,
             "samples": 120}  # fmt: skip
    assert format_state(state) == "trial 0: subtask 2 (slide, attempt 1), in contact, 120 samples"


@pytest.mark.processes
def test_watch_prints_each_change(rig, zsession, start_service, wait_alive) -> None:
    start_service("segmenter")
    wait_alive(zsession, rig, "segmenter")
    q = start_service(
        "query", "estimates", "--watch", "--set", "query.count=2", "--timeout", "20", name="q"
    )
    dec = Decimator()
    samples = [s for raw, _ in run_trial(TrialConfig(seed=0)) for s in dec.update(raw)]
    pub = declare_publisher(zsession, key(rig, "teleop/sample"))
    done = threading.Event()

    def publish() -> None:  # until the watcher has printed its 2 tables (bounded)
        for i, s in enumerate(samples):
            if done.is_set():
                return
            pub.put(encode_sample(s, i))

    t = threading.Thread(target=publish, daemon=True)
    t.start()
    rc = q.wait(120)
    done.set()
    t.join(30)
    out = q.output()
    assert rc == 0, out
    tables = out.split("property           estimate")
    assert len(tables) == 3, out  # the first answer, then one change
    assert " mm " in tables[2] and "Traceback" not in out  # the change has a value in mm
