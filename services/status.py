"""``propid status [--json]``: who is alive on the rig and their last health report.

Liveliness tokens (``alive/<process>``, services/health.py ``list_alive``) say who runs now;
health reports heard within ``wait_s`` (``collect_health``) give each one's counts, timing,
status and last error. A process with health but no token is shown as ``gone``.
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass, field
from typing import Any

from propid.core.errors import ConfigError
from propid.core.stream.messages import health_to_dict

from .config import CommonConfig, register_section
from .health import collect_health, list_alive

_MAIN_COUNTS = ("received", "published", "samples", "blocks", "written", "dropped", "drops")


@dataclass
class Config:
    """``[status]``: ``wait_s`` listens that long for health reports (they come ~1 Hz);
    ``json`` prints one JSON object ``{"rig", "alive": [...], "health": {process: report}}``."""

    common: CommonConfig = field(default_factory=CommonConfig)
    wait_s: float = 1.5
    json: bool = False

    def __post_init__(self) -> None:
        if not (math.isfinite(self.wait_s) and self.wait_s > 0):
            raise ConfigError("status.wait_s", "a positive number (s)", self.wait_s)


register_section("status", Config)


def gather(session: Any, rig: str, wait_s: float = 1.5) -> dict[str, Any]:
    """``{"rig", "alive": [names], "health": {name: health dict}}``."""
    health = collect_health(session, rig, wait_s)
    alive = list_alive(session, rig)
    return {
        "rig": rig,
        "alive": alive,
        "health": {name: health_to_dict(h) for name, h in health.items()},
    }


def format_table(status: dict[str, Any]) -> str:
    """One line per process: alive, status, uptime, main counts, timing p99, last error."""
    names = sorted(set(status["alive"]) | set(status["health"]))
    if not names:
        return f"rig {status['rig']}: nobody is alive"
    rows = [f"{'process':<12} {'alive':<5} {'status':<9} {'uptime_s':>9}  counts / timing"]
    for n in names:
        h = status["health"].get(n)
        alive = "yes" if n in status["alive"] else "gone"
        if h is None:
            rows.append(f"{n:<12} {alive:<5} {'?':<9} {'':>9}  (no health heard)")
            continue
        counts = h.get("counts", {})
        main = [f"{k}={counts[k]}" for k in _MAIN_COUNTS if k in counts]
        bad = sum(v for k, v in counts.items() if k.startswith(("bad_", "raw_bad", "rejected")))
        if bad:
            main.append(f"bad={bad}")
        p99 = [f"{k}={v:.2f}" for k, v in h.get("timing", {}).items() if k.endswith("_p99")]
        rows.append(
            f"{n:<12} {alive:<5} {h.get('status', '?'):<9} {h.get('uptime_s', 0):9.1f}  "
            + " ".join(main + p99)
        )
        if h.get("last_error"):
            rows.append(f"{'':<12} last error: {h['last_error']}")
    return "\n".join(rows)


def main(config: Config, session: Any) -> int:
    """0; 1 when nobody is alive on the rig."""
    status = gather(session, config.common.rig, config.wait_s)
    if config.json:
        print(json.dumps(status))
    else:
        print(format_table(status))
    if not status["alive"]:
        print(f"propid status: nobody is alive on rig {config.common.rig!r}", file=sys.stderr)
        return 1
    return 0
