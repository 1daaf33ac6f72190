"""Shared by the RVF tests: tiny configs and a nominal checkpoint in the nominal stage's format.

The checkpoint is a freshly initialised actor whose location bias is set to drive at nearly full speed
straight ahead: a policy that collides often within a few dozen steps, so tiny collections have positives.
"""

from __future__ import annotations

from pathlib import Path

import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from dugmr.artifacts import atomic_save
from dugmr.models import make_actor, make_critic
from dugmr.stages.common import config_hash
from dugmr.stages.nominal_ppo import build_env, checkpoint_state

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"

# ogm: no tracker, the cheapest grid observation; short episodes, small grids of work.
ENV = [
    "observation=ogm",
    "env.max_steps=80",
    "env.pedestrians.count=[3,3]",
    "env.world.obstacles=[4,4]",  # obstacles in narrow corridors: a straight-driving policy hits them
    "env.world.width=[1.6,1.8]",
]


def compose_cfg(run_dir: Path, *overrides: str):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose(config_name="config", overrides=[*ENV, f"run_dir={run_dir}", *overrides])


def make_nominal_checkpoint(run_dir: Path, speed_bias: float = 2.0) -> Path:
    """``run_dir/nominal.pt`` and ``run_dir/config.yaml`` as the nominal stage writes them."""
    run_dir.mkdir(parents=True, exist_ok=True)
    cfg = compose_cfg(run_dir, "stage=nominal")
    OmegaConf.save(cfg, run_dir / "config.yaml", resolve=True)
    env = build_env(cfg, 1, 0)
    torch.manual_seed(0)
    actor = make_actor(env.observation_spec, env.action_spec, cfg.model)
    critic = make_critic(env.observation_spec, cfg.model)
    state = actor.state_dict()
    bias = next(k for k in state if k.endswith("net.head.bias"))
    with torch.no_grad():
        state[bias].copy_(torch.tensor([speed_bias, 0.0]))
    actor.load_state_dict(state)
    env.close()
    path = run_dir / "nominal.pt"
    atomic_save(checkpoint_state(actor, critic, cfg, config_hash(cfg), frames=0, updates=0), path)
    return path


def make_rvf_artifacts(run_dir: Path, logit_bias: float = 0.0, eps_on: float = 0.6, eps_return: float = 0.3) -> None:
    """``run_dir/rvf.pt`` (a fresh RVF whose head bias is ``logit_bias``) and ``run_dir/thresholds.json``, both
    made for the config of :func:`make_nominal_checkpoint` (which must have run first)."""
    import json

    from dugmr.models import make_rvf
    from dugmr.stages.rvf_train import rvf_checkpoint

    cfg = OmegaConf.load(run_dir / "config.yaml")
    env = build_env(cfg, 1, 0)
    torch.manual_seed(1)
    rvf = make_rvf(env.observation_spec, cfg.model)
    head = rvf.module.head
    with torch.no_grad():
        head.weight.zero_()
        head.bias.fill_(float(logit_bias))
    obs = env.observation_spec["observation"]
    shapes = {k: list(obs[k].shape[1:]) for k in obs.keys()}
    env.close()
    chash = config_hash(cfg)
    manifest = {"observation": str(cfg.observation.name), "sections": {"env": None}, "settings": {"horizon": 40}}
    atomic_save(
        rvf_checkpoint(
            rvf, manifest, OmegaConf.to_container(cfg.model, resolve=True), chash, observation_shapes=shapes
        ),
        run_dir / "rvf.pt",
    )
    (run_dir / "thresholds.json").write_text(
        json.dumps(
            {
                "eps_on": eps_on,
                "eps_return": eps_return,
                "feasible": True,
                "observation": str(cfg.observation.name),
                "config_hash": chash,
            }
        )
    )
