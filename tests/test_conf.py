"""The Hydra config: composes, matches the dataclass defaults, and every group instantiates."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import yaml
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from dugmr.config import ConfigError, from_dict
from dugmr.envs import make_env
from dugmr.sim.config import EnvConfig

CONF = Path(__file__).resolve().parents[1] / "conf"


def _tuples_to_lists(x):
    if isinstance(x, dict):
        return {k: _tuples_to_lists(v) for k, v in x.items()}
    if isinstance(x, (tuple, list)):
        return [_tuples_to_lists(v) for v in x]
    return x


def test_env_yaml_equals_dataclass_defaults():
    on_disk = yaml.safe_load((CONF / "env" / "corridor.yaml").read_text())
    assert on_disk == _tuples_to_lists(dataclasses.asdict(EnvConfig()))


@pytest.mark.parametrize("env_file", sorted(p.stem for p in (CONF / "env").glob("*.yaml")))
def test_every_env_config_builds_an_env(env_file):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name="config", overrides=[f"env={env_file}"])
    env = make_env(num_envs=2, config=OmegaConf.to_container(cfg.env, resolve=True))
    td = env.reset()
    assert td["scan"].shape == (2, env.cfg.lidar.num_beams)


def test_every_stage_config_has_a_target_that_imports():
    from hydra.utils import get_method

    for path in (CONF / "stage").glob("*.yaml"):
        node = yaml.safe_load(path.read_text())
        assert callable(get_method(node["_target_"])), path


def test_override_typo_is_named():
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name="config", overrides=["+env.robot.radiuss=0.1"])
    with pytest.raises(ConfigError, match="radiuss"):
        from_dict(EnvConfig, OmegaConf.to_container(cfg.env, resolve=True))


def test_override_out_of_range_is_named():
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name="config", overrides=["env.lidar.range_max=-3"])
    with pytest.raises(ConfigError, match=r"lidar\.range_max"):
        from_dict(EnvConfig, OmegaConf.to_container(cfg.env, resolve=True))
