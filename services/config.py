"""Service configuration: one TOML file, defaults in code, env and command-line overrides.

Precedence (lowest first): dataclass defaults < TOML file < environment variables
``PROPID_<SECTION>_<KEY>`` < ``--set section.key=value`` < dedicated flags (``--rig`` ...).

Every section is a dataclass with defaults, checked in ``__post_init__`` (ConfigError naming
the key and the expected form). A service's config dataclass may declare a field ``common:
CommonConfig``; the loader fills it from the ``[common]`` section, so ``main(config, session)``
reaches the rig name as ``config.common.rig``.

Example file (see deploy/propid.toml)::

    [common]
    rig = "rig1"
    mode = "client"
    connect = ["tcp/router.lab:7447"]

    [controller]
    speed = 1.0
    trials = 1

Override values are parsed as TOML values when they parse (``2.5``, ``true``,
``["tcp/a:1", "tcp/b:2"]``) and otherwise taken as bare strings; a list of strings also
accepts a comma-separated form (``tcp/a:1,tcp/b:2``).

Other modules add their sections with :func:`register_section` (at import) or by listing a
lazy ``"module:Class"`` reference in ``SECTIONS``.
"""

from __future__ import annotations

import dataclasses
import enum
import importlib
import math
import os
import re
import tomllib
import types
import typing
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin

from propid.core.errors import ConfigError
from propid.core.ident.refine import MAX_ANGULAR_COMPLIANCE, MAX_COMPLIANCE

T = TypeVar("T")

#: The loopback port of the embedded default (peer mode, scouting off). Distinct from
#: zenohd's 7447 so a local router or other Zenoh applications never join by accident.
DEFAULT_PORT = 7457

#: Environment variable naming the config file when ``--config`` is not given.
CONFIG_ENV = "PROPID_CONFIG"

_RIG_RE = re.compile(r"^[A-Za-z0-9_\-]+$")
_LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")


def _check_endpoints(key: str, endpoints: list[str]) -> None:
    for ep in endpoints:
        if not isinstance(ep, str) or "/" not in ep or ep.startswith("/"):
            raise ConfigError(key, "a list of Zenoh locators like 'tcp/host:port'", endpoints)


@dataclass
class CommonConfig:
    """The ``[common]`` section every process reads.

    ``mode`` "peer" with empty ``connect`` and ``listen`` is the embedded default: listen on
    ``tcp/127.0.0.1:<port>`` (and an ephemeral loopback port) and connect to
    ``tcp/127.0.0.1:<port>``, so processes on one machine find each other without a router
    (services/session.py explains why this survives any process restarting). "client" connects
    to the routers in ``connect`` (``tcp/127.0.0.1:<port>`` when empty).
    ``zenoh_config`` optionally names a Zenoh JSON5 file used as the base configuration.
    ``zenoh_log_level``: Zenoh's own log, routed through Python logging to stderr, from this
    level up (a peer dialling itself on the shared port is logged at DEBUG only).

    ``arm_compliance`` (m/N) and ``arm_angular_compliance`` (rad/(N·m)) are the rig's
    calibrated remote-arm compliance (1/stiffness): the encoders lag the tip by the contact
    force over the stiffness, and the joint refinement compensates it (core/ident/refine.py).
    ``arm_compliance_std`` / ``arm_angular_compliance_std`` (same units): how well the
    calibration is known; none or 0 holds it fixed, > 0 makes it the prior of an estimated
    compliance. None = not calibrated: the compliance is estimated from the data with a wide
    PHANToM-class prior. They live here, beside the rig name, because they
    describe the rig: the recorder stores them in every archive's metadata, so ``propid
    identify`` of an archive compensates exactly as the live segmenter did.

    Lab network credentials (deploy/README.md): ``user``/``password`` for the router's
    user/password authentication (the password from the config file or
    ``PROPID_COMMON_PASSWORD``, never the command line; shown as ``***``), and ``tls_ca``,
    ``tls_cert``, ``tls_key`` (PEM files) for TLS links (mutual TLS: the certificate is this
    host's, signed by the lab CA; checked at start, services/tls.py).
    """

    rig: str = "rig1"
    mode: Literal["peer", "client"] = "peer"
    connect: list[str] = field(default_factory=list)
    listen: list[str] = field(default_factory=list)
    port: int = DEFAULT_PORT
    multicast_scouting: bool = False
    zenoh_config: str = ""
    log_level: str = "INFO"
    zenoh_log_level: str = "WARNING"
    arm_compliance: float | None = None
    arm_angular_compliance: float | None = None
    arm_compliance_std: float | None = None
    arm_angular_compliance_std: float | None = None
    user: str = ""
    password: str = field(default="", repr=False)
    tls_ca: str = ""
    tls_cert: str = ""
    tls_key: str = ""

    def __post_init__(self) -> None:
        self._check_credentials()
        if not _RIG_RE.match(self.rig):
            raise ConfigError("common.rig", "letters, digits, '_' or '-' (a key chunk)", self.rig)
        if self.mode not in ("peer", "client"):
            raise ConfigError("common.mode", "'peer' or 'client'", self.mode)
        _check_endpoints("common.connect", self.connect)
        _check_endpoints("common.listen", self.listen)
        if not 1 <= self.port <= 65535:
            raise ConfigError("common.port", "a TCP port 1..65535", self.port)
        self.log_level = str(self.log_level).upper()
        if self.log_level not in _LOG_LEVELS:
            raise ConfigError("common.log_level", f"one of {_LOG_LEVELS}", self.log_level)
        self.zenoh_log_level = str(self.zenoh_log_level).upper()
        if self.zenoh_log_level not in _LOG_LEVELS:
            raise ConfigError(
                "common.zenoh_log_level", f"one of {_LOG_LEVELS}", self.zenoh_log_level
            )
        for name in (
            "arm_compliance",
            "arm_angular_compliance",
            "arm_compliance_std",
            "arm_angular_compliance_std",
        ):
            v = getattr(self, name)
            if v is not None and not (
                isinstance(v, int | float)
                and not isinstance(v, bool)
                and math.isfinite(v)
                and v >= 0
            ):
                raise ConfigError(
                    f"common.{name}", "none or a finite number >= 0 (m/N, rad/(N·m))", v
                )
        for name, limit, unit in (
            ("arm_compliance", MAX_COMPLIANCE, "m/N"),
            ("arm_compliance_std", MAX_COMPLIANCE, "m/N"),
            ("arm_angular_compliance", MAX_ANGULAR_COMPLIANCE, "rad/(N·m)"),
            ("arm_angular_compliance_std", MAX_ANGULAR_COMPLIANCE, "rad/(N·m)"),
        ):
            v = getattr(self, name)
            if v is not None and v > limit:
                raise ConfigError(
                    f"common.{name}", f"at most {limit:g} {unit} (is the value in mm/N?)", v
                )
        if self.zenoh_config and not Path(self.zenoh_config).is_file():
            raise ConfigError(
                "common.zenoh_config", "an existing Zenoh JSON5 file", self.zenoh_config
            )

    def _check_credentials(self) -> None:
        """User/password and TLS files (deploy/README.md): both or neither of user and
        password; the three TLS files together, the certificate valid and signed by the CA."""
        if bool(self.user) != bool(self.password):
            missing = "common.password" if self.user else "common.user"
            raise ConfigError(missing, "set together with the other (user and password)", "")
        if self.password:
            self.password = Secret(self.password)
        tls = {"common.tls_ca": self.tls_ca, "common.tls_cert": self.tls_cert}
        tls["common.tls_key"] = self.tls_key
        if any(tls.values()) and not all(tls.values()):
            unset = [k for k, v in tls.items() if not v]
            raise ConfigError(unset[0], "set with the other TLS files (ca, cert, key)", "")
        if all(tls.values()):
            from .tls import check_certificate

            keys = ("common.tls_cert", "common.tls_key", "common.tls_ca")
            check_certificate(self.tls_cert, self.tls_key, self.tls_ca, keys=keys)
        uses_tls = any(ep.startswith(("tls/", "quic/")) for ep in self.connect + self.listen)
        if uses_tls and not self.tls_ca:
            raise ConfigError("common.tls_ca", "the lab CA file for tls/ endpoints", "")


class Secret(str):
    """A password: a str for Zenoh, shown as ``***`` by repr and in copies, so
    ``dataclasses.asdict`` (``--print-config``, archive metadata) never holds it."""

    def __repr__(self) -> str:
        return "'***'"

    def __deepcopy__(self, _memo: object) -> str:
        return "***"

    def __copy__(self) -> str:
        return "***"


@dataclass
class ControllerConfig:
    """``[controller]``: the simulated controller (services/controller.py).

    ``speed`` is the simulated-time rate relative to wall time (2.0 = twice real time) or
    "max" (as fast as subscribers take the data: reliable + BLOCK publishers); ``pacing`` is
    services/pacing.py's mode for the per-block deadlines ("spin", "sleep"), or "step": each
    100 µs step at its own deadline (sleep then spin), ``rt_priority`` its SCHED_FIFO
    priority (0 = normal scheduling; 10 is what bench/controller.py measures; needs
    CAP_SYS_NICE, refused with a warning otherwise). ``trials`` runs
    that many trials one after another (0 = forever), ``pause_s`` of wall time apart; trial k
    uses seed ``seed + k``. ``block`` is the number of 10 kHz steps per raw block;
    ``max_trial_s`` caps a trial's simulated time. ``wait_for`` names processes (e.g.
    ``["decimator", "recorder"]``) whose liveliness tokens must exist before the first block
    is published (at most ``wait_timeout_s``), so nothing is published into the void.
    ``publish_queue`` bounds the loop → publishing-thread queue (messages; full = dropped,
    counted in health, except at speed "max" where the loop waits); while subscribers that
    were there are gone (a router outage) the publishing thread holds the queue up to
    ``hold_s`` s (0 = never), so a short outage delays the data instead of losing it.
    """

    common: CommonConfig = field(default_factory=CommonConfig)
    seed: int = 0
    randomise: bool = False
    speed: float | Literal["max"] = 1.0
    pacing: Literal["spin", "sleep", "step"] = "spin"
    rt_priority: int = 0
    block: int = 100
    trials: int = 1
    pause_s: float = 1.0
    truth: bool = True
    max_trial_s: float = 60.0
    wait_for: list[str] = field(default_factory=list)
    wait_timeout_s: float = 30.0
    health_period_s: float = 1.0
    publish_queue: int = 6000
    hold_s: float = 30.0

    def __post_init__(self) -> None:
        if not isinstance(self.publish_queue, int) or self.publish_queue < 1:
            raise ConfigError(
                "controller.publish_queue", "an integer >= 1 (messages)", self.publish_queue
            )
        if self.speed != "max" and not (
            isinstance(self.speed, (int, float)) and math.isfinite(self.speed) and self.speed > 0
        ):
            raise ConfigError("controller.speed", "a positive number or 'max'", self.speed)
        if not 1 <= self.block <= 100_000:
            raise ConfigError(
                "controller.block", "an integer 1..100000 (steps per block)", self.block
            )
        if not 0 <= self.rt_priority <= 99:
            raise ConfigError(
                "controller.rt_priority", "an integer 0..99 (0 = off)", self.rt_priority
            )
        if self.trials < 0:
            raise ConfigError("controller.trials", "an integer >= 0 (0 = forever)", self.trials)
        for name in ("pause_s", "max_trial_s", "wait_timeout_s", "health_period_s", "hold_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ConfigError(f"controller.{name}", "a finite number >= 0 (seconds)", v)
        if self.health_period_s <= 0:
            raise ConfigError("controller.health_period_s", "a positive number (s)", 0)


@dataclass
class DecimatorServiceConfig:
    """``[decimator]``: the decimator service (services/decimator.py); ``mode``,
    ``max_fill_ms``, ``switch_window_ms`` and ``resync_blocks`` are those of
    core/decimate.py's DecimatorConfig; ``queue_size`` bounds the callback → worker queue
    (overflow is counted as drops); the last ``recent_s`` s of samples published are kept and
    answered on ``teleop/recent`` (a restarted segmenter catches up from them; 0 = off)."""

    common: CommonConfig = field(default_factory=CommonConfig)
    mode: Literal["filter", "subsample"] = "subsample"
    max_fill_ms: float = 50.0
    switch_window_ms: float = 20.0
    resync_blocks: int = 3
    queue_size: int = 10_000
    health_period_s: float = 1.0
    recent_s: float = 30.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.recent_s) and self.recent_s >= 0):
            raise ConfigError("decimator.recent_s", "a number >= 0 (s)", self.recent_s)
        if self.queue_size < 1:
            raise ConfigError("decimator.queue_size", "an integer >= 1", self.queue_size)
        if not (math.isfinite(self.health_period_s) and self.health_period_s > 0):
            raise ConfigError(
                "decimator.health_period_s", "a positive number (s)", self.health_period_s
            )
        self.core()  # checks the decimator fields (ConfigError names decimator.<key>)

    def core(self) -> Any:
        """The core DecimatorConfig of these settings."""
        from propid.core.stream.decimate import DecimatorConfig

        return DecimatorConfig(
            mode=self.mode,
            max_fill_ms=self.max_fill_ms,
            switch_window_ms=self.switch_window_ms,
            resync_blocks=self.resync_blocks,
        )


#: Section name → dataclass, or a lazy "module:attr" reference resolved when the section is
#: loaded or validated. Sections reserved here but not yet implemented map to None: their
#: tables are accepted unvalidated until their dataclass is registered.
SECTIONS: dict[str, type | str | None] = {
    "common": CommonConfig,
    "controller": ControllerConfig,
    "decimator": DecimatorServiceConfig,
    "segmenter": "propid.services.segmenter:Config",
    "recorder": "propid.services.recorder:Config",
    "replay": "propid.services.replay:Config",
    "identify": "propid.services.identify_cmd:Config",
    "query": "propid.services.query:Config",
    "status": "propid.services.status:Config",
    "up": "propid.services.up:Config",
    "demo": "propid.services.demo:Config",
    "info": "propid.services.info:Config",
    "view": "propid.services.view:Config",
    "router": "propid.services.router:Config",
}


def register_section(name: str, cls: type) -> type:
    """Register (or replace) the dataclass of section ``name``; returns ``cls``."""
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"section {name!r}: {cls!r} is not a dataclass")
    SECTIONS[name] = cls
    return cls


def section_class(name: str) -> type | None:
    """The dataclass of a section (resolving lazy references), None if reserved only."""
    if name not in SECTIONS:
        raise ConfigError(name, f"a section among {sorted(SECTIONS)}", name)
    ref = SECTIONS[name]
    if isinstance(ref, str):
        module, _, attr = ref.partition(":")
        try:
            ref = getattr(importlib.import_module(module), attr)
        except (ImportError, AttributeError):
            return None
        SECTIONS[name] = ref
    return ref


# ---------------------------------------------------------------------------- raw sources


def read_toml(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Parse a TOML config file; ConfigError (key 'config') when unreadable or invalid."""
    p = Path(path)
    try:
        with p.open("rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError("config", "an existing TOML file", str(p)) from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError("config", f"valid TOML ({e})", str(p)) from None
    for name, table in data.items():
        if not isinstance(table, dict):
            raise ConfigError(name, "a [section] table", table)
    return data


def _parse_text(text: str) -> Any:
    """A TOML value if ``text`` parses as one, else the bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _put(tree: dict[str, Any], dotted: list[str], value: Any) -> None:
    node = tree
    for part in dotted[:-1]:
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise ConfigError(".".join(dotted), "a key inside a table", value)
    node[dotted[-1]] = value


def parse_sets(items: Iterable[str]) -> dict[str, Any]:
    """``["section.key=value", ...]`` → nested dict (values parsed as TOML when possible)."""
    tree: dict[str, Any] = {}
    for item in items:
        path, sep, text = item.partition("=")
        dotted = path.strip().split(".")
        if not sep or len(dotted) < 2 or not all(dotted):
            raise ConfigError(item, "--set section.key=value", item)
        _put(tree, dotted, _parse_text(text.strip()))
    return tree


def _fields_of(cls: type) -> dict[str, Any]:
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls) if f.init}


def _env_key(section_cls: type, rest: list[str]) -> list[str] | None:
    """Map upper-case env tokens to a field path of ``section_cls`` (nested dataclasses)."""
    fields_ = _fields_of(section_cls)
    for i in range(len(rest), 0, -1):
        name = "_".join(rest[:i]).lower()
        if name not in fields_:
            continue
        if i == len(rest):
            return [name]
        sub = fields_[name]
        if isinstance(sub, type) and dataclasses.is_dataclass(sub):
            tail = _env_key(sub, rest[i:])
            if tail is not None:
                return [name, *tail]
    return None


def parse_env(env: Mapping[str, str]) -> dict[str, Any]:
    """``PROPID_<SECTION>_<KEY>=value`` → nested dict. Variables whose section is not a
    known section are ignored (e.g. PROPID_CONFIG); an unknown key in a known, implemented
    section raises ConfigError."""
    tree: dict[str, Any] = {}
    names = sorted(SECTIONS, key=len, reverse=True)
    for var, text in env.items():
        if not var.startswith("PROPID_") or var == CONFIG_ENV:
            continue
        tokens = var[len("PROPID_") :].split("_")
        for name in names:
            n = len(name.split("_"))
            if [t.lower() for t in tokens[:n]] != name.split("_") or len(tokens) <= n:
                continue
            cls = section_class(name)
            path: list[str] | None
            if cls is None:
                path = ["_".join(tokens[n:]).lower()]
            else:
                path = _env_key(cls, tokens[n:])
                if path is None:
                    raise ConfigError(var, f"a key of [{name}]: {sorted(_fields_of(cls))}", text)
            _put(tree, [name, *path], _parse_text(text))
            break
    return tree


def merge(*trees: Mapping[str, Any]) -> dict[str, Any]:
    """Deep-merge nested dicts, later ones winning."""
    out: dict[str, Any] = {}
    for tree in trees:
        for k, v in tree.items():
            if isinstance(v, Mapping) and isinstance(out.get(k), dict):
                out[k] = merge(out[k], v)
            elif isinstance(v, Mapping):
                out[k] = merge(v)
            else:
                out[k] = v
    return out


# ---------------------------------------------------------------------------- typing


def _type_name(tp: Any) -> str:
    origin = get_origin(tp)
    if origin is Literal:
        return " or ".join(repr(a) for a in get_args(tp))
    if origin in (list, tuple):
        args = get_args(tp)
        return f"a list of {_type_name(args[0])}" if args else "a list"
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a) for a in get_args(tp))
    if tp is type(None):
        return "none"
    if tp is float:
        return "a number"
    if tp is int:
        return "an integer"
    if tp is bool:
        return "true or false"
    if tp is str:
        return "a string"
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return " or ".join(repr(m.value) for m in tp)
    return getattr(tp, "__name__", str(tp))


def _coerce(key: str, tp: Any, value: Any) -> Any:
    """Check (and gently convert) ``value`` against the annotation ``tp``."""
    origin = get_origin(tp)
    bad = ConfigError(key, _type_name(tp), value)
    if origin in (typing.Union, types.UnionType):
        return _coerce_union(key, tp, value, bad)
    if origin is Literal:
        if value in get_args(tp):
            return value
        raise bad
    if origin in (list, tuple):
        return _coerce_sequence(key, tp, origin, value, bad)
    if tp is Any:
        return value
    if tp is bool or tp is int or tp is float or tp is str:
        return _coerce_scalar(key, tp, value, bad)
    return _coerce_class(key, tp, value, bad)


def _coerce_union(key: str, tp: Any, value: Any, bad: ConfigError) -> Any:
    """``X | Y | None``: None for None or an empty/"none" text when allowed, else the first
    member type ``value`` fits."""
    args = get_args(tp)
    if type(None) in args and (value is None or value in ("", "none", "None")):
        return None
    for a in args:
        if a is type(None):
            continue
        try:
            return _coerce(key, a, value)
        except ConfigError:
            pass
    raise bad


def _coerce_sequence(key: str, tp: Any, origin: Any, value: Any, bad: ConfigError) -> Any:
    """``list[X]`` / ``tuple[X, ...]``: a list or a comma-separated text, each item an X."""
    (inner, *_) = get_args(tp) or (Any,)
    if isinstance(value, str):
        value = [v.strip() for v in value.split(",") if v.strip()]
    if not isinstance(value, (list, tuple)):
        raise bad
    items = [_coerce(key, inner, v) for v in value]
    return tuple(items) if origin is tuple else items


def _coerce_scalar(key: str, tp: type, value: Any, bad: ConfigError) -> Any:
    """``bool`` (also from true/yes/on/1, false/no/off/0), ``int`` (not bool), ``float``
    (finite; ints accepted), ``str``."""
    if tp is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "yes", "on", "1"):
            return True
        if isinstance(value, str) and value.lower() in ("false", "no", "off", "0"):
            return False
        raise bad
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise bad
    if tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            if not math.isfinite(value):
                raise ConfigError(key, "a finite number", value)
            return float(value)
        raise bad
    if isinstance(value, str):
        return value
    raise bad


def _coerce_class(key: str, tp: Any, value: Any, bad: ConfigError) -> Any:
    """An enum (a member, its value or its name), a dataclass (an instance or a table of its
    keys, built recursively) or any other class (an instance)."""
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        if isinstance(value, tp):
            return value
        for member in tp:
            if value == member.value or value == member.name:
                return member
        raise ConfigError(key, " or ".join(repr(m.value) for m in tp), value)
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, Mapping):
            raise ConfigError(key, f"a table of {tp.__name__} keys", value)
        return build(tp, value, prefix=key)
    if isinstance(tp, type) and isinstance(value, tp):
        return value
    raise bad


def build(cls: type[T], table: Mapping[str, Any], prefix: str = "") -> T:
    """Construct dataclass ``cls`` from a (possibly partial) table, type-checking every key;
    unknown keys and wrong types raise ConfigError naming ``prefix.key``."""
    fields_ = _fields_of(cls)
    kwargs: dict[str, Any] = {}
    for k, v in table.items():
        full = f"{prefix}.{k}" if prefix else k
        if k not in fields_:
            raise ConfigError(full, f"a key among {sorted(fields_)}", v)
        kwargs[k] = _coerce(full, fields_[k], v)
    try:
        return cls(**kwargs)
    except ConfigError as e:
        # a core dataclass names its keys by its usual section (e.g. "segmenter.window");
        # nested elsewhere (``segmenter.core``, ``identify.core``) the message names the path
        if prefix and not e.key.startswith(prefix + ".") and e.key != prefix:
            raise ConfigError(
                f"{prefix}.{e.key.rsplit('.', 1)[-1]}", e.expected, e.actual
            ) from None
        raise
    except (TypeError, ValueError) as e:
        raise ConfigError(prefix or cls.__name__, f"valid values ({e})", dict(table)) from None


def validate(tree: Mapping[str, Any]) -> None:
    """Check every section of a merged tree: unknown sections, unknown keys, wrong types."""
    for name, table in tree.items():
        if name not in SECTIONS:
            raise ConfigError(name, f"a section among {sorted(SECTIONS)}", "[" + name + "]")
        if not isinstance(table, Mapping):
            raise ConfigError(name, "a [section] table", table)
        cls = section_class(name)
        if cls is not None:
            build(cls, _without_common(cls, table), prefix=name)


def _without_common(cls: type, table: Mapping[str, Any]) -> Mapping[str, Any]:
    return {k: v for k, v in table.items() if not (k == "common" and "common" in _fields_of(cls))}


# ---------------------------------------------------------------------------- entry point


def load_tree(
    path: str | os.PathLike[str] | None = None,
    *,
    env: Mapping[str, str] | None = None,
    sets: Iterable[str] = (),
    overrides: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The merged, validated raw tree (file < env < --set < overrides)."""
    env = os.environ if env is None else env
    if path is None and env.get(CONFIG_ENV):
        path = env[CONFIG_ENV]
    file_tree = read_toml(path) if path is not None else {}
    tree = merge(file_tree, parse_env(env), parse_sets(sets), overrides or {})
    validate(tree)
    return tree


def load(
    cls: type[T],
    section: str,
    path: str | os.PathLike[str] | None = None,
    *,
    env: Mapping[str, str] | None = None,
    sets: Iterable[str] = (),
    overrides: Mapping[str, Any] | None = None,
) -> T:
    """Load the config of one service: section ``section`` as dataclass ``cls``, with its
    ``common`` field (if it has one) filled from ``[common]``.

    ``overrides`` is a nested dict applied last (the CLI's dedicated flags), e.g.
    ``{"common": {"rig": "rig2"}}``. The whole file is validated, not only this section.
    """
    tree = load_tree(path, env=env, sets=sets, overrides=overrides)
    table = dict(tree.get(section, {}))
    if "common" in _fields_of(cls):
        table["common"] = build(CommonConfig, tree.get("common", {}), prefix="common")
    return build(cls, table, prefix=section)


def load_common(
    path: str | os.PathLike[str] | None = None,
    *,
    env: Mapping[str, str] | None = None,
    sets: Iterable[str] = (),
    overrides: Mapping[str, Any] | None = None,
) -> CommonConfig:
    """Only the ``[common]`` section (e.g. for ``propid query`` or ``status``)."""
    return load(CommonConfig, "common", path, env=env, sets=sets, overrides=overrides)


def as_dict(config: Any) -> dict[str, Any]:
    """A dataclass config as plain data (for metadata records, ``--print-config``)."""
    return dataclasses.asdict(config)
