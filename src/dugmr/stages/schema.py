"""Typed schemas of the stage nodes (``conf/stage/*.yaml``), checked once when a stage is dispatched.

One dataclass per stage, field for field the keys of its YAML, with the YAML's values as defaults
(``tests/test_stage_schema.py`` keeps the two equal; a value the YAML takes by interpolation, such as
``${run_dir}/rvf.pt``, has a placeholder of its type here). The stages still read ``cfg.stage.*``; the
schema only refuses a node before anything runs: an unknown key (``+stage.not_a_field=5``, a typo in a
YAML file) or a value outside its range fails with a :class:`~dugmr.config.ConfigError` that names the
field as it is overridden (``stage.ppo.gamma=2 is outside the allowed range [0.0, 1.0]``, or
``pipeline.stages.nominal.ppo.gamma`` inside the pipeline), in the message style of :mod:`dugmr.sim.config`.

:func:`check_stage` is called by the CLI (``dugmr.cli.run_stage``) on ``cfg.stage``;
:func:`dugmr.stages.pipeline.run` calls :func:`check_node` on each of its stages' nodes before it writes
anything. A node whose ``_target_`` is not one of :data:`SCHEMAS` (a stage of one's own) is not checked.

The ranges are sanity bounds (what the code can run at all, e.g. ``num_envs >= 1``, a discount in
``[0, 1]``, a PPO clip in ``(0, 1]``), not recommendations; the YAML comments and docs/training.md give
the reasons for the values.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from dugmr.benchmark.metrics import NEAR_PED_DISTANCE
from dugmr.config import ConfigError, check_range, from_dict
from dugmr.rewards import DRLVORewardConfig, RecoveryRewardConfig
from dugmr.safety_cost import COST_INPUTS, CostConfig
from dugmr.threads import parse_setting

# Upper bounds shared by several fields (sanity, not tuning).
MAX_ENVS = 4096  # environments stepped together (as the simulator's world_pool bound)
MAX_COUNT = 10**12  # frames, episodes, env steps
MAX_SEED = 2**63 - 1
MAX_THREADS = 1024


def check_int(name: str, value: int, lo: int, hi: int) -> None:
    """:func:`~dugmr.config.check_range` for an integer field (the bounds print as integers)."""
    if not lo <= value <= hi:
        raise ConfigError(f"{name}={value!r} is outside the allowed range [{lo}, {hi}]")


def check_threads(name: str, value: int | str) -> None:
    """``auto`` or an integer in [1, MAX_THREADS] (:func:`dugmr.threads.parse_setting`)."""
    n = parse_setting(value, name)
    if n is not None:
        check_int(name, n, 1, MAX_THREADS)


def check_choice(name: str, value: Any, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ConfigError(f"{name}={value!r} must be one of {', '.join(choices)}")


def check_nonempty(name: str, value: str) -> None:
    if not value:
        raise ConfigError(f"{name} must not be empty")


# --- pieces shared by the training stages ----------------------------------------------------------------


@dataclass
class PPOConfig:
    """``stage.ppo`` of the recovery stage (the nominal stage changes some defaults)."""

    lr: float = 3.0e-4
    anneal_lr: bool = True
    gamma: float = 0.99
    lmbda: float = 0.95
    clip_epsilon: float = 0.2
    entropy_coef: float = 0.001
    critic_coef: float = 0.5
    loss_critic_type: str = "l2"
    clip_value: float | None = None  # ClipPPOLoss's value clipping; null = off
    epochs: int = 4
    minibatch_size: int = 256
    max_grad_norm: float = 0.5
    normalize_advantage: bool = True
    reward_scale: float = 1.0
    adam_eps: float = 1.0e-5

    def validate(self, p: str) -> None:
        check_range(f"{p}lr", self.lr, 0.0, 1.0, lo_open=True)
        check_range(f"{p}gamma", self.gamma, 0.0, 1.0)
        check_range(f"{p}lmbda", self.lmbda, 0.0, 1.0)
        check_range(f"{p}clip_epsilon", self.clip_epsilon, 0.0, 1.0, lo_open=True)
        check_range(f"{p}entropy_coef", self.entropy_coef, 0.0, 1.0)
        check_range(f"{p}critic_coef", self.critic_coef, 0.0, 100.0)
        check_choice(f"{p}loss_critic_type", self.loss_critic_type, ("l1", "l2", "smooth_l1"))  # ClipPPOLoss's
        check_int(f"{p}epochs", self.epochs, 1, 10_000)
        check_int(f"{p}minibatch_size", self.minibatch_size, 1, MAX_COUNT)
        check_range(f"{p}max_grad_norm", self.max_grad_norm, 0.0, 1e6, lo_open=True)
        check_range(f"{p}reward_scale", self.reward_scale, 0.0, 1e6, lo_open=True)
        check_range(f"{p}adam_eps", self.adam_eps, 0.0, 1.0, lo_open=True)
        if self.clip_value is not None:
            check_range(f"{p}clip_value", self.clip_value, 0.0, 1e6, lo_open=True)


@dataclass
class NominalPPOConfig(PPOConfig):
    """``stage.ppo`` of the nominal stage."""

    lr: float = 5.0e-4
    entropy_coef: float = 0.0005
    epochs: int = 3
    minibatch_size: int = 512
    reward_scale: float = 0.1


@dataclass
class EvalConfig:
    """``stage.eval``: the fixed procedural validation tasks (``seed`` interpolates ``validation_seed``)."""

    every: int = 20
    episodes: int = 64
    seed: int = 0  # ${validation_seed}
    max_steps: int = 0  # ${env.max_steps}
    final: bool = True

    def validate(self, p: str) -> None:
        check_int(f"{p}every", self.every, 1, MAX_COUNT)
        check_int(f"{p}episodes", self.episodes, 1, MAX_ENVS)
        check_int(f"{p}seed", self.seed, 0, MAX_SEED)
        check_int(f"{p}max_steps", self.max_steps, 1, 10_000_000)  # env.max_steps' range


@dataclass
class RecoveryEvalConfig(EvalConfig):
    baseline: bool = True  # also validate the nominal policy alone once, at the start


@dataclass
class CheckpointConfig:
    every: int = 5

    def validate(self, p: str) -> None:
        check_int(f"{p}every", self.every, 1, MAX_COUNT)


@dataclass
class RecoveryLogConfig:
    window: int = 200

    def validate(self, p: str) -> None:
        check_int(f"{p}window", self.window, 1, MAX_COUNT)


@dataclass
class NominalLogConfig(RecoveryLogConfig):
    curve_every: int = 10

    def validate(self, p: str) -> None:
        super().validate(p)
        check_int(f"{p}curve_every", self.curve_every, 1, MAX_COUNT)


@dataclass
class CollectorConfig:
    kind: str = "single"
    workers: int = 2
    exclude_keys: tuple[str, ...] = ("scan", "tracks", "truth", "final_goal")

    def validate(self, p: str) -> None:
        check_choice(f"{p}kind", self.kind, ("single", "multi_sync"))
        check_int(f"{p}workers", self.workers, 1, 256)


def _check_batch(p: str, num_envs: int, frames_per_batch: int, total_frames: int) -> None:
    check_int(f"{p}num_envs", num_envs, 1, MAX_ENVS)
    check_int(f"{p}frames_per_batch", frames_per_batch, 1, MAX_COUNT)
    check_int(f"{p}total_frames", total_frames, 1, MAX_COUNT)


# --- the stages ------------------------------------------------------------------------------------------


@dataclass
class DemoStage:
    name: str = "demo"
    _target_: str = "dugmr.stages.demo.run"
    num_envs: int = 1
    max_steps: int = 400
    gif: str = "episode.gif"
    gif_every: int = 2
    bench_batches: tuple[int, ...] = (1, 16, 64, 256)
    bench_steps: int = 200

    def validate(self, p: str) -> None:
        check_int(f"{p}num_envs", self.num_envs, 1, MAX_ENVS)
        check_int(f"{p}max_steps", self.max_steps, 1, 10_000_000)
        check_nonempty(f"{p}gif", self.gif)
        check_int(f"{p}gif_every", self.gif_every, 1, 10_000)
        if not self.bench_batches:
            raise ConfigError(f"{p}bench_batches must list at least one batch size")
        for i, b in enumerate(self.bench_batches):
            check_int(f"{p}bench_batches[{i}]", b, 1, MAX_ENVS)
        check_int(f"{p}bench_steps", self.bench_steps, 1, MAX_COUNT)


@dataclass
class NominalStage:
    name: str = "nominal"
    _target_: str = "dugmr.stages.nominal_ppo.run"
    num_envs: int = 64
    frames_per_batch: int = 4096
    total_frames: int = 2_000_000
    num_threads: int | str = "auto"  # auto (dugmr/threads.py) or an integer >= 1
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    ppo: NominalPPOConfig = field(default_factory=NominalPPOConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig)
    log: NominalLogConfig = field(default_factory=NominalLogConfig)
    progress: bool = True
    # A policy checkpoint (nominal.pt or a run's latest.pt) whose actor and critic weights start a fresh run
    # (fine-tuning on another training distribution); null = random initialisation. A resumed run continues
    # from its own checkpoint and ignores it.
    init_from: str | None = None

    def validate(self, p: str) -> None:
        _check_batch(p, self.num_envs, self.frames_per_batch, self.total_frames)
        check_threads(f"{p}num_threads", self.num_threads)
        if self.init_from is not None and not str(self.init_from).strip():
            raise ConfigError(f"{p}init_from is empty; give a checkpoint path or null")
        if self.frames_per_batch % self.num_envs:  # the collector steps every env the same number of times
            raise ConfigError(
                f"{p}frames_per_batch={self.frames_per_batch} must be a multiple of {p}num_envs={self.num_envs}"
            )
        self.collector.validate(f"{p}collector.")
        if self.collector.kind == "multi_sync" and self.num_envs % self.collector.workers:
            raise ConfigError(
                f"{p}num_envs={self.num_envs} must be a multiple of {p}collector.workers={self.collector.workers}"
            )
        self.ppo.validate(f"{p}ppo.")
        self.eval.validate(f"{p}eval.")
        self.checkpoint.validate(f"{p}checkpoint.")
        self.log.validate(f"{p}log.")


@dataclass
class DRLVOPPOConfig(PPOConfig):
    """``stage.ppo`` of the DRL-VO stage (released / SB3 values, conf/stage/drl_vo.yaml)."""

    lr: float = 1.0e-3
    anneal_lr: bool = False
    entropy_coef: float = 0.0
    epochs: int = 10
    minibatch_size: int = 128


@dataclass
class DRLVOStage(NominalStage):
    """``conf/stage/drl_vo.yaml``: the nominal stage's fields, DRL-VO's PPO values and its reward."""

    name: str = "drl_vo"
    _target_: str = "dugmr.stages.drl_vo.run"
    num_envs: int = 8
    frames_per_batch: int = 512
    ppo: DRLVOPPOConfig = field(default_factory=DRLVOPPOConfig)  # type: ignore[assignment]
    reward: DRLVORewardConfig = field(default_factory=DRLVORewardConfig)

    def validate(self, p: str) -> None:
        super().validate(p)
        if self.collector.kind != "single":
            raise ConfigError(f"{p}collector.kind={self.collector.kind!r} must be single for stage=drl_vo")
        self.reward.validate(f"{p}reward.")


@dataclass
class MultiplierConfig:
    """``stage.lagrangian.multiplier`` of the PPO-Lagrangian stage (Ray et al. 2019's penalty_init, penalty_lr)."""

    init: float = 1.0
    lr: float = 0.05
    optimizer: str = "adam"

    def validate(self, p: str) -> None:
        check_range(f"{p}init", self.init, 0.0, 1e6)
        check_range(f"{p}lr", self.lr, 0.0, 1e3, lo_open=True)
        check_choice(f"{p}optimizer", self.optimizer, ("adam", "sgd"))


@dataclass
class LagrangianConfig:
    """``stage.lagrangian``: the safety cost, its limit on the mean episode cost, the cost critic's GAE and
    loss weight, the multiplier."""

    cost: CostConfig = field(default_factory=CostConfig)
    cost_limit: float = 14.0
    cost_gamma: float = 0.99
    cost_lmbda: float = 0.95
    cost_critic_coef: float = 0.5
    multiplier: MultiplierConfig = field(default_factory=MultiplierConfig)

    def validate(self, p: str) -> None:
        self.cost.validate(prefix=f"{p}cost.")
        check_range(f"{p}cost_limit", self.cost_limit, 0.0, 1e9)
        check_range(f"{p}cost_gamma", self.cost_gamma, 0.0, 1.0)
        check_range(f"{p}cost_lmbda", self.cost_lmbda, 0.0, 1.0)
        check_range(f"{p}cost_critic_coef", self.cost_critic_coef, 0.0, 100.0)
        self.multiplier.validate(f"{p}multiplier.")


@dataclass
class LagrangianStage(NominalStage):
    """The PPO-Lagrangian stage: the nominal stage's fields plus ``lagrangian``."""

    name: str = "ppo_lagrangian"
    _target_: str = "dugmr.stages.ppo_lagrangian.run"
    lagrangian: LagrangianConfig = field(default_factory=LagrangianConfig)

    def validate(self, p: str) -> None:
        super().validate(p)
        dropped = [k for k in COST_INPUTS if k in self.collector.exclude_keys]
        if dropped:
            raise ConfigError(f"{p}collector.exclude_keys must not list {dropped}: the safety cost reads them")
        self.lagrangian.validate(f"{p}lagrangian.")


@dataclass
class RecoveryStage:
    name: str = "recovery"
    _target_: str = "dugmr.stages.recovery_ppo.run"
    nominal: str = ""  # ${run_dir}/nominal.pt
    rvf: str = ""  # ${run_dir}/rvf.pt
    thresholds: str = ""  # ${run_dir}/thresholds.json
    policy_config: str = "auto"
    init: str = "nominal"
    seed_offset: int = 4241
    max_env_steps_per_batch: int = 2_000_000
    num_envs: int = 64
    frames_per_batch: int = 2048
    total_frames: int = 400_000
    num_threads: int | str = "auto"  # auto (dugmr/threads.py) or an integer >= 1
    reward: RecoveryRewardConfig = field(default_factory=RecoveryRewardConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    eval: RecoveryEvalConfig = field(default_factory=RecoveryEvalConfig)
    checkpoint: CheckpointConfig = field(default_factory=lambda: CheckpointConfig(every=2))
    log: RecoveryLogConfig = field(default_factory=RecoveryLogConfig)
    progress: bool = True

    def validate(self, p: str) -> None:
        for k in ("nominal", "rvf", "thresholds", "policy_config"):
            check_nonempty(f"{p}{k}", getattr(self, k))
        check_choice(f"{p}init", self.init, ("nominal", "scratch"))
        check_int(f"{p}seed_offset", self.seed_offset, 0, 2**31 - 1)
        check_int(f"{p}max_env_steps_per_batch", self.max_env_steps_per_batch, 1, MAX_COUNT)
        _check_batch(p, self.num_envs, self.frames_per_batch, self.total_frames)
        check_threads(f"{p}num_threads", self.num_threads)
        self.reward.validate(prefix=f"{p}reward.")
        self.ppo.validate(f"{p}ppo.")
        self.eval.validate(f"{p}eval.")
        self.checkpoint.validate(f"{p}checkpoint.")
        self.log.validate(f"{p}log.")


@dataclass
class RVFCollectStage:
    name: str = "rvf_collect"
    _target_: str = "dugmr.stages.rvf_collect.run"
    policy: str = ""  # ${run_dir}/nominal.pt
    policy_config: str = "auto"
    dataset: str = ""  # ${run_dir}/dataset
    episodes: int = 50_000
    horizon: int = 40
    num_envs: int = 64
    episodes_per_shard: int = 256
    neg_fraction: float = 0.1
    val_fraction: float = 0.2
    split_seed: int = 0  # ${seed}
    env_seed: int = 100_000
    num_threads: int | str = "auto"  # auto (dugmr/threads.py) or an integer >= 1
    progress: bool = True

    def validate(self, p: str) -> None:
        for k in ("policy", "policy_config", "dataset"):
            check_nonempty(f"{p}{k}", getattr(self, k))
        check_int(f"{p}episodes", self.episodes, 1, MAX_COUNT)
        check_int(f"{p}horizon", self.horizon, 1, 100_000)
        check_int(f"{p}num_envs", self.num_envs, 1, MAX_ENVS)
        check_int(f"{p}episodes_per_shard", self.episodes_per_shard, 1, MAX_COUNT)
        check_range(f"{p}neg_fraction", self.neg_fraction, 0.0, 1.0, lo_open=True)
        # both splits must be able to hold an episode
        check_range(f"{p}val_fraction", self.val_fraction, 0.0, 1.0, lo_open=True, hi_open=True)
        check_int(f"{p}split_seed", self.split_seed, 0, MAX_SEED)
        check_int(f"{p}env_seed", self.env_seed, 0, MAX_SEED)
        check_threads(f"{p}num_threads", self.num_threads)


@dataclass
class RVFTrainStage:
    name: str = "rvf_train"
    _target_: str = "dugmr.stages.rvf_train.run"
    dataset: str = ""  # ${run_dir}/dataset
    out: str = "rvf.pt"
    model_from_policy: bool = True
    pos_weight: str | float = "auto"
    init_seed_offset: int = 7919
    batch_size: int = 256
    lr: float = 3.0e-4
    weight_decay: float = 0.0
    max_grad_norm: float = 1.0  # 0 = no clipping
    max_epochs: int = 30
    steps_per_epoch: int | None = None  # null = one pass over the training split
    patience: int = 4
    min_delta: float = 1.0e-4
    thresholds: tuple[float, ...] = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.634, 0.7, 0.8, 0.9)
    eval_batch: int = 1024
    in_memory_gb: float = 4.0
    num_threads: int | str = "auto"  # auto (dugmr/threads.py) or an integer >= 1
    progress: bool = True

    def validate(self, p: str) -> None:
        check_nonempty(f"{p}dataset", self.dataset)
        check_nonempty(f"{p}out", self.out)
        if isinstance(self.pos_weight, str):
            check_choice(f"{p}pos_weight", self.pos_weight, ("auto",))
        else:
            check_range(f"{p}pos_weight", self.pos_weight, 0.0, 1e9, lo_open=True)
        check_int(f"{p}init_seed_offset", self.init_seed_offset, 0, 2**31 - 1)
        check_int(f"{p}batch_size", self.batch_size, 1, MAX_COUNT)
        check_range(f"{p}lr", self.lr, 0.0, 1.0)  # 0: the initial weights stay (an early-stopping check)
        check_range(f"{p}weight_decay", self.weight_decay, 0.0, 1.0)
        check_range(f"{p}max_grad_norm", self.max_grad_norm, 0.0, 1e6)
        check_int(f"{p}max_epochs", self.max_epochs, 1, 1_000_000)
        if self.steps_per_epoch is not None:
            check_int(f"{p}steps_per_epoch", self.steps_per_epoch, 1, MAX_COUNT)
        check_int(f"{p}patience", self.patience, 1, 1_000_000)
        check_range(f"{p}min_delta", self.min_delta, 0.0, 1.0)
        for i, t in enumerate(self.thresholds):
            check_range(f"{p}thresholds[{i}]", t, 0.0, 1.0)
        check_int(f"{p}eval_batch", self.eval_batch, 1, MAX_COUNT)
        check_range(f"{p}in_memory_gb", self.in_memory_gb, 0.0, 1e6)
        check_threads(f"{p}num_threads", self.num_threads)


@dataclass
class CalibrateStage:
    name: str = "calibrate"
    _target_: str = "dugmr.stages.calibrate.run"
    rvf: str = ""  # ${run_dir}/rvf.pt
    dataset: str = ""  # ${run_dir}/dataset
    min_recall: float = 0.90
    recall_level: str = "event"
    max_fpr: float = 0.25
    min_warning_s: float = 0.5
    return_ratio: float = 0.5
    missed_events: str = "zero"
    fallback: str = "none"
    max_table_rows: int = 500
    eval_batch: int = 1024
    num_threads: int | str = "auto"  # auto (dugmr/threads.py) or an integer >= 1

    def validate(self, p: str) -> None:
        check_nonempty(f"{p}rvf", self.rvf)
        check_nonempty(f"{p}dataset", self.dataset)
        check_range(f"{p}min_recall", self.min_recall, 0.0, 1.0)
        check_choice(f"{p}recall_level", self.recall_level, ("event", "step"))
        check_range(f"{p}max_fpr", self.max_fpr, 0.0, 1.0)
        check_range(f"{p}min_warning_s", self.min_warning_s, 0.0, 1e6)
        # eps_return = return_ratio * eps_on: above 1 the switch would hand back at a higher risk than it took over
        check_range(f"{p}return_ratio", self.return_ratio, 0.0, 1.0, lo_open=True)
        check_choice(f"{p}missed_events", self.missed_events, ("zero", "exclude"))
        check_choice(f"{p}fallback", self.fallback, ("none", "closest"))
        check_int(f"{p}max_table_rows", self.max_table_rows, 1, MAX_COUNT)
        check_int(f"{p}eval_batch", self.eval_batch, 1, MAX_COUNT)
        check_threads(f"{p}num_threads", self.num_threads)


@dataclass
class EvaluateStage:
    name: str = "evaluate"
    _target_: str = "dugmr.stages.evaluate.run"
    num_threads: int | str = "auto"  # auto (dugmr/threads.py) or an integer >= 1
    progress: bool = True
    progress_every: int = 200
    episodes_file: str = "episodes.jsonl"
    summary_file: str = "summary.json"
    near_ped_distance: float = NEAR_PED_DISTANCE
    save_trajectories: bool = True
    trajectory_stride: int = 5

    def validate(self, p: str) -> None:
        check_threads(f"{p}num_threads", self.num_threads)
        check_int(f"{p}progress_every", self.progress_every, 1, MAX_COUNT)
        check_nonempty(f"{p}episodes_file", self.episodes_file)
        check_nonempty(f"{p}summary_file", self.summary_file)
        check_range(f"{p}near_ped_distance", self.near_ped_distance, 0.0, 100.0)
        check_int(f"{p}trajectory_stride", self.trajectory_stride, 1, 1_000_000)


@dataclass
class ReportStage:
    name: str = "report"
    _target_: str = "dugmr.stages.report.run"
    runs: tuple[str, ...] | str = ("runs/evaluate/*",)
    benchmark: str | None = "clinical"
    output: str = "runs/report/results_table.md"
    output_tex: str | None = "runs/report/results_table.tex"
    allow_empty: bool = False
    comparisons: tuple[tuple[str, str], ...] = (
        ("policy (ogm)", "policy (dugm)"),
        ("policy (ogm_v2)", "policy (dugm)"),
        ("policy (ddgm)", "policy (dugm)"),
        ("policy (ddgm_fi)", "policy (dugm)"),
        ("policy (lidar_history)", "policy (dugm)"),
        ("policy (dugm)", "dugm + recovery"),
        ("policy (ogm)", "ogm + recovery"),
        ("policy (lidar_history)", "lidar_history + recovery"),
        ("dugm + stop-on-risk", "dugm + recovery"),
        ("dwa", "dugm + recovery"),
        ("mppi", "dugm + recovery"),
        ("orca", "dugm + recovery"),
        ("drl_vo", "dugm + recovery"),
        ("ogm_lagrangian", "dugm + recovery"),
        ("stop", "dugm + recovery"),
    )
    # "paper" (dugmr.benchmark.paper.PAPER_ORDERINGS) or a list of claims of that form
    orderings: str | tuple[dict[str, Any], ...] = "paper"
    significance: float = 0.05
    paper_rows: dict[str, str] = field(
        default_factory=lambda: {
            "dwa": "DWA",
            "mppi": "Nav2 MPPI",
            "orca": "ORCA",
            "drl_vo": "DRL-VO",
            "ogm_lagrangian": "OGM-Lagrangian",
            "policy (ogm)": "OGM",
            "policy (ogm_v2)": "OGM-V2",
            "policy (ddgm)": "DDGM",
            "policy (ddgm_fi)": "DDGM+FI",
            "policy (dugm)": "DUGM",
            "policy (lidar_history)": "LiDAR history",
            "dugm + recovery": "DUGM + recovery",
            "ogm + recovery": "OGM + recovery",
            "lidar_history + recovery": "LiDAR history + recovery",
        }
    )
    figures: str | None = "runs/report/figures"
    trajectory_tasks: tuple[int, ...] = (3, 45, 75)

    def validate(self, p: str) -> None:
        runs = (self.runs,) if isinstance(self.runs, str) else self.runs
        if not runs or not all(isinstance(r, str) and r for r in runs):
            raise ConfigError(f"{p}runs must be a glob or a non-empty list of globs, got {self.runs!r}")
        check_nonempty(f"{p}output", self.output)
        for i, pair in enumerate(self.comparisons):
            if not isinstance(pair, (list, tuple)) or len(pair) != 2 or not all(isinstance(m, str) for m in pair):
                raise ConfigError(f"{p}comparisons[{i}]={pair!r} must be a pair [method a, method b]")
        if not isinstance(self.paper_rows, Mapping) or not all(
            isinstance(k, str) and isinstance(v, str) for k, v in self.paper_rows.items()
        ):
            raise ConfigError(f"{p}paper_rows must map method names to Table I row names, got {self.paper_rows!r}")
        for i, t in enumerate(self.trajectory_tasks):
            check_int(f"{p}trajectory_tasks[{i}]", t, 0, MAX_COUNT)
        check_range(f"{p}significance", self.significance, 0.0, 1.0, lo_open=True, hi_open=True)
        if isinstance(self.orderings, str):
            check_choice(f"{p}orderings", self.orderings, ("paper",))
        else:
            from dugmr.benchmark.report import CLAIM_KINDS, PAPER_COLUMN

            for i, c in enumerate(self.orderings):
                kinds = [k for k in CLAIM_KINDS if isinstance(c, Mapping) and k in c]
                if not isinstance(c, Mapping) or len(kinds) != 1 or not isinstance(c.get("claim"), str):
                    raise ConfigError(
                        f"{p}orderings[{i}]={c!r} must be a mapping with a claim (text) and exactly one of "
                        f"{list(CLAIM_KINDS)}"
                    )
                check_choice(f"{p}orderings[{i}].outcome", c.get("outcome", "success"), tuple(PAPER_COLUMN))


@dataclass
class PipelineStage:
    name: str = "pipeline"
    _target_: str = "dugmr.stages.pipeline.run"
    skip_done: bool = True

    def validate(self, p: str) -> None:
        pass


@dataclass
class Table1Stage:
    name: str = "table1"
    _target_: str = "dugmr.stages.table1.run"
    skip_done: bool = True

    def validate(self, p: str) -> None:
        pass


@dataclass
class ExportStage:
    name: str = "export"
    _target_: str = "dugmr.stages.export.run"
    checkpoint: str | None = None
    out: str | None = None
    recovery: str | None = None
    check_samples: int = 64

    def validate(self, p: str) -> None:
        if self.recovery is not None and self.recovery != "stop":
            raise ConfigError(f"{p}recovery={self.recovery!r} must be null (the run's recovery.pt) or 'stop'")
        check_int(f"{p}check_samples", self.check_samples, 1, 1_000_000)


@dataclass
class RecordStage:
    name: str = "record"
    _target_: str = "dugmr.stages.record.run"
    episodes: int = 1
    max_steps: int = 600
    storage: str = "sqlite3"
    distro: str = "humble"

    def validate(self, p: str) -> None:
        check_int(f"{p}episodes", self.episodes, 1, 100_000)
        check_int(f"{p}max_steps", self.max_steps, 1, MAX_COUNT)
        check_choice(f"{p}storage", self.storage, ("sqlite3", "mcap"))
        check_choice(f"{p}distro", self.distro, ("humble", "jazzy"))


@dataclass
class ReplayStage:
    name: str = "replay"
    _target_: str = "dugmr.stages.replay.run"
    bag: str | None = None
    run: str = "checkpoints/dugm"
    backend: str = "torch"
    bundle: str | None = None
    scan_topic: str = "/scan"
    odom_topic: str = "/odom"
    goal_topic: str | None = None
    goal: tuple[float, float] | None = None
    reference_topic: str | None = "/cmd_vel"
    scan_rate: str = "auto"
    scan_timeout: float = 0.3
    odom_timeout: float = 0.2
    odom_jump: float = 0.5
    nan_beams: str = "stop"
    out_bag: str = "replay_bag"
    storage: str = "sqlite3"
    figure: str | None = "replay.png"

    def validate(self, p: str) -> None:
        check_choice(f"{p}backend", self.backend, ("torch", "onnx"))
        if self.backend == "onnx" and not self.bundle:
            raise ConfigError(f"{p}bundle: backend=onnx needs the ONNX bundle directory (stage=export writes it)")
        check_choice(f"{p}scan_rate", self.scan_rate, ("auto", "hold"))
        check_range(f"{p}scan_timeout", self.scan_timeout, 0.0, 60.0, lo_open=True)
        check_range(f"{p}odom_timeout", self.odom_timeout, 0.0, 60.0, lo_open=True)
        check_range(f"{p}odom_jump", self.odom_jump, 0.0, 1000.0, lo_open=True)
        check_choice(f"{p}nan_beams", self.nan_beams, ("stop", "invalid"))
        check_choice(f"{p}storage", self.storage, ("sqlite3", "mcap"))
        check_nonempty(f"{p}out_bag", self.out_bag)


# ``_target_`` -> schema: the stage a node runs decides how it is checked.
SCHEMAS: dict[str, type] = {
    cls._target_: cls  # type: ignore[attr-defined]
    for cls in (
        DemoStage,
        NominalStage,
        DRLVOStage,
        LagrangianStage,
        RecoveryStage,
        RVFCollectStage,
        RVFTrainStage,
        CalibrateStage,
        EvaluateStage,
        ReportStage,
        PipelineStage,
        Table1Stage,
        ExportStage,
        RecordStage,
        ReplayStage,
    )
}


def check_node(node: Mapping[str, Any], prefix: str = "stage.") -> Any:
    """The validated schema instance of a stage node, a mapping or a ``DictConfig`` (``None`` for a
    ``_target_`` outside :data:`SCHEMAS`); :class:`ConfigError` naming ``prefix + field`` for an unknown key or
    a bad value."""
    from omegaconf import DictConfig, OmegaConf

    if isinstance(node, DictConfig):  # resolved against its root config
        node = OmegaConf.to_container(node, resolve=True)  # type: ignore[assignment]
    target = node.get("_target_")
    cls = SCHEMAS.get(str(target))
    if cls is None:
        return None
    out: Any = from_dict(cls, node, prefix=prefix)
    out.validate(prefix)
    return out


def check_stage(cfg: Any) -> Any:
    """:func:`check_node` of ``cfg.stage`` (its interpolations resolved against the whole config)."""
    return check_node(cfg.stage)
