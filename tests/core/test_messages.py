"""core/messages.py: exact round trips, schema agreement, and rejection with a reason."""

from __future__ import annotations

import copy
import json
from typing import Any

import jsonschema
import numpy as np
import pytest

from propid.core.errors import MessageError
from propid.core.model.properties import Geometry
from propid.core.stream import messages as m
from propid.core.stream.raw import RAW_FIELDS, RawBlock, TruthBlock
from propid.core.stream.sample import Sample
from propid.schemas import load_schema, schema_names


def _raw(n: int = 5, seed: int = 0) -> RawBlock:
    rng = np.random.default_rng(seed)
    cols = {k: rng.normal(size=n) * 10.0 ** rng.integers(-9, 3) for k in RAW_FIELDS}
    return RawBlock(stamp_ns=123_456_789, seq=7, columns=cols, switch=rng.random(n) > 0.5)


def _truth(n: int = 5) -> TruthBlock:
    return TruthBlock(
        stamp_ns=100_000,
        seq=3,
        subtask=np.arange(n) % 7 + 1,
        contacts=np.arange(n) % 32,
        geometry=Geometry(table_slope=0.01),
    )


def _sample() -> Sample:
    return Sample(1_000_000, 0.01, -0.08, 0.1, 1e-3, -2e-3, 0.5, 1.25, -3.5, 0.01, True)


def _health() -> m.Health:
    return m.Health(
        stamp_ns=1_700_000_000_000_000_000,
        seq=2,
        process="decimator",
        pid=42,
        uptime_s=3.5,
        counts={"received": 10, "bad_json": 1},
        timing={"loop_ms_p50": 0.2, "rate_hz": 50.0},
        host="h",
        last_error="bad json",
    )


def _validator(name: str) -> jsonschema.Draft202012Validator:
    return jsonschema.Draft202012Validator(load_schema(name))


def test_schemas_are_valid_and_listed() -> None:
    names = schema_names()
    for name in ("raw_block", "truth_block", "sample", "health"):
        assert name in names
    for name in names:
        jsonschema.Draft202012Validator.check_schema(load_schema(name))


def test_raw_block_round_trip_is_exact_and_schema_valid() -> None:
    b = _raw(101)
    data = m.encode_raw_block(b)
    _validator("raw_block").validate(json.loads(data))
    r = m.decode_raw_block(data)
    assert (r.stamp_ns, r.seq, r.period_ns, r.n) == (b.stamp_ns, b.seq, b.period_ns, 101)
    for k in RAW_FIELDS:
        assert r.columns[k].dtype == np.float64
        assert np.array_equal(r.columns[k], b.columns[k])  # bit-exact (repr round trip)
    assert np.array_equal(r.switch, b.switch) and r.switch.dtype == np.bool_


def test_truth_block_round_trip() -> None:
    b = _truth(9)
    d = m.truth_block_to_dict(b)
    _validator("truth_block").validate(d)
    assert d["geometry"]["hole_width"] == b.geometry.hole_width
    r = m.decode_truth_block(m.encode_truth_block(b))
    assert np.array_equal(r.subtask, b.subtask) and np.array_equal(r.contacts, b.contacts)
    assert r.geometry == b.geometry and r.seq == 3 and r.n == 9


def test_sample_round_trip_with_seq() -> None:
    s = _sample()
    data = m.encode_sample(s, seq=11)
    _validator("sample").validate(json.loads(data))
    assert m.decode_sample(data) == s
    assert m.decode_sample_with_seq(data) == (s, 11)
    assert m.decode("sample", json.loads(data)) == s


def test_health_round_trip() -> None:
    h = _health()
    d = m.health_to_dict(h)
    _validator("health").validate(d)
    assert m.decode_health(m.encode_health(h)) == h


def _set(d: dict[str, Any], path: str, value: Any) -> dict[str, Any]:
    d = copy.deepcopy(d)
    node = d
    *head, last = path.split(".")
    for p in head:
        node = node[p]
    if value is _DELETE:
        del node[last]
    else:
        node[last] = value
    return d


_DELETE = object()

_BAD: list[tuple[str, str, Any, str]] = [
    ("raw_block", "stamp_ns", _DELETE, "missing field"),
    ("raw_block", "stamp_ns", 1.5, "expected an integer"),
    ("raw_block", "stamp_ns", True, "expected an integer"),
    ("raw_block", "seq", -1, ">= 0"),
    ("raw_block", "n", 0, "in 1..100000"),
    ("raw_block", "extra", 1, "unknown field"),
    ("raw_block", "columns.fx", [1.0, 2.0], "expected 5 values"),
    ("raw_block", "columns.fy", [1.0, "2", 3.0, 4.0, 5.0], "expected numbers"),
    ("raw_block", "columns.fy", [1.0, True, 3.0, 4.0, 5.0], "expected numbers"),
    ("raw_block", "columns.fy", [1.0, None, 3.0, 4.0, 5.0], "expected numbers"),
    ("raw_block", "columns.torque", _DELETE, "missing field"),
    ("raw_block", "columns.mass", [0.0] * 5, "unknown field"),
    ("raw_block", "columns", [], "expected an object"),
    ("raw_block", "switch", [0, 1, 0, 1, 0], "expected booleans"),
    ("raw_block", "switch", "yes", "expected an array"),
    ("truth_block", "subtask", [1, 2, 8, 1, 1], "in 1..7"),
    ("truth_block", "contacts", [0, 0, 32, 0, 0], "in 0..31"),
    ("truth_block", "contacts", [0, 0, 1.0, 0, 0], "expected integers"),
    ("truth_block", "geometry.peg_width", "w", "expected a number"),
    ("truth_block", "geometry.hole_depth", _DELETE, "missing field"),
    ("sample", "x", "0", "expected a number"),
    ("sample", "switch", 1, "expected true or false"),
    ("sample", "theta", _DELETE, "missing field"),
    ("sample", "stamp_ns", -5, ">= 0"),
    ("health", "status", "fine", "expected one of"),
    ("health", "counts", {"x": -1}, ">= 0"),
    ("health", "counts", {"x": 1.5}, "expected an integer"),
    ("health", "process", "", "non-empty"),
    # bounded decode: nothing out of range reaches arithmetic
    ("sample", "stamp_ns", 2**63, "2\\^63-1"),
    ("sample", "stamp_ns", 10**30, "integer literal of 31 characters"),
    ("sample", "seq", 2**64 - 3334, "integer literal of 20|2\\^63-1"),
    ("sample", "x", 10**399, "integer literal of 400 characters"),
    ("sample", "fx", -2e6, "<= 1e\\+06"),
    ("raw_block", "stamp_ns", 2**63, "2\\^63-1"),
    ("raw_block", "columns.fy", [0.0, 0.0, 3e6, 0.0, 0.0], "fy\\[2\\]: expected \\|value\\|"),
    ("raw_block", "columns.fy", [0.0, 0.0, 10**399, 0.0, 0.0], "integer literal"),
    ("truth_block", "geometry.peg_width", 1e300, "<= 1e\\+06"),
    ("health", "counts", {"x": 2**63}, "2\\^63-1"),
]

_SCHEMA_CANNOT_SAY = {("columns.fx", "expected 5 values"), ("contacts", "expected integers")}

_GOOD = {
    "raw_block": lambda: m.raw_block_to_dict(_raw()),
    "truth_block": lambda: m.truth_block_to_dict(_truth()),
    "sample": lambda: m.sample_to_dict(_sample(), 0),
    "health": lambda: m.health_to_dict(_health()),
}


@pytest.mark.parametrize(("name", "path", "value", "reason"), _BAD)
def test_bad_fields_rejected_with_reason_by_decoder_and_schema(
    name: str, path: str, value: Any, reason: str
) -> None:
    d = _set(_GOOD[name](), path, value)
    with pytest.raises(MessageError, match=reason):
        m.decode(name, m.to_json(d))
    # The decoder is stricter than JSON Schema can say in two ways: arrays must have n items,
    # and integers must be written without a fraction (the schema's "integer" accepts 1.0).
    if (path, reason) not in _SCHEMA_CANNOT_SAY:
        assert not _validator(name).is_valid(d)


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"not json", "not JSON"),
        (b"\xff\xfe", "not UTF-8"),
        (b"[1, 2]", "expected an object"),
        (b'{"stamp_ns": NaN}', "non-finite number NaN"),
        (b'{"stamp_ns": -Infinity}', "non-finite number -Infinity"),
        (b"[" * 100_000, "not JSON"),
    ],
)
def test_bad_payloads(payload: bytes, reason: str) -> None:
    with pytest.raises(MessageError, match=reason):
        m.decode_sample(payload)


def test_overflowing_number_is_non_finite() -> None:
    d = m.sample_to_dict(_sample(), 0)
    text = json.dumps(d).replace('"x": 0.01', '"x": 1e999')
    with pytest.raises(MessageError, match="finite"):
        m.decode_sample(text.encode())
    raw = m.raw_block_to_dict(_raw())
    raw["columns"]["fx"][2] = float("inf")
    with pytest.raises(MessageError, match=r"columns.fx\[2\]: expected a finite number"):
        m.decode_raw_block(raw)


def test_bounds_hold_for_mappings_too() -> None:
    """A dict handed to a decoder (not parsed JSON) with a 400-digit integer is refused
    with a reason, never an OverflowError."""
    d = m.sample_to_dict(_sample(), 0)
    for k in ("x", "stamp_ns", "seq"):
        with pytest.raises(MessageError, match=k):
            m.decode_sample({**d, k: 10**400})
    raw = m.raw_block_to_dict(_raw())
    raw["columns"]["fx"][1] = 10**400
    with pytest.raises(MessageError, match="columns.fx"):
        m.decode_raw_block(raw)
    raw = m.raw_block_to_dict(_raw())
    raw["columns"]["fx"] = np.array([0.0, 0.0, 0.0, 5e6, 0.0])
    with pytest.raises(MessageError, match=r"columns.fx\[3\]"):
        m.decode_raw_block(raw)


def test_largest_accepted_values_decode() -> None:
    d = m.sample_to_dict(_sample(), 2**63 - 1)
    d.update(stamp_ns=2**63 - 1, fx=m.MAX_ABS_VALUE, fy=-m.MAX_ABS_VALUE)
    s, seq = m.decode_sample_with_seq(m.to_json(d))
    assert (s.stamp_ns, seq, s.fx, s.fy) == (2**63 - 1, 2**63 - 1, 1e6, -1e6)
    _validator("sample").validate(d)


def test_huge_payload_refused_unparsed() -> None:
    with pytest.raises(MessageError, match="exceeds"):
        m.parse_json(b" " * (m.MAX_PAYLOAD_BYTES + 1))


def test_encoding_non_finite_raises_message_error() -> None:
    b = _raw()
    b.columns["fx"][0] = np.nan
    with pytest.raises(MessageError, match="cannot encode"):
        m.encode_raw_block(b)


def test_unknown_type() -> None:
    with pytest.raises(MessageError, match="no decoder"):
        m.decode("nope", b"{}")
