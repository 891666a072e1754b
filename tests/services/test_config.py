"""services/config.py: precedence, parsing of overrides, validation messages."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import pytest

from propid.core.errors import ConfigError
from propid.services import config as cfg
from propid.services.config import CommonConfig, ControllerConfig


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "propid.toml"
    p.write_text(text)
    return p


def test_defaults_without_file_or_env() -> None:
    c = cfg.load(ControllerConfig, "controller", env={})
    assert c == ControllerConfig()
    assert c.common == CommonConfig()
    assert c.common.port == cfg.DEFAULT_PORT


def test_precedence_file_env_set_overrides(tmp_path: Path) -> None:
    p = _write(
        tmp_path,
        '[common]\nrig = "filerig"\nport = 9000\nlog_level = "debug"\n'
        "[controller]\nseed = 1\ntrials = 2\nspeed = 3.0\n",
    )
    env = {"PROPID_CONTROLLER_SEED": "5", "PROPID_COMMON_PORT": "9001"}
    c = cfg.load(
        ControllerConfig,
        "controller",
        p,
        env=env,
        sets=["controller.seed=7"],
        overrides={"common": {"port": 9002}},
    )
    assert c.common.rig == "filerig"
    assert c.common.log_level == "DEBUG"
    assert c.trials == 2 and c.speed == 3.0
    assert c.seed == 7  # --set beats env beats file
    assert c.common.port == 9002  # dedicated flag beats all


def test_config_file_from_env(tmp_path: Path) -> None:
    p = _write(tmp_path, '[common]\nrig = "envfile"\n')
    assert cfg.load_common(env={cfg.CONFIG_ENV: str(p)}).rig == "envfile"


def test_override_value_parsing() -> None:
    c = cfg.load(
        ControllerConfig,
        "controller",
        env={"PROPID_CONTROLLER_SPEED": "max", "PROPID_CONTROLLER_RANDOMISE": "yes"},
        sets=[
            "common.connect=tcp/10.0.0.1:7447,tcp/10.0.0.2:7447",
            'common.listen=["tcp/0.0.0.0:7448"]',
            "controller.pause_s=2",
        ],
    )
    assert c.speed == "max" and c.randomise is True
    assert c.common.connect == ["tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447"]
    assert c.common.listen == ["tcp/0.0.0.0:7448"]
    assert c.pause_s == 2.0 and isinstance(c.pause_s, float)


def test_env_with_underscored_key_and_unrelated_vars() -> None:
    env = {"PROPID_COMMON_LOG_LEVEL": "warning", "PROPID_SOMETHING_ELSE": "x", "HOME": "/"}
    assert cfg.load_common(env=env).log_level == "WARNING"


@pytest.mark.parametrize(
    ("sets", "key", "expected"),
    [
        (["controller.nope=1"], "controller.nope", "a key among"),
        (["common.port=abc"], "common.port", "an integer"),
        (["common.port=70000"], "common.port", "TCP port"),
        (["common.mode=router"], "common.mode", "'peer' or 'client'"),
        (["common.rig=a/b"], "common.rig", "key chunk"),
        (["common.connect=localhost"], "common.connect", "tcp/host:port"),
        (["controller.speed=-1"], "controller.speed", "positive number or 'max'"),
        (["controller.speed=fast"], "controller.speed", "a number or 'max'"),
        (["controller.trials=1.5"], "controller.trials", "an integer"),
        (["nosuch.x=1"], "nosuch", "a section among"),
        (["noequals"], "noequals", "section.key=value"),
    ],
)
def test_errors_name_the_key(sets: list[str], key: str, expected: str) -> None:
    with pytest.raises(ConfigError) as e:
        cfg.load(ControllerConfig, "controller", env={}, sets=sets)
    assert e.value.key == key
    assert expected in str(e.value)


def test_unknown_env_key_in_known_section() -> None:
    with pytest.raises(ConfigError) as e:
        cfg.load_common(env={"PROPID_CONTROLLER_SPED": "1"})
    assert e.value.key == "PROPID_CONTROLLER_SPED"


def test_whole_file_is_validated(tmp_path: Path) -> None:
    p = _write(tmp_path, "[controller]\ntrials = -1\n")
    with pytest.raises(ConfigError) as e:
        cfg.load_common(p, env={})
    assert e.value.key == "controller.trials"


def test_bad_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="existing TOML file"):
        cfg.load_common(tmp_path / "missing.toml", env={})
    with pytest.raises(ConfigError, match="valid TOML"):
        cfg.load_common(_write(tmp_path, "[common\n"), env={})
    with pytest.raises(ConfigError, match="a \\[section\\] table"):
        cfg.load_common(_write(tmp_path, "rig = 1\n"), env={})


def test_reserved_sections_pass_until_registered(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(cfg.SECTIONS, "reserved_later", None)
    p = _write(tmp_path, "[reserved_later]\nanything = 1\n")
    assert cfg.load_common(p, env={}) == CommonConfig()


@dataclass
class Inner:
    gain: float = 1.0


@dataclass
class XConfig:
    common: CommonConfig = field(default_factory=CommonConfig)
    inner: Inner = field(default_factory=Inner)
    name: str | None = None


def test_register_section(tmp_path: Path) -> None:
    cfg.register_section("xtest", XConfig)
    try:
        p = _write(tmp_path, '[common]\nrig = "r9"\n[xtest]\nname = "a"\n[xtest.inner]\ngain = 2\n')
        x = cfg.load(XConfig, "xtest", p, env={"PROPID_XTEST_INNER_GAIN": "3.5"})
        assert x.common.rig == "r9" and x.name == "a" and x.inner.gain == 3.5
        with pytest.raises(ConfigError) as e:
            cfg.load(XConfig, "xtest", p, env={}, sets=["xtest.inner.gian=1"])
        assert e.value.key == "xtest.inner.gian"
    finally:
        del cfg.SECTIONS["xtest"]


def test_as_dict_round_trip() -> None:
    c = ControllerConfig(seed=3)
    d = cfg.as_dict(c)
    assert d["seed"] == 3 and d["common"]["rig"] == "rig1"
    assert cfg.build(ControllerConfig, {**d, "common": d["common"]}) == c


def test_arm_compliance_is_a_checked_rig_setting() -> None:
    from propid.core.errors import ConfigError
    from propid.core.ident.config import SegmenterConfig
    from propid.core.ident.refine import RefineConfig
    from propid.services.config import CommonConfig
    from propid.services.rig import rig_refine_config, rig_segmenter_config

    assert CommonConfig().arm_compliance is None
    for bad in (-1e-4, float("nan"), True, "stiff"):
        with pytest.raises(ConfigError, match="common.arm_compliance"):
            CommonConfig(arm_compliance=bad)  # type: ignore[arg-type]
    base = RefineConfig()
    assert rig_refine_config(base, CommonConfig()) is base  # uncalibrated: unchanged
    rig = CommonConfig(arm_compliance=2e-4, arm_angular_compliance=0.05)
    got = rig_refine_config(base, rig)
    assert (got.compliance, got.angular_compliance) == (2e-4, 0.05)
    # an archive's stored [common] (dict form) and an explicit value, which wins
    got = rig_refine_config(base, {"arm_compliance": 1e-4}, angular_compliance=0.01)
    assert (got.compliance, got.angular_compliance) == (1e-4, 0.01)
    # the segmenter gets the stiffness (1/compliance); 0 = rigid; explicit stiffness kept
    seg = rig_segmenter_config(SegmenterConfig(), rig)
    assert (seg.arm_stiffness_n_per_m, seg.arm_stiffness_nm_per_rad) == (5000.0, 20.0)
    rigid = rig_segmenter_config(SegmenterConfig(), {"arm_compliance": 0.0})
    assert rigid.arm_stiffness_n_per_m is None
    own = SegmenterConfig(arm_stiffness_n_per_m=3000.0)
    assert rig_segmenter_config(own, rig).arm_stiffness_n_per_m == 3000.0


def test_nested_core_config_errors_name_the_full_key() -> None:
    from propid.core.errors import ConfigError
    from propid.services.config import load
    from propid.services.segmenter import Config as SegConfig

    with pytest.raises(ConfigError) as e:
        load(SegConfig, "segmenter", env={}, sets=["segmenter.core.window=2"])
    assert e.value.key == "segmenter.core.window"


def test_rig_compliance_in_the_wrong_units_is_a_config_error_naming_the_key() -> None:
    from propid.core.errors import ConfigError

    for key, value in (("arm_compliance", 0.2), ("arm_compliance_std", 0.05)):
        with pytest.raises(ConfigError, match=f"common.{key}.*mm/N"):
            CommonConfig(**{key: value})
    ok = CommonConfig(arm_compliance=2e-4, arm_compliance_std=5e-5)
    assert (ok.arm_compliance, ok.arm_compliance_std) == (2e-4, 5e-5)
