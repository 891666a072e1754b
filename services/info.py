"""``propid info FILE… [--json]``: what an archive holds, as ``mcap info`` tells it but in
propid's terms — files, channels (topic, schema, messages), time span, rigs, the trials its
samples split into (as ``identify`` splits them), and the arm compliance the recorder stored.

Exit 0; 2 for a missing or non-MCAP file; 1 for an MCAP file without propid data.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from propid.core.errors import ConfigError, MessageError
from propid.core.stream.trials import split_trials

from .config import register_section


@dataclass
class Config:
    """``[info]``: ``files`` (MCAP files or folders), ``json`` output, ``trial_gap_s`` as
    the segmenter's (s of source time without samples that start a trial)."""

    files: list[str] = field(default_factory=list)
    json: bool = False
    trial_gap_s: float = 0.5

    def __post_init__(self) -> None:
        if not (isinstance(self.trial_gap_s, int | float) and self.trial_gap_s > 0):
            raise ConfigError("info.trial_gap_s", "a positive number (s)", self.trial_gap_s)


register_section("info", Config)


def archive_info(files: list[Path], trial_gap_s: float = 0.5) -> dict[str, Any]:
    """The summary object (``--json``'s): files, channels, messages, span, rigs, trials,
    compliance."""
    from propid.core.stream.messages import decode_sample

    from .archive import iter_messages
    from .identify_cmd import archived_common

    channels: dict[str, dict[str, Any]] = {}
    first = last = None
    samples = []
    bad = 0
    for m in iter_messages(files):
        ch = channels.setdefault(
            m.topic, {"topic": m.topic, "schema": m.schema_name, "messages": 0}
        )
        ch["messages"] += 1
        first = m.log_time_ns if first is None else min(first, m.log_time_ns)
        last = m.log_time_ns if last is None else max(last, m.log_time_ns)
        if m.topic.endswith("/teleop/sample"):
            try:
                samples.append(decode_sample(m.data))
            except (MessageError, ValueError, TypeError, KeyError):
                bad += 1
    trials = list(split_trials(samples, int(round(trial_gap_s * 1e9))))
    common = archived_common(files)
    rigs = sorted({t.split("/")[1] for t in channels if t.startswith("propid/") and "/" in t[7:]})
    return {
        "files": [{"path": str(f), "bytes": f.stat().st_size} for f in files],
        "channels": sorted(channels.values(), key=lambda c: c["topic"]),
        "messages": sum(c["messages"] for c in channels.values()),
        "start_ns": first,
        "end_ns": last,
        "duration_s": (last - first) / 1e9 if first is not None and last is not None else 0.0,
        "rigs": rigs,
        "samples": len(samples),
        "undecodable_samples": bad,
        "trials": [
            {"trial": k, "start_ns": t[0].stamp_ns, "end_ns": t[-1].stamp_ns, "samples": len(t)}
            for k, t in enumerate(trials)
        ],
        "compliance": {
            "m_per_n": common.get("arm_compliance"),
            "rad_per_nm": common.get("arm_angular_compliance"),
        },
    }


def format_info(info: dict[str, Any]) -> str:
    """The summary for people."""
    size = sum(f["bytes"] for f in info["files"])
    c = info["compliance"]
    stored = (
        f"{c['m_per_n']} m/N, {c['rad_per_nm']} rad/(N·m)"
        if c["m_per_n"] is not None or c["rad_per_nm"] is not None
        else "none stored"
    )
    lines = [
        f"files:      {len(info['files'])} ({size / 1e6:.1f} MB)",
        f"messages:   {info['messages']}, recorded over {info['duration_s']:.3f} s",
        f"rigs:       {', '.join(info['rigs']) or '—'}",
        f"compliance: {stored}",
        f"trials:     {len(info['trials'])} ({info['samples']} samples, "
        f"{info['undecodable_samples']} undecodable)",
    ]
    for t in info["trials"]:
        lines.append(
            f"  trial {t['trial']}: {t['start_ns'] / 1e9:.3f}–{t['end_ns'] / 1e9:.3f} s, "
            f"{t['samples']} samples"
        )
    width = max([len(ch["topic"]) for ch in info["channels"]] + [5])
    lines.append(f"channels:   {len(info['channels'])}")
    for ch in info["channels"]:
        lines.append(f"  {ch['topic']:<{width}}  {ch['schema'] or '(no schema)':<22} "
                     f"{ch['messages']:>8}")  # fmt: skip
    return "\n".join(lines)


def main(config: Config) -> int:
    """``propid info``: 0; 2 for a missing or non-MCAP file, 1 without propid data."""
    from .archive import ArchiveError
    from .inputs import InputError, archive_inputs, require_propid_data

    try:
        files = archive_inputs(config.files)
        require_propid_data(files)
        info = archive_info(files, config.trial_gap_s)
    except InputError as e:
        print(f"propid info: error: {e}", file=sys.stderr)
        return e.rc
    except (ArchiveError, OSError) as e:
        print(f"propid info: error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(info) if config.json else format_info(info))
    return 0
