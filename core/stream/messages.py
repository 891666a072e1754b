"""Message (de)serialisation: RawBlock, TruthBlock, Sample and Health ↔ dict ↔ JSON bytes.

The wire form is a JSON object per message (docs/design.md 'Conventions'), described by
``schemas/<name>.schema.json``. Every message has ``stamp_ns`` (integer ns, source time) and
``seq`` (per publisher, so gaps show). Decoding validates by hand, fast, and raises
:class:`MessageError` with an actionable reason (missing field, wrong type, non-finite value,
wrong array length, ...); it accepts exactly what the schemas accept. ``NaN``/``Infinity``
tokens (which ``json.loads`` would accept) and overflowing numbers like ``1e999`` are rejected.

Wire forms (all SI units):

* raw_block: ``{stamp_ns, seq, period_ns, n, columns: {<RAW_FIELDS>: [n numbers]},
  switch: [n booleans]}``
* truth_block: ``{stamp_ns, seq, period_ns, n, subtask: [n ints 1..7], contacts: [n ints
  0..31], geometry: {<Geometry fields>, hole_width}}`` (hole_width is derived, ignored on read)
* sample: ``{stamp_ns, seq, x, y, theta, vx, vy, omega, fx, fy, torque, switch}``
* health: see :class:`Health`.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from propid.core.errors import ConfigError, MessageError
from propid.core.model.properties import Geometry
from propid.core.stream.raw import RAW_FIELDS, RawBlock, TruthBlock
from propid.core.stream.sample import FLOAT_FIELDS, Sample

#: Largest payload accepted by the decoders (bytes); larger ones are refused unparsed.
MAX_PAYLOAD_BYTES = 16 * 2**20
#: Largest block (steps per raw/truth block) accepted.
MAX_BLOCK_STEPS = 100_000
#: Largest valid contact mask (five primary contacts, core/raw.CONTACT_BITS).
MAX_CONTACT_MASK = 31

_GEOMETRY_FIELDS = tuple(f.name for f in dataclasses.fields(Geometry))
_NUMBER = (int, float)


# ---------------------------------------------------------------------------- JSON


def _reject_constant(token: str) -> Any:
    raise MessageError(f"non-finite number {token} (JSON allows only finite numbers)")


def parse_json(data: bytes | bytearray | memoryview | str, max_bytes: int = MAX_PAYLOAD_BYTES):
    """Parse one JSON object; MessageError if too large, not UTF-8/JSON, NaN/inf, or not an
    object."""
    if len(data) > max_bytes:
        raise MessageError(f"payload of {len(data)} bytes exceeds the {max_bytes}-byte limit")
    try:
        if not isinstance(data, str):
            data = bytes(data).decode("utf-8")
        obj = json.loads(data, parse_constant=_reject_constant)
    except MessageError:
        raise
    except UnicodeDecodeError as e:
        raise MessageError(f"payload is not UTF-8 ({e.reason} at byte {e.start})") from None
    except (json.JSONDecodeError, RecursionError) as e:
        raise MessageError(f"payload is not JSON ({e})") from None
    if not isinstance(obj, dict):
        raise MessageError(f"payload is a JSON {type(obj).__name__}, expected an object")
    return obj


def to_json(obj: Mapping[str, Any]) -> bytes:
    """Compact UTF-8 JSON; MessageError if anything is non-finite or not serialisable."""
    try:
        return json.dumps(obj, allow_nan=False, separators=(",", ":")).encode("utf-8")
    except (ValueError, TypeError) as e:
        raise MessageError(f"cannot encode message: {e}") from None


def _as_dict(data: bytes | bytearray | memoryview | str | Mapping[str, Any]) -> Mapping[str, Any]:
    if isinstance(data, Mapping):
        return data
    return parse_json(data)


# ---------------------------------------------------------------------------- field checks


def _type_name(v: Any) -> str:
    return "null" if v is None else type(v).__name__


def _check_keys(d: Mapping[str, Any], required: tuple[str, ...], what: str, optional=()) -> None:
    missing = [k for k in required if k not in d]
    if missing:
        raise MessageError(f"{what}: missing field(s) {missing}")
    extra = [k for k in d if k not in required and k not in optional]
    if extra:
        raise MessageError(f"{what}: unknown field(s) {sorted(map(str, extra))}")


def _int(d: Mapping[str, Any], k: str, what: str, lo: int = 0, hi: int | None = None) -> int:
    v = d[k]
    if type(v) is not int:
        raise MessageError(f"{what}.{k}: expected an integer, got {_type_name(v)} {v!r:.40}")
    if v < lo or (hi is not None and v > hi):
        rng = f">= {lo}" if hi is None else f"in {lo}..{hi}"
        raise MessageError(f"{what}.{k}: expected an integer {rng}, got {v}")
    return v


def _float(d: Mapping[str, Any], k: str, what: str) -> float:
    v = d[k]
    if type(v) not in _NUMBER:
        raise MessageError(f"{what}.{k}: expected a number, got {_type_name(v)} {v!r:.40}")
    f = float(v)
    if not math.isfinite(f):
        raise MessageError(f"{what}.{k}: expected a finite number, got {v}")
    return f


def _bool(d: Mapping[str, Any], k: str, what: str) -> bool:
    v = d[k]
    if type(v) is not bool:
        raise MessageError(f"{what}.{k}: expected true or false, got {_type_name(v)} {v!r:.40}")
    return v


def _list(v: Any, name: str, n: int) -> list[Any] | np.ndarray:
    if isinstance(v, np.ndarray):
        if v.ndim != 1:
            raise MessageError(f"{name}: expected a flat array, got shape {v.shape}")
    elif not isinstance(v, list):
        raise MessageError(f"{name}: expected an array, got {_type_name(v)}")
    if len(v) != n:
        raise MessageError(f"{name}: expected {n} values (n), got {len(v)}")
    return v


def _float_array(v: Any, name: str, n: int) -> np.ndarray:
    v = _list(v, name, n)
    if isinstance(v, np.ndarray):
        if v.dtype.kind not in "fiu":
            raise MessageError(f"{name}: expected numbers, got dtype {v.dtype}")
    elif not set(map(type, v)) <= {float, int}:
        bad = next(x for x in v if type(x) not in _NUMBER)
        raise MessageError(f"{name}: expected numbers, got {_type_name(bad)} {bad!r:.40}")
    arr = np.asarray(v, dtype=np.float64)
    if not np.isfinite(arr).all():
        i = int(np.flatnonzero(~np.isfinite(arr))[0])
        raise MessageError(f"{name}[{i}]: expected a finite number, got {arr[i]}")
    return arr


def _int_array(v: Any, name: str, n: int, lo: int, hi: int) -> np.ndarray:
    v = _list(v, name, n)
    if isinstance(v, np.ndarray):
        if v.dtype.kind not in "iu":
            raise MessageError(f"{name}: expected integers, got dtype {v.dtype}")
    elif not set(map(type, v)) <= {int}:
        bad = next(x for x in v if type(x) is not int)
        raise MessageError(f"{name}: expected integers, got {_type_name(bad)} {bad!r:.40}")
    arr = np.asarray(v, dtype=np.int64)
    out = (arr < lo) | (arr > hi)
    if out.any():
        i = int(np.flatnonzero(out)[0])
        raise MessageError(f"{name}[{i}]: expected an integer in {lo}..{hi}, got {arr[i]}")
    return arr


def _bool_array(v: Any, name: str, n: int) -> np.ndarray:
    v = _list(v, name, n)
    if isinstance(v, np.ndarray):
        if v.dtype != np.bool_:
            raise MessageError(f"{name}: expected booleans, got dtype {v.dtype}")
    elif not set(map(type, v)) <= {bool}:
        bad = next(x for x in v if type(x) is not bool)
        raise MessageError(f"{name}: expected booleans, got {_type_name(bad)} {bad!r:.40}")
    return np.asarray(v, dtype=np.bool_)


def _block_header(d: Mapping[str, Any], what: str) -> tuple[int, int, int, int]:
    stamp = _int(d, "stamp_ns", what)
    seq = _int(d, "seq", what)
    period = _int(d, "period_ns", what, lo=1)
    n = _int(d, "n", what, lo=1, hi=MAX_BLOCK_STEPS)
    return stamp, seq, period, n


# ---------------------------------------------------------------------------- raw block

_RAW_KEYS = ("stamp_ns", "seq", "period_ns", "n", "columns", "switch")


def raw_block_to_dict(block: RawBlock) -> dict[str, Any]:
    """The wire dict of a raw block (floats as JSON numbers, exact round trip)."""
    return {
        "stamp_ns": int(block.stamp_ns),
        "seq": int(block.seq),
        "period_ns": int(block.period_ns),
        "n": block.n,
        "columns": {k: np.asarray(block.columns[k], dtype=np.float64).tolist() for k in RAW_FIELDS},
        "switch": np.asarray(block.switch, dtype=np.bool_).tolist(),
    }


def raw_block_from_dict(d: Mapping[str, Any]) -> RawBlock:
    """Validate a wire dict and build the RawBlock (MessageError with the reason)."""
    what = "raw_block"
    _check_keys(d, _RAW_KEYS, what)
    stamp, seq, period, n = _block_header(d, what)
    cols = d["columns"]
    if not isinstance(cols, Mapping):
        raise MessageError(f"{what}.columns: expected an object, got {_type_name(cols)}")
    _check_keys(cols, RAW_FIELDS, f"{what}.columns")
    columns = {k: _float_array(cols[k], f"{what}.columns.{k}", n) for k in RAW_FIELDS}
    switch = _bool_array(d["switch"], f"{what}.switch", n)
    return RawBlock(stamp_ns=stamp, seq=seq, columns=columns, switch=switch, period_ns=period)


def encode_raw_block(block: RawBlock) -> bytes:
    return to_json(raw_block_to_dict(block))


def decode_raw_block(data: bytes | str | Mapping[str, Any]) -> RawBlock:
    return raw_block_from_dict(_as_dict(data))


# ---------------------------------------------------------------------------- truth block

_TRUTH_KEYS = ("stamp_ns", "seq", "period_ns", "n", "subtask", "contacts", "geometry")


def truth_block_to_dict(block: TruthBlock) -> dict[str, Any]:
    """The wire dict of a truth block; geometry carries all nine property keys."""
    return {
        "stamp_ns": int(block.stamp_ns),
        "seq": int(block.seq),
        "period_ns": int(block.period_ns),
        "n": block.n,
        "subtask": np.asarray(block.subtask, dtype=np.int64).tolist(),
        "contacts": np.asarray(block.contacts, dtype=np.int64).tolist(),
        "geometry": block.geometry.as_properties(),
    }


def _geometry(g: Any, what: str) -> Geometry:
    if not isinstance(g, Mapping):
        raise MessageError(f"{what}: expected an object, got {_type_name(g)}")
    _check_keys(g, _GEOMETRY_FIELDS, what, optional=("hole_width",))
    values = {k: _float(g, k, what) for k in _GEOMETRY_FIELDS}
    if "hole_width" in g:
        _float(g, "hole_width", what)
    try:
        return Geometry(**values)
    except ConfigError as e:
        raise MessageError(f"{what}: {e}") from None


def truth_block_from_dict(d: Mapping[str, Any]) -> TruthBlock:
    what = "truth_block"
    _check_keys(d, _TRUTH_KEYS, what)
    stamp, seq, period, n = _block_header(d, what)
    subtask = _int_array(d["subtask"], f"{what}.subtask", n, 1, 7)
    contacts = _int_array(d["contacts"], f"{what}.contacts", n, 0, MAX_CONTACT_MASK)
    geometry = _geometry(d["geometry"], f"{what}.geometry")
    return TruthBlock(
        stamp_ns=stamp,
        seq=seq,
        subtask=subtask,
        contacts=contacts,
        geometry=geometry,
        period_ns=period,
    )


def encode_truth_block(block: TruthBlock) -> bytes:
    return to_json(truth_block_to_dict(block))


def decode_truth_block(data: bytes | str | Mapping[str, Any]) -> TruthBlock:
    return truth_block_from_dict(_as_dict(data))


# ---------------------------------------------------------------------------- sample

_SAMPLE_KEYS = ("stamp_ns", "seq", *FLOAT_FIELDS, "switch")


def sample_to_dict(sample: Sample, seq: int) -> dict[str, Any]:
    """The wire dict of a 50 Hz sample (``seq`` is the publisher's counter)."""
    d: dict[str, Any] = {"stamp_ns": int(sample.stamp_ns), "seq": int(seq)}
    for k in FLOAT_FIELDS:
        d[k] = float(getattr(sample, k))
    d["switch"] = bool(sample.switch)
    return d


def sample_from_dict_with_seq(d: Mapping[str, Any]) -> tuple[Sample, int]:
    """Validate a sample wire dict: (Sample, seq)."""
    what = "sample"
    _check_keys(d, _SAMPLE_KEYS, what)
    stamp = _int(d, "stamp_ns", what)
    seq = _int(d, "seq", what)
    values = {k: _float(d, k, what) for k in FLOAT_FIELDS}
    return Sample(stamp_ns=stamp, switch=_bool(d, "switch", what), **values), seq


def sample_from_dict(d: Mapping[str, Any]) -> Sample:
    return sample_from_dict_with_seq(d)[0]


def encode_sample(sample: Sample, seq: int) -> bytes:
    return to_json(sample_to_dict(sample, seq))


def decode_sample(data: bytes | str | Mapping[str, Any]) -> Sample:
    return sample_from_dict(_as_dict(data))


def decode_sample_with_seq(data: bytes | str | Mapping[str, Any]) -> tuple[Sample, int]:
    return sample_from_dict_with_seq(_as_dict(data))


# ---------------------------------------------------------------------------- health

_HEALTH_KEYS = ("stamp_ns", "seq", "process", "pid", "uptime_s", "status", "counts", "timing")
_HEALTH_OPTIONAL = ("host", "last_error")
HEALTH_STATUS = ("ok", "degraded", "stopping")


@dataclass
class Health:
    """A process's health report (~1 Hz on ``health/<process>``).

    ``stamp_ns``: wall-clock time of the report (ns since the Unix epoch); ``uptime_s``;
    ``status`` one of HEALTH_STATUS; ``counts``: non-negative integer counters supplied by the
    service (e.g. ``received``, ``published``, ``dropped``, ``bad_json``, ``gaps``);
    ``timing``: finite numbers whose names say their unit (``loop_ms_p50``, ``rate_hz``,
    ``lateness_ms_max``, ...); ``last_error``: the latest error reason ("" if none).
    """

    stamp_ns: int
    seq: int
    process: str
    pid: int
    uptime_s: float
    status: str = "ok"
    counts: dict[str, int] = field(default_factory=dict)
    timing: dict[str, float] = field(default_factory=dict)
    host: str = ""
    last_error: str = ""


def health_to_dict(h: Health) -> dict[str, Any]:
    return {
        "stamp_ns": int(h.stamp_ns),
        "seq": int(h.seq),
        "process": h.process,
        "pid": int(h.pid),
        "uptime_s": float(h.uptime_s),
        "status": h.status,
        "counts": {str(k): int(v) for k, v in h.counts.items()},
        "timing": {str(k): float(v) for k, v in h.timing.items()},
        "host": h.host,
        "last_error": h.last_error,
    }


def health_from_dict(d: Mapping[str, Any]) -> Health:
    what = "health"
    _check_keys(d, _HEALTH_KEYS, what, optional=_HEALTH_OPTIONAL)
    for k in ("process", "status", *[k for k in _HEALTH_OPTIONAL if k in d]):
        if not isinstance(d[k], str):
            raise MessageError(f"{what}.{k}: expected a string, got {_type_name(d[k])}")
    if not d["process"]:
        raise MessageError(f"{what}.process: expected a non-empty string")
    if d["status"] not in HEALTH_STATUS:
        raise MessageError(f"{what}.status: expected one of {HEALTH_STATUS}, got {d['status']!r}")
    uptime = _float(d, "uptime_s", what)
    if uptime < 0:
        raise MessageError(f"{what}.uptime_s: expected a number >= 0, got {uptime}")
    counts, timing = d["counts"], d["timing"]
    if not isinstance(counts, Mapping):
        raise MessageError(f"{what}.counts: expected an object, got {_type_name(counts)}")
    if not isinstance(timing, Mapping):
        raise MessageError(f"{what}.timing: expected an object, got {_type_name(timing)}")
    return Health(
        stamp_ns=_int(d, "stamp_ns", what),
        seq=_int(d, "seq", what),
        process=d["process"],
        pid=_int(d, "pid", what),
        uptime_s=uptime,
        status=d["status"],
        counts={k: _int(counts, k, f"{what}.counts") for k in counts},
        timing={k: _float(timing, k, f"{what}.timing") for k in timing},
        host=d.get("host", ""),
        last_error=d.get("last_error", ""),
    )


def encode_health(h: Health) -> bytes:
    return to_json(health_to_dict(h))


def decode_health(data: bytes | str | Mapping[str, Any]) -> Health:
    return health_from_dict(_as_dict(data))


# ---------------------------------------------------------------------------- by name

#: Schema name → (decode dict → object). ``decode(name, data)`` dispatches on it.
DECODERS = {
    "raw_block": raw_block_from_dict,
    "truth_block": truth_block_from_dict,
    "sample": sample_from_dict,
    "health": health_from_dict,
}


def decode(name: str, data: bytes | str | Mapping[str, Any]) -> Any:
    """Decode and validate a message of schema ``name`` (a key of DECODERS)."""
    try:
        fn = DECODERS[name]
    except KeyError:
        raise MessageError(f"no decoder for message type {name!r}") from None
    return fn(_as_dict(data))
