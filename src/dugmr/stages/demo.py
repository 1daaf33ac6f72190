"""Demo stage: render one episode of the default world to a GIF and print the env speed table."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict

from dugmr.control.base import robot_config_of
from dugmr.control.scripted import GoalSeekingController
from dugmr.envs import make_env
from dugmr.sim.render import write_gif
from dugmr.speed import env_speed


def run(cfg: DictConfig) -> dict[str, Any]:
    st = cfg.stage
    run_dir = Path(cfg.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    env_cfg: dict[str, Any] = OmegaConf.to_container(cfg.env, resolve=True)  # type: ignore[assignment]
    env_cfg["max_steps"] = int(st.max_steps)
    env = make_env(num_envs=int(st.num_envs), seed=int(cfg.seed), device=cfg.device, config=env_cfg)
    seeker = GoalSeekingController(robot_config_of(env))
    td = env.reset()
    frames = [env.render(0)]
    outcome = "running"
    steps = 0
    for steps in range(1, int(st.max_steps) + 1):
        action = seeker.act(td)
        td = env.step(TensorDict({**td.to_dict(), "action": action}, batch_size=td.batch_size))["next"]
        if steps % int(st.gif_every) == 0:
            frames.append(env.render(0))
        if bool(td["done"][0]):
            outcome = "success" if bool(td["success"][0]) else "collision" if bool(td["collision"][0]) else "timeout"
            frames.append(env.render(0))
            break
    gif = write_gif(frames, run_dir / st.gif, fps=max(1, 10 // int(st.gif_every)))
    print(f"episode: {outcome} after {steps} steps ({steps * env.cfg.dt:.1f} s) -> {gif}")
    rows = [env_speed.run_isolated("dugmr", num_envs=int(b), steps=int(st.bench_steps)) for b in st.bench_batches]
    print(env_speed.table(rows))
    result = {"episode_outcome": outcome, "episode_steps": steps, "gif": str(gif), "bench": rows}
    (run_dir / "demo.json").write_text(json.dumps(result, indent=2))
    OmegaConf.save(cfg, run_dir / "config.yaml", resolve=True)
    return result
