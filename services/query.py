"""``propid query estimates|state|task [--timeout S]``: ask the segmenter from any host.

Sends a Zenoh ``get`` on ``propid/<rig>/ident/<what>`` (the segmenter service's queryables,
services/segmenter.py) and prints the JSON reply. A freshly opened peer session may not have
its links yet, so the query is repeated (every ≤ 1 s) until an answer comes or ``timeout_s``
passes; then exit 1 with a message naming the key. Use ``--connect``/``--mode client`` to ask
across hosts (README.md).
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import dataclass, field
from typing import Any, Literal

from propid.core.errors import ConfigError

from .config import CommonConfig, register_section
from .session import ESTIMATES, STATE, TASK, QueryError, key, query

WHAT = {"estimates": ESTIMATES, "state": STATE, "task": TASK}


@dataclass
class Config:
    """``[query]``: ``what`` to ask ("estimates", "state" or "task"), ``timeout_s`` to wait
    for an answer, ``compact`` prints one line of JSON instead of an indented object."""

    common: CommonConfig = field(default_factory=CommonConfig)
    what: Literal["estimates", "state", "task"] = "estimates"
    timeout_s: float = 5.0
    compact: bool = False

    def __post_init__(self) -> None:
        if self.what not in WHAT:
            raise ConfigError("query.what", f"one of {sorted(WHAT)}", self.what)
        if not (math.isfinite(self.timeout_s) and self.timeout_s > 0):
            raise ConfigError("query.timeout_s", "a positive number (s)", self.timeout_s)


register_section("query", Config)


def ask(session: Any, rig: str, what: str, timeout_s: float = 5.0) -> dict[str, Any] | None:
    """The first answer to ``ident/<what>`` as a dict, None when nobody answered within
    ``timeout_s``; QueryError when the segmenter answered with an error."""
    selector = key(rig, WHAT[what])
    deadline = time.monotonic() + timeout_s
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            return None
        replies = query(session, selector, timeout_s=min(left, 1.0))
        if replies:
            return json.loads(replies[0][1])


def main(config: Config, session: Any) -> int:
    """0 and the JSON on stdout; 1 when nobody answers or the answer is an error."""
    selector = key(config.common.rig, WHAT[config.what])
    try:
        reply = ask(session, config.common.rig, config.what, config.timeout_s)
    except QueryError as e:
        print(f"propid query: {selector} answered with an error: {e}", file=sys.stderr)
        return 1
    if reply is None:
        print(
            f"propid query: nobody answered {selector} within {config.timeout_s:g} s "
            f"(is a segmenter running for rig {config.common.rig!r}, reachable with these "
            "--port/--connect/--mode settings?)",
            file=sys.stderr,
        )
        return 1
    print(json.dumps(reply) if config.compact else json.dumps(reply, indent=2))
    return 0
