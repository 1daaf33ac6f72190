"""The PPO skeleton (stages/ppo_loop.py): the learning-rate schedule against a hand computation, a toy
variant's hooks (loss, multiplier step, extra checkpoint state) called and resumed, and ``stage.ppo.clip_value``
reaching ``ClipPPOLoss`` in the nominal and the recovery stage."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import pytest
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torchrl.modules import ProbabilisticActor, TanhNormal, ValueOperator

from dugmr.artifacts import load_checkpoint
from dugmr.stages.ppo_loop import PPOStage, annealed_lr

sys.path.insert(0, str(Path(__file__).parent))
from rvf_util import compose_cfg, make_nominal_checkpoint, make_rvf_artifacts  # noqa: E402


def test_annealed_lr_is_linear_in_the_frames_before_the_update():
    # 3 updates of 2048 frames out of 6144: 1, 2/3, 1/3 of the base rate; off: the base rate
    assert [annealed_lr(6e-4, True, f, 6144) for f in (0, 2048, 4096)] == pytest.approx([6e-4, 4e-4, 2e-4])
    assert annealed_lr(6e-4, True, 7000, 6144) == 0.0  # past the budget (a resumed, extended run): not negative
    assert annealed_lr(6e-4, False, 4096, 6144) == 6e-4


# --- a toy variant: no simulator, batches of a 2-D observation, a Lagrange-like multiplier -------------------

N = 8  # frames per batch


class ToyPPO(PPOStage):
    """A PPO-Lagrangian-shaped variant: an extra loss term scaled by a multiplier it updates and checkpoints."""

    name = "toy"

    def __init__(self, run_dir: Path, total: int, resuming: bool = False) -> None:
        cfg = OmegaConf.create(
            {
                "seed": 3,
                "observation": {"name": "toy"},
                "env": {"kind": "toy"},
                "model": {"hidden": 8},
                "logger": {"name": "csv"},
                "stage": {
                    "num_threads": 1,
                    "total_frames": total,
                    "progress": False,
                    "eval": {"every": 2, "final": True},
                    "checkpoint": {"every": 1},
                    "log": {"window": 10},
                    "ppo": {
                        "lr": 6e-3,
                        "anneal_lr": True,
                        "clip_epsilon": 0.2,
                        "entropy_coef": 0.0,
                        "critic_coef": 0.5,
                        "loss_critic_type": "l2",
                        "clip_value": None,
                        "normalize_advantage": False,
                        "reward_scale": 0.5,
                        "epochs": 2,
                        "minibatch_size": 4,
                        "max_grad_norm": 1.0,
                        "adam_eps": 1e-5,
                    },
                },
            }
        )
        self.prepare(cfg, run_dir, run_dir / "toy", resuming, int(cfg.seed))
        self.calls: dict[str, int] = {}
        self.multiplier = 1.0
        self.rewards_seen: list[torch.Tensor] = []

    def _count(self, name: str) -> None:
        self.calls[name] = self.calls.get(name, 0) + 1

    def setup(self) -> None:
        net = torch.nn.Sequential(torch.nn.Linear(2, 2), NormalParamExtractor())
        self.actor = ProbabilisticActor(
            TensorDictModule(net, ["observation"], ["loc", "scale"]),
            in_keys=["loc", "scale"],
            distribution_class=TanhNormal,
            return_log_prob=True,
        )
        self.critic = ValueOperator(torch.nn.Linear(2, 1), in_keys=["observation"])

    def make_collector(self, remaining: int) -> None:
        self.remaining_at_start = remaining

    def collect(self):
        while self.frames < self.total:
            td = TensorDict({"observation": torch.randn(N, 2)}, batch_size=[N])
            with torch.no_grad():
                td = self.actor(td)
            td["next"] = TensorDict({"reward": torch.full((N, 1), 2.0)}, batch_size=[N])
            yield td, {"cost": 0.25}

    def batch_metrics(self, batch, stats):
        return {"train/cost": stats["cost"]}

    def compute_advantage(self, batch) -> None:
        self._count("compute_advantage")
        self.rewards_seen.append(batch["next", "reward"].clone())
        with torch.no_grad():
            value = self.critic(batch.select("observation"))["state_value"]
        batch["state_value"] = value
        batch["value_target"] = batch["next", "reward"]
        batch["advantage"] = batch["next", "reward"] - value

    def minibatch_loss(self, td):
        self._count("minibatch_loss")
        loss, out = super().minibatch_loss(td)
        return loss + self.multiplier * 0.0 * td["advantage"].sum(), out

    def after_optimize(self, batch) -> dict[str, Any]:
        self.multiplier += 0.5  # a multiplier step from the batch's cost
        return {"loss/multiplier": self.multiplier}

    def validate(self) -> dict[str, float]:
        self._count("validate")
        return {"eval/SR": 0.5}

    def extra_state(self) -> dict[str, Any]:
        return {"multiplier": self.multiplier}

    def load_extra_state(self, ckpt) -> None:
        self._count("load_extra_state")
        self.multiplier = float(ckpt["multiplier"])

    def rng_env(self):
        return None

    def close(self) -> None:
        self._count("close")


def _rows(run_dir: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in (run_dir / "toy" / "metrics.jsonl").read_text().splitlines()]


def test_a_variant_configures_the_loop_through_its_hooks(tmp_path):
    stage = ToyPPO(tmp_path, total=3 * N)
    out = stage.run()
    assert out["updates"] == 3 and out["frames"] == 3 * N
    # 2 epochs x 2 minibatches of 4 per update, one advantage and one multiplier step per update
    assert stage.calls["minibatch_loss"] == 3 * 2 * 2 and stage.calls["compute_advantage"] == 3
    assert stage.calls["validate"] == 2 and stage.calls["close"] == 1  # update 2 (every 2) and the last one
    assert all(torch.equal(r, torch.full((N, 1), 1.0)) for r in stage.rewards_seen)  # reward x reward_scale
    rows = _rows(tmp_path)
    assert [r["loss/lr"] for r in rows] == pytest.approx([6e-3, 4e-3, 2e-3])  # 1 - frames_before / total
    assert [r["loss/multiplier"] for r in rows] == [1.5, 2.0, 2.5]
    assert [("eval/SR" in r) for r in rows] == [False, True, True]
    assert {"loss/grad_norm_actor", "loss/grad_norm_critic", "loss/loss_objective"} <= set(rows[0])
    final = load_checkpoint(tmp_path / "toy.pt", observation="toy", config_hash=stage.chash)
    assert final["stage"] == "toy" and final["multiplier"] == 2.5 and final["eval"] == {"eval/SR": 0.5}
    latest = load_checkpoint(tmp_path / "toy" / "checkpoints" / "latest.pt")
    assert latest["updates"] == 3 and latest["multiplier"] == 2.5 and "optim" in latest


def test_a_variant_resumes_from_its_checkpoint_with_its_extra_state(tmp_path):
    ToyPPO(tmp_path, total=2 * N).run()
    again = ToyPPO(tmp_path, total=4 * N, resuming=True)
    out = again.run()
    assert again.calls["load_extra_state"] == 1 and again.remaining_at_start == 2 * N
    assert out["updates"] == 4 and again.multiplier == 3.0  # 1 + 4 steps of 0.5, two of them before the resume
    rows = _rows(tmp_path)
    assert [r["updates"] for r in rows] == [1, 2, 3, 4]
    # the extended budget re-anchors the schedule: update 3 starts after 16 of 32 frames
    assert rows[2]["loss/lr"] == pytest.approx(6e-3 * (1 - 16 / 32))


# --- clip_value reaches ClipPPOLoss in both stages -------------------------------------------------------------


@pytest.mark.parametrize("clip", [None, 0.25])
def test_clip_value_reaches_the_loss_of_both_stages(tmp_path, clip):
    from dugmr.stages.nominal_ppo import NominalPPO
    from dugmr.stages.recovery_ppo import RecoveryPPO

    make_nominal_checkpoint(tmp_path)
    make_rvf_artifacts(tmp_path, eps_on=0.5, eps_return=0.25)
    setting = f"stage.ppo.clip_value={'null' if clip is None else clip}"
    small = ["stage.num_envs=2", "stage.eval.episodes=2", "stage.num_threads=1"]
    for kind, cls, run_dir in (("nominal", NominalPPO, tmp_path / "n"), ("recovery", RecoveryPPO, tmp_path)):
        stage = cls(compose_cfg(run_dir, f"stage={kind}", *small, "stage.frames_per_batch=32", setting))
        stage.setup()
        loss = stage.make_loss()
        if clip is None:
            assert loss.clip_value is None, kind
        else:
            assert float(loss.clip_value) == pytest.approx(clip), kind
        stage.close()
