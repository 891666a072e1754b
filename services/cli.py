"""The ``propid`` console script: one table of subcommands over one config loader.

Each subcommand is a :class:`Command`: its config section and dataclass, its entry point
``main(config, session) -> int`` (or ``main(config) -> int`` when ``session=False``), and
optional extra flags mapped onto config keys. Entry points and dataclasses may be given as
lazy ``"module:attr"`` strings so ``propid --help`` stays fast and one broken module cannot
break the others. Add a subcommand with :func:`register` (or an entry in ``COMMANDS``).

Common flags (every subcommand): ``--config FILE`` (else $PROPID_CONFIG), ``--set
section.key=value`` (repeatable), ``--rig``, ``--mode peer|client``, ``--connect EP``,
``--listen EP`` (repeatable or comma-separated), ``--port``, ``--log-level``,
``--print-config`` (print the effective config as JSON and exit).
Exit codes: the entry point's, 2 for a config error, 1 when the Zenoh session cannot be
opened (e.g. no router in client mode), 130 on a second Ctrl-C.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from propid.core.errors import ConfigError

from . import config as cfgmod


def _resolve(ref: Any) -> Any:
    if isinstance(ref, str):
        module, _, attr = ref.partition(":")
        return getattr(importlib.import_module(module), attr)
    return ref


@dataclass(frozen=True)
class Flag:
    """An extra flag: ``argparse`` arguments plus the config key it sets (``section.key``).
    ``convert`` maps the parsed value to the config value (default: as parsed)."""

    names: tuple[str, ...]
    key: str
    kwargs: dict[str, Any] = field(default_factory=dict)
    convert: Callable[[Any], Any] | None = None


@dataclass(frozen=True)
class Command:
    name: str
    help: str
    section: str
    config_cls: type | str
    main: Callable[..., int] | str
    flags: tuple[Flag, ...] = ()
    session: bool = True
    positional: Callable[[argparse.ArgumentParser], None] | None = None
    # maps parsed positional arguments onto config overrides {section: {key: value}}
    positional_overrides: Callable[[argparse.Namespace], dict[str, Any]] | None = None


def _speed(text: str) -> float | str:
    if text == "max":
        return "max"
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError("a number (× real time) or 'max'") from None


COMMANDS: dict[str, Command] = {}


def register(cmd: Command) -> Command:
    """Add (or replace) a subcommand."""
    COMMANDS[cmd.name] = cmd
    return cmd


register(
    Command(
        name="controller",
        help="run simulated trials, publish teleop/raw and sim/truth",
        section="controller",
        config_cls=cfgmod.ControllerConfig,
        main="propid.services.controller:main",
        flags=(
            Flag(
                ("--speed",), "controller.speed", {"type": _speed, "help": "K × real time or max"}
            ),
            Flag(("--pacing",), "controller.pacing", {"choices": ["spin", "sleep"]}),
            Flag(("--trials",), "controller.trials", {"type": int, "help": "0 = forever"}),
            Flag(("--seed",), "controller.seed", {"type": int}),
            Flag(
                ("--randomise",), "controller.randomise", {"action": "store_true", "default": None}
            ),
            Flag(("--pause",), "controller.pause_s", {"type": float, "help": "s between trials"}),
            Flag(("--block",), "controller.block", {"type": int, "help": "steps per raw block"}),
            Flag(
                ("--wait-for",),
                "controller.wait_for",
                {
                    "action": "append",
                    "help": "process whose liveliness token to wait for (repeatable)",
                },
            ),
            Flag(("--no-truth",), "controller.truth", {"action": "store_false", "default": None}),
        ),
    )
)
register(
    Command(
        name="decimator",
        help="10 kHz teleop/raw → 50 Hz teleop/sample",
        section="decimator",
        config_cls=cfgmod.DecimatorServiceConfig,
        main="propid.services.decimator:main",
        flags=(Flag(("--decimation",), "decimator.mode", {"choices": ["filter", "subsample"]}),),
    )
)
# The lead registers here: segmenter, record (propid.services.recorder:main, section
# "recorder", class "propid.services.recorder:Config"), replay, identify, recover (session=False),
# query, status, up, demo.


def _split_list(values: list[str] | None) -> list[str] | None:
    if values is None:
        return None
    return [v.strip() for item in values for v in item.split(",") if v.strip()]


def build_parser() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    g = common.add_argument_group("common options")
    g.add_argument("--config", metavar="FILE", help="TOML config file (else $PROPID_CONFIG)")
    g.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override one config value (repeatable)",
    )
    g.add_argument("--rig", help="rig name: keys live under propid/<rig>/")
    g.add_argument("--mode", choices=["peer", "client"], help="Zenoh mode")
    g.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="Zenoh endpoint to connect to, e.g. tcp/10.0.0.2:7447 (repeatable)",
    )
    g.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help="Zenoh endpoint to listen on (repeatable)",
    )
    g.add_argument("--port", type=int, help="loopback port of the embedded default (7457)")
    g.add_argument("--log-level", choices=["DEBUG", "INFO", "WARNING", "ERROR"], type=str.upper)
    g.add_argument(
        "--print-config",
        action="store_true",
        help="print the effective configuration as JSON and exit",
    )
    parser = argparse.ArgumentParser(
        prog="propid", description="Real-time identification of contact geometry."
    )
    subs = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for cmd in COMMANDS.values():
        p = subs.add_parser(cmd.name, help=cmd.help, description=cmd.help, parents=[common])
        for f in cmd.flags:
            kwargs = dict(f.kwargs)
            if kwargs.get("action") not in ("store_true", "store_false", "count"):
                kwargs.setdefault("metavar", f.key.partition(".")[2].upper())
            p.add_argument(*f.names, dest=_dest(f), **kwargs)
        if cmd.positional is not None:
            cmd.positional(p)
    return parser


def _dest(f: Flag) -> str:
    return "flag__" + f.key.replace(".", "__")


def overrides_from_args(cmd: Command, args: argparse.Namespace) -> dict[str, Any]:
    """The dedicated flags as a nested override dict (applied after --set)."""
    out: dict[str, Any] = {}
    common: dict[str, Any] = {}
    for name in ("rig", "mode", "port"):
        if getattr(args, name, None) is not None:
            common[name] = getattr(args, name)
    if args.log_level:
        common["log_level"] = args.log_level
    for name in ("connect", "listen"):
        v = _split_list(getattr(args, name, None))
        if v is not None:
            common[name] = v
    if common:
        out["common"] = common
    for f in cmd.flags:
        v = getattr(args, _dest(f), None)
        if v is None:
            continue
        if f.convert is not None:
            v = f.convert(v)
        section, _, k = f.key.partition(".")
        out.setdefault(section, {})[k] = v
    if cmd.positional_overrides is not None:
        out = cfgmod.merge(out, cmd.positional_overrides(args))
    return out


def load_command_config(cmd: Command, args: argparse.Namespace) -> Any:
    return cfgmod.load(
        _resolve(cmd.config_cls),
        cmd.section,
        args.config,
        sets=args.set,
        overrides=overrides_from_args(cmd, args),
    )


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    cmd = COMMANDS[args.command]
    try:
        config = load_command_config(cmd, args)
    except ConfigError as e:
        print(f"propid {cmd.name}: error: {e}", file=sys.stderr)
        return 2
    if args.print_config:
        print(json.dumps(cfgmod.as_dict(config), indent=2, default=str))
        return 0
    from .runtime import setup_logging

    common = getattr(config, "common", None) or cfgmod.load_common(args.config, sets=args.set)
    setup_logging(common.log_level, cmd.name)
    entry = _resolve(cmd.main)
    try:
        if not cmd.session:
            return int(entry(config))
        import zenoh

        from .session import open_session

        try:
            session = open_session(common)
        except zenoh.ZError as e:
            print(f"propid {cmd.name}: error: cannot open the Zenoh session: {e}", file=sys.stderr)
            return 1
        with session:
            return int(entry(config, session))
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
