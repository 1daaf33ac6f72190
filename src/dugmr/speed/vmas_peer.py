"""VMAS peer simulator for the environment speed benchmark.

The scene mirrors our simulator's training world so the two step rates can be
compared like for like:

* a corridor 20 m long and 4 m wide (inside a 20 m x 20 m area), built from
  **50 static wall segments** (VMAS ``Line`` landmarks): each long wall is cut
  into 10 segments of 2 m (20), the two end caps (2), and 7 square boxes of
  0.6 m set alternately against the walls, 4 sides each (28);
* **5 pedestrians**: circles of radius 0.25 m.  They are extra VMAS agents
  pushed every step along randomly drifting headings (about 1.2 m/s), so they
  really walk, collide with walls and each other, and the LiDAR sees them;
* **the robot**: a circle of radius 0.089 m carrying a **360-ray LiDAR** over
  360 degrees with 8 m range (``vmas.sensors.Lidar``).  The scan is part of
  the robot's observation, so it is ray-cast on every step.

Our training world is a corridor with about 50 segments, 3 to 5 pedestrians
and a 360-beam LiDAR, so one VMAS step here costs about the same work per
environment: 360 rays against about 55 shapes, plus robot, pedestrian and wall
collisions.  VMAS batches ``num_envs`` copies of the world on one torch device.

``vmas`` is optional (``pip install -e '.[bench]'``).  This module imports
without it, and ``VMAS_AVAILABLE`` says whether it is there.
"""

from __future__ import annotations

import time
from typing import Any

import torch

try:  # vmas is an optional benchmark dependency
    import vmas
    from vmas.simulator.core import Agent, Landmark, Line, Sphere, World
    from vmas.simulator.scenario import BaseScenario
    from vmas.simulator.sensors import Lidar

    VMAS_AVAILABLE = True
except ImportError:  # pragma: no cover - depends on the environment
    vmas = None
    VMAS_AVAILABLE = False
    BaseScenario = object  # type: ignore[assignment,misc]

ROBOT_RADIUS = 0.089
PED_RADIUS = 0.25
NUM_MOVING = 5
LIDAR_RAYS = 360
LIDAR_RANGE = 8.0
HALF_LENGTH = 10.0  # corridor runs along x in [-10, 10]
HALF_WIDTH = 2.0  # and along y in [-2, 2]
BOX_SIDE = 0.6
NUM_BOXES = 7


def _wall_segments() -> list[tuple[float, float, float, float]]:
    """The 50 wall segments as (center_x, center_y, length, angle)."""
    segs: list[tuple[float, float, float, float]] = []
    seg_len = 2.0 * HALF_LENGTH / 10
    for i in range(10):  # two long walls, 10 segments each
        cx = -HALF_LENGTH + seg_len * (i + 0.5)
        segs += [(cx, HALF_WIDTH, seg_len, 0.0), (cx, -HALF_WIDTH, seg_len, 0.0)]
    for cx in (-HALF_LENGTH, HALF_LENGTH):  # end caps
        segs.append((cx, 0.0, 2.0 * HALF_WIDTH, torch.pi / 2))
    h = BOX_SIDE / 2
    for k in range(NUM_BOXES):  # boxes against alternating walls
        bx = -7.5 + 15.0 * k / (NUM_BOXES - 1)
        by = (HALF_WIDTH - h) * (1 if k % 2 == 0 else -1)
        segs += [
            (bx, by + h, BOX_SIDE, 0.0),
            (bx, by - h, BOX_SIDE, 0.0),
            (bx - h, by, BOX_SIDE, torch.pi / 2),
            (bx + h, by, BOX_SIDE, torch.pi / 2),
        ]
    assert len(segs) == 50
    return segs


class CorridorScenario(BaseScenario):  # type: ignore[misc,valid-type]
    """Corridor with 50 wall segments, 5 random-walking pedestrians, a LiDAR robot."""

    def make_world(self, batch_dim: int, device: torch.device, **kwargs: Any) -> World:
        world = World(batch_dim, device, dt=0.1, x_semidim=HALF_LENGTH, y_semidim=HALF_WIDTH)
        self.lidar = Lidar(world, n_rays=LIDAR_RAYS, max_range=LIDAR_RANGE)
        self.robot = Agent(
            name="robot",
            shape=Sphere(radius=ROBOT_RADIUS),
            sensors=[self.lidar],
            max_speed=1.0,
        )
        world.add_agent(self.robot)
        for i in range(NUM_MOVING):
            world.add_agent(
                Agent(
                    name=f"ped_{i}",
                    shape=Sphere(radius=PED_RADIUS),
                    u_multiplier=3.0,  # full push -> ~1.2 m/s walking speed
                    max_speed=1.4,
                )
            )
        self.segments = _wall_segments()
        for j, (_, _, length, _) in enumerate(self.segments):
            world.add_landmark(
                Landmark(name=f"wall_{j}", shape=Line(length=length), collide=True, movable=False)
            )
        return world

    def reset_world_at(self, env_index: int | None = None) -> None:
        w = self.world
        n = w.batch_dim if env_index is None else 1

        def place(entity: Any, xy: torch.Tensor, rot: float | None = None) -> None:
            entity.set_pos(xy if env_index is None else xy[0], batch_index=env_index)
            if rot is not None:
                r = torch.full((n, 1), rot, device=w.device)
                entity.set_rot(r if env_index is None else r[0], batch_index=env_index)

        for lm, (cx, cy, _, ang) in zip(w.landmarks, self.segments, strict=True):
            place(lm, torch.tensor([[cx, cy]], device=w.device).repeat(n, 1), ang)
        place(self.robot, torch.tensor([[-9.0, 0.0]], device=w.device).repeat(n, 1))
        for ped in w.agents[1:]:
            x = torch.empty(n, 1, device=w.device).uniform_(-7.0, 9.0)
            y = torch.empty(n, 1, device=w.device).uniform_(-1.0, 1.0)
            place(ped, torch.cat([x, y], dim=1))

    def observation(self, agent: Agent) -> torch.Tensor:
        state = torch.cat([agent.state.pos, agent.state.vel], dim=-1)
        if agent is self.robot:  # LiDAR is the last LIDAR_RAYS values
            return torch.cat([state, self.lidar.measure()], dim=-1)
        return state

    def reward(self, agent: Agent) -> torch.Tensor:
        return torch.zeros(self.world.batch_dim, device=self.world.device)


def _require_vmas() -> None:
    if not VMAS_AVAILABLE:
        raise ImportError(
            "The VMAS peer benchmark needs the optional 'vmas' package: pip install -e '.[bench]'"
        )


def make_vmas_env(num_envs: int, device: str = "cpu", seed: int = 0) -> Any:
    """Build the batched VMAS corridor environment (agent 0 is the robot)."""
    _require_vmas()
    return vmas.make_env(
        CorridorScenario(),
        num_envs=num_envs,
        device=device,
        continuous_actions=True,
        seed=seed,
    )


class _RandomActions:
    """Uniform random robot actions; pedestrians walk on randomly drifting headings."""

    def __init__(self, env: Any, num_envs: int) -> None:
        self.env, self.n = env, num_envs
        self.heading = torch.rand(NUM_MOVING, num_envs, device=env.device) * 2 * torch.pi

    def __call__(self) -> list[torch.Tensor]:
        robot, peds = self.env.agents[0], self.env.agents[1:]
        self.heading += 0.3 * torch.randn_like(self.heading)
        u = (torch.rand(self.n, 2, device=self.env.device) * 2.0 - 1.0) * robot.u_range
        walk = torch.stack([self.heading.cos(), self.heading.sin()], dim=-1)
        return [u] + [walk[i] * p.u_range for i, p in enumerate(peds)]


def run_vmas(num_envs: int, steps: int = 200, warmup: int = 20, device: str = "cpu", seed: int = 0) -> dict:
    """Step the scene with random actions; time only the ``steps`` after ``warmup``."""
    env = make_vmas_env(num_envs, device=device, seed=seed)
    env.reset()
    actions = _RandomActions(env, num_envs)
    for _ in range(warmup):
        env.step(actions())
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    start = time.perf_counter()
    for _ in range(steps):
        env.step(actions())
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    elapsed = time.perf_counter() - start
    return {
        "env_steps_per_s": num_envs * steps / elapsed,
        "batched_steps_per_s": steps / elapsed,
        "num_envs": num_envs,
        "num_segments": 50,
        "num_moving": NUM_MOVING,
        "lidar_rays": LIDAR_RAYS,
        "vmas_version": str(vmas.__version__),
    }


if __name__ == "__main__":
    _require_vmas()
    _env = make_vmas_env(4)
    _obs = _env.step(_RandomActions(_env, 4)())[0][0][:, -LIDAR_RAYS:]
    print(f"lidar check: min {_obs.min():.3f} m, max {_obs.max():.3f} m")
    print(f"vmas {vmas.__version__}, torch {torch.__version__}, threads {torch.get_num_threads()}")
    print(f"{'num_envs':>8} {'env-steps/s':>12} {'batched steps/s':>16}")
    for _n in (1, 16, 64):
        _r = run_vmas(_n)
        print(f"{_n:>8} {_r['env_steps_per_s']:>12.1f} {_r['batched_steps_per_s']:>16.1f}")
