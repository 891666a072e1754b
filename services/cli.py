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


def _files_positional(p: argparse.ArgumentParser) -> None:
    p.add_argument("files", nargs="*", metavar="FILE", help="MCAP files or folders of them")


def _files_override(section: str) -> Callable[[argparse.Namespace], dict[str, Any]]:
    def convert(args: argparse.Namespace) -> dict[str, Any]:
        return {section: {"files": list(args.files)}} if args.files else {}

    return convert


def _query_positional(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "what",
        nargs="?",
        choices=["estimates", "state", "task"],
        help="what to ask the segmenter (default: estimates)",
    )


def _recover_positional(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", nargs="?", metavar="FILE", help="the unfinished MCAP file")


_JSON = {"action": "store_true", "default": None, "help": "one JSON object on stdout"}

register(
    Command(
        name="segmenter",
        help="50 Hz teleop/sample → ident/state, ident/estimates, ident/events; queryables",
        section="segmenter",
        config_cls="propid.services.segmenter:Config",
        main="propid.services.segmenter:main",
        flags=(
            Flag(
                ("--task-file",), "segmenter.task_file", {"help": "task TOML (default: packaged)"}
            ),
            Flag(
                ("--test-mode",),
                "segmenter.core",
                {"choices": ["r2", "chi2"], "help": "window acceptance test"},
                convert=lambda v: {"test_mode": v},
            ),
            Flag(
                ("--trial-gap",),
                "segmenter.trial_gap_s",
                {"type": float, "help": "s of source time without samples that start a trial"},
            ),
        ),
    )
)
register(
    Command(
        name="record",
        help="archive everything under propid/<rig>/ to MCAP (SIGTERM finishes the file)",
        section="recorder",
        config_cls="propid.services.recorder:Config",
        main="propid.services.recorder:main",
        flags=(
            Flag(("--out", "-o"), "recorder.out", {"help": "folder of the MCAP files"}),
            Flag(
                ("--include",),
                "recorder.include",
                {"action": "append", "help": "topic glob to record (repeatable)"},
            ),
            Flag(
                ("--exclude",),
                "recorder.exclude",
                {"action": "append", "help": "topic glob not to record (repeatable)"},
            ),
        ),
    )
)
register(
    Command(
        name="replay",
        help="republish an archive with its original timing (or --speed K / max)",
        section="replay",
        config_cls="propid.services.replay:Config",
        main="propid.services.replay:main",
        flags=(
            Flag(("--speed",), "replay.speed", {"type": _speed, "help": "K × real time or max"}),
            Flag(("--to-rig",), "replay.rig", {"help": "republish under propid/<RIG>/"}),
            Flag(
                ("--include",),
                "replay.include",
                {"action": "append", "help": "topic glob to replay (repeatable)"},
            ),
            Flag(
                ("--exclude",),
                "replay.exclude",
                {"action": "append", "help": "topic glob not to replay (repeatable)"},
            ),
        ),
        positional=_files_positional,
        positional_overrides=_files_override("replay"),
    )
)
register(
    Command(
        name="identify",
        help="identify the properties offline from an archive (per trial)",
        section="identify",
        config_cls="propid.services.identify_cmd:Config",
        main="propid.services.identify_cmd:main",
        session=False,
        flags=(
            Flag(("--json",), "identify.json", _JSON),
            Flag(
                ("--source",),
                "identify.source",
                {"choices": ["sample", "raw"], "help": "recorded samples or re-decimated raw"},
            ),
            Flag(("--only-rig",), "identify.rig", {"help": "only this rig's keys"}),
            Flag(("--task-file",), "identify.task_file", {"help": "task TOML"}),
            Flag(("--progress",), "identify.progress", {"choices": ["auto", "on", "off"]}),
        ),
        positional=_files_positional,
        positional_overrides=_files_override("identify"),
    )
)
register(
    Command(
        name="recover",
        help="salvage an unfinished MCAP file into a valid indexed one",
        section="recover",
        config_cls="propid.services.recover:Config",
        main="propid.services.recover:main",
        session=False,
        flags=(
            Flag(("--out", "-o"), "recover.out", {"help": "output file"}),
            Flag(("--json",), "recover.json", _JSON),
        ),
        positional=_recover_positional,
        positional_overrides=lambda a: {"recover": {"file": a.file}} if a.file else {},
    )
)
register(
    Command(
        name="query",
        help="ask the segmenter for its current estimates, state or task (from any host)",
        section="query",
        config_cls="propid.services.query:Config",
        main="propid.services.query:main",
        flags=(
            Flag(("--timeout",), "query.timeout_s", {"type": float, "help": "s to wait"}),
            Flag(("--compact",), "query.compact", {"action": "store_true", "default": None}),
        ),
        positional=_query_positional,
        positional_overrides=lambda a: {"query": {"what": a.what}} if a.what else {},
    )
)
register(
    Command(
        name="status",
        help="who is alive on the rig and their last health (counts, timing, errors)",
        section="status",
        config_cls="propid.services.status:Config",
        main="propid.services.status:main",
        flags=(
            Flag(("--json",), "status.json", _JSON),
            Flag(("--wait",), "status.wait_s", {"type": float, "help": "s to listen"}),
        ),
    )
)
register(
    Command(
        name="up",
        help="start every process as its own OS process, supervised; Ctrl-C stops all",
        section="up",
        config_cls="propid.services.up:Config",
        main="propid.services.up:main",
        session=False,
        flags=(
            Flag(
                ("--processes",),
                "up.processes",
                {"help": "comma-separated subset of recorder,decimator,segmenter,controller"},
            ),
            Flag(("--trials",), "up.trials", {"type": int, "help": "0 = forever"}),
        ),
    )
)
register(
    Command(
        name="demo",
        help="one simulated trial end to end through the real processes; estimates vs truth",
        section="demo",
        config_cls="propid.services.demo:Config",
        main="propid.services.demo:main",
        session=False,
        flags=(
            Flag(("--json",), "demo.json", _JSON),
            Flag(("--seed",), "demo.seed", {"type": int}),
            Flag(("--speed",), "demo.speed", {"type": _speed, "help": "K × real time or max"}),
            Flag(("--out",), "demo.out", {"help": "archive folder (default: a temp folder)"}),
        ),
    )
)
register(
    Command(
        name="report",
        help="Table 1 and Figs. 5-8 of archived trials (report.md + self-contained report.html)",
        section="report",
        config_cls="propid.services.report:Config",
        main="propid.services.report:main",
        session=False,
        flags=(
            Flag(("--out", "-o"), "report.out", {"help": "output folder (default: report)"}),
            Flag(
                ("--source",),
                "report.source",
                {"choices": ["sample", "raw"], "help": "recorded samples, or re-decimated raw"},
            ),
            Flag(
                ("--no-refine",),
                "report.refine",
                {"action": "store_false", "default": None, "help": "skip the joint refinement"},
            ),
            Flag(
                ("--compliance",),
                "report.compliance",
                {"type": float, "help": "arm compliance (m/N) for the refinement, 0 = off"},
            ),
            Flag(
                ("--angular-compliance",),
                "report.angular_compliance",
                {"type": float, "help": "arm angular compliance (rad/(N·m)), 0 = off"},
            ),
        ),
        positional=_files_positional,
        positional_overrides=_files_override("report"),
    )
)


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
    setup_logging(common.log_level, cmd.name, zenoh_level=common.zenoh_log_level, route_zenoh=True)
    entry = _resolve(cmd.main)
    if cmd.name == "up" and args.config:
        import os
        from pathlib import Path

        os.environ[cfgmod.CONFIG_ENV] = str(Path(args.config).resolve())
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
