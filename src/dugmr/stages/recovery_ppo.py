"""Recovery policy stage: PPO on recovery decisions with the nominal policy and the RVF frozen (paper, Sec.
Recovery Policy and Runtime Switching; docs/recovery.md).

    dugmr stage=recovery run_dir=runs/dugm_r          # reads run_dir/{nominal.pt, rvf.pt, thresholds.json}
    dugmr stage=recovery run_dir=runs/dugm_r stage.total_frames=400000     # the same command again resumes

Reads top to bottom: adopt the nominal run's env/observation/tracker/model settings; load the frozen nominal
actor, the frozen RVF and the thresholds (checked against each other); create the recovery actor and critic
(independent networks of the same template); then one loop of collect recovery transitions (semi-MDP,
dugmr/recovery/rollout.py) -> GAE per decision -> PPO epochs -> log / validate the switching controller /
checkpoint. "Frames" here are recovery transitions (decisions), the only ones that enter the buffer.
Writes to the run directory:

    recovery.yaml                      the resolved config of this stage
    recovery/checkpoints/latest.pt     every ``checkpoint.every`` updates, atomically (networks, optimizer,
                                       RNG, counters); a killed run resumes from it
    recovery/metrics.jsonl, .csv       one row per update (train/*, reward/<term>, loss/*, eval/*, time/*)
    recovery.pt                        the final recovery actor and critic (what the switching controller loads)
"""

from __future__ import annotations

import math
import time
from collections import deque
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import ClipPPOLoss

from dugmr.artifacts import (
    CHECKPOINT_VERSION,
    adopt_policy_config,
    atomic_save,
    load_checkpoint,
    load_policy,
    load_rvf,
    load_thresholds,
)
from dugmr.config import from_dict
from dugmr.control.switching import SwitchingController
from dugmr.errors import MissingFileError
from dugmr.loggers import make_logger
from dugmr.models import count_parameters, make_actor, make_critic
from dugmr.recovery import RecoveryCollector, semi_mdp_advantage
from dugmr.rewards import RECOVERY_TERMS, RecoveryRewardConfig
from dugmr.stages.common import (
    Progress,
    config_hash,
    evaluate,
    first_episode_outcomes,
    outcome_summary,
    ppo_epochs,
    resolved,
    rng_state,
    seed_everything,
    set_rng_state,
)
from dugmr.stages.nominal_ppo import build_env

OUTCOMES = ("success", "collision", "timeout")


def recovery_checkpoint(
    actor: torch.nn.Module, critic: torch.nn.Module, cfg: DictConfig, chash: str, **extra: Any
) -> dict[str, Any]:
    """What every recovery checkpoint holds (``recovery.pt`` and ``checkpoints/recovery_latest.pt``)."""
    return {
        "version": CHECKPOINT_VERSION,
        "stage": "recovery",
        "observation": str(cfg.observation.name),
        "config_hash": chash,
        "model": resolved(cfg.model),
        "env": resolved(cfg.env),
        "actor": actor.state_dict(),
        "critic": critic.state_dict(),
        **extra,
    }


@torch.no_grad()
def validate(controller: SwitchingController, env: EnvBase, seed: int, max_steps: int) -> dict[str, float]:
    """SR, CR, TR, mean successful speed and recovery share of a switching controller on the fixed tasks of
    ``env`` (its first episode per environment after seeding with ``seed``, as the nominal stage validates)."""
    env.set_seed(int(seed))
    td = env.reset()
    controller.reset(None)
    b = int(env.batch_size[0])
    rec_steps = torch.zeros(b)
    alive = torch.ones(b, dtype=torch.bool)

    def policy(x: Any) -> Any:
        out = controller(x)
        rec_steps.add_((out.get("recovery_active") & alive).float())
        return out

    def on_done(mask: torch.Tensor) -> None:
        alive.logical_and_(~mask.reshape(b))
        controller.reset(mask)

    outcome, speed_sum, steps, _ = first_episode_outcomes(env, td, policy, int(max_steps), on_done=on_done)
    out = outcome_summary(outcome, speed_sum, steps)
    out["eval/recovery_fraction"] = float(rec_steps.sum() / steps.sum().clamp(min=1))
    return out


def run(cfg: DictConfig) -> dict[str, Any]:
    # Settings: the nominal run's sections, the frozen artifacts, the run directory
    st = cfg.stage
    run_dir = Path(str(cfg.resume or cfg.run_dir))
    run_dir.mkdir(parents=True, exist_ok=True)
    paths = {k: Path(str(st[k])) for k in ("nominal", "rvf", "thresholds")}
    for k, p in paths.items():
        if not p.is_file():
            raise MissingFileError(f"stage.{k}={p}: no such file (run the stages before stage=recovery)")
    cfg, _ = adopt_policy_config(cfg, paths["nominal"], st.get("policy_config", "auto"))
    st = cfg.stage
    ppo = st.ppo
    saved_file = run_dir / "recovery.yaml"
    OmegaConf.save(cfg, saved_file, resolve=True)
    torch.set_num_threads(int(st.num_threads))
    seed = int(cfg.seed) + int(st.seed_offset)
    seed_everything(seed)
    chash = config_hash(cfg)
    obs_name = str(cfg.observation.name)
    reward_cfg = from_dict(RecoveryRewardConfig, resolved(st.reward), prefix="stage.reward.")
    reward_cfg.validate()
    total, fpb = int(st.total_frames), int(st.frames_per_batch)

    # Envs, frozen nominal actor and RVF, thresholds
    env = build_env(cfg, int(st.num_envs), seed, exclude=["scan", "tracks", "truth", "final_goal"])
    eval_env = build_env(cfg, int(st.eval.episodes), int(st.eval.seed), exclude=["scan", "tracks", "truth"])
    nominal = load_policy(paths["nominal"], obs_name, env, config_hash=chash).eval()
    rvf = load_rvf(paths["rvf"], observation=obs_name, config_hash=chash)
    thresholds = load_thresholds(paths["thresholds"])
    if thresholds.get("config_hash") not in (None, chash):
        raise ValueError(f"stage.thresholds={paths['thresholds']} was calibrated for another config (hash differs)")
    eps_on, eps_return = float(thresholds["eps_on"]), float(thresholds["eps_return"])
    for module in (nominal, rvf):
        for param in module.parameters():
            param.requires_grad_(False)

    # Recovery networks: independent instances; optionally initialized from the nominal actor's weights
    torch.manual_seed(seed)
    actor = make_actor(env.observation_spec, env.action_spec, cfg.model)
    critic = make_critic(env.observation_spec, cfg.model)
    if str(st.init) == "nominal":
        actor.load_state_dict(nominal.state_dict())
    elif str(st.init) != "scratch":
        raise ValueError(f"stage.init={st.init!r}; expected 'scratch' or 'nominal'")
    loss_module = ClipPPOLoss(
        actor_network=actor,
        critic_network=critic,
        clip_epsilon=float(ppo.clip_epsilon),
        entropy_bonus=float(ppo.entropy_coef) > 0,
        entropy_coeff=float(ppo.entropy_coef),
        critic_coeff=float(ppo.critic_coef),
        loss_critic_type=str(ppo.loss_critic_type),
        normalize_advantage=bool(ppo.normalize_advantage),
    )
    optim = torch.optim.Adam(loss_module.parameters(), lr=float(ppo.lr), eps=float(ppo.adam_eps))
    lp_key = loss_module.tensor_keys.sample_log_prob
    switching = SwitchingController(nominal, actor, rvf, eps_on, eps_return)

    # Resume
    frames, updates, wall_before = 0, 0, 0.0
    window: dict[str, deque] = {k: deque(maxlen=int(st.log.window)) for k in OUTCOMES}
    work = run_dir / "recovery"  # logs and the resumable checkpoint (the nominal stage owns run_dir/metrics.*)
    latest = work / "checkpoints" / "latest.pt"
    if latest.is_file():
        ckpt = load_checkpoint(latest, observation=obs_name, config_hash=chash)
        actor.load_state_dict(ckpt["actor"])
        critic.load_state_dict(ckpt["critic"])
        optim.load_state_dict(ckpt["optim"])
        frames, updates, wall_before = int(ckpt["frames"]), int(ckpt["updates"]), float(ckpt["wall_time"])
        for k, v in ckpt.get("window", {}).items():
            window[k].extend(v)
        set_rng_state(ckpt["rng"], env)
    logger = make_logger(cfg.logger, work, resolved(cfg))
    if hasattr(logger, "truncate"):
        logger.truncate(updates)
    collector = RecoveryCollector(env, nominal, actor, rvf, eps_on, eps_return, reward_cfg, log_prob_key=lp_key)

    print(
        f"recovery: observation={obs_name} seed={seed} run_dir={run_dir} eps_on={eps_on:.4f} "
        f"eps_return={eps_return:.4f} init={st.init}\n  actor {count_parameters(actor):,} params, critic "
        f"{count_parameters(critic):,} params; {int(st.num_envs)} envs, {fpb} recovery transitions per update; "
        f"{frames:,}/{total:,} done",
        flush=True,
    )
    baseline: dict[str, float] = {}
    if updates == 0 and st.eval.baseline:  # the nominal policy alone on the same validation tasks
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            baseline = {
                k.replace("eval/", "baseline/"): v
                for k, v in evaluate(nominal, eval_env, int(st.eval.seed), int(st.eval.max_steps)).items()
            }
        print(
            "recovery: nominal alone on the validation tasks: " + ", ".join(f"{k}={v:.3f}" for k, v in baseline.items())
        )
    progress = Progress(total, initial=frames, enabled=bool(st.progress))
    gen = torch.Generator().manual_seed(seed + updates)
    last_eval: dict[str, float] = {}
    t_start = time.perf_counter()

    # Training loop
    while frames < total:
        t0 = time.perf_counter()
        actor.eval()
        batch, cstats = collector.collect(fpb, max_env_steps=int(st.max_env_steps_per_batch))
        collect_s = time.perf_counter() - t0
        n = int(batch.batch_size[0])
        frames += n
        updates += 1
        metrics: dict[str, Any] = {"frames": frames, "updates": updates, **baseline}
        baseline = {}
        steps = max(cstats["steps"], 1)
        metrics["train/recovery_fraction"] = cstats["recovery_steps"] / steps
        metrics["train/activations_per_1k_steps"] = 1000.0 * cstats["activations"] / steps
        metrics["train/env_steps"] = cstats["steps"]
        metrics["train/short_batch"] = bool(cstats["starved"])  # stage.max_env_steps_per_batch reached
        metrics["train/handoff_failure_rate"] = (
            cstats["handoff_failures"] / cstats["handoff_ends"] if cstats["handoff_ends"] else float("nan")
        )
        metrics["train/mean_continuation"] = float(batch.get("continuation").float().mean())
        for k in OUTCOMES:
            window[k].extend([1.0 if k == o else 0.0 for o in OUTCOMES for _ in range(cstats[o])])
        if window["success"]:
            metrics.update({f"train/{k[0].upper()}R": sum(window[k]) / len(window[k]) for k in OUTCOMES})
        terms = batch.get("terms")
        for i, name in enumerate(RECOVERY_TERMS):
            metrics[f"reward/{name}"] = float(terms[:, i].mean())
        metrics["reward/total"] = float(batch.get(("next", "reward")).mean())

        # Learning rate, advantage, PPO epochs
        lr = float(ppo.lr) * (max(0.0, 1.0 - (frames - n) / total) if ppo.anneal_lr else 1.0)
        for group in optim.param_groups:
            group["lr"] = lr
        t1 = time.perf_counter()
        batch.set(("next", "reward"), batch.get(("next", "reward")) * float(ppo.reward_scale))
        semi_mdp_advantage(batch, critic, float(ppo.gamma), float(ppo.lmbda))
        actor.train()
        losses = ppo_epochs(loss_module, actor, critic, batch, ppo, optim, gen)
        actor.eval()
        metrics.update({f"loss/{k}": v for k, v in losses.items()})
        metrics["loss/lr"] = lr
        update_s = time.perf_counter() - t1

        # Validation of the switching controller (deterministic recovery) on the fixed tasks
        t2 = time.perf_counter()
        if updates % int(st.eval.every) == 0 or (frames >= total and st.eval.final):
            last_eval = validate(switching, eval_env, int(st.eval.seed), int(st.eval.max_steps))
            metrics.update(last_eval)
        metrics["time/collect"] = collect_s
        metrics["time/update"] = update_s
        metrics["time/eval"] = time.perf_counter() - t2
        metrics["time/env_steps_per_s"] = cstats["steps"] / max(collect_s, 1e-9)
        wall = wall_before + time.perf_counter() - t_start
        metrics["time/wall"] = wall

        if updates % int(st.checkpoint.every) == 0 or frames >= total:
            atomic_save(
                recovery_checkpoint(
                    actor,
                    critic,
                    cfg,
                    chash,
                    optim=optim.state_dict(),
                    frames=frames,
                    updates=updates,
                    wall_time=wall,
                    rng=rng_state(env),
                    window={k: list(v) for k, v in window.items()},
                    eps_on=eps_on,
                    eps_return=eps_return,
                ),
                latest,
            )
        logger.log(metrics, step=updates)
        progress.update(
            n,
            rec=round(metrics["train/recovery_fraction"], 3),
            CR=metrics.get("train/CR", float("nan")),
            eSR=last_eval.get("eval/SR", float("nan")),
            eCR=last_eval.get("eval/CR", float("nan")),
        )
    progress.close()

    # Final artifact
    if not last_eval and st.eval.final:
        last_eval = validate(switching, eval_env, int(st.eval.seed), int(st.eval.max_steps))
    final = recovery_checkpoint(
        actor, critic, cfg, chash, frames=frames, updates=updates, eval=last_eval, eps_on=eps_on, eps_return=eps_return
    )
    atomic_save(final, run_dir / "recovery.pt")
    logger.close()
    eval_env.close()
    env.close()
    result = {"run_dir": str(run_dir), "frames": frames, "updates": updates, "config_hash": chash, **last_eval}
    print(
        "recovery: done "
        + ", ".join(
            f"{k}={v:.3f}" if isinstance(v, float) and not math.isnan(v) else f"{k}={v}" for k, v in result.items()
        ),
        flush=True,
    )
    return result
