"""The DUGM-R switching controller: the switching rule's truth table with hysteresis, per-environment reset,
a stop command (never NaN) on non-finite RVF scores or actions, and refusal of artifacts that do not belong
together."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from dugmr.artifacts import atomic_save, load_checkpoint
from dugmr.config import ConfigError
from dugmr.control.switching import SwitchingController, check_thresholds, switch_rule
from dugmr.sim.config import RobotConfig

sys.path.insert(0, str(Path(__file__).parent))
from rvf_util import make_nominal_checkpoint, make_rvf_artifacts  # noqa: E402

ON, RET = 0.6, 0.3


def test_switch_rule_truth_table():
    prev_nom, prev_rec = torch.tensor([False]), torch.tensor([True])
    cases = [  # (score, previous, expected): the paper's three cases, boundaries included
        (0.7, prev_nom, True),
        (0.7, prev_rec, True),
        (ON, prev_nom, True),  # r >= eps_on: recovery
        (0.1, prev_nom, False),
        (0.1, prev_rec, False),
        (RET, prev_rec, False),  # r <= eps_return: nominal
        (0.45, prev_nom, False),
        (0.45, prev_rec, True),  # between: previous
        (float("nan"), prev_nom, False),
        (float("nan"), prev_rec, True),  # no evidence: previous
    ]
    for score, prev, want in cases:
        got = switch_rule(torch.tensor([score]), prev, ON, RET)
        assert bool(got) is want, (score, bool(prev), want)


def test_hysteresis_over_a_score_sequence():
    scores = [0.1, 0.5, 0.65, 0.5, 0.31, 0.3, 0.5, 0.59, 0.6]
    want = [False, False, True, True, True, False, False, False, True]
    state = torch.tensor([False])
    got = []
    for s in scores:
        state = switch_rule(torch.tensor([s]), state, ON, RET)
        got.append(bool(state))
    assert got == want


def test_thresholds_are_checked():
    assert check_thresholds(0.6, 0.3) == (0.6, 0.3)
    for on, ret in ((0.3, 0.6), (1.2, 0.5), (0.5, -0.1), (None, 0.1)):
        with pytest.raises(ConfigError, match="eps_"):
            check_thresholds(on, ret)


def _stub_controller(rec_action=(-0.5, 0.3)) -> SwitchingController:
    """Modules on a toy observation: the RVF's logit is ``observation/logit``; constant actions."""
    key = ("observation", "logit")
    rvf = TensorDictModule(lambda x: x.clone(), in_keys=[key], out_keys=["rvf_logit"])
    nominal = TensorDictModule(lambda x: torch.tensor([0.5, 0.0]).expand(x.shape[0], 2).clone(), [key], ["action"])
    rec = torch.tensor(rec_action)
    recovery = TensorDictModule(lambda x: rec.expand(x.shape[0], 2).clone(), [key], ["action"])
    return SwitchingController(nominal, recovery, rvf, ON, RET, robot=RobotConfig())


def _td(scores: list[float]) -> TensorDict:
    logits = torch.tensor([math.log(s / (1 - s)) if 0 < s < 1 else s for s in scores])
    return TensorDict({"observation": {"logit": logits[:, None]}}, batch_size=[len(scores)])


def test_controller_switches_per_environment_and_reset_clears_one():
    c = _stub_controller()
    out = c(_td([0.7, 0.1]))
    assert out["recovery_active"].tolist() == [True, False]
    assert torch.allclose(out["action"], torch.tensor([[-0.5, 0.3], [0.5, 0.0]]))
    assert torch.allclose(out["rvf_score"], torch.tensor([0.7, 0.1]), atol=1e-6)
    out = c(_td([0.45, 0.45]))  # between the thresholds: both keep their previous policy
    assert out["recovery_active"].tolist() == [True, False]
    c.reset(torch.tensor([True, False]))
    out = c(_td([0.45, 0.65]))
    assert out["recovery_active"].tolist() == [False, True]
    c.reset(None)
    assert c(_td([0.45, 0.45]))["recovery_active"].tolist() == [False, False]


def test_non_finite_score_or_action_commands_a_stop():
    c = _stub_controller()
    stop = c.command_action(torch.zeros(1, 2))[0]  # v = 0, w = 0 in action space
    with pytest.warns(RuntimeWarning, match="stop commanded"):
        out = c(_td([0.7, float("nan")]))
    assert out["controller_fault"].tolist() == [False, True]
    assert torch.isfinite(out["action"]).all()
    assert torch.allclose(out["action"][1], stop)
    assert math.isnan(float(out["rvf_score"][1]))
    assert c.faults == 1
    c = _stub_controller(rec_action=(float("nan"), 0.0))
    with pytest.warns(RuntimeWarning):
        out = c(_td([0.7, 0.1]))  # env 0 in recovery, whose action is NaN
    assert out["controller_fault"].tolist() == [True, False]
    assert torch.allclose(out["action"][0], stop) and torch.allclose(out["action"][1], torch.tensor([0.5, 0.0]))


@pytest.fixture(scope="module")
def artifacts(tmp_path_factory):
    run = tmp_path_factory.mktemp("dugm_r")
    make_nominal_checkpoint(run)
    make_rvf_artifacts(run)
    atomic_save(load_checkpoint(run / "nominal.pt") | {"stage": "recovery"}, run / "recovery.pt")
    return run


def _load(run: Path, **paths):
    from omegaconf import OmegaConf

    from dugmr.stages.nominal_ppo import build_env

    cfg = OmegaConf.load(run / "config.yaml")
    env = build_env(cfg, 2, 0)
    files = {
        k: run / f
        for k, f in (
            ("nominal", "nominal.pt"),
            ("rvf", "rvf.pt"),
            ("recovery", "recovery.pt"),
            ("thresholds", "thresholds.json"),
        )
    }
    files.update(paths)
    return SwitchingController.from_artifacts(env=env, observation=str(cfg.observation.name), **files), env


def test_from_artifacts_loads_a_consistent_set_and_drives(artifacts):
    c, env = _load(artifacts)
    td = env.reset()
    out = c(td.clone())
    assert out["action"].shape == (2, 2) and torch.isfinite(out["action"]).all()
    assert c.eps_on == 0.6 and c.eps_return == 0.3
    env.close()


def test_from_artifacts_refuses_a_mix(artifacts, tmp_path):
    ck = load_checkpoint(artifacts / "rvf.pt")
    atomic_save(ck | {"observation": "dugm"}, tmp_path / "rvf_dugm.pt")
    with pytest.raises(ValueError, match="observation 'dugm'"):
        _load(artifacts, rvf=tmp_path / "rvf_dugm.pt")
    rec = load_checkpoint(artifacts / "recovery.pt")
    atomic_save(rec | {"config_hash": "0" * 64}, tmp_path / "recovery_other.pt")
    with pytest.raises(ValueError, match="config hash"):
        _load(artifacts, recovery=tmp_path / "recovery_other.pt")
    th = json.loads((artifacts / "thresholds.json").read_text())
    (tmp_path / "infeasible.json").write_text(json.dumps(th | {"eps_on": None, "eps_return": None}))
    with pytest.raises(ValueError, match="no feasible threshold"):
        _load(artifacts, thresholds=tmp_path / "infeasible.json")
    with pytest.raises(FileNotFoundError, match="controller.recovery"):
        _load(artifacts, recovery=tmp_path / "missing.pt")


def test_stop_on_risk_ablation_stops_while_the_switch_is_on(tmp_path):
    make_nominal_checkpoint(tmp_path)
    make_rvf_artifacts(tmp_path, logit_bias=2.0)  # score 0.88 >= eps_on 0.6 everywhere
    c, env = _load(tmp_path, recovery="stop")  # no recovery.pt needed
    out = c(env.reset())
    assert out["recovery_active"].all()
    assert torch.allclose(out["action"], c.command_action(torch.zeros(2, 2)))
    env.close()
