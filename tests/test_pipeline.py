"""``dugmr pipeline=dugm_r``: the chain composes (experiment=quick reaches every stage's node), runs end to end
on a tiny config in one run directory, skips a stage whose artifact exists, and a second run continues."""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from rvf_util import compose_cfg, make_nominal_checkpoint  # noqa: E402

TINY = [
    "pipeline=dugm_r",
    "pipeline.stages.rvf_collect.episodes=24",
    "pipeline.stages.rvf_collect.episodes_per_shard=12",
    "pipeline.stages.rvf_collect.num_envs=4",
    "pipeline.stages.rvf_collect.horizon=10",
    "pipeline.stages.rvf_collect.neg_fraction=0.5",
    "pipeline.stages.rvf_collect.val_fraction=0.4",
    "pipeline.stages.rvf_collect.num_threads=1",
    "pipeline.stages.rvf_collect.progress=false",
    "pipeline.stages.rvf_train.max_epochs=1",
    "pipeline.stages.rvf_train.num_threads=1",
    "pipeline.stages.rvf_train.progress=false",
    "pipeline.stages.calibrate.fallback=closest",
    "pipeline.stages.calibrate.num_threads=1",
    "pipeline.stages.recovery.num_envs=4",
    "pipeline.stages.recovery.frames_per_batch=16",
    "pipeline.stages.recovery.total_frames=16",
    "pipeline.stages.recovery.max_env_steps_per_batch=20000",
    "pipeline.stages.recovery.ppo.minibatch_size=8",
    "pipeline.stages.recovery.ppo.epochs=1",
    "pipeline.stages.recovery.eval.episodes=2",
    "pipeline.stages.recovery.eval.max_steps=30",
    "pipeline.stages.recovery.num_threads=1",
    "pipeline.stages.recovery.progress=false",
    "+pipeline.evaluate.benchmark_overrides.procedural.episodes=2",
]


def test_quick_preset_reaches_every_stage_of_the_pipeline(tmp_path):
    cfg = compose_cfg(tmp_path, "pipeline=dugm_r", "experiment=quick")
    assert cfg.stage.name == "pipeline"
    st = cfg.pipeline.stages
    assert st.nominal.total_frames == 491_520 and st.rvf_collect.episodes == 256
    assert st.calibrate.fallback == "closest" and st.recovery.total_frames == 8192
    assert list(cfg.pipeline.order) == ["nominal", "rvf_collect", "rvf_train", "calibrate", "recovery", "evaluate"]
    assert str(st.recovery.rvf) == f"{tmp_path}/rvf.pt"  # every stage looks in the shared run directory
    # the preset still configures the nominal stage alone
    assert compose_cfg(tmp_path, "stage=nominal", "experiment=quick").stage.total_frames == 61_440


def test_pipeline_chain_runs_and_skips_what_is_done(tmp_path, capsys):
    from dugmr.stages import pipeline

    make_nominal_checkpoint(tmp_path)  # a nominal.pt that collides often: the chain has positives to learn
    out = pipeline.run(compose_cfg(tmp_path, *TINY))
    text = capsys.readouterr().out
    assert "nominal: " in text and "exists, skipped" in text
    for f in ("dataset/manifest.json", "rvf.pt", "thresholds.json", "recovery.pt", "pipeline.json"):
        assert (tmp_path / f).is_file(), f
    ev = out["evaluate"]
    assert set(ev) == {"procedural_policy", "procedural_dugm_r"}
    assert ev["procedural_policy"]["episodes"] == 2 * 3 and ev["procedural_policy"]["seeds"] == [0, 1, 2]
    assert ev["procedural_dugm_r"]["recovery_step_share"] is not None
    assert ev["procedural_policy"]["recovery_step_share"] is None  # the nominal policy has no switch
    assert json.loads((tmp_path / "pipeline.json").read_text())["evaluate"] == json.loads(json.dumps(ev))
    # the same command again: nothing is retrained, the summaries are read back
    pipeline.run(compose_cfg(tmp_path, *TINY))
    text = capsys.readouterr().out
    assert "recovery.pt exists, skipped" in text and "summary.json exists, skipped" in text
