"""The ``propid`` console script: one table of subcommands over one config loader.

Each subcommand is a :class:`Command`: its config section and dataclass, its entry point
``main(config, session) -> int`` (or ``main(config) -> int`` when ``session=False``), and
optional extra flags mapped onto config keys. Entry points and dataclasses may be given as
lazy ``"module:attr"`` strings so ``propid --help`` stays fast and one broken module cannot
break the others. Add a subcommand with :func:`register` (or an entry in ``COMMANDS``).

Common flags (every subcommand): ``--config FILE`` (else $PROPID_CONFIG), ``--set
section.key=value`` (repeatable), ``--rig``, ``--mode peer|client``, ``--connect EP``,
``--listen EP`` (repeatable or comma-separated), ``--port``, ``--log-level``,
``--print-config`` (print the effective config as JSON and exit). The offline commands
(``identify``, ``recover``, ``report``, ``info``, ``completion``) have no Zenoh flags.
Exit codes: the entry point's, 2 for a config error (also ``--set common.password``: secrets
never come from the command line), a bad flag (the subcommand's usage on stderr) or a router
that refuses this host's credentials or certificate (services/netcheck.py names which), 1 when
the Zenoh session cannot be opened otherwise (e.g. no router reachable in client mode), 130 on
a second Ctrl-C, 141 when stdout is closed early (``propid … | head``: nothing printed about
it).
Unknown ``PROPID_*`` environment variables are warned about on stderr (a typo is otherwise a
setting silently not applied).
"""

from __future__ import annotations

import argparse
import difflib
import importlib
import json
import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from propid import __version__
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
    #: False for offline commands: no --rig/--mode/--connect/--listen/--port flags
    zenoh: bool = True
    #: ``check(config) -> rc`` run before the session opens (0 = go on), e.g. input files
    check: Callable[[Any], int] | str | None = None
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
            Flag(
                ("--pacing",),
                "controller.pacing",
                {"choices": ["spin", "sleep"], "help": "how to wait between blocks"},
            ),
            Flag(("--trials",), "controller.trials", {"type": int, "help": "0 = forever"}),
            Flag(("--seed",), "controller.seed", {"type": int, "help": "seed of the first trial"}),
            Flag(
                ("--randomise",),
                "controller.randomise",
                {
                    "action": "store_true",
                    "default": None,
                    "help": "draw each trial's geometry at random (seeded)",
                },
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
            Flag(
                ("--no-truth",),
                "controller.truth",
                {"action": "store_false", "default": None, "help": "do not publish sim/truth"},
            ),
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
        flags=(
            Flag(
                ("--decimation",),
                "decimator.mode",
                {"choices": ["filter", "subsample"], "help": "anti-alias filter or subsample"},
            ),
        ),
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
        check="propid.services.replay:check_inputs",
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
            Flag(
                ("--progress",),
                "identify.progress",
                {
                    "choices": ["auto", "on", "off"],
                    "help": "progress bar on stderr (auto: long archives, stderr a terminal)",
                },
            ),
            Flag(("--jobs",), "identify.jobs", {"type": int, "help": "trials in N processes"}),
            Flag(
                ("--provisional",),
                "identify.provisional",
                {
                    "action": "store_true",
                    "default": None,
                    "help": "also run the live fast path (provisional/confirmed/retracted "
                    "events); the estimates are the same either way",
                },
            ),
        ),
        zenoh=False,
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
        zenoh=False,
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
            Flag(
                ("--compact",),
                "query.compact",
                {"action": "store_true", "default": None, "help": "with --json: one line"},
            ),
            Flag(("--json",), "query.json", _JSON),
            Flag(
                ("--watch",),
                "query.watch",
                {"action": "store_true", "default": None, "help": "follow changes until Ctrl-C"},
            ),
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
                {
                    "help": "comma-separated subset of recorder (or record), decimator, "
                    "segmenter, controller, and view (not by default)"
                },
                convert=lambda v: [p.strip() for p in v.split(",") if p.strip()],
            ),
            Flag(
                ("--trials",),
                "up.trials",
                {"type": int, "help": "trials to run, then stop everything (0 = forever)"},
            ),
            Flag(("--out", "-o"), "up.out", {"help": "archive folder of the recorder"}),
        ),
    )
)
register(
    Command(
        name="router",
        help="the lab's Zenoh router (mutual TLS, user/password, access control; deploy/)",
        section="router",
        config_cls="propid.services.router:Config",
        main="propid.services.router:main",
        session=False,
        flags=(Flag(("--router-config",), "router.config", {"help": "Zenoh JSON5 router file"}),),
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
            Flag(("--seed",), "demo.seed", {"type": int, "help": "seed of the simulated trial"}),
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
        zenoh=False,
    )
)
register(
    Command(
        name="info",
        help="what an archive holds: channels, counts, duration, trials, rig, compliance",
        section="info",
        config_cls="propid.services.info:Config",
        main="propid.services.info:main",
        session=False,
        flags=(Flag(("--json",), "info.json", _JSON),),
        positional=_files_positional,
        positional_overrides=_files_override("info"),
        zenoh=False,
    )
)
register(
    Command(
        name="view",
        help="live Foxglove view of a rig: a WebSocket server for the Foxglove app",
        section="view",
        config_cls="propid.services.view:Config",
        main="propid.services.view:main",
        flags=(
            Flag(("--host",), "view.host", {"help": "address to serve on (default 127.0.0.1)"}),
            Flag(("--ws-port",), "view.ws_port", {"type": int, "help": "WebSocket port (8765)"}),
        ),
    )
)


def _split_list(values: list[str] | None) -> list[str] | None:
    if values is None:
        return None
    return [v.strip() for item in values for v in item.split(",") if v.strip()]


def _base_options() -> argparse.ArgumentParser:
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
    g.add_argument(
        "--log-level",
        choices=["DEBUG", "INFO", "WARNING", "ERROR"],
        type=str.upper,
        help="log level of stderr messages",
    )
    g.add_argument(
        "--print-config",
        action="store_true",
        help="print the effective configuration as JSON and exit",
    )
    return common


def _zenoh_options() -> argparse.ArgumentParser:
    zopts = argparse.ArgumentParser(add_help=False)
    g = zopts.add_argument_group("Zenoh options")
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
    return zopts


def _add_flag(p: argparse.ArgumentParser, f: Flag) -> None:
    kwargs = dict(f.kwargs)
    if kwargs.get("action") not in ("store_true", "store_false", "count"):
        if "choices" in kwargs:  # argparse shows {a,b} in usage and help
            kwargs["help"] = kwargs.get("help", "") + " (one of: %(choices)s)"
        else:
            kwargs.setdefault("metavar", f.key.partition(".")[2].upper())
    p.add_argument(*f.names, dest=_dest(f), **kwargs)


def build_parser() -> argparse.ArgumentParser:
    base, zopts = _base_options(), _zenoh_options()
    parser = argparse.ArgumentParser(
        prog="propid", description="Real-time identification of contact geometry."
    )
    parser.add_argument("--version", action="version", version=f"propid {__version__}")
    subs = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    subs.add_parser(
        "completion",
        help="print a bash or zsh completion script",
        description='print a completion script: eval "$(propid completion bash)"',
    ).add_argument("shell", choices=["bash", "zsh"], help="the shell (one of: %(choices)s)")
    for cmd in COMMANDS.values():
        parents = [base, zopts] if cmd.zenoh else [base]
        p = subs.add_parser(cmd.name, help=cmd.help, description=cmd.help, parents=parents)
        for f in cmd.flags:
            _add_flag(p, f)
        if cmd.positional is not None:
            cmd.positional(p)
    return parser


def subparser(parser: argparse.ArgumentParser, name: str) -> argparse.ArgumentParser | None:
    """The parser of subcommand ``name`` (None when there is none)."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action.choices.get(name)
    return None


def parse(argv: Sequence[str] | None) -> tuple[argparse.ArgumentParser, argparse.Namespace]:
    """Parse ``argv``; an unknown flag after a subcommand is reported with that
    subcommand's usage (argparse's default shows the top-level one)."""
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:
        sub = subparser(parser, args.command) or parser
        sub.error(_unknown_message(sub, extra))
    return parser, args


def _unknown_message(p: argparse.ArgumentParser, extra: list[str]) -> str:
    msg = "unrecognized arguments: " + " ".join(extra)
    flags = [o for a in p._actions for o in a.option_strings]
    close = difflib.get_close_matches(extra[0].split("=")[0], flags, n=1)
    return msg + (f" (did you mean {close[0]}?)" if close else "")


def unknown_env(env: dict[str, str] | os._Environ[str]) -> list[str]:
    """Warnings for ``PROPID_*`` variables that name no config section (they would be
    ignored): one line each, with the nearest known name when there is one."""
    sections = set(cfgmod.SECTIONS) | {c.section for c in COMMANDS.values()}
    out: list[str] = []
    for var in sorted(v for v in env if v.startswith("PROPID_")):
        if var == cfgmod.CONFIG_ENV:
            continue
        tokens = [t.lower() for t in var[len("PROPID_") :].split("_")]
        if any(
            tokens[: len(s.split("_"))] == s.split("_") and len(tokens) > len(s.split("_"))
            for s in sections
        ):
            continue
        guess = difflib.get_close_matches(tokens[0].upper(), [s.upper() for s in sections], n=1)
        hint = f" (did you mean PROPID_{guess[0]}_…?)" if guess else ""
        out.append(
            f"propid: warning: environment variable {var} is not a propid setting and is "
            f"ignored{hint}; expected {cfgmod.CONFIG_ENV} or PROPID_<SECTION>_<KEY> with a "
            f"section among {sorted(sections)}"
        )
    return out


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


#: Keys never taken from the command line (``ps`` shows it to every user of the host).
SECRET_KEYS = ("common.password",)


def load_command_config(cmd: Command, args: argparse.Namespace) -> Any:
    for item in args.set:
        if item.partition("=")[0].strip() in SECRET_KEYS:
            raise ConfigError(
                item.partition("=")[0].strip(),
                "the config file or $PROPID_COMMON_PASSWORD, never the command line",
                "--set",
            )
    return cfgmod.load(
        _resolve(cmd.config_cls),
        cmd.section,
        args.config,
        sets=args.set,
        overrides=overrides_from_args(cmd, args),
    )


def main(argv: Sequence[str] | None = None) -> int:
    """The console script: :func:`run` made quiet on a closed stdout (exit 141)."""
    try:
        rc = run(argv)
        sys.stdout.flush()
        return rc
    except BrokenPipeError:
        # the reader went away (``propid … | head``): no traceback, and none at exit either
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141


def run(argv: Sequence[str] | None = None) -> int:
    """Parse, load the config, run the subcommand; its exit code."""
    parser, args = parse(argv)
    if args.command == "completion":
        from .completion import script

        print(script(parser, args.shell), end="")
        return 0
    for line in unknown_env(os.environ):
        print(line, file=sys.stderr)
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

    level = {"common": {"log_level": args.log_level}} if args.log_level else None
    common = getattr(config, "common", None) or cfgmod.load_common(
        args.config, sets=args.set, overrides=level
    )
    setup_logging(common.log_level, cmd.name, zenoh_level=common.zenoh_log_level, route_zenoh=True)
    entry = _resolve(cmd.main)
    if cmd.name == "up":
        from pathlib import Path

        if args.config:
            os.environ[cfgmod.CONFIG_ENV] = str(Path(args.config).resolve())
        return _interruptible(lambda: int(entry(config, [f"--set={s}" for s in args.set])))
    if not cmd.session:
        return _interruptible(lambda: int(entry(config)))
    if cmd.check is not None and (rc := int(_resolve(cmd.check)(config))):
        return rc
    import zenoh

    from .session import open_session

    try:
        session = open_session(common)
    except zenoh.ZError as e:
        from .netcheck import explain_open_failure

        rc, why = explain_open_failure(common, e)
        print(f"propid {cmd.name}: error: cannot open the Zenoh session: {why}", file=sys.stderr)
        return rc
    with session:
        return _interruptible(lambda: int(entry(config, session)))


def _interruptible(fn: Callable[[], int]) -> int:
    try:
        return fn()
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
