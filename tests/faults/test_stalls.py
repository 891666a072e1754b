"""Fault suite, stalled and restarted processes, a router outage: nobody waits for a stopped
subscriber, loss shows as "degraded" with its reason, trials are not split by any of it, a
restarted segmenter resumes its trial.

Every fault is bounded (a stop of a few seconds, waits with timeouts); the asserts are on
counts, sequences and estimates, never on durations.
"""

from __future__ import annotations

import json
import signal
import threading
from pathlib import Path
from typing import Any

import propid_bench_faults as faults  # loaded by conftest.py from bench/faults.py
import pytest

pytestmark = pytest.mark.faults

_TICK = threading.Event()  # never set: its wait() is an interruptible bounded pause


def _pause(seconds: float) -> None:
    """The duration of an injected fault (not a synchronisation)."""
    _TICK.wait(seconds)


def _seqs(mon: Any, rel: str) -> list[int]:
    with mon.lock:
        return list(mon.seqs.get(rel, []))


def _pipeline(frig: Any, *, trials: int = 1, trial_s: float = 30, seg: tuple[str, ...] = ()):
    faults._pipeline(
        frig,
        frig.workdir / "archive",
        trials=trials,
        extra=("--set", f"controller.max_trial_s={trial_s}"),
        segmenter=seg,
    )
    return {p.args[0]: p for p in frig.procs}


def _running(mon: Any, n_states: int = 100, timeout: float = 90) -> None:
    ok = mon.wait(lambda: len(mon.times.get("ident/state", [])) > n_states, timeout)
    assert ok, f"pipeline not running: {mon.health}"


def test_stopped_recorder_stalls_nobody_and_reports_its_loss(frig: Any, monitor: Any) -> None:
    procs = _pipeline(frig, trials=0, trial_s=60)
    _running(monitor)
    rec = procs["record"]
    raw_before = len(monitor.times["teleop/raw"])
    rec.signal(signal.SIGSTOP)
    _pause(10.0)
    rec.signal(signal.SIGCONT)
    raw_during = len(monitor.times["teleop/raw"]) - raw_before
    assert monitor.wait(lambda: "degraded" in monitor.statuses.get("recorder", set()), 20)
    ctl, seg = monitor.counts("controller"), monitor.counts("segmenter")
    # the controller never waited: nothing dropped from its queue, which stayed short
    assert ctl["publish_dropped"] == 0 and ctl["publish_queue_high_water"] < 50
    # an independent subscriber and the segmenter got every block and sample meanwhile
    assert raw_during >= 900  # 10 s at 100 blocks/s, received while the recorder was stopped
    assert seg["dropped"] == 0 and seg["seq_gaps"] == 0 and seg["trials"] == 1
    assert "seq_gaps" in monitor.health["recorder"]["last_error"]
    rcs = {n: p.stop() for n, p in procs.items()}
    summary = json.loads(rec.output().strip().splitlines()[-1])["recorder"]
    assert summary["seq_gaps"] > 0 and rcs["record"] == 1  # missed data: documented exit 1
    assert rcs["controller"] == 0 and rcs["segmenter"] == 0 and rcs["decimator"] == 0
    assert rec.errors().count("losing data") <= 2  # one line per loss episode, not per message


def test_stopped_decimator_is_loss_not_a_new_trial(frig: Any, monitor: Any) -> None:
    """The decimator SIGSTOPped 10 s mid-trial: never a second trial. What was lost on
    the way is counted and flags the trial: raw blocks the decimator missed (the raw stream
    drops on congestion, services/session.py), or samples of its catch-up burst after
    SIGCONT that the sample link dropped (also DROP on congestion; seen once in CI with no
    raw block lost). Where everything arrived (seen once in CI) the trial is whole."""
    procs = _pipeline(frig, trials=1, trial_s=30)
    _running(monitor)
    procs["decimator"].signal(signal.SIGSTOP)
    _pause(10.0)
    procs["decimator"].signal(signal.SIGCONT)
    assert procs["controller"].p.wait(120) == 0
    assert monitor.wait(lambda: monitor.counts("segmenter").get("held_samples", 1) == 0, 20)
    seg, dec = monitor.counts("segmenter"), monitor.counts("decimator")
    assert seg["trials"] == 1  # no false split
    assert {m["trial"] for m in monitor.estimates} == {0}
    last = [m for m in monitor.estimates if m["trial"] == 0][-1]
    lost_blocks = dec["raw_missing_blocks"] + dec["dropped"]
    # never more missing than the 10 s stopped (500 samples) and a burst's margin
    assert seg["trial_missing_samples"] <= 600
    if lost_blocks:
        # the samples those blocks would have given are missing in the trial
        assert seg["trial_gaps"] >= 1
        assert seg["trial_missing_samples"] >= lost_blocks // 2 - 10
        assert "degraded" in monitor.statuses["decimator"]
    if seg["trial_gaps"]:  # lost anywhere on the way: counted and flagged
        assert seg["trial_missing_samples"] >= 1
        assert "degraded" in monitor.statuses["segmenter"]
        assert last["complete"] is False and last["gaps"] >= 1
    else:  # every block and sample arrived: nothing missing, nothing flagged
        assert lost_blocks == 0 and seg["trial_missing_samples"] == 0
        assert last["complete"] is True and last["gaps"] == 0


def test_stopped_segmenter_is_not_a_new_trial_and_its_loss_is_flagged(
    frig: Any, monitor: Any
) -> None:
    """The segmenter SIGSTOPped 5 s mid-trial: what reaches it late is handled in order,
    what it lost is counted and flags the trial; never a second trial."""
    procs = _pipeline(frig, trials=1, trial_s=30)
    _running(monitor)
    procs["segmenter"].signal(signal.SIGSTOP)
    _pause(5.0)
    procs["segmenter"].signal(signal.SIGCONT)
    _running(monitor, n_states=len(monitor.times["ident/state"]) + 100)  # it goes on
    assert procs["controller"].p.wait(120) == 0
    assert monitor.wait(lambda: monitor.counts("segmenter").get("held_samples", 1) == 0, 20)
    seg = monitor.counts("segmenter")
    assert seg["trials"] == 1 and {m["trial"] for m in monitor.estimates} == {0}
    last = [m for m in monitor.estimates if m["trial"] == 0][-1]
    if seg["trial_missing_samples"] or seg["seq_gaps"]:
        assert last["complete"] is False and "degraded" in monitor.statuses["segmenter"]
    else:  # nothing lost: the trial is whole
        assert last["complete"] is True and last["gaps"] == 0
    assert procs["segmenter"].alive()


def test_restarted_decimator_and_forged_samples_do_not_split_the_trial(
    frig: Any, monitor: Any
) -> None:
    procs = _pipeline(frig, trials=1, trial_s=30)
    _running(monitor)
    procs["decimator"].signal(signal.SIGKILL)
    procs["decimator"].p.wait(5)
    frig.start("decimator", name="decimator-restarted")
    _running(monitor, n_states=len(monitor.times["ident/state"]) + 100)
    # through the monitor's session, which the segmenter's subscription reached long ago
    pub = monitor.session.declare_publisher(f"propid/{frig.rig}/teleop/sample")
    try:  # 20 forged samples, 11.6 days ahead, continuing one another
        good = dict.fromkeys(("x", "y", "theta", "vx", "vy", "omega", "fx", "fy", "torque"), 0.0)
        for i in range(20):
            d = {"stamp_ns": 10**15 + i * 20_000_000, "seq": 7 + i, **good, "switch": False}
            pub.put(json.dumps(d).encode())
        assert procs["controller"].p.wait(120) == 0
    finally:
        pub.undeclare()
    assert monitor.wait(lambda: monitor.counts("segmenter").get("held_samples", 1) == 0, 20)
    seg = monitor.counts("segmenter")
    assert seg["trials"] == 1 and seg["stray_samples"] == 20
    assert seg["trial_gaps"] >= 1  # the restart's loss, flagged
    assert {m["trial"] for m in monitor.estimates} == {0}


def test_killed_segmenter_resumes_its_trial_with_the_same_estimates(
    frig: Any, monitor: Any
) -> None:
    from propid.core.ident.identify import identify
    from propid.core.stream.messages import decode_sample
    from propid.services.archive import iter_messages

    ckpt = ("--set", f"segmenter.checkpoint={frig.workdir / 'segmenter.npz'}")
    procs = _pipeline(frig, trials=1, trial_s=30, seg=ckpt)
    _running(monitor, n_states=400)
    procs["segmenter"].signal(signal.SIGKILL)
    procs["segmenter"].p.wait(5)
    frig.start("segmenter", *ckpt, name="segmenter-restarted")
    assert procs["controller"].p.wait(120) == 0
    assert monitor.wait(
        lambda: any(not m["refining"] and m["trial"] == 0 for m in monitor.estimates[-3:]), 30
    )
    rcs = frig.stop_all()
    assert rcs["record-0"] in (0, 1)
    samples = [
        decode_sample(m.data)
        for m in iter_messages([frig.workdir / "archive"])
        if m.topic.endswith("/teleop/sample")
    ]
    final = [m for m in monitor.estimates if m["trial"] == 0][-1]
    assert final["resumed"] is True and final["complete"] is True
    rel = faults.rel_change(final["chained"], identify(samples).estimates)
    assert rel <= 1e-9, rel


def test_router_outage_delays_data_instead_of_losing_it(tmp_path: Path) -> None:
    port = faults.free_port()
    router = faults.open_router(port)
    rig = faults.Rig(tmp_path, client_of=port)
    try:
        faults._pipeline(
            rig, tmp_path / "archive", trials=1, extra=("--set", "controller.max_trial_s=30")
        )
        s = rig.session()
        mon = faults.Monitor(s, rig.rig)
        try:
            _running(mon)
            router.close()
            _pause(3.0)
            router = faults.open_router(port)
            assert rig.procs[3].p.wait(120) == 0
            held = mon.counts("controller").get("publish_held_ms", 0)
            statuses = {k: set(v) for k, v in mon.statuses.items()}
        finally:
            mon.close()
            s.close()
        rig.stop_all()
    finally:
        rig.stop_all()
        router.close()
    blocks = faults.archived_raw(tmp_path / "archive", rig.rig)
    lost = faults.missing_source_s(blocks)
    assert lost <= 0.3, f"{lost} s of source time missing from the archive"
    assert held > 0 and "degraded" in statuses["controller"]  # held: said, not silent
