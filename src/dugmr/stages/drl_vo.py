"""DRL-VO baseline stage: PPO on DRL-VO's observation, networks and reward (Xie and Dames, IEEE T-RO 2023).

    dugmr stage=drl_vo                          # observation=drl_vo, model=drl_vo come with the stage
    dugmr stage=drl_vo experiment=quick         # a few updates of a narrow network (the tests)
    dugmr stage=drl_vo resume=<run_dir>         # continue after an interruption
    dugmr stage=evaluate controller=policy controller.checkpoint=<run_dir>/drl_vo.pt controller.label=drl_vo

The nominal stage's loop (``NominalPPO``: collector, GAE on one critic pass, checkpoint and resume) with
DRL-VO's parts: ``setup`` builds the ``drl_vo`` observation (``observations/drl_vo.py``), the shared-extractor
networks (``models/drl_vo.py``) and appends :class:`DRLVOReward`, which replaces the env's nominal reward by
DRL-VO's (``rewards.py``: ``drl_vo_*``) before the episode return is summed; ``optimize`` runs the PPO epochs
in ``train()`` mode (batch norms on minibatch statistics) and collection, values and validation in
``eval()`` mode, as Stable-Baselines3 does; the gradient is clipped as one norm over all parameters (SB3).
``batch_metrics`` logs DRL-VO's terms as ``reward/drl_vo_<term>`` beside the nominal terms the env still
computes (``reward/<term>``; ``reward/total`` is DRL-VO's). Writes ``drl_vo.pt`` and
``checkpoints/latest.pt`` in the run directory.
"""

from __future__ import annotations

from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import Transform
from torchrl.objectives.value import GAE

from dugmr.config import ConfigError, from_dict
from dugmr.models.drl_vo import make_drl_vo_actor_critic
from dugmr.observations.drl_vo import front_beams
from dugmr.rewards import (
    DRL_VO_TERMS,
    DRLVORewardConfig,
    drl_vo_collision,
    drl_vo_goal,
    drl_vo_heading,
    drl_vo_rotation,
    vo_heading,
)
from dugmr.sim.config import EnvConfig
from dugmr.stages.common import Timers, instrument_env, plot_curves
from dugmr.stages.nominal_ppo import NominalPPO, build_env

TERMS_KEY = "drl_vo_terms"


class DRLVOReward(Transform):
    """Replaces ``("next", "reward")`` by DRL-VO's reward and writes its terms under ``drl_vo_terms/<term>``.

    Reads at the step's end: ``final_goal`` (its distance for r_g), ``success``, ``timeout``, ``collision``,
    ``scan`` (the nearest return in the front ``fov_deg``, r_c), ``prev_command`` (the executed v and w:
    r_w and the robot speed of the velocity obstacles), ``local_goal`` (the sub-goal) and the tracker's
    ``tracks/mean``, ``tracks/valid`` (r_theta). Keeps, per environment, the last ``progress_lag`` goal
    distances (the released ``dist_to_goal_reg``): r_g's progress is ``d_{max(t - lag, 0)} - d_t`` with t
    the steps since the reset (0 at the first step, as released).
    """

    def __init__(self, cfg: DRLVORewardConfig, env_cfg: EnvConfig, fov_deg: float) -> None:
        super().__init__(in_keys=["scan"], out_keys=["reward"])
        self.cfg = cfg
        self.beams = front_beams(env_cfg.lidar.num_beams, fov_deg)
        self._dist: torch.Tensor | None = None  # [B, lag] goal distances
        self._t: torch.Tensor | None = None  # [B] steps since the reset

    def get_state(self) -> dict[str, Any]:
        return {
            "dist": None if self._dist is None else self._dist.clone(),
            "t": None if self._t is None else self._t.clone(),
        }

    def set_state(self, state: dict[str, Any]) -> None:
        self._dist = None if state["dist"] is None else state["dist"].clone()
        self._t = None if state["t"] is None else state["t"].clone()

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        b = tensordict_reset.batch_size[0]
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(-1)
        if mask is None or self._t is None or self._t.shape[0] != b:
            self._t = torch.zeros(b, dtype=torch.long)
            self._dist = torch.zeros(b, int(self.cfg.progress_lag))
        else:
            self._t = torch.where(mask.cpu(), torch.zeros_like(self._t), self._t)
        zeros = torch.zeros(b, 1, device=tensordict_reset.device)
        for term in DRL_VO_TERMS:
            tensordict_reset.set((TERMS_KEY, term), zeros.clone())
        return tensordict_reset

    def progress(self, dist: torch.Tensor) -> torch.Tensor:
        """``d_{max(t - lag, 0)} - d_t`` for the goal distances ``dist`` [B] of this step; advances the state."""
        assert self._t is not None and self._dist is not None
        lag = int(self.cfg.progress_lag)
        d = dist.detach().cpu().float()
        first = self._t == 0
        self._dist[first] = d[first, None]  # the released register starts as copies of the first distance
        slot = self._t % lag
        rows = torch.arange(d.shape[0])
        out = self._dist[rows, slot] - d
        self._dist[rows, slot] = d
        self._t += 1
        return out.to(dist.device)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        if self._t is None or self._t.shape[0] != next_tensordict.batch_size[0]:
            self._reset(None, next_tensordict.clone(False))  # type: ignore[arg-type]
        cfg = self.cfg
        flag = lambda k: next_tensordict.get(k).reshape(-1).bool()  # noqa: E731
        success, collided, timed_out = flag("success"), flag("collision"), flag("timeout")
        dist = next_tensordict.get("final_goal").float().norm(dim=-1)
        scan = next_tensordict.get("scan").float()[:, self.beams.to(next_tensordict.device or "cpu")]
        scan = torch.where(torch.isfinite(scan), scan, torch.full_like(scan, float("inf")))
        nearest = scan.min(-1).values
        cmd = next_tensordict.get("prev_command").float()
        mean = next_tensordict.get(("tracks", "mean")).float()
        valid = next_tensordict.get(("tracks", "valid")).bool()
        theta = vo_heading(next_tensordict.get("local_goal").float(), mean[..., :2], mean[..., 2:4], valid,
                           cmd[:, 0], cfg)  # fmt: skip
        terms = {
            "goal": drl_vo_goal(success, timed_out, self.progress(dist), cfg),
            "collision": drl_vo_collision(collided, nearest, cfg),
            "rotation": drl_vo_rotation(cmd[:, 1], cfg),
            "heading": drl_vo_heading(theta, cfg),
        }
        total = torch.zeros_like(dist)
        for name in DRL_VO_TERMS:
            next_tensordict.set((TERMS_KEY, name), terms[name][:, None].float())
            total = total + terms[name]
        next_tensordict.set("reward", total[:, None].to(next_tensordict.get("reward").dtype))
        return next_tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        batch, device = observation_spec.shape, observation_spec.device
        observation_spec[TERMS_KEY] = Composite(
            {t: Unbounded(shape=(*batch, 1), dtype=torch.float32, device=device) for t in DRL_VO_TERMS},
            shape=batch,
            device=device,
        )
        return observation_spec


def reward_config(cfg: DictConfig) -> DRLVORewardConfig:
    """The validated ``stage.reward`` node."""
    node = OmegaConf.to_container(cfg.stage.reward, resolve=True)
    out = from_dict(DRLVORewardConfig, node, prefix="stage.reward.")  # type: ignore[arg-type]
    out.validate("stage.reward.")
    return out


def env_config(cfg: DictConfig) -> EnvConfig:
    return from_dict(EnvConfig, OmegaConf.to_container(cfg.env, resolve=True), prefix="env.")  # type: ignore[arg-type]


class DRLVOPPO(NominalPPO):
    """PPO on DRL-VO's observation, networks and reward (module docstring)."""

    name = "drl_vo"

    def __init__(self, cfg: DictConfig) -> None:
        for group in ("observation", "model"):
            if str(cfg[group].name) != "drl_vo":
                raise ConfigError(
                    f"stage=drl_vo needs {group}=drl_vo, got {group}={cfg[group].name} "
                    "(conf/stage/drl_vo.yaml selects both unless the command line overrides them)"
                )
        self.reward_cfg = reward_config(cfg)
        super().__init__(cfg)

    def _reward(self) -> DRLVOReward:
        return DRLVOReward(self.reward_cfg, env_config(self.cfg), float(self.cfg.observation.drl_vo.lidar_fov))

    def setup(self) -> None:
        cfg = self.cfg
        self.exclude = list(cfg.stage.collector.exclude_keys or [])
        self.env = build_env(cfg, self.num_envs, self.seed, self.exclude, reward=self._reward)
        self.eval_env = build_env(
            cfg, int(cfg.stage.eval.episodes), int(cfg.stage.eval.seed), exclude=["scan", "tracks", "truth"]
        )
        self.timers = Timers()
        instrument_env(self.env, self.timers)
        self.actor, self.critic = make_drl_vo_actor_critic(self.env.observation_spec, self.env.action_spec, cfg.model)
        self.init_weights()
        self.timers.wrap_module(self.actor, "inference")
        ppo = cfg.stage.ppo
        self.gae = GAE(gamma=float(ppo.gamma), lmbda=float(ppo.lmbda), value_network=None, average_gae=False)

    def make_collector(self, remaining: int) -> None:
        if self.cfg.stage.collector.kind == "multi_sync":  # the workers' envs need the reward transform too
            raise ConfigError("stage=drl_vo supports stage.collector.kind=single only")
        super().make_collector(remaining)

    def grad_groups(self) -> dict[str, Any]:
        # SB3 clips one norm over all the policy's parameters; the features extractor is shared
        return {"all": list(self.loss_module.parameters())}

    def optimize(self, batch: TensorDictBase) -> dict[str, float]:
        self.actor.train()
        self.critic.train()
        try:
            return super().optimize(batch)
        finally:
            self.actor.eval()
            self.critic.eval()

    def batch_metrics(self, batch: TensorDictBase, stats: dict[str, Any]) -> dict[str, Any]:
        metrics = super().batch_metrics(batch, stats)
        nxt = batch["next"]
        for term in DRL_VO_TERMS:
            metrics[f"reward/drl_vo_{term}"] = float(nxt[TERMS_KEY, term].mean())
        return metrics

    def banner(self) -> str:
        return super().banner().replace("nominal:", "drl_vo:", 1)

    def plot(self, rows: list[dict[str, Any]], final: bool) -> None:
        if final or self.updates % int(self.cfg.stage.log.curve_every) == 0 or self.frames >= self.total:
            plot_curves(rows, self.run_dir / "curve.png", title=f"DRL-VO PPO, seed {self.seed}")


def run(cfg: DictConfig) -> dict[str, Any]:
    """Train the DRL-VO baseline (see the module docstring)."""
    return DRLVOPPO(cfg).run()
