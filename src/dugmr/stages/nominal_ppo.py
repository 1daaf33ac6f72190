"""Nominal policy stage: PPO with TorchRL on the simulator's nominal reward (paper, Sec. Nominal Policy).

    dugmr stage=nominal observation=dugm seed=0                # default budget
    dugmr stage=nominal experiment=quick                        # ~1 minute on 2 cores
    dugmr stage=nominal observation=dugm experiment=paper_cpu   # the full local budget (~2 h)
    dugmr stage=nominal resume=<run_dir>                        # continue after an interruption

The loop (collect -> advantage -> PPO epochs -> log / evaluate / checkpoint) is the PPO skeleton of
``stages/ppo_loop.py``; :class:`NominalPPO` configures it: the batched env and TorchRL collector, GAE on one
critic pass (:func:`bootstrap_values`), the training statistics and the validation. Writes to the run directory:

    config.yaml                the resolved config
    checkpoints/latest.pt      every ``checkpoint.every`` updates, atomically: networks, optimizer, RNG
                               states, frame and update counts, observation type, config hash
    nominal.pt                 the final policy and critic (what the next stages load:
                               ``dugmr.artifacts.load_policy``)
    metrics.csv, metrics.jsonl one row per update (train/*, reward/*, loss/*, time/*, eval/*)
    curve.png                  learning curve
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any, ClassVar

import torch
from omegaconf import DictConfig, OmegaConf, open_dict
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.data import Composite
from torchrl.envs import EnvBase, ExcludeTransform, RewardSum, StepCounter, Transform
from torchrl.objectives.value import GAE

from dugmr.artifacts import load_checkpoint, load_weights
from dugmr.config import ConfigError, from_dict
from dugmr.envs import env_state, make_env, set_env_state
from dugmr.models import count_parameters, make_actor, make_critic
from dugmr.rundir import release_run_dir
from dugmr.sim.config import EnvConfig
from dugmr.stages.common import Timers, evaluate, instrument_env, plot_curves, prepare_run, write_run_config
from dugmr.stages.ppo_loop import OUTCOMES, PPOStage, policy_checkpoint


def build_env(
    cfg: DictConfig,
    num_envs: int,
    seed: int,
    exclude: list[str] | None = None,
    reward: Callable[[], Transform] | None = None,
) -> EnvBase:
    """The batched training (or validation) env of the config, with episode return and length counters;
    ``reward()``, when given, is a transform appended before them that rewrites the reward (DRL-VO's)."""
    env_cfg = OmegaConf.to_container(cfg.env, resolve=True)
    obs_cfg = OmegaConf.to_container(cfg.observation, resolve=True)
    perception = cfg.get("perception")
    tracker_cfg = OmegaConf.to_container(perception, resolve=True) if perception is not None else None
    env = make_env(
        num_envs=num_envs,
        observation=str(cfg.observation.name),
        seed=seed,
        device=cfg.device,
        config=env_cfg,  # type: ignore[arg-type]
        observation_config=obs_cfg,
        tracker_config=tracker_cfg,
    )
    if reward is not None:
        env.append_transform(reward())
    env.append_transform(RewardSum())
    env.append_transform(StepCounter())
    spec = env.observation_spec
    leaves: list = []  # ExcludeTransform matches leaf keys: expand composites such as "tracks"
    for k in exclude or []:
        if k in spec.keys():
            sub = spec[k]
            leaves += (
                [(k, *(s if isinstance(s, tuple) else (s,))) for s in sub.keys(True, True)]
                if isinstance(sub, Composite)
                else [k]
            )
    if leaves:
        env.append_transform(ExcludeTransform(*leaves))
    return env


#: What a validation distribution (conf/validation/) sets: the worlds and the pedestrians. The robot, the
#: LiDAR, the planner, the reward, dt and the time limit stay the training env's (the policy's own setting).
VALIDATION_SECTIONS = ("world", "pedestrians")


def validation_config(cfg: DictConfig) -> DictConfig:
    """``cfg`` with the validation distribution's env (``validation`` in the config, conf/validation/): the
    training ``env`` with its :data:`VALIDATION_SECTIONS` overlaid by ``validation.env``'s; the config itself
    where ``validation.env`` is empty (``validation=train``) or absent.

    The validation env is checked like any env; an error names the ``validation`` group."""
    val = cfg.get("validation")
    if val is None or not val.get("env"):
        return cfg
    out = cfg.copy()
    with open_dict(out):
        out.env = OmegaConf.merge(cfg.env, {k: val.env[k] for k in VALIDATION_SECTIONS if k in val.env})
    try:
        from_dict(EnvConfig, OmegaConf.to_container(out.env, resolve=True))  # type: ignore[arg-type]
    except ConfigError as e:
        raise ConfigError(f"validation={val.get('name', '?')}: the validation env is invalid: {e}") from e
    return out


def validation_name(cfg: DictConfig) -> str:
    """The name of the config's validation distribution (``train`` when the config has none)."""
    val = cfg.get("validation")
    return "train" if val is None else str(val.get("name", "train"))


def bootstrap_values(critic: TensorDictModuleBase, batch: TensorDictBase) -> None:
    """Write V(s_t) and V(s_{t+1}) into a ``[B, T]`` batch with one critic pass over the T root observations.

    Inside a trajectory s_{t+1} is the next root observation, so V(s_{t+1}) = V(s_t+1); only where a step
    ended an episode (its next observation is the final one, the root after it is a reset) and at the last
    step does the critic also run on ``("next", ...)``. TorchRL's GAE with a value network runs the critic
    on both halves under vmap, which measured 3-4x slower here (docs/training.md).
    """
    key = critic.out_keys[0]
    value = critic(batch.select(*critic.in_keys)).get(key)  # [B, T, 1]
    done = batch.get(("next", "done")).squeeze(-1).clone()
    done[:, -1] = True
    next_value = torch.empty_like(value)
    next_value[:, :-1] = value[:, 1:]
    if bool(done.any()):
        ends = batch.get("next")[done].select(*critic.in_keys)
        next_value[done] = critic(ends).get(key)
    batch.set(key, value)
    batch.set(("next", key), next_value)


def checkpoint_state(
    actor: torch.nn.Module, critic: torch.nn.Module, cfg: DictConfig, chash: str, **extra: Any
) -> dict[str, Any]:
    """What every nominal checkpoint holds (``nominal.pt`` and ``checkpoints/latest.pt``)."""
    return policy_checkpoint("nominal", actor, critic, cfg, chash, **extra)


class NominalPPO(PPOStage):
    """PPO on the simulator's nominal reward: TorchRL collector over the batched env, GAE (Sec. Nominal Policy)."""

    name = "nominal"
    window_keys: ClassVar[tuple[str, ...]] = (*OUTCOMES, "return", "length")
    #: builds a training env (cfg, num_envs, seed, exclude); a module-level function, so that the multi_sync
    #: workers' makers do not capture the stage (a variant such as PPO-Lagrangian adds its transforms)
    build_train_env = staticmethod(build_env)

    def __init__(self, cfg: DictConfig) -> None:
        cfg, run_dir, resuming = prepare_run(cfg, final=f"{self.name}.pt")
        try:
            self.prepare(cfg, run_dir, run_dir, resuming, int(cfg.seed))  # takes the lock again: run() drops it
        finally:
            release_run_dir(run_dir)  # prepare_run's hold
        try:
            st = cfg.stage
            self.num_envs, self.fpb = int(st.num_envs), int(st.frames_per_batch)
            if self.fpb % self.num_envs:
                raise ValueError(
                    f"stage.frames_per_batch={self.fpb} must be a multiple of stage.num_envs={self.num_envs}"
                )
        except BaseException:
            release_run_dir(run_dir)
            raise

    def setup(self) -> None:
        # training env and the fixed validation set; actor and critic are independent instances
        cfg = self.cfg
        self.exclude = list(cfg.stage.collector.exclude_keys or [])
        self.env = self.build_train_env(cfg, self.num_envs, self.seed, self.exclude)
        self.eval_env = build_env(
            validation_config(cfg),
            int(cfg.stage.eval.episodes),
            int(cfg.stage.eval.seed),
            exclude=["scan", "tracks", "truth"],
        )
        self.timers = Timers()
        instrument_env(self.env, self.timers)
        self.actor = make_actor(self.env.observation_spec, self.env.action_spec, cfg.model)
        self.critic = make_critic(self.env.observation_spec, cfg.model)
        self.init_weights()
        self.timers.wrap_module(self.actor, "inference")
        # values come from one critic pass per update (bootstrap_values); GAE only does the recursion
        ppo = cfg.stage.ppo
        self.gae = GAE(gamma=float(ppo.gamma), lmbda=float(ppo.lmbda), value_network=None, average_gae=False)

    def init_weights(self) -> None:
        """``stage.init_from``: actor and critic weights of an earlier policy checkpoint of the same observation
        type and model config (a fresh run only: :meth:`resume` then loads the run's own checkpoint over it)."""
        path = self.cfg.stage.get("init_from")
        if path is None:
            return
        ckpt = load_checkpoint(path, observation=str(self.cfg.observation.name), require=("model", "actor", "critic"))
        load_weights(self.actor, ckpt["actor"], path, "actor")
        load_weights(self.critic, ckpt["critic"], path, "critic")
        print(f"{self.name}: actor and critic initialised from {path}", flush=True)

    def make_collector(self, remaining: int) -> None:
        cfg, st = self.cfg, self.cfg.stage
        if st.collector.kind == "single":
            self.collector: Any = Collector(
                self.env,
                self.actor,
                frames_per_batch=self.fpb,
                total_frames=remaining,
                device=cfg.device,
                auto_register_policy_transforms=False,
            )
        elif st.collector.kind == "multi_sync":
            workers = int(st.collector.workers)
            if self.num_envs % workers:
                raise ValueError(
                    f"stage.num_envs={self.num_envs} must be a multiple of stage.collector.workers={workers}"
                )
            self.env.close()
            n, seed, exclude, builder = self.num_envs // workers, self.seed, self.exclude, self.build_train_env
            makers = [(lambda i=i: builder(cfg, n, seed + 1000 * i, exclude)) for i in range(workers)]
            self.collector = MultiSyncCollector(
                makers, self.actor, frames_per_batch=self.fpb, total_frames=remaining, device=cfg.device
            )
        else:
            raise ValueError(f"stage.collector.kind={st.collector.kind!r}; expected 'single' or 'multi_sync'")

    def write_config(self) -> None:
        write_run_config(self.cfg, self.run_dir)

    def collector_state(self) -> dict[str, Any] | None:
        # the single collector's env is this process's: its state and the carried tensordict (the next root
        # observation, episode return and step counters) are the collection's position; the multi_sync
        # workers' envs live in other processes and are not saved (a resume starts new episodes there)
        if self.cfg.stage.collector.kind != "single":
            return None
        out: dict[str, Any] = {"env": env_state(self.env), "carrier": self.collector._carrier.clone()}
        if getattr(self.collector, "track_traj_ids", False):
            out["traj_pool"] = self.collector._traj_pool.state_dict()
        return out

    def load_collector_state(self, state: Any) -> None:
        if self.cfg.stage.collector.kind != "single":
            return
        set_env_state(self.env, state["env"])
        self.collector._carrier = state["carrier"].clone()
        if "traj_pool" in state:
            self.collector._traj_pool.load_state_dict(state["traj_pool"])

    def banner(self) -> str:
        return (
            f"{self.name}: observation={self.cfg.observation.name} seed={self.seed} run_dir={self.run_dir}\n"
            f"  actor {count_parameters(self.actor):,} params, critic {count_parameters(self.critic):,} params; "
            f"{self.num_envs} envs x {self.fpb // self.num_envs} steps per update; "
            f"{self.frames:,}/{self.total:,} frames done; validation={validation_name(self.cfg)}"
        )

    def collect(self) -> Iterator[tuple[TensorDictBase, dict[str, Any]]]:
        for batch in self.collector:
            # collection = sim + tracker + observation + inference + collector overhead
            yield batch, {"parts": self.timers.pop()}
        self.collector.shutdown()

    def batch_metrics(self, batch: TensorDictBase, stats: dict[str, Any]) -> dict[str, Any]:
        # episode statistics and per-term reward (raw, before scaling)
        window = self.window
        nxt = batch["next"]
        done = nxt["done"].squeeze(-1)
        if bool(done.any()):
            for k in OUTCOMES:
                window[k].extend(nxt[k].squeeze(-1)[done].float().tolist())
            window["return"].extend(nxt["episode_reward"].squeeze(-1)[done].tolist())
            window["length"].extend(nxt["step_count"].squeeze(-1)[done].float().tolist())
        metrics: dict[str, Any] = {}
        for term in nxt["reward_terms"].keys():
            metrics[f"reward/{term}"] = float(nxt["reward_terms", term].mean())
        metrics["reward/total"] = float(nxt["reward"].mean())
        metrics["train/episodes"] = int(done.sum())
        if window["success"]:
            metrics.update({f"train/{k[0].upper()}R": sum(window[k]) / len(window[k]) for k in OUTCOMES})
            metrics["train/episode_return"] = sum(window["return"]) / len(window["return"])
            metrics["train/episode_length"] = sum(window["length"]) / len(window["length"])
        return metrics

    def compute_advantage(self, batch: TensorDictBase) -> None:
        with torch.no_grad():
            bootstrap_values(self.critic, batch)
            self.gae(batch)

    def after_optimize(self, batch: TensorDictBase) -> dict[str, Any]:
        self.collector.update_policy_weights_()
        return {"loss/value_mean": float(batch["state_value"].mean())}

    def validate(self) -> dict[str, float]:
        st = self.cfg.stage
        return evaluate(self.actor, self.eval_env, int(st.eval.seed), int(st.eval.max_steps))

    def rng_env(self) -> Any:
        return self.env if self.cfg.stage.collector.kind == "single" else None

    def timing_metrics(self, t: Any, batch: TensorDictBase, stats: dict[str, Any]) -> dict[str, Any]:
        self.timers.pop()  # the loss's and the validation's forward passes are not collection time
        parts = stats["parts"]
        out: dict[str, Any] = {f"time/{k}": v for k, v in parts.items()}
        out["time/collector_other"] = max(0.0, t["collect"] - sum(parts.values()))
        out["time/collect"] = t["collect"]
        out["time/update"] = t["update"]
        out["time/gae"] = t["advantage"]
        out["time/eval"] = t["eval"]
        out["time/fps"] = batch.numel() / max(t["collect"] + t["update"], 1e-9)  # collection plus updates
        return out

    def progress_fields(self, metrics: Any) -> dict[str, Any]:
        return {
            "fps": round(metrics["time/fps"]),
            "SR": metrics.get("train/SR", float("nan")),
            "CR": metrics.get("train/CR", float("nan")),
            "eSR": self.last_eval.get("eval/SR", float("nan")),
        }

    def plot(self, rows: list[dict[str, Any]], final: bool) -> None:
        if final or self.updates % int(self.cfg.stage.log.curve_every) == 0 or self.frames >= self.total:
            title = f"nominal PPO, {self.cfg.observation.name}, seed {self.seed}"
            plot_curves(rows, self.run_dir / "curve.png", title=title)


def run(cfg: DictConfig) -> dict[str, Any]:
    """Train the nominal policy (see the module docstring for what the run directory receives)."""
    return NominalPPO(cfg).run()
