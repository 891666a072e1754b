"""End to end on loopback: decimator, segmenter and recorder processes; raw blocks in with
malformed payloads on every subscribed key; ``propid query`` from a separate process returns
the live segmenter's estimates, equal to the offline decimator + identify of the clean data."""

from __future__ import annotations

import json
import math
from typing import Any

import pytest

from propid.core.ident.identify import identify
from propid.core.ident.refine import final_estimates
from propid.core.ident.refiner import identify_refined
from propid.core.sim.trial import TrialConfig, run_trial
from propid.core.stream.decimate import Decimator
from propid.core.stream.messages import encode_raw_block, raw_block_to_dict, sample_to_dict
from propid.services.archive import iter_messages
from propid.services.query import ask
from propid.services.session import QueryError, declare_publisher, key


@pytest.fixture(scope="module")
def trial() -> dict[str, Any]:
    dec = Decimator()
    raws, samples, n_after = [], [], []
    for raw, _truth in run_trial(TrialConfig(seed=0)):
        raws.append(raw)
        samples.extend(dec.update(raw))
        n_after.append(len(samples))
    return {"raw": raws, "samples": samples, "n_after": n_after}


#: Raw blocks published before waiting for them to be handled (1 s of data).
_CHUNK = 100


def _last_json(text: str) -> dict[str, Any]:
    for line in reversed(text.splitlines()):
        if line.startswith("{"):
            return json.loads(line)
    raise AssertionError(f"no JSON line in:\n{text}")


def _bad_raw(raw: Any) -> list[bytes]:
    d = raw_block_to_dict(raw)
    col = next(iter(d["columns"]))
    marked = {**d, "columns": {**d["columns"], col: [123.456, *d["columns"][col][1:]]}}
    nan = json.dumps(marked).replace("123.456", "NaN", 1).encode()
    assert b"NaN" in nan
    return [
        b"not json {",
        json.dumps({**d, "n": d["n"] + 1}).encode(),  # schema-invalid: wrong array lengths
        nan,
        b'{"x": "' + b"y" * (17 * 2**20) + b'"}',  # huge
    ]


def _bad_samples(sample: Any) -> list[bytes]:
    d = sample_to_dict(sample, 0)
    return [
        b"\xff\xfe not utf-8",
        json.dumps({k: v for k, v in d.items() if k != "fy"}).encode(),  # schema-invalid
        json.dumps(dict(d, fx=123.456)).replace("123.456", "NaN").encode(),
        b'{"x": "' + b"y" * (17 * 2**20) + b'"}',  # huge
        json.dumps(dict(d, stamp_ns=0)).encode(),  # out of order: an earlier stamp
    ]


def test_live_pipeline_survives_malformed_and_query_returns_live_estimates(
    trial: dict[str, Any],
    common_config,
    zsession,
    start_service,
    wait_alive,
    wait_until,
    tmp_path,
) -> None:
    rig = common_config.rig
    rec = start_service("record", "--out", str(tmp_path / "archive"), name="recorder")
    dec = start_service("decimator")
    seg = start_service("segmenter")
    for name in ("recorder", "decimator", "segmenter"):
        wait_alive(zsession, rig, name)
    raw_pub = declare_publisher(zsession, key(rig, "teleop/raw"))
    sample_pub = declare_publisher(zsession, key(rig, "teleop/sample"))
    try:
        wait_until(lambda: raw_pub.matching_status.matching, timeout=15)
        wait_until(lambda: sample_pub.matching_status.matching, timeout=15)
        half = len(trial["raw"]) // 2
        n_half = trial["n_after"][half - 1]

        def handled() -> int:
            try:
                return int((ask(zsession, rig, "state", 2.0) or {}).get("samples", 0))
            except QueryError:  # {"error": "no value yet"}: no sample handled so far
                return 0

        # in chunks of 1 s of data, each handled before the next: the data streams drop on
        # congestion by design (services/session.py STREAM_QOS), and one burst of the whole
        # half (~7 s of raw blocks at once) made the recorder miss 121 of a stream's
        # messages in one CI run of 6 (it exits 1 on any gap)
        for start in range(0, half, _CHUNK):
            end = min(start + _CHUNK, half)
            for raw in trial["raw"][start:end]:
                raw_pub.put(encode_raw_block(raw))
            n = trial["n_after"][end - 1]
            wait_until(lambda n=n: handled() >= n, timeout=60, message="first half not handled")
        bad_raw = _bad_raw(trial["raw"][half])
        bad_samples = _bad_samples(trial["samples"][n_half - 1])
        for p in bad_raw:
            raw_pub.put(p)
        for p in bad_samples:
            sample_pub.put(p)
        for start in range(half, len(trial["raw"]), _CHUNK):
            end = min(start + _CHUNK, len(trial["raw"]))
            for raw in trial["raw"][start:end]:
                raw_pub.put(encode_raw_block(raw))
            # a lower bound only: the far-earlier stamp is counted once later samples show
            # it stray
            n = trial["n_after"][end - 1]
            wait_until(lambda n=n: handled() >= n, timeout=60, message="a chunk not handled")
        total = len(trial["samples"]) + len(bad_samples)
        wait_until(lambda: handled() >= total, timeout=60, message="not every sample handled")

        # the joint refinement runs once the stream pauses: ask until it is done
        for attempt in range(20):
            q = start_service(
                "query", "estimates", "--compact", "--timeout", "20", name=f"q{attempt}"
            )
            assert q.wait(60) == 0, q.output()
            live = _last_json(q.output())
            if not live["refining"]:
                break
        assert not live["refining"], "the refinement never finished"
        chained, refined = identify_refined(trial["samples"])
        assert chained.estimates == identify(trial["samples"]).estimates
        for got, want in (
            (live["chained"], chained.estimates),
            (live["estimates"], final_estimates(chained.estimates, refined)),
        ):
            assert sorted(got) == sorted(want)
            for k, v in want.items():
                assert got[k]["n"] == v["n"]
                assert math.isclose(got[k]["value"], v["value"], abs_tol=1e-9)
                assert math.isclose(got[k]["std"], v["std"], abs_tol=1e-9)
        assert live["trial"] == 0

        st = start_service("status", "--json", "--wait", "2.5", name="status")
        assert st.wait(60) == 0, st.output()
        status = _last_json(st.output())
        assert {"recorder", "decimator", "segmenter"} <= set(status["alive"])
        dec_counts = status["health"]["decimator"]["counts"]
        seg_counts = status["health"]["segmenter"]["counts"]
        # the huge ones are refused in the callback, uncopied ("oversized")
        assert dec_counts["bad_raw_block"] == len(bad_raw) - 1 and dec_counts["oversized"] == 1
        assert seg_counts["bad_sample"] == len(bad_samples) - 2 and seg_counts["oversized"] == 1
        # the far-earlier stamp was held as a restarted clock's candidate, then found stray
        assert seg_counts["stray_samples"] == 1 and seg_counts["rejected"] == 0
        assert seg_counts["dropped"] == 0 and dec_counts["dropped"] == 0
    finally:
        raw_pub.undeclare()
        sample_pub.undeclare()
    # every service stayed up and stops cleanly; the recorder kept everything
    assert seg.stop() == 0, seg.output()
    assert dec.stop() == 0, dec.output()
    assert rec.stop() == 0, rec.output()
    summary = _last_json(rec.output())["recorder"]
    assert summary["drops"] == 0
    topics = [m.topic for m in iter_messages(summary["files"])]
    assert topics.count(key(rig, "teleop/raw")) == len(trial["raw"]) + len(bad_raw)


def test_query_with_nobody_answering_exits_1(start_service) -> None:
    q = start_service("query", "state", "--timeout", "1", "--rig", "nobody_here", name="q")
    assert q.wait(30) == 1
    assert "nobody answered propid/nobody_here/ident/state" in q.output()
