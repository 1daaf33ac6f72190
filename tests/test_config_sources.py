"""One place per setting: the validation seed, the tracker's sensor fields (and the config hash they used to
enter twice) and experiment=quick's per-stage deltas."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import torch
import yaml
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from dugmr.cli import root_setting
from dugmr.perception.config import ENV_FIELDS
from dugmr.stages.common import config_hash, resolved

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"


def _compose(tmp_path, *overrides):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose(config_name="config", overrides=[f"run_dir={tmp_path}", *overrides])


# --- the validation seed --------------------------------------------------------------------------------


def test_the_validation_seed_is_defined_once_and_reaches_every_user(tmp_path):
    seed = yaml.safe_load((CONF / "config.yaml").read_text())["validation_seed"]
    assert root_setting("validation_seed") == seed  # what the scripts' --seed defaults read
    assert _compose(tmp_path, "stage=nominal").stage.eval.seed == seed
    assert _compose(tmp_path, "stage=recovery").stage.eval.seed == seed
    assert _compose(tmp_path, "stage=evaluate", "benchmark=procedural").benchmark.world_seed == seed
    pl = _compose(tmp_path, "pipeline=dugm_r").pipeline.stages
    assert pl.nominal.eval.seed == pl.recovery.eval.seed == seed
    # one override moves all of them together
    moved = _compose(tmp_path, "stage=nominal", "validation_seed=5")
    assert moved.stage.eval.seed == 5


def test_no_config_or_script_repeats_the_validation_seed():
    seed = str(root_setting("validation_seed"))
    files = [*CONF.rglob("*.yaml"), *(ROOT / "scripts").glob("*.py")]
    repeats = [str(f.relative_to(ROOT)) for f in files if f.name != "config.yaml" and seed in f.read_text()]
    assert repeats == []


# --- the tracker's num_beams, range_max, dt -------------------------------------------------------------


def test_the_perception_group_leaves_the_env_fields_to_the_env(tmp_path):
    cfg = _compose(tmp_path, "stage=nominal")
    assert not set(ENV_FIELDS) & set(cfg.perception)


def test_the_config_hash_is_the_same_with_or_without_copies_of_the_env_fields(tmp_path):
    cfg = resolved(_compose(tmp_path, "stage=nominal"))
    env = cfg["env"]
    old_form = {**cfg, "perception": {**cfg["perception"], "num_beams": 360, "range_max": 8.0, "dt": 0.1}}
    assert (env["lidar"]["num_beams"], env["lidar"]["range_max"], env["dt"]) == (360, 8.0, 0.1)
    assert config_hash(old_form) == config_hash(cfg)
    # a stray copy cannot move the hash; the env's value does
    assert config_hash({**cfg, "perception": {**cfg["perception"], "dt": 0.05}}) == config_hash(cfg)
    assert config_hash({**cfg, "env": {**env, "dt": 0.05}}) != config_hash(cfg)


@pytest.mark.parametrize("artifact", ["nominal.pt", "rvf.pt", "recovery.pt"])
def test_the_committed_checkpoints_still_verify(artifact):
    # their config.yaml was saved when conf/perception/ still copied the env fields
    run = ROOT / "checkpoints" / "dugm"
    saved = OmegaConf.load(run / "config.yaml")
    assert set(ENV_FIELDS) <= set(saved.perception)
    ckpt = torch.load(run / artifact, map_location="cpu", weights_only=False)
    assert ckpt["config_hash"] == config_hash(saved)
    without = OmegaConf.to_container(saved)
    for k in ENV_FIELDS:
        del without["perception"][k]
    assert config_hash(without) == ckpt["config_hash"]


# --- experiment=quick -----------------------------------------------------------------------------------


def test_quick_yaml_names_exactly_the_files_that_hold_its_deltas(tmp_path):
    text = (CONF / "experiment" / "quick.yaml").read_text()
    assert yaml.safe_load(text) is None  # it sets nothing itself
    named = set(re.findall(r"conf/experiment_stage/(quick_\w+)\.yaml", text))
    assert named == {p.stem for p in (CONF / "experiment_stage").glob("quick_*.yaml")}
    # each named file is what experiment=quick adds for its stage: the quick config differs from the default
    # there, and for a stage without a file it is the default
    for stage, where in (("nominal", "stage"), ("pipeline", "pipeline.stages")):
        base = _compose(tmp_path, f"stage={stage}" if stage != "pipeline" else "pipeline=dugm_r")
        quick = _compose(tmp_path, f"stage={stage}" if stage != "pipeline" else "pipeline=dugm_r", "experiment=quick")
        assert resolved(OmegaConf.select(quick, where)) != resolved(OmegaConf.select(base, where))
    for stage in ("recovery", "rvf_collect", "calibrate"):
        assert resolved(_compose(tmp_path, f"stage={stage}", "experiment=quick")) == resolved(
            _compose(tmp_path, f"stage={stage}")
        )
