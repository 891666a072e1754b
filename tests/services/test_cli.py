"""The propid CLI: subcommand table, flags → config, config errors → exit 2."""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import pytest

from propid.services import cli
from propid.services import config as cfgmod
from propid.services.config import CommonConfig


def test_print_config_applies_flags_over_sets(capsys: pytest.CaptureFixture[str]) -> None:
    rc = cli.main(
        [
            "controller",
            "--set",
            "controller.trials=5",
            "--trials",
            "2",
            "--speed",
            "max",
            "--rig",
            "lab3",
            "--connect",
            "tcp/10.0.0.1:7447,tcp/10.0.0.2:7447",
            "--mode",
            "client",
            "--print-config",
        ]
    )
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    assert d["trials"] == 2 and d["speed"] == "max"
    assert d["common"]["rig"] == "lab3" and d["common"]["mode"] == "client"
    assert d["common"]["connect"] == ["tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447"]


def test_decimator_flags(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["decimator", "--decimation", "filter", "--print-config"]) == 0
    assert json.loads(capsys.readouterr().out)["mode"] == "filter"


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["controller", "--set", "controller.speeed=2"], "controller.speeed"),
        (["controller", "--set", "common.port=x"], "common.port"),
        (["decimator", "--config", "/nonexistent/propid.toml"], "existing TOML file"),
    ],
)
def test_config_errors_exit_2_naming_the_key(
    argv: list[str], needle: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(argv) == 2
    assert needle in capsys.readouterr().err


def test_bad_flag_value_is_an_argparse_error() -> None:
    with pytest.raises(SystemExit) as e:
        cli.main(["controller", "--speed", "fast"])
    assert e.value.code == 2


@dataclass
class EchoConfig:
    common: CommonConfig = field(default_factory=CommonConfig)
    word: str = "hi"


def _echo(config: EchoConfig) -> int:
    print(f"{config.common.rig}:{config.word}")
    return 7


def test_register_a_sessionless_command(capsys: pytest.CaptureFixture[str]) -> None:
    cfgmod.register_section("echo", EchoConfig)
    cli.register(
        cli.Command(
            name="echo",
            help="test",
            section="echo",
            config_cls=EchoConfig,
            main=_echo,
            session=False,
            flags=(cli.Flag(("--word",), "echo.word"),),
        )
    )
    try:
        assert cli.main(["echo", "--word", "yo", "--rig", "r2"]) == 7
        assert capsys.readouterr().out.strip() == "r2:yo"
    finally:
        del cli.COMMANDS["echo"]
        del cfgmod.SECTIONS["echo"]
