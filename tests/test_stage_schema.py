"""Stage schemas (dugmr.stages.schema): every conf/stage/*.yaml key has a field and every field a key, the
composed defaults (and the presets) validate, and each bad value is refused at dispatch, by its field's name,
before the stage writes anything."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from dugmr.cli import run_stage
from dugmr.config import ConfigError
from dugmr.stages import pipeline
from dugmr.stages.schema import SCHEMAS, check_node

CONF = Path(__file__).resolve().parents[1] / "conf"
STAGES = sorted(p.stem for p in (CONF / "stage").glob("*.yaml"))


def _compose(run_dir, *overrides):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose(config_name="config", overrides=[f"run_dir={run_dir}", *overrides])


def _unmatched(node, cls, where=""):
    """Keys of ``node`` without a field of ``cls`` and fields without a key, recursing into nested schemas (a
    field whose default is a plain mapping, such as report's paper_rows, is one leaf)."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    out = [f"{where}{k} (no field)" for k in node if k not in fields]
    out += [f"{where}{k} (no key)" for k in fields if k not in node]
    for k, f in fields.items():
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        if k in node and dataclasses.is_dataclass(default):
            assert isinstance(node[k], dict), f"{where}{k}"
            out += _unmatched(node[k], type(default), f"{where}{k}.")
    return out


def _defaults(cls):
    return dataclasses.asdict(cls())


def _lists(x):
    if isinstance(x, dict):
        return {k: _lists(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_lists(v) for v in x]
    return x


def _mismatches(yaml_node, defaults, where=""):
    """Leaves whose YAML value differs from the schema default (interpolations are the YAML's alone)."""
    out = []
    for k, v in yaml_node.items():
        if isinstance(v, dict) and isinstance(defaults[k], dict) and k != "paper_rows":
            out += _mismatches(v, defaults[k], f"{where}{k}.")
        elif not (isinstance(v, str) and "${" in v) and _lists(v) != _lists(defaults[k]):
            out.append((f"{where}{k}", v, defaults[k]))
    return out


def _stage_yaml(name):
    node = OmegaConf.to_container(OmegaConf.load(CONF / "stage" / f"{name}.yaml"))
    node.pop("defaults", None)  # evaluate.yaml's: it picks the controller and benchmark groups
    return node


@pytest.mark.parametrize("name", STAGES)
def test_every_stage_yaml_has_a_schema_field_for_field_and_value_for_value(name):
    node = _stage_yaml(name)
    cls = SCHEMAS[node["_target_"]]
    assert _unmatched(node, cls) == []
    assert _mismatches(node, _defaults(cls)) == []


# Each stage alone, and the presets where they change a stage: (overrides, the stage nodes they reach).
CASES = [([f"stage={s}"], ["stage"]) for s in STAGES]
CASES += [([f"stage={s}", "experiment=quick"], ["stage"]) for s in STAGES if s != "pipeline"]
CASES += [(["experiment=smoke"], ["stage"]), (["experiment=paper_cpu"], ["stage"])]
PIPELINE_NODES = ["stage", *(f"pipeline.stages.{s}" for s in ("nominal", "rvf_collect", "rvf_train", "calibrate"))]
PIPELINE_NODES.append("pipeline.stages.recovery")
CASES += [(["pipeline=dugm_r"], PIPELINE_NODES), (["pipeline=dugm_r", "experiment=quick"], PIPELINE_NODES)]


@pytest.mark.parametrize(("overrides", "nodes"), CASES, ids=lambda x: " ".join(x) if isinstance(x[0], str) else "")
def test_composed_stage_nodes_match_their_schema_and_validate(tmp_path, overrides, nodes):
    cfg = _compose(tmp_path, *overrides)
    for where in nodes:
        node = OmegaConf.to_container(OmegaConf.select(cfg, where), resolve=True)
        cls = SCHEMAS[node["_target_"]]
        assert _unmatched(node, cls, f"{where}.") == []
        checked = check_node(node, prefix=f"{where}.")
        assert isinstance(checked, cls)
    if "pipeline=dugm_r" in overrides:
        pipeline.check_stages(cfg, tmp_path)  # the evaluation nodes too
    assert list(tmp_path.iterdir()) == []  # composing and checking write nothing


def test_presets_reach_the_schema_values(tmp_path):
    # the checked instance carries the composed values (a preset's delta is not lost on the way)
    assert check_node(_compose(tmp_path, "experiment=smoke").stage, "stage.").ppo.epochs == 1
    quick = _compose(tmp_path, "pipeline=dugm_r", "experiment=quick").pipeline.stages
    node = OmegaConf.to_container(quick.recovery, resolve=True)
    assert check_node(node, "pipeline.stages.recovery.").ppo.minibatch_size == 128


# One rule each: (stage, override, what the message must say).
BAD = [
    ("nominal", "+stage.total_frame=5", r"unknown field\(s\) \['stage\.total_frame'\]"),
    ("nominal", "+stage.ppo.lrr=0.001", r"\['stage\.ppo\.lrr'\]"),
    ("demo", "+stage.not_a_field=5", r"\['stage\.not_a_field'\]"),
    ("nominal", "stage.total_frames=0", r"stage\.total_frames=0 is outside the allowed range \[1, "),
    ("nominal", "stage.total_frames=-100", r"stage\.total_frames=-100 is outside"),
    ("nominal", "stage.num_envs=0", r"stage\.num_envs=0 is outside the allowed range \[1, 4096\]"),
    ("nominal", "stage.frames_per_batch=100", r"stage\.frames_per_batch=100 must be a multiple of stage\.num_envs=64"),
    ("nominal", "stage.ppo.gamma=2", r"stage\.ppo\.gamma=2\.0 is outside the allowed range \[0\.0, 1\.0\]"),
    ("nominal", "stage.ppo.lmbda=-0.5", r"stage\.ppo\.lmbda=-0\.5 is outside the allowed range \[0\.0, 1\.0\]"),
    (
        "nominal",
        "stage.ppo.clip_epsilon=7",
        r"stage\.ppo\.clip_epsilon=7\.0 is outside the allowed range \(0\.0, 1\.0\]",
    ),
    ("nominal", "stage.ppo.clip_epsilon=-0.2", r"stage\.ppo\.clip_epsilon=-0\.2 is outside"),
    ("nominal", "stage.ppo.max_grad_norm=-1", r"stage\.ppo\.max_grad_norm=-1\.0 is outside the allowed range \(0\.0, "),
    ("nominal", "stage.ppo.epochs=0", r"stage\.ppo\.epochs=0 is outside the allowed range \[1, "),
    ("nominal", "stage.ppo.clip_value=-1", r"stage\.ppo\.clip_value=-1\.0 is outside"),
    ("nominal", "stage.num_envs=many", r"stage\.num_envs must be an integer, got 'many'"),
    ("nominal", "stage.collector.kind=async", r"stage\.collector\.kind='async' must be one of single, multi_sync"),
    ("recovery", "stage.ppo.epochs=0", r"stage\.ppo\.epochs=0 is outside"),
    ("recovery", "stage.ppo.clip_epsilon=7", r"stage\.ppo\.clip_epsilon=7\.0 is outside"),
    ("recovery", "stage.reward.clearance_range=0", r"stage\.reward\.clearance_range=0\.0 is outside"),
    ("recovery", "stage.init=random", r"stage\.init='random' must be one of nominal, scratch"),
    ("rvf_collect", "stage.val_fraction=2", r"stage\.val_fraction=2\.0 is outside the allowed range \(0\.0, 1\.0\)"),
    ("rvf_collect", "stage.neg_fraction=0", r"stage\.neg_fraction=0\.0 is outside the allowed range \(0\.0, 1\.0\]"),
    ("rvf_train", "stage.pos_weight=heavy", r"stage\.pos_weight='heavy' must be one of auto"),
    ("rvf_train", "stage.steps_per_epoch=1.5", r"stage\.steps_per_epoch must be an integer or null, got 1\.5"),
    ("calibrate", "stage.min_recall=5", r"stage\.min_recall=5\.0 is outside the allowed range \[0\.0, 1\.0\]"),
    ("calibrate", "stage.return_ratio=2", r"stage\.return_ratio=2\.0 is outside the allowed range \(0\.0, 1\.0\]"),
    ("calibrate", "stage.recall_level=episode", r"stage\.recall_level='episode' must be one of event, step"),
    ("evaluate", "stage.trajectory_stride=0", r"stage\.trajectory_stride=0 is outside"),
    ("report", "stage.comparisons=[[a,b,c]]", r"stage\.comparisons\[0\]=\['a', 'b', 'c'\] must be a pair"),
    ("demo", "stage.bench_batches=[0]", r"stage\.bench_batches\[0\]=0 is outside"),
]


@pytest.mark.parametrize(("stage", "override", "message"), BAD, ids=[b[1] for b in BAD])
def test_a_bad_stage_value_is_refused_by_name_before_anything_is_written(tmp_path, stage, override, message):
    run_dir = tmp_path / "run"
    cfg = _compose(run_dir, f"stage={stage}", override)
    with pytest.raises(ConfigError, match=message):
        run_stage(cfg)
    assert not run_dir.exists()


def test_the_good_values_next_to_the_bounds_pass(tmp_path):
    # the bounds are the ones the messages print: the closed ends are allowed
    ok = ["stage.ppo.gamma=1", "stage.ppo.lmbda=0", "stage.ppo.clip_epsilon=1", "stage.ppo.clip_value=0.2"]
    check_node(OmegaConf.to_container(_compose(tmp_path, "stage=nominal", *ok).stage, resolve=True))
    ok = ["stage.min_recall=1", "stage.max_fpr=0", "stage.min_warning_s=0", "stage.return_ratio=1"]
    check_node(OmegaConf.to_container(_compose(tmp_path, "stage=calibrate", *ok).stage, resolve=True))
    ok = ["stage.pos_weight=3", "stage.lr=0"]  # lr 0: test_rvf_stages' early-stopping check runs with it
    check_node(OmegaConf.to_container(_compose(tmp_path, "stage=rvf_train", *ok).stage, resolve=True))


def test_a_node_of_another_target_is_not_checked():
    assert check_node({"_target_": "my_package.my_stage.run", "anything": -1}) is None


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("pipeline.stages.recovery.ppo.gamma=2", r"pipeline\.stages\.recovery\.ppo\.gamma=2\.0 is outside"),
        ("+pipeline.stages.calibrate.min_recal=0.9", r"\['pipeline\.stages\.calibrate\.min_recal'\]"),
        ("pipeline.stages.recovery.reward.alpha=-1", r"pipeline\.stages\.recovery\.reward\.alpha=-1\.0 is outside"),
        ("stage.skip_done=maybe", r"stage\.skip_done must be true or false"),
    ],
)
def test_the_pipeline_checks_every_stage_before_the_first_runs(tmp_path, override, message):
    # the last stage's bad value fails before the nominal stage trains or pipeline.yaml is written
    run_dir = tmp_path / "run"
    cfg = _compose(run_dir, "pipeline=dugm_r", override)
    with pytest.raises(ConfigError, match=message):
        run_stage(cfg)
    assert not run_dir.exists()
