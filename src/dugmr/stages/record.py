"""``dugmr stage=record``: simulator episodes of a controller written as ROS 2 bags (``deploy/record.py``).

    dugmr stage=record                                   # DUGM-R (checkpoints/dugm), 1 episode, sqlite3
    dugmr stage=record stage.storage=mcap stage.episodes=3 controller=dwa

Writes ``run_dir/bag_<i>/`` per episode and ``run_dir/record.json`` (outcomes, steps, bag paths).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from dugmr.deploy.record import record_episode
from dugmr.envs import make_env
from dugmr.stages.common import resolved, seed_everything
from dugmr.stages.evaluate import build_controller, controller_class, env_requirements


def env_config_for(cfg: DictConfig, node: DictConfig) -> dict[str, Any]:
    """The simulator config a learned controller was trained in (its run's config.yaml), else ``cfg.env``."""
    ck = node.get("checkpoint")
    if ck:
        for cand in (Path(str(ck)).parent / "config.yaml", Path(str(ck)).parent.parent / "config.yaml"):
            if cand.is_file():
                saved = OmegaConf.load(cand)
                if isinstance(saved, DictConfig) and saved.get("env") is not None:
                    return resolved(saved.env)
    return resolved(cfg.env)


def run(cfg: DictConfig) -> dict[str, Any]:
    st, node = cfg.stage, cfg.get("controller")
    cls = controller_class(node)
    run_dir = Path(str(cfg.run_dir))
    run_dir.mkdir(parents=True, exist_ok=True)
    episodes = int(st.episodes)
    if episodes < 1:
        raise ValueError(f"stage.episodes={episodes}: must be >= 1")
    seed_everything(int(cfg.seed))
    req = env_requirements(cls, node, cfg)
    env_cfg = env_config_for(cfg, node)
    env_cfg["max_steps"] = int(st.max_steps)
    out = []
    for i in range(episodes):
        env = make_env(
            1,
            observation=req["observation"],
            seed=int(cfg.seed) + i,
            config=env_cfg,
            observation_config=req["observation_config"],
            tracker_config=req["tracker_config"],
            tracks=req["tracks"],
        )
        ctrl = build_controller(cls, node, env, req["observation"])
        rec = record_episode(
            env, ctrl, run_dir / f"bag_{i}", str(st.storage), int(st.max_steps) + 1, distro=str(st.distro)
        )
        env.close()
        rec.pop("commands")
        out.append(rec)
        print(f"record: episode {i}: {rec['outcome']} after {rec['steps']} steps -> {rec['bag']}", flush=True)
    summary = {"controller": str(node.get("name")), "observation": req["observation"], "episodes": out}
    (run_dir / "record.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary
