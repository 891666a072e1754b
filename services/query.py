"""``propid query estimates|state|task [--json] [--watch] [--timeout S]``: ask the segmenter
from any host.

Sends a Zenoh ``get`` on ``propid/<rig>/ident/<what>`` (the segmenter service's queryables,
services/segmenter.py) and prints the reply for people: the estimates as a table in mm (the
slope as is) with ± std, the state as one line, the task as its subtasks; ``--json`` prints
the reply as JSON (indented; ``--compact``: one line). A freshly opened peer session may not
have its links yet, so the query is repeated (every ≤ 1 s) until an answer comes or
``timeout_s`` passes; then exit 1 with a message naming the key. ``--watch`` then follows
``ident/estimates`` (or ``ident/state``) and prints again whenever a value changes (an
estimate or its std; the state's trial, subtask, attempt or contact), until
Ctrl-C (or ``count`` prints). Use ``--connect``/``--mode client`` to ask across hosts
(README.md).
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
    for an answer, ``json`` prints JSON instead of a table, ``compact`` one line of JSON
    (implies ``json``), ``watch`` follows changes, ``count`` stops watching after that many
    prints (0 = until Ctrl-C)."""

    common: CommonConfig = field(default_factory=CommonConfig)
    what: Literal["estimates", "state", "task"] = "estimates"
    timeout_s: float = 5.0
    compact: bool = False
    json: bool = False
    watch: bool = False
    count: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.count, int) or self.count < 0:
            raise ConfigError("query.count", "an integer >= 0 (0 = until Ctrl-C)", self.count)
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


def format_estimates(reply: dict[str, Any]) -> str:
    """The estimates reply as a table: value and ± std in mm (the slope as is), the number
    of samples and where each value comes from."""
    from propid.core.model.properties import LENGTH_KEYS, PROPERTY_KEYS

    est = reply.get("estimates") or {}
    head = f"trial {reply.get('trial')}, subtask {reply.get('subtask')}"
    if reply.get("refining"):
        head += " (refining)"
    lines = [head, f"{'property':<16} {'estimate':>10} {'± std':>8}  {'unit':<4} {'n':>5}  source"]
    for k in PROPERTY_KEYS:
        e = est.get(k)
        scale, unit = (1e3, "mm") if k in LENGTH_KEYS else (1.0, "")
        if not e or e.get("value") is None:
            lines.append(f"{k:<16} {'—':>10}")
            continue
        std = e.get("std")
        std_s = f"{std * scale:8.3f}" if std is not None else f"{'':>8}"
        lines.append(
            f"{k:<16} {e['value'] * scale:10.3f} {std_s}  {unit:<4} {e.get('n', ''):>5}  "
            f"{e.get('source', '')}"
        )
    return "\n".join(lines)


def format_state(reply: dict[str, Any]) -> str:
    """One line: trial, subtask (name, attempt), contact, samples handled."""
    contact = "in contact" if reply.get("in_contact") else "no contact"
    return (
        f"trial {reply.get('trial')}: subtask {reply.get('subtask')} ({reply.get('name')}, "
        f"attempt {reply.get('attempt')}), {contact}, {reply.get('samples', '?')} samples"
    )


def format_reply(what: str, reply: dict[str, Any], config: Config) -> str:
    """The text ``propid query`` prints for ``reply``."""
    if config.json or config.compact or what == "task":
        return json.dumps(reply) if config.compact else json.dumps(reply, indent=2)
    return format_estimates(reply) if what == "estimates" else format_state(reply)


def _watch(config: Config, session: Any, last: dict[str, Any]) -> int:
    """Print again whenever a new answer differs from the last; 0 at Ctrl-C or ``count``."""
    import threading

    from .runtime import Inbox, install_stop_signals

    stop = threading.Event()
    restore = install_stop_signals(stop)
    inbox = Inbox(maxsize=100)
    suffix = ESTIMATES if config.what == "estimates" else STATE
    sub = session.declare_subscriber(key(config.common.rig, suffix), inbox)
    printed = 1
    try:
        while not stop.is_set() and (config.count == 0 or printed < config.count):
            item = inbox.get(timeout=0.2)
            if item is None:
                continue
            try:
                reply = json.loads(item.payload)
            except ValueError:
                continue
            if _changed(config.what, last, reply):
                print(format_reply(config.what, reply, config), flush=True)
                printed += 1
                last = reply
    finally:
        sub.undeclare()
        restore()
    return 0


def _changed(what: str, old: dict[str, Any], new: dict[str, Any]) -> bool:
    if what == "estimates":  # a value or its std changed (not only the bookkeeping)
        return _numbers(new.get("estimates")) != _numbers(old.get("estimates"))
    fields = ("trial", "subtask", "attempt", "in_contact")
    return any(new.get(f) != old.get(f) for f in fields)


def _numbers(est: Any) -> dict[str, tuple[Any, Any]]:
    if not isinstance(est, dict):
        return {}
    return {k: (e.get("value"), e.get("std")) for k, e in est.items() if isinstance(e, dict)}


def main(config: Config, session: Any) -> int:
    """0 and the answer on stdout; 1 when nobody answers or the answer is an error."""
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
    print(format_reply(config.what, reply, config), flush=True)
    if config.watch and config.what != "task":
        return _watch(config, session, reply)
    return 0
