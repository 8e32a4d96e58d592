"""Typed configuration: the shipped params.yaml and every profile load; errors name the key."""

from __future__ import annotations

from pathlib import Path

import pytest

from pph.config import Config, ConfigError, load_config, profile_overrides
from pph.tools.profile import command_for, hydra_value

ROOT = Path(__file__).resolve().parents[1]
PARAMS = ROOT / "params.yaml"
PROFILES = sorted(p.stem for p in (ROOT / "profiles").glob("*.yaml"))


def test_shipped_params_load():
    cfg = load_config(PARAMS)
    assert isinstance(cfg, Config)
    assert cfg.recursion_names() == ["r0", "r1", "r2", "r3"]
    assert 0 < cfg.data.labeled_fraction <= 1


@pytest.mark.parametrize("profile", ["default", *PROFILES])
def test_every_profile_loads(profile):
    cfg = load_config(PARAMS, profile=profile)
    for key, value in profile_overrides(profile, ROOT / "profiles"):
        node = cfg
        for part in key.split("."):
            node = getattr(node, part)
        expected = (
            float(value) if isinstance(node, float) and not isinstance(value, bool) else value
        )
        assert node == expected, key


def test_tiny_profile_is_smaller():
    tiny, default = load_config(PARAMS, profile="tiny"), load_config(PARAMS)
    assert tiny.data.n_train_per_category < default.data.n_train_per_category
    assert tiny.train.epochs < default.train.epochs


def test_overrides_are_typed():
    cfg = load_config(
        PARAMS, ["train.epochs=3", "data.categories=[car,chair]", "search.sigma=0.02"]
    )
    assert cfg.train.epochs == 3 and cfg.data.categories == ["car", "chair"]
    assert cfg.search.sigma == pytest.approx(0.02)


@pytest.mark.parametrize(
    ("override", "fragment"),
    [
        ("train.epoch=3", "unknown key train.epoch"),
        ("train.epochs=abc", "train.epochs: expected int"),
        ("data.source=imagenet", "data.source: expected 'synthetic' | 'pascal3d'"),
        ("filter.use_mc=maybe", "filter.use_mc: expected bool"),
        ("nosection.key=1", "unknown key nosection"),
        ("train.epochs", "expected section.key=value"),
    ],
)
def test_bad_overrides_name_the_key(override, fragment):
    with pytest.raises(ConfigError) as exc:
        load_config(PARAMS, [override])
    assert fragment in str(exc.value)
    assert "\n" not in str(exc.value)


def test_unknown_key_in_file_names_file_and_key(tmp_path):
    bad = tmp_path / "params.yaml"
    bad.write_text(PARAMS.read_text().replace("  lr: 0.001", "  lr: 0.001\n  lrr: 0.1"))
    with pytest.raises(ConfigError, match=r"params.yaml: unknown key train.lrr"):
        load_config(bad)


def test_unsafe_yaml_is_refused(tmp_path):
    bad = tmp_path / "params.yaml"
    bad.write_text("data: !!python/object/apply:os.system ['true']\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(bad)


def test_profile_runs_as_dvc_experiment():
    assert command_for("default") == ["dvc", "repro"]
    cmd = command_for("tiny")
    assert cmd[:3] == ["dvc", "exp", "run"]
    sets = {cmd[i + 1] for i in range(3, len(cmd), 2)}
    assert "train.epochs=2" in sets
    assert hydra_value([1, "a b", True, None]) == "[1,'a b',true,null]"


def test_unknown_profile():
    with pytest.raises(ConfigError, match="no such profile"):
        command_for("nope")
