"""Issue 12, "a lab user's day": the CLI as a user runs it, through subprocesses (exit codes,
stdout/stderr separation, the messages). Rows of the issue's table are named in each test."""

from __future__ import annotations

import io
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from propid import __version__
from propid.core.model.properties import Geometry
from propid.core.sim.world import sim_arm_compliance
from propid.services import cli
from propid.services.recorder import ArchiveWriter

pytestmark = pytest.mark.processes

#: the console script, as a user runs it (its sys.path does not start with the cwd)
PROPID = str(Path(sys.executable).with_name("propid"))
ROOT = Path(__file__).parents[2]


def _run(*args: str, cwd: Path | None = None, env: dict | None = None, timeout: float = 120):
    full = {k: v for k, v in os.environ.items() if not k.startswith("PROPID_")}
    full.update(env or {})
    return subprocess.run(
        [PROPID, *args], capture_output=True, text=True, cwd=cwd, env=full, timeout=timeout
    )


@pytest.fixture(scope="module")
def bad_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("bad")
    (d / "notmcap.mcap").write_text("hello\n")
    with ArchiveWriter(d / "foreign", "r", start_ns=0) as w:  # MCAP, but no propid/ channel
        w.write("other/topic", b"{}", 1)
    return {
        "notmcap": d / "notmcap.mcap",
        "missing": d / "nope.mcap",
        "foreign": next((d / "foreign").glob("*.mcap")),
    }


# ---------------------------------------------------------------- rows 1, 2, 6, 7 (up)


def test_up_trials_ends_with_out_set_record_and_the_sim_compliance(
    tmp_path: Path, free_port: int, rig: str
) -> None:
    """Row 1: ``up --trials 1`` ends by itself; row 2: a ``propid`` folder in the cwd does not
    shadow the package; row 6: ``--out``, ``--set`` reach the children, ``record`` accepted;
    row 7: the simulated rig's compliance is stored, as in the demo."""
    (tmp_path / "propid").mkdir()  # what broke the children run as `python -m` from here
    arch = tmp_path / "arch"
    r = _run(
        "up", "--trials", "1", "--port", str(free_port), "--rig", rig, "--out", str(arch),
        "--processes", "record,decimator,segmenter,controller",
        "--set", 'controller.speed="max"', "--set", "controller.randomise=true",
        "--set", "controller.seed=7",
        cwd=tmp_path, timeout=300,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    assert "ImportError" not in r.stderr and "the controller finished its trials" in r.stderr
    assert "restarting" not in r.stderr  # a finished controller is not a crash
    ident = _run("identify", str(arch), "--json")
    assert ident.returncode == 0, ident.stderr
    d = json.loads(ident.stdout)
    assert d["n_trials"] == 1 and d["n_samples"] > 500
    lin, ang = sim_arm_compliance()
    assert d["compliance"] == {"m_per_n": lin, "rad_per_nm": ang}
    # --set controller.randomise/seed reached the controller: not the reference geometry
    assert d["truth"] != Geometry().as_properties()
    errors = {k: abs(d["estimates"][k]["value"] - v) for k, v in d["truth"].items()}
    assert errors["peg_width"] < 1e-4, errors  # compensated: as in the demo (−0.019 mm)
    text = _run("identify", str(arch))
    assert text.returncode == 0 and re.search(r"^trial 0 \(", text.stdout, re.M)


def test_up_processes_rejects_unknown_names() -> None:
    from propid.core.errors import ConfigError
    from propid.services.up import Config, commands

    assert Config(processes=["record"]).processes == ["recorder"]
    with pytest.raises(ConfigError, match=r"up\.processes"):
        Config(processes=["recordr"])
    argv = commands(Config(processes=["record", "controller"], out="/x"), [])
    assert argv["recorder"][1:3] == ["-P", "-m"] and argv["recorder"][-2:] == ["--out", "/x"]


# ---------------------------------------------------------------- row 5 (bad files)


@pytest.mark.parametrize("command", ["identify", "report", "info", "recover", "replay"])
def test_bad_files_exit_2_or_1_with_a_message(
    command: str, bad_files: dict[str, Path], tmp_path: Path, free_port: int
) -> None:
    extra = ["--port", str(free_port)] if command == "replay" else []
    extra += ["-o", str(tmp_path / "out")] if command in ("report", "recover") else []
    for kind, rc, needle in (
        ("notmcap", 2, "not an MCAP file"),
        ("missing", 2, "no such file"),
        ("foreign", 1, "holds no propid data"),
    ):
        if command == "recover" and kind == "foreign":
            continue  # recover salvages any MCAP file
        r = _run(command, str(bad_files[kind]), *extra, cwd=tmp_path)
        assert r.returncode == rc, (command, kind, r.stdout, r.stderr)
        assert r.stdout == "", (command, kind, r.stdout)
        assert f"propid {command}: error:" in r.stderr and needle in r.stderr, r.stderr
        assert str(bad_files[kind]) in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "out").exists()  # nothing written for a bad input


# ---------------------------------------------------------------- rows 8, 9 (the CLI)


def test_version_and_top_level_help() -> None:
    r = _run("--version")
    assert r.returncode == 0 and r.stdout.strip() == f"propid {__version__}"
    r = _run("--help")
    assert r.returncode == 0 and "info" in r.stdout and "completion" in r.stdout


def test_a_flag_typo_prints_the_subcommands_usage(bad_files: dict[str, Path]) -> None:
    r = _run("identify", str(bad_files["notmcap"]), "--jsn")
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.startswith("usage: propid identify ")
    assert "unrecognized arguments: --jsn (did you mean --json?)" in r.stderr


def test_every_flag_has_help_and_choices_are_listed() -> None:
    parser = cli.build_parser()
    subs = {n: cli.subparser(parser, n) for n in [*cli.COMMANDS, "completion"]}
    for name, p in subs.items():
        assert p is not None, name
        for action in p._actions:
            assert action.help, (name, action.option_strings or action.dest)

    def flat(name: str) -> str:
        return " ".join(subs[name].format_help().split())  # argparse wraps lines

    assert "--decimation {filter,subsample}" in flat("decimator")
    assert "one of: filter, subsample" in flat("decimator")
    assert "one of: sample, raw" in flat("identify") and "one of: sample, raw" in flat("report")


@pytest.mark.parametrize("command", ["identify", "recover", "report", "info"])
def test_offline_commands_have_no_zenoh_flags(command: str) -> None:
    r = _run(command, "--help")
    assert r.returncode == 0
    for flag in ("--connect", "--listen", "--mode", "--port"):
        assert flag not in r.stdout, (command, flag)
    assert "--connect" in _run("query", "--help").stdout


def test_unknown_propid_variables_are_warned_about() -> None:
    r = _run("query", "--print-config", env={"PROPID_SEGMENTR_TRIAL_GAP_S": "1"})
    assert r.returncode == 0 and json.loads(r.stdout)["what"] == "estimates"
    assert "PROPID_SEGMENTR_TRIAL_GAP_S" in r.stderr and "PROPID_SEGMENTER_" in r.stderr
    quiet = _run("query", "--print-config", env={"PROPID_SEGMENTER_TRIAL_GAP_S": "1"})
    assert quiet.stderr == ""


def test_quiet_on_a_closed_pipe() -> None:
    full = {k: v for k, v in os.environ.items() if not k.startswith("PROPID_")}
    p = subprocess.Popen(
        [PROPID, "completion", "bash"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=full,
    )
    assert p.stdout is not None and p.stderr is not None
    p.stdout.close()  # the reader is gone before the first write (as `| head -0`)
    err = p.stderr.read().decode()
    assert p.wait(60) == 141
    assert err == "", err


def test_completion_scripts_are_valid_shell() -> None:
    r = _run("completion", "bash")
    assert r.returncode == 0 and "complete -o default -F _propid propid" in r.stdout
    for word in ("identify", "view", "info", "--decimation", "filter subsample"):
        assert word in r.stdout
    check = subprocess.run(["bash", "-n"], input=r.stdout, text=True, capture_output=True)
    assert check.returncode == 0, check.stderr
    zsh = _run("completion", "zsh")
    assert zsh.returncode == 0 and zsh.stdout.startswith("autoload -U +X bashcompinit")


def test_progress_only_on_a_terminal() -> None:
    from propid.services.identify_cmd import PROGRESS_MIN_MESSAGES, _progress_enabled

    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    big = PROGRESS_MIN_MESSAGES
    assert not _progress_enabled("auto", big, io.StringIO())  # a file: no \r lines
    assert _progress_enabled("auto", big, Tty())
    assert not _progress_enabled("auto", big - 1, Tty())
    assert _progress_enabled("on", 1, io.StringIO()) and not _progress_enabled("off", big, Tty())


def test_info_describes_an_archive(tmp_path: Path) -> None:
    from dataclasses import replace

    from propid.core.sim.trial import TrialConfig, run_trial
    from propid.core.stream.decimate import Decimator
    from propid.core.stream.messages import encode_sample

    dec = Decimator()
    samples = [s for raw, _ in run_trial(TrialConfig(seed=0)) for s in dec.update(raw)][:200]
    later = [replace(s, stamp_ns=s.stamp_ns + 100_000_000_000) for s in samples[:50]]
    with ArchiveWriter(tmp_path, "rigI", start_ns=0) as w:
        for i, s in enumerate(samples + later):  # 100 s without samples: a second trial
            w.write("propid/rigI/teleop/sample", encode_sample(s, i), s.stamp_ns)
    r = _run("info", str(tmp_path), "--json")
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert info["rigs"] == ["rigI"] and info["samples"] == 250
    assert [t["samples"] for t in info["trials"]] == [200, 50]
    assert info["channels"] == [
        {"topic": "propid/rigI/teleop/sample", "schema": "sample", "messages": 250}
    ]
    assert info["compliance"] == {"m_per_n": None, "rad_per_nm": None}
    text = _run("info", str(tmp_path))
    assert "trials:     2 (250 samples" in text.stdout and "none stored" in text.stdout


# ---------------------------------------------------------------- row 12 (docs)


def test_the_model_and_design_are_in_the_repository() -> None:
    assert (ROOT / "docs" / "model.md").is_file() and (ROOT / "docs" / "architecture.md").is_file()
    model = (ROOT / "docs" / "model.md").read_text()
    for part in ("x_T ∈ [−w/2, w/2]", "x + M y = ρ", "W_h = (ρ − α − M β)/√(1+M²)"):
        assert part in model
    cited = []
    for folder in ("core", "services", "schemas", "bench", "docs", "deploy", "tests"):
        for p in (ROOT / folder).rglob("*"):
            if p.suffix in (".py", ".md", ".toml", ".json") and p.name != Path(__file__).name:
                text = p.read_text(errors="replace")
                if "MODEL.md" in text or "DESIGN.md" in text:
                    cited.append(str(p.relative_to(ROOT)))
    readme = (ROOT / "README.md").read_text()
    assert "MODEL.md" not in readme and "DESIGN.md" not in readme
    # core/ident and core/sim are other helpers' to edit: their citations are left to them
    others = [c for c in cited if not c.startswith(("core/ident/", "core/sim/"))]
    assert others == [], others
