"""Nominal policy stage: PPO with TorchRL on the simulator's nominal reward (paper, Sec. Nominal Policy).

    dugmr stage=nominal observation=dugm seed=0                # default budget
    dugmr stage=nominal experiment=quick                        # ~1 minute on 2 cores
    dugmr stage=nominal observation=dugm experiment=paper_cpu   # the full local budget (~2 h)
    dugmr stage=nominal resume=<run_dir>                        # continue after an interruption

Reads top to bottom: create the env, the networks, the loss, the collector; then one loop of collect ->
advantage -> PPO epochs -> log / evaluate / checkpoint. Writes to the run directory:

    config.yaml                the resolved config
    checkpoints/latest.pt      every ``checkpoint.every`` updates, atomically: networks, optimizer, RNG
                               states, frame and update counts, observation type, config hash
    nominal.pt                 the final policy and critic (what the next stages load:
                               ``dugmr.artifacts.load_policy``)
    metrics.csv, metrics.jsonl one row per update (train/*, reward/*, loss/*, time/*, eval/*)
    curve.png                  learning curve
"""

from __future__ import annotations

import math
import time
from collections import deque
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.data import Composite
from torchrl.envs import EnvBase, ExcludeTransform, RewardSum, StepCounter
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from dugmr.artifacts import CHECKPOINT_VERSION, atomic_save, load_checkpoint
from dugmr.envs import make_env
from dugmr.loggers import make_logger
from dugmr.models import count_parameters, make_actor, make_critic
from dugmr.stages.common import (
    Progress,
    Timers,
    config_hash,
    evaluate,
    instrument_env,
    plot_curves,
    ppo_epochs,
    prepare_run,
    resolved,
    rng_state,
    seed_everything,
    set_rng_state,
)

OUTCOMES = ("success", "collision", "timeout")


def build_env(cfg: DictConfig, num_envs: int, seed: int, exclude: list[str] | None = None) -> EnvBase:
    """The batched training (or validation) env of the config, with episode return and length counters."""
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
    return {
        "version": CHECKPOINT_VERSION,
        "stage": "nominal",
        "observation": str(cfg.observation.name),
        "config_hash": chash,
        "model": resolved(cfg.model),
        "env": resolved(cfg.env),
        "actor": actor.state_dict(),
        "critic": critic.state_dict(),
        **extra,
    }


def run(cfg: DictConfig) -> dict[str, Any]:
    # Run directory (fresh or resumed) and settings
    cfg, run_dir, resuming = prepare_run(cfg)
    st = cfg.stage
    ppo = st.ppo
    torch.set_num_threads(int(st.num_threads))
    seed = int(cfg.seed)
    seed_everything(seed)
    chash = config_hash(cfg)
    num_envs, fpb, total = int(st.num_envs), int(st.frames_per_batch), int(st.total_frames)
    if fpb % num_envs:
        raise ValueError(f"stage.frames_per_batch={fpb} must be a multiple of stage.num_envs={num_envs}")

    # Create envs: training and the fixed validation set
    exclude = list(st.collector.exclude_keys or [])
    env = build_env(cfg, num_envs, seed, exclude)
    eval_env = build_env(cfg, int(st.eval.episodes), int(st.eval.seed), exclude=["scan", "tracks", "truth"])
    timers = Timers()
    instrument_env(env, timers)

    # Create networks: actor and critic are independent instances (nothing shared)
    actor = make_actor(env.observation_spec, env.action_spec, cfg.model)
    critic = make_critic(env.observation_spec, cfg.model)
    timers.wrap_module(actor, "inference")

    # Create loss and optimizer
    # Values come from one critic pass per update (``bootstrap_values``); GAE only does the recursion.
    advantage = GAE(gamma=float(ppo.gamma), lmbda=float(ppo.lmbda), value_network=None, average_gae=False)
    loss_module = ClipPPOLoss(
        actor_network=actor,
        critic_network=critic,
        clip_epsilon=float(ppo.clip_epsilon),
        entropy_bonus=float(ppo.entropy_coef) > 0,
        entropy_coeff=float(ppo.entropy_coef),
        critic_coeff=float(ppo.critic_coef),
        loss_critic_type=str(ppo.loss_critic_type),
        normalize_advantage=bool(ppo.normalize_advantage),
        clip_value=ppo.clip_value,
    )
    optim = torch.optim.Adam(loss_module.parameters(), lr=float(ppo.lr), eps=float(ppo.adam_eps))

    # Resume: networks, optimizer, counters, RNG
    frames, updates, wall_before = 0, 0, 0.0
    window: dict[str, deque] = {k: deque(maxlen=int(st.log.window)) for k in (*OUTCOMES, "return", "length")}
    latest = run_dir / "checkpoints" / "latest.pt"
    if resuming and latest.is_file():
        ckpt = load_checkpoint(latest, observation=str(cfg.observation.name), config_hash=chash)
        actor.load_state_dict(ckpt["actor"])
        critic.load_state_dict(ckpt["critic"])
        optim.load_state_dict(ckpt["optim"])
        frames, updates, wall_before = int(ckpt["frames"]), int(ckpt["updates"]), float(ckpt["wall_time"])
        for k, v in ckpt.get("window", {}).items():
            window[k].extend(v)
        set_rng_state(ckpt["rng"], env)
    logger = make_logger(cfg.logger, run_dir, resolved(cfg))
    if hasattr(logger, "truncate"):
        logger.truncate(updates)  # rows written after the checkpoint are replayed, not duplicated
    remaining = max(0, total - frames)

    # Create collector
    collector: Any
    if st.collector.kind == "single":
        collector = Collector(
            env,
            actor,
            frames_per_batch=fpb,
            total_frames=remaining,
            device=cfg.device,
            auto_register_policy_transforms=False,
        )
    elif st.collector.kind == "multi_sync":
        workers = int(st.collector.workers)
        if num_envs % workers:
            raise ValueError(f"stage.num_envs={num_envs} must be a multiple of stage.collector.workers={workers}")
        env.close()
        makers = [(lambda i=i: build_env(cfg, num_envs // workers, seed + 1000 * i, exclude)) for i in range(workers)]
        collector = MultiSyncCollector(makers, actor, frames_per_batch=fpb, total_frames=remaining, device=cfg.device)
    else:
        raise ValueError(f"stage.collector.kind={st.collector.kind!r}; expected 'single' or 'multi_sync'")

    print(
        f"nominal: observation={cfg.observation.name} seed={seed} run_dir={run_dir}\n"
        f"  actor {count_parameters(actor):,} params, critic {count_parameters(critic):,} params; "
        f"{num_envs} envs x {fpb // num_envs} steps per update; {frames:,}/{total:,} frames done",
        flush=True,
    )
    progress = Progress(total, initial=frames, enabled=bool(st.progress))
    rows: list[dict[str, Any]] = list(getattr(logger, "rows", []))
    last_eval: dict[str, float] = {}
    gen = torch.Generator().manual_seed(seed + updates)
    t_start = time.perf_counter()
    t_collect = time.perf_counter()

    # Training loop
    for batch in collector:
        collect_s = time.perf_counter() - t_collect
        parts = timers.pop()  # collection = sim + tracker + observation + inference + collector overhead
        t_update = time.perf_counter()
        n = batch.numel()
        frames += n
        updates += 1

        # Episode statistics and per-term reward (raw, before scaling)
        nxt = batch["next"]
        done = nxt["done"].squeeze(-1)
        if bool(done.any()):
            for k in OUTCOMES:
                window[k].extend(nxt[k].squeeze(-1)[done].float().tolist())
            window["return"].extend(nxt["episode_reward"].squeeze(-1)[done].tolist())
            window["length"].extend(nxt["step_count"].squeeze(-1)[done].float().tolist())
        metrics: dict[str, Any] = {"frames": frames, "updates": updates}
        for term in nxt["reward_terms"].keys():
            metrics[f"reward/{term}"] = float(nxt["reward_terms", term].mean())
        metrics["reward/total"] = float(nxt["reward"].mean())
        metrics["train/episodes"] = int(done.sum())
        if window["success"]:
            metrics.update({f"train/{k[0].upper()}R": sum(window[k]) / len(window[k]) for k in OUTCOMES})
            metrics["train/episode_return"] = sum(window["return"]) / len(window["return"])
            metrics["train/episode_length"] = sum(window["length"]) / len(window["length"])

        # Learning-rate schedule
        lr = float(ppo.lr) * (max(0.0, 1.0 - (frames - n) / total) if ppo.anneal_lr else 1.0)
        for group in optim.param_groups:
            group["lr"] = lr

        # Advantage (GAE) on the scaled reward, then PPO epochs over shuffled minibatches
        nxt["reward"] = nxt["reward"] * float(ppo.reward_scale)
        with torch.no_grad():
            bootstrap_values(critic, batch)
            advantage(batch)
        gae_s = time.perf_counter() - t_update
        losses = ppo_epochs(loss_module, actor, critic, batch, ppo, optim, gen)
        collector.update_policy_weights_()
        metrics.update({f"loss/{k}": v for k, v in losses.items()})
        metrics["loss/lr"] = lr
        metrics["loss/value_mean"] = float(batch["state_value"].mean())
        update_s = time.perf_counter() - t_update

        # Validation with the deterministic policy on the fixed task set
        t_other = time.perf_counter()
        if updates % int(st.eval.every) == 0 or (frames >= total and st.eval.final):
            last_eval = evaluate(actor, eval_env, int(st.eval.seed), int(st.eval.max_steps))
            metrics.update(last_eval)
        timers.pop()  # the loss's and the validation's forward passes are not collection time
        eval_s = time.perf_counter() - t_other

        # Time split of this update
        env_parts = sum(parts.values())
        metrics.update({f"time/{k}": v for k, v in parts.items()})
        metrics["time/collector_other"] = max(0.0, collect_s - env_parts)
        metrics["time/collect"] = collect_s
        metrics["time/update"] = update_s
        metrics["time/gae"] = gae_s
        metrics["time/eval"] = eval_s
        metrics["time/fps"] = n / max(collect_s + update_s, 1e-9)  # collection plus updates
        wall = wall_before + time.perf_counter() - t_start
        metrics["time/wall"] = wall

        # Checkpoint (atomic), log, curve, progress bar
        if updates % int(st.checkpoint.every) == 0 or frames >= total:
            atomic_save(
                checkpoint_state(
                    actor,
                    critic,
                    cfg,
                    chash,
                    optim=optim.state_dict(),
                    frames=frames,
                    updates=updates,
                    wall_time=wall,
                    rng=rng_state(env if st.collector.kind == "single" else None),
                    window={k: list(v) for k, v in window.items()},
                ),
                latest,
            )
        logger.log(metrics, step=updates)
        rows.append({"step": updates, **metrics})
        if updates % int(st.log.curve_every) == 0 or frames >= total:
            plot_curves(rows, run_dir / "curve.png", title=f"nominal PPO, {cfg.observation.name}, seed {seed}")
        progress.update(
            n,
            fps=round(metrics["time/fps"]),
            SR=metrics.get("train/SR", float("nan")),
            CR=metrics.get("train/CR", float("nan")),
            eSR=last_eval.get("eval/SR", float("nan")),
        )
        t_collect = time.perf_counter()

    collector.shutdown()
    progress.close()

    # Final artifacts: nominal.pt (policy + critic, small), curve, summary
    if not last_eval and st.eval.final:
        last_eval = evaluate(actor, eval_env, int(st.eval.seed), int(st.eval.max_steps))
    final = checkpoint_state(actor, critic, cfg, chash, frames=frames, updates=updates, eval=last_eval)
    atomic_save(final, run_dir / "nominal.pt")
    plot_curves(rows, run_dir / "curve.png", title=f"nominal PPO, {cfg.observation.name}, seed {seed}")
    logger.close()
    eval_env.close()
    if not env.is_closed:
        env.close()
    result = {"run_dir": str(run_dir), "frames": frames, "updates": updates, "config_hash": chash, **last_eval}
    print(
        "nominal: done "
        + ", ".join(
            f"{k}={v:.3f}" if isinstance(v, float) and not math.isnan(v) else f"{k}={v}" for k, v in result.items()
        ),
        flush=True,
    )
    return result
