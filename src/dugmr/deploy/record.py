"""Simulator episodes as ROS 2 bags (``dugmr stage=record``): what the robot's topics would have carried.

Per control step k (stamp ``t0 + k dt``): ``/scan`` (the scan the controller saw, 0.0 for invalid returns,
the simulator's beam layout in the LaserScan fields), ``/odom`` (pose in the odometry frame = the simulator's
world frame; twist = the executed command), ``/local_goal`` (the planner's look-ahead point, frame
``base_footprint``: exactly what the policy read), ``/goal_pose`` (the task goal, frame ``odom``),
``/cmd_vel`` (the controller's command), ``/dugmr/risk`` and ``/dugmr/mode`` (switching controllers).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import torch

from dugmr.deploy.bag import BagWriter, LidarGeometry
from dugmr.sim.robot import action_to_command

T0_NS = 1_700_000_000 * 1_000_000_000  # an epoch-like start, as a robot's clock gives


def record_episode(
    env: Any,
    controller: Any,
    path: str | Path,
    storage: str = "sqlite3",
    max_steps: int = 600,
    t0_ns: int = T0_NS,
    distro: str = "humble",
) -> dict[str, Any]:
    """Run one episode of ``controller`` on ``env`` (batch 1, already seeded) and write it to the bag ``path``.

    Returns the episode's outcome and the commands [T, 2] (v, w) the controller gave.
    """
    from dugmr.stages.evaluate import interface_view

    base = getattr(env, "base_env", env)
    if int(base.batch_size[0]) != 1:
        raise ValueError(f"record_episode needs a batch-1 env, got {tuple(base.batch_size)}")
    cfg = base.cfg
    geom = LidarGeometry.of_env(cfg)
    dt_ns = int(round(cfg.dt * 1e9))
    td = env.reset()
    controller.reset(None)
    keys = list(controller.in_keys)
    commands, outcome, steps = [], "running", 0
    with BagWriter(path, storage, distro) as bag, torch.no_grad():
        for k in range(int(max_steps)):
            t = t0_ns + k * dt_ns
            out = controller(interface_view(td, keys))
            action = out.get("action").to(torch.float32)
            cmd = action_to_command(action, cfg.robot)[0].tolist()
            x, y, yaw, v, w = td.get("odom")[0].tolist()
            lg = td.get("local_goal")[0].tolist()
            fg = td.get("final_goal")[0].tolist()
            c, s = math.cos(yaw), math.sin(yaw)
            bag.scan(t, td.get("scan")[0].numpy(), geom, scan_time=float(cfg.dt))
            bag.odom(t, x, y, yaw, v, w)
            bag.pose(t, lg[0], lg[1], 0.0, topic="/local_goal", frame="base_footprint")
            bag.pose(t, x + c * fg[0] - s * fg[1], y + s * fg[0] + c * fg[1], 0.0, topic="/goal_pose")
            bag.twist(t, cmd[0], cmd[1])
            if "rvf_score" in out.keys():
                bag.float32(t, float(out.get("rvf_score")[0]), "/dugmr/risk")
                rec = bool(out.get("recovery_active")[0])
                fault = bool(out.get("controller_fault")[0])
                bag.string(t, "stop: controller fault" if fault else ("recovery" if rec else "nominal"), "/dugmr/mode")
            commands.append(cmd)
            steps = k + 1
            td.set("action", action)
            td = env.step(td)
            nxt = td.get("next")
            if bool(nxt.get("done").any()):
                outcome = next((n for n in ("success", "collision", "timeout") if bool(nxt.get(n).any())), "done")
                break
            td = env.step_mdp(td)
    return {
        "steps": steps,
        "outcome": outcome,
        "commands": commands,
        "bag": str(path),
        "storage": storage,
        "task_id": int(base.world_state()["task_id"][0]),
    }
