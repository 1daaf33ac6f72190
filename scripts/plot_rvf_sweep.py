"""The RVF spatial sweep (paper, Fig. rvf-spatial-sweep): RVF scores over robot positions in one fixed scene
for four motion states: down at 0.1 and 0.2 m/s, left and right at 0.2 m/s.

    python scripts/plot_rvf_sweep.py --rvf runs/rvf_dugm/rvf.pt [--scene-seed 3] [--step 0.25]

How a query is made (real observations, not a hand-drawn input): one world is sampled (procedural corridor of
the RVF's env config, or its ``world_file``) and copied into a batch of environments, one per query position;
each robot starts ``warmup`` control steps before its query point, already moving with the panel's velocity
(heading = the motion direction), and drives straight at that speed for ``warmup`` steps, so the tracker sees
a short history and ``prev_command`` holds the velocity; the RVF then scores the observation at the query
point. Pedestrians start where the world puts them and move with the simulator's dynamics during the warm-up.
Positions outside the free space of the corridor (unreachable for the planner) or closer than the collision
distance to anything are left blank. Green = low score, red = high; blue arrows show the motion direction.
Writes ``--out`` (default: ``rvf_sweep.png`` beside the checkpoint).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

from dugmr.artifacts import load_rvf  # noqa: E402
from dugmr.models import LOGIT_KEY  # noqa: E402
from dugmr.sim.planner import BLOCKED_COST  # noqa: E402
from dugmr.stages.nominal_ppo import build_env  # noqa: E402

# (label, direction in the world frame, speed m/s): the paper's four panels; "down" is -y in the figure
STATES = [
    ("(a) down, 0.1 m/s", (0.0, -1.0), 0.1),
    ("(b) down, 0.2 m/s", (0.0, -1.0), 0.2),
    ("(c) left, 0.2 m/s", (-1.0, 0.0), 0.2),
    ("(d) right, 0.2 m/s", (1.0, 0.0), 0.2),
]


def fixed_world(env, scene_seed: int):
    """Make the env's generator return copies of one world (the scene) with the starts we set."""
    base = env.base_env
    gen = base.generator
    original = gen.sample
    world = original(1, torch.Generator().manual_seed(int(scene_seed)))
    starts: dict[str, torch.Tensor] = {}

    def sample(k, _gen, task_id=None):
        out = world.expand(k).clone()
        if "start" in starts:
            out["start"] = starts["start"][:k].clone()
        return out

    gen.sample = sample
    return world, starts


@torch.no_grad()
def sweep(env, rvf, world, starts, xy: torch.Tensor, direction, speed: float, warmup: int) -> torch.Tensor:
    """RVF scores [N] at the query points ``xy`` for the motion (direction, speed)."""
    base = env.base_env
    dt, v_max = base.cfg.dt, base.cfg.robot.v_max
    d = torch.tensor(direction, dtype=torch.float32)
    yaw = math.atan2(float(d[1]), float(d[0]))
    b = xy.shape[0]
    start = torch.cat([xy - d * speed * dt * warmup, torch.full((b, 1), yaw)], dim=-1)
    starts["start"] = start
    td = env.reset()
    base.world_state()["command"][:] = torch.tensor([speed, 0.0])  # already moving at the query velocity
    action = torch.tensor([2 * speed / v_max - 1, 0.0]).expand(b, 2).clone()
    for _ in range(warmup):
        td = env.step(td.set("action", action))
        td = env.step_mdp(td)
    return torch.sigmoid(rvf(td.select("observation")).get(LOGIT_KEY)).reshape(-1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rvf", required=True, help="rvf.pt of stage=rvf_train")
    ap.add_argument(
        "--config",
        help="config with the RVF's env/observation/perception (default: rvf_collect.yaml beside the checkpoint)",
    )
    ap.add_argument("--scene-seed", type=int, default=3)
    ap.add_argument("--kind", default="T", help="corridor kind of a procedural scene: straight, L or T")
    ap.add_argument("--step", type=float, default=0.25, help="grid spacing of the query positions (m)")
    ap.add_argument("--warmup", type=int, default=5, help="control steps driven before the query")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    rvf_path = Path(args.rvf)
    cfg = OmegaConf.load(args.config or rvf_path.parent / "rvf_collect.yaml")
    rvf = load_rvf(rvf_path, observation=str(cfg.observation.name))
    if cfg.env.get("world_file") is None and args.kind:  # only the scene's shape; the observation is unchanged
        cfg.env.world.kinds, cfg.env.world.kind_probs = [args.kind], [1.0]

    # Query grid over the scene's walls' bounding box; free cells from the planner's cost-to-go
    probe = build_env(cfg, 1, 0, exclude=["scan", "tracks", "truth", "final_goal"])
    world, _ = fixed_world(probe, args.scene_seed)
    probe.reset()
    s = probe.base_env.world_state()
    seg = s["segments"][0][s["seg_mask"][0]].reshape(-1, 2)
    lo, hi = seg.min(0).values, seg.max(0).values
    xs = torch.arange(float(lo[0]) + args.step / 2, float(hi[0]), args.step)
    ys = torch.arange(float(lo[1]) + args.step / 2, float(hi[1]), args.step)
    gx, gy = torch.meshgrid(xs, ys, indexing="xy")
    pts = torch.stack([gx.reshape(-1), gy.reshape(-1)], -1)
    planner = probe.base_env.planner
    r, c = planner.cell_of(pts, s["origin"][0].expand(pts.shape[0], 2))
    dist = s["plan_dist"][0][r * planner.cfg.size[1] + c]
    free = torch.isfinite(dist) & (dist < BLOCKED_COST * planner.cfg.resolution * 0.5)
    clear = probe.base_env._clearance(pts, {k: v[:1].expand(pts.shape[0], *v.shape[1:]) for k, v in s.items()})
    free &= clear + probe.base_env.cfg.robot.radius > probe.base_env.cfg.collision_distance + 0.05
    probe.close()
    q = pts[free]
    print(f"plot_rvf_sweep: {int(free.sum())} query positions of {pts.shape[0]} ({args.step} m grid)", flush=True)

    env = build_env(cfg, int(q.shape[0]), 0, exclude=["scan", "tracks", "truth", "final_goal"])
    world, starts = fixed_world(env, args.scene_seed)
    fields = []
    for label, direction, speed in STATES:
        score = torch.full((pts.shape[0],), float("nan"))
        score[free] = sweep(env, rvf, world, starts, q, direction, speed, args.warmup)
        fields.append(score.reshape(gx.shape).numpy())
        print(f"  {label}: score min {np.nanmin(fields[-1]):.3f} max {np.nanmax(fields[-1]):.3f}", flush=True)
    env.close()

    # Figure: score field, walls and obstacles, pedestrians (start positions), goal, motion arrows
    aspect = (float(ys[-1]) - float(ys[0]) + args.step) / (float(xs[-1]) - float(xs[0]) + args.step)
    fig, axes = plt.subplots(
        2, 2, figsize=(11, 1.2 + 10 * aspect), sharex=True, sharey=True, layout="constrained", squeeze=False
    )
    w = world[0]
    ext = [
        float(xs[0]) - args.step / 2,
        float(xs[-1]) + args.step / 2,
        float(ys[0]) - args.step / 2,
        float(ys[-1]) + args.step / 2,
    ]
    for ax, (label, direction, speed), field in zip(axes.flat, STATES, fields, strict=True):
        im = ax.imshow(field, origin="lower", extent=ext, cmap="RdYlGn_r", vmin=0, vmax=1, interpolation="nearest")
        for a, bb in w["segments"][w["seg_mask"]].reshape(-1, 2, 2).tolist():
            ax.plot([a[0], bb[0]], [a[1], bb[1]], color="k", lw=1.2)
        for x, y, rad in w["circles"][w["circ_mask"]].tolist():
            ax.add_patch(plt.Circle((x, y), rad, color="k", fill=False, lw=1.2))
        if "ped_start" in w.keys():
            for x, y in w["ped_start"][w["ped_mask"]].tolist():
                ax.add_patch(plt.Circle((x, y), 0.25, color="0.3", alpha=0.6))
        ax.plot(*w["goal"].tolist(), marker="*", color="gold", ms=14, mec="k")
        sub = slice(None, None, 3)
        keep = np.isfinite(field)[sub, sub]  # arrows on every third free query position only
        px, py = gx.numpy()[sub, sub][keep], gy.numpy()[sub, sub][keep]
        ax.quiver(
            px,
            py,
            np.full(px.shape, direction[0]),
            np.full(px.shape, direction[1]),
            color="tab:blue",
            scale=30,
            width=0.004,
            alpha=0.8,
        )
        ax.set_title(label)
        ax.text(
            0.02,
            0.98,
            f"v = {speed} m/s, dir {direction}",
            transform=ax.transAxes,
            va="top",
            fontsize=8,
            bbox={"facecolor": "white", "alpha": 0.8},
        )
        ax.set_aspect("equal")
    fig.colorbar(im, ax=axes, shrink=0.6, label="RVF score (uncalibrated)")
    fig.suptitle(f"RVF spatial sweep, scene seed {args.scene_seed} ({cfg.observation.name}); pedestrians at start")
    out = Path(args.out) if args.out else rvf_path.parent / "rvf_sweep.png"
    fig.savefig(out, dpi=90)
    print(f"plot_rvf_sweep: wrote {out}", flush=True)


if __name__ == "__main__":
    main()
