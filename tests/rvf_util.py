"""Shared by the RVF tests: tiny configs and a nominal checkpoint in the nominal stage's format.

The checkpoint is a freshly initialised actor whose location bias is set to drive at nearly full speed
straight ahead: a policy that collides often within a few dozen steps, so tiny collections have positives.
"""

from __future__ import annotations

from pathlib import Path

import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from dugmr.models import make_actor, make_critic
from dugmr.stages.common import atomic_save, config_hash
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
