"""The nominal PPO stage: configs compose and instantiate, a CLI smoke run writes every artifact, checkpoints
round-trip and refuse another observation type, an interrupted run resumes its frame count, the same seed
gives the same first update, GAE matches a hand-computed return, loggers keep the run directory's record."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from tensordict import TensorDict
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import ValueOperator
from torchrl.objectives.value import GAE

from dugmr import rewards
from dugmr.artifacts import atomic_save, load_checkpoint, load_policy
from dugmr.envs import make_env
from dugmr.loggers import CSVLogger, make_logger
from dugmr.models import make_actor, make_critic
from dugmr.stages import nominal_ppo
from dugmr.stages.common import config_hash

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"

# Seconds, not minutes: 2 envs, 16 steps per update, 1 epoch, a 2-task validation set of 5 steps.
TINY = [
    "stage=nominal",
    "experiment=smoke",
    "observation=ogm",
    "stage.num_envs=2",
    "stage.frames_per_batch=32",
    "stage.total_frames=32",
    "stage.ppo.minibatch_size=16",
    "stage.eval.episodes=2",
    "stage.eval.max_steps=5",
    "stage.eval.final=false",
    "stage.log.curve_every=1000",
]


def _cfg(run_dir: Path, *overrides: str):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose(config_name="config", overrides=[*TINY, f"run_dir={run_dir}", *overrides])


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    """Two one-update runs with the same seed (shared by the round-trip and determinism tests)."""
    dirs = [tmp_path_factory.mktemp(f"nominal{i}") for i in range(2)]
    results = [nominal_ppo.run(_cfg(d)) for d in dirs]
    return dirs, results


# --- config -------------------------------------------------------------------------------------------


def test_every_config_group_composes_and_instantiates(tmp_path):
    env_specs = {}
    for obs in sorted(p.stem for p in (CONF / "observation").glob("*.yaml")):
        env = make_env(num_envs=1, observation=obs)
        env_specs[obs] = (env.observation_spec, env.action_spec)
    for exp in sorted(p.stem for p in (CONF / "experiment").glob("*.yaml")):
        for model in sorted(p.stem for p in (CONF / "model").glob("*.yaml")):
            with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
                cfg = compose(
                    config_name="config",
                    overrides=["stage=nominal", f"experiment={exp}", f"model={model}", "run_dir=x"],
                )
            assert cfg.stage.name == "nominal" and cfg.stage.total_frames > 0
            assert cfg.stage.frames_per_batch % cfg.stage.num_envs == 0, exp
            for obs, (ospec, aspec) in env_specs.items():
                if model == "drl_vo" and obs != "drl_vo":  # DRL-VO's networks read only their own observation
                    with pytest.raises(ValueError, match="observation=drl_vo"):
                        make_actor(ospec, aspec, cfg.model)
                    continue
                make_actor(ospec, aspec, cfg.model)
                make_critic(ospec, cfg.model)
    for logger in sorted(p.stem for p in (CONF / "logger").glob("*.yaml")):
        if logger == "tensorboard":
            pytest.importorskip("tensorboard")
        with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
            cfg = compose(config_name="config", overrides=[f"logger={logger}", "run_dir=x"])
        log = make_logger(cfg.logger, tmp_path / logger, {"a": 1})
        log.log({"x": 1.0}, step=1)
        log.close()
        assert (tmp_path / logger / "metrics.csv").is_file()


def test_wandb_logger_defaults_to_offline():
    node = OmegaConf.load(CONF / "logger" / "wandb.yaml")
    assert node.mode == "offline"


@pytest.mark.parametrize("launcher", ["local_parallel", "slurm", "joblib"])
def test_launcher_configs_compose(launcher):
    plugin = "hydra_plugins.hydra_submitit_launcher" if launcher == "slurm" else "hydra_plugins.hydra_joblib_launcher"
    pytest.importorskip(plugin)
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(
            config_name="config", overrides=[f"hydra/launcher={launcher}", "stage=nominal"], return_hydra_config=True
        )
    assert "Launcher" in cfg.hydra.launcher._target_


# --- the stage end to end ----------------------------------------------------------------------------


def test_cli_smoke_run_writes_every_artifact(tmp_path):
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "dugmr.cli",
            "stage=nominal",
            "experiment=smoke",
            f"run_dir={tmp_path}",
            f"hydra.run.dir={tmp_path}/hydra",
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env={**os.environ, "WANDB_MODE": "disabled"},
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    for name in ("config.yaml", "metrics.csv", "metrics.jsonl", "curve.png", "nominal.pt", "checkpoints/latest.pt"):
        assert (tmp_path / name).is_file(), name
    rows = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert [r["frames"] for r in rows] == [64, 128]
    for term in rewards.NOMINAL_TERMS:
        assert f"reward/{term}" in rows[-1]
    for key in ("eval/SR", "eval/CR", "eval/TR", "eval/speed", "time/sim", "time/update", "time/fps"):
        assert key in rows[-1], key
    ckpt = load_checkpoint(tmp_path / "nominal.pt", observation="dugm")
    assert ckpt["frames"] == 128 and len(ckpt["config_hash"]) == 64


def test_checkpoint_round_trip(two_runs):
    dirs, _ = two_runs
    env = make_env(num_envs=3, observation="ogm", seed=5)
    td = env.reset()
    ckpt = load_checkpoint(dirs[0] / "nominal.pt", observation="ogm")
    actor = make_actor(env.observation_spec, env.action_spec, ckpt["model"])
    actor.load_state_dict(ckpt["actor"])
    loaded = load_policy(dirs[0] / "nominal.pt", "ogm", env)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        torch.testing.assert_close(actor(td.clone())["action"], loaded(td.clone())["action"])
    critic = make_critic(env.observation_spec, ckpt["model"])
    critic.load_state_dict(ckpt["critic"])
    latest = torch.load(dirs[0] / "checkpoints" / "latest.pt", weights_only=False)
    assert {"optim", "rng", "frames", "updates", "observation", "config_hash"} <= set(latest)
    assert set(latest["rng"]) == {"torch", "numpy", "python", "env"}


def test_checkpoint_for_another_observation_fails_naming_both(two_runs):
    dirs, _ = two_runs
    with pytest.raises(ValueError, match=r"'ogm'.*'dugm'"):
        load_checkpoint(dirs[0] / "nominal.pt", observation="dugm")
    with pytest.raises(ValueError, match="config hash"):
        load_checkpoint(dirs[0] / "nominal.pt", observation="ogm", config_hash="0" * 64)


def test_same_seed_gives_identical_first_update(two_runs):
    dirs, results = two_runs
    a, b = (torch.load(d / "nominal.pt", weights_only=False) for d in dirs)
    assert results[0]["frames"] == results[1]["frames"] == 32
    for k in a["actor"]:
        assert torch.equal(a["actor"][k], b["actor"][k]), k
    for k in a["critic"]:
        assert torch.equal(a["critic"][k], b["critic"][k]), k


def _interrupted_run(run_dir: Path, monkeypatch) -> None:
    """A 4-update run into ``run_dir`` interrupted after update 3 is logged, before update 4 (latest.pt is
    update 2's)."""
    cfg = _cfg(run_dir, "stage.total_frames=128", "stage.checkpoint.every=2", "stage.log.curve_every=1")
    calls = {"n": 0}
    real_plot = nominal_ppo.plot_curves

    def crash_on_third(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real_plot(*args, **kwargs)

    monkeypatch.setattr(nominal_ppo, "plot_curves", crash_on_third)
    with pytest.raises(KeyboardInterrupt):
        nominal_ppo.run(cfg)
    monkeypatch.setattr(nominal_ppo, "plot_curves", real_plot)


def test_resume_after_an_interruption_continues_the_frame_count(tmp_path, monkeypatch):
    _interrupted_run(tmp_path, monkeypatch)
    assert torch.load(tmp_path / "checkpoints" / "latest.pt", weights_only=False)["frames"] == 64
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        again = compose(config_name="config", overrides=["stage=nominal", f"resume={tmp_path}", "run_dir=ignored"])
    result = nominal_ppo.run(again)
    assert result["frames"] == 128 and result["updates"] == 4
    rows = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [1, 2, 3, 4]  # update 3 is redone, not duplicated
    assert [r["frames"] for r in rows] == [32, 64, 96, 128]


def test_config_hash_tracks_what_the_network_sees(tmp_path):
    a = _cfg(tmp_path)
    b = _cfg(tmp_path, "stage.ppo.lr=1e-3")
    c = _cfg(tmp_path, "observation=dugm")
    d = _cfg(tmp_path, "model.fusion=64")
    assert config_hash(a) == config_hash(b)
    assert len({config_hash(a), config_hash(c), config_hash(d)}) == 3


# --- pieces -------------------------------------------------------------------------------------------


class _Chain(EnvBase):
    """Reward 1 every step, terminates after ``length`` steps: the return from step t is sum gamma^k."""

    batch_locked = False

    def __init__(self, length: int = 4):
        super().__init__(batch_size=torch.Size([]))
        self.length = length
        self.observation_spec = Composite(observation=Unbounded(shape=(1,)))
        self.action_spec = Bounded(-1.0, 1.0, shape=(1,))
        self.reward_spec = Unbounded(shape=(1,))

    def _reset(self, td):
        self.t = 0
        return TensorDict({"observation": torch.zeros(1)}, [])

    def _step(self, td):
        self.t += 1
        done = torch.tensor([self.t >= self.length])
        return TensorDict(
            {"observation": torch.full((1,), float(self.t)), "reward": torch.ones(1), "done": done, "terminated": done},
            [],
        )

    def _set_seed(self, seed):
        pass


def test_gae_on_a_tiny_env_gives_the_known_return():
    gamma, length = 0.9, 4
    rollout = _Chain(length).rollout(length)
    zero_value = ValueOperator(torch.nn.Linear(1, 1), in_keys=["observation"])
    torch.nn.init.zeros_(zero_value.module.weight)
    torch.nn.init.zeros_(zero_value.module.bias)
    # lambda = 1 and V = 0: the advantage is the discounted return to the end of the episode
    with torch.no_grad():
        out = GAE(gamma=gamma, lmbda=1.0, value_network=zero_value)(rollout.unsqueeze(0))
    expected = torch.tensor([sum(gamma**k for k in range(length - t)) for t in range(length)])
    torch.testing.assert_close(out["advantage"].reshape(-1), expected)
    torch.testing.assert_close(out["value_target"].reshape(-1), expected)
    # lambda = 0 and V = c: the one-step TD error r + gamma c (1 - terminated) - c
    c = 2.0
    torch.nn.init.constant_(zero_value.module.bias, c)
    with torch.no_grad():
        out = GAE(gamma=gamma, lmbda=0.0, value_network=zero_value)(rollout.unsqueeze(0))
    td0 = torch.tensor([1 + gamma * c - c] * (length - 1) + [1 - c])
    torch.testing.assert_close(out["advantage"].reshape(-1), td0)


def test_single_pass_values_equal_torchrl_two_pass_across_episode_ends():
    """bootstrap_values (one critic pass + the episode ends) gives TorchRL's GAE result exactly."""
    gen = torch.Generator().manual_seed(0)
    B, T = 3, 12
    obs = torch.randn(B, T, 5, generator=gen)
    nxt = torch.cat([obs[:, 1:], torch.randn(B, 1, 5, generator=gen)], 1)
    done = torch.zeros(B, T, 1, dtype=torch.bool)
    terminated = torch.zeros_like(done)
    done[0, 3] = terminated[0, 3] = True  # a collision: the next root is a reset
    done[1, 6] = True  # a timeout (truncated): the final observation's value is bootstrapped
    for b, t in ((0, 3), (1, 6)):
        nxt[b, t] = torch.randn(5, generator=gen)
    batch = TensorDict(
        {
            "observation": obs,
            "next": {
                "observation": nxt,
                "reward": torch.randn(B, T, 1, generator=gen),
                "done": done,
                "terminated": terminated,
            },
        },
        batch_size=[B, T],
    )
    critic = ValueOperator(torch.nn.Linear(5, 1), in_keys=["observation"])
    with torch.no_grad():
        ref = GAE(gamma=0.9, lmbda=0.8, value_network=critic)(batch.clone())
        ours = batch.clone()
        nominal_ppo.bootstrap_values(critic, ours)
        GAE(gamma=0.9, lmbda=0.8, value_network=None)(ours)
    for k in ("state_value", ("next", "state_value"), "advantage", "value_target"):
        torch.testing.assert_close(ours[k], ref[k], msg=str(k))


def test_atomic_save_keeps_the_old_file_when_writing_fails(tmp_path, monkeypatch):
    path = tmp_path / "ckpt.pt"
    atomic_save({"v": 1}, path)

    def broken(obj, f):
        f.write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", broken)
    with pytest.raises(OSError):
        atomic_save({"v": 2}, path)
    monkeypatch.undo()
    assert torch.load(path, weights_only=False) == {"v": 1}
    atomic_save({"v": 3}, path)
    assert torch.load(path, weights_only=False) == {"v": 3}
    assert sorted(p.name for p in tmp_path.iterdir() if p.suffix == ".pt") == ["ckpt.pt"]


def test_csv_logger_unions_columns_and_truncates(tmp_path):
    log = CSVLogger(tmp_path)
    log.log({"a": 1.0}, step=1)
    log.log({"a": 2.0, "eval/SR": 0.5}, step=2)
    log.log({"a": 3.0}, step=3)
    header = (tmp_path / "metrics.csv").read_text().splitlines()[0]
    assert header == "step,a,eval/SR"
    again = CSVLogger(tmp_path)
    again.truncate(2)
    assert [json.loads(x)["step"] for x in (tmp_path / "metrics.jsonl").read_text().splitlines()] == [1, 2]
    assert len((tmp_path / "metrics.csv").read_text().splitlines()) == 3


# --- slow: real processes ---------------------------------------------------------------------------


def _cli(*args: str, cwd: Path = ROOT, timeout: int = 600) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "dugmr.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        env={**os.environ, "WANDB_MODE": "disabled"},
        timeout=timeout,
    )


@pytest.mark.slow
@pytest.mark.parametrize("launcher", ["basic", "joblib"])
def test_multirun_names_each_run_by_its_overrides(tmp_path, launcher):
    if launcher == "joblib":
        pytest.importorskip("hydra_plugins.hydra_joblib_launcher")
    extra = ["hydra/launcher=joblib", "hydra.launcher.n_jobs=2"] if launcher == "joblib" else []
    proc = _cli(
        "-m",
        "stage=nominal",
        "experiment=smoke",
        "observation=ogm,lidar_history",
        "seed=0,1",
        f"hydra.sweep.dir={tmp_path}",
        *extra,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    dirs = sorted(p.name for p in tmp_path.iterdir() if p.is_dir())
    assert len(dirs) == 4
    for d in dirs:
        assert "observation=" in d and "seed=" in d
        assert (tmp_path / d / "nominal.pt").is_file()


@pytest.mark.slow
def test_resume_after_kill_minus_nine(tmp_path):
    """A real SIGKILL between checkpoints; the resumed run ends at the planned frame count, its rows equal an
    uninterrupted run's (time/* aside: same machine, one thread) and no temporary file is left."""
    import signal
    import time

    common = ["stage=nominal", "experiment=smoke", "observation=ogm", "stage.total_frames=1280"]
    common += ["stage.num_threads=1", "stage.checkpoint.every=1"]
    whole = tmp_path / "whole"
    res = _cli(*common, f"run_dir={whole}", f"hydra.run.dir={whole}/hydra")
    assert res.returncode == 0, res.stderr[-3000:]
    tmp_path = tmp_path / "killed"
    args = [*common, f"run_dir={tmp_path}", f"hydra.run.dir={tmp_path}/hydra"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "dugmr.cli", *args],
        cwd=ROOT,
        env={**os.environ, "WANDB_MODE": "disabled"},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    latest = tmp_path / "checkpoints" / "latest.pt"
    deadline = time.time() + 300
    while not latest.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.2)
    time.sleep(1.0)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done = torch.load(latest, weights_only=False)["frames"]
    assert 0 < done < 1280
    res = _cli("stage=nominal", f"resume={tmp_path}", f"hydra.run.dir={tmp_path}/hydra2")
    assert res.returncode == 0, res.stderr[-3000:]
    assert torch.load(tmp_path / "nominal.pt", weights_only=False)["frames"] == 1280
    steps = [json.loads(x)["step"] for x in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert steps == list(range(1, len(steps) + 1))

    def rows(d):
        lines = (d / "metrics.jsonl").read_text().splitlines()
        return [{k: v for k, v in json.loads(x).items() if not k.startswith("time/")} for x in lines]

    assert rows(tmp_path) == rows(whole)
    assert not list(tmp_path.rglob("*.tmp"))


def test_init_from_starts_a_fresh_run_with_the_checkpoints_weights(two_runs, tmp_path):
    """stage.init_from: the new run's actor and critic start as the checkpoint's (a fine-tuning start), not as
    the seed's random init; a checkpoint of another observation type or a missing file fails naming it."""
    dirs, _ = two_runs
    ckpt = load_checkpoint(dirs[0] / "nominal.pt", observation="ogm")
    stage = nominal_ppo.NominalPPO(_cfg(tmp_path / "ft", "seed=7", f"stage.init_from={dirs[0] / 'nominal.pt'}"))
    try:
        stage.setup()
        for net, key in ((stage.actor, "actor"), (stage.critic, "critic")):
            for name, value in net.state_dict().items():
                torch.testing.assert_close(value, ckpt[key][name], rtol=0, atol=0, msg=f"{key}.{name}")
        fresh = nominal_ppo.NominalPPO(_cfg(tmp_path / "scratch", "seed=7"))
        try:
            fresh.setup()
            state = fresh.actor.state_dict()
            differs = any(not torch.equal(v, ckpt["actor"][k]) for k, v in state.items() if v.is_floating_point())
            assert differs  # the check above is not vacuous: a random init is not the checkpoint
        finally:
            fresh.unlock()
    finally:
        stage.unlock()
    with pytest.raises(ValueError, match=r"'ogm'.*'dugm'"):
        nominal_ppo.run(_cfg(tmp_path / "wrong", "observation=dugm", f"stage.init_from={dirs[0] / 'nominal.pt'}"))
    with pytest.raises(FileNotFoundError, match="nope.pt"):
        nominal_ppo.run(_cfg(tmp_path / "missing", f"stage.init_from={tmp_path / 'nope.pt'}"))


def test_a_portable_checkpoint_resumes_elsewhere_without_the_collection_state(tmp_path, monkeypatch):
    """scripts/portable_checkpoint.py: latest.pt without the collector's state (what a committed, resumable
    checkpoint of a long run is) resumes in another directory and finishes the frame count."""
    sys.path.insert(0, str(ROOT / "scripts"))
    import portable_checkpoint

    run = tmp_path / "run"
    _interrupted_run(run, monkeypatch)
    moved = tmp_path / "elsewhere"
    assert portable_checkpoint.main([str(run), str(moved)]) == 0
    full = torch.load(run / "checkpoints" / "latest.pt", weights_only=False)
    small = torch.load(moved / "checkpoints" / "latest.pt", weights_only=False)
    assert full["collector"] is not None and small["collector"] is None
    assert small["frames"] == 64 and set(small) == set(full)
    for k in ("actor", "critic"):
        assert all(torch.equal(small[k][n], full[k][n]) for n in full[k])
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        again = compose(config_name="config", overrides=["stage=nominal", f"resume={moved}", "run_dir=ignored"])
    result = nominal_ppo.run(again)
    assert result["frames"] == 128 and result["updates"] == 4
    rows = [json.loads(line) for line in (moved / "metrics.jsonl").read_text().splitlines()]
    assert [r["frames"] for r in rows] == [32, 64, 96, 128]
    with pytest.raises(FileNotFoundError, match="no checkpoints/latest.pt"):
        portable_checkpoint.main([str(tmp_path / "nothing"), str(tmp_path / "dst")])
