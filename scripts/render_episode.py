"""Write a GIF of one episode: ``python scripts/render_episode.py --out runs/episode.gif [--seed 0]``.

The robot is driven by the scripted goal-seeking controller of the demo stage (``dugmr.control.scripted``), or
by random actions with ``--random``; pass ``--world-file`` to render a fixed map.
"""

from __future__ import annotations

import argparse

from tensordict import TensorDict

from dugmr import make_env
from dugmr.control.scripted import GoalSeekingController
from dugmr.sim.render import write_gif


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="runs/episode.gif")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--world-file", default=None)
    ap.add_argument("--random", action="store_true")
    ap.add_argument("--size", type=int, default=480)
    args = ap.parse_args()
    env = make_env(num_envs=1, seed=args.seed, world_file=args.world_file, max_steps=args.steps)
    seeker = GoalSeekingController()
    td = env.reset()
    frames = [env.render(0, size=args.size)]
    for _ in range(args.steps):
        action = env.action_spec.rand() if args.random else seeker.act(td)
        td = env.step(TensorDict({**td.to_dict(), "action": action}, batch_size=[1]))["next"]
        frames.append(env.render(0, size=args.size))
        if bool(td["done"][0]):
            break
    outcome = [k for k in ("success", "collision", "timeout") if bool(td[k][0])] or ["running"]
    print(f"{outcome[0]} after {len(frames) - 1} steps -> {write_gif(frames, args.out)}")


if __name__ == "__main__":
    main()
