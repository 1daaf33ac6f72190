"""Draw one scene and what every representation makes of it: ``python scripts/plot_observations.py``.

Writes ``docs/figures/observations.png``: the top-down world (robot, pedestrians with velocity arrows,
LiDAR endpoints) beside every channel of OGM, OGM-V2, DDGM, DDGM+FI, DUGM and the LiDAR history. The scene
is a procedural corridor (``--seed``) after ``--steps`` steps of the scripted goal-seeking controller, so
that the tracker has confirmed the moving pedestrians.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from tensordict import TensorDict  # noqa: E402

from dugmr import make_env  # noqa: E402
from dugmr.control.scripted import GoalSeekingController  # noqa: E402
from dugmr.observations import OBSERVATIONS  # noqa: E402

CHANNELS = {
    "ogm": ["U_t (unsafe)", "S_t (endpoints)"],
    "ogm_v2": ["U_t", "S_t", "v_x / 0.7", "v_y / 0.7"],
    "ddgm": ["U_t", "max(S_t, D_t) centres"],
    "ddgm_fi": ["U_t", "max(S_t, D_t) fixed inflation"],
    "dugm": ["U_t", "C_t = max(S_t, D_t)"],
}


def scene(seed: int, steps: int) -> dict[str, TensorDict]:
    """Run every representation on the same trajectory (same seed, same actions) and keep the last step."""
    out = {}
    seeker = GoalSeekingController()
    for name in OBSERVATIONS:
        env = make_env(num_envs=1, observation=name, seed=seed, config={"pedestrians": {"count": (5, 5)}})
        td = env.reset()
        for _ in range(steps):
            td = env.step(TensorDict({**td.to_dict(), "action": seeker.act(td)}, [1]))["next"]
            if bool(td["done"][0]):
                break
        out[name] = td
        out[name + "/render"] = env.base_env.render(0, size=400, robot_frame=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--out", default="docs/figures/observations.png")
    args = ap.parse_args()
    data = scene(args.seed, args.steps)
    rows = [*CHANNELS, "lidar_history"]
    fig, axes = plt.subplots(len(rows), 5, figsize=(15, 3.1 * len(rows)))
    for r, name in enumerate(rows):
        ax0 = axes[r, 0]
        ax0.imshow(data[name + "/render"])
        ax0.set_title(f"{name}: the scene, robot frame (not an input)", fontsize=9)
        if name == "lidar_history":
            hist = data[name]["observation", "history"][0].float()
            for k in range(4):
                ax = axes[r, k + 1]
                ax.imshow(
                    hist[2 * k : 2 * k + 2].repeat_interleave(20, 0), aspect="auto", cmap="viridis", vmin=0, vmax=1
                )
                ax.set_title(f"frame t-{3 - k}: range/8 (top), valid (bottom)", fontsize=8)
        else:
            grid = data[name]["observation", "grid"][0].float()
            for c, title in enumerate(CHANNELS[name]):
                ax = axes[r, c + 1]
                lo = -1.0 if "v_" in title else 0.0
                ax.imshow(grid[c], cmap="coolwarm" if lo < 0 else "magma", vmin=lo, vmax=1.0)
                ax.set_title(title, fontsize=9)
                ax.plot([31.5], [31.5], marker="^", color="cyan", markersize=6)
        used = 5 if name == "lidar_history" else 1 + len(CHANNELS[name])
        for c, ax in enumerate(axes[r]):
            ax.set_xticks([])
            ax.set_yticks([])
            if c >= used:
                ax.axis("off")
    fig.suptitle(
        "Each representation of one scene; grids: row 0 = 8 m ahead, column 0 = 8 m to the left; cyan = robot",
        fontsize=11,
    )
    fig.tight_layout(rect=(0, 0, 1, 0.98))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=80)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
