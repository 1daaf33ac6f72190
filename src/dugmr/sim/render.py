"""Top-down RGB rendering of one environment (Pillow, no display needed) and GIF writing.

Drawn: walls and box edges (black), static circles (grey), pedestrians (orange discs with velocity arrows),
the planner's path (light blue), the local goal (blue), the goal (green), LiDAR endpoints (red dots) and
the robot (dark blue disc with a heading tick).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from PIL import Image, ImageDraw

from dugmr.sim.config import EnvConfig
from dugmr.sim.planner import planned_path


def render_state(
    state: dict[str, torch.Tensor],
    obs: dict[str, torch.Tensor],
    index: int,
    cfg: EnvConfig,
    size: int = 480,
    extent: float | None = None,
    robot_frame: bool = False,
) -> np.ndarray:
    """RGB uint8 array [size, size, 3].

    World view (default): centred on the world, ``extent`` m wide (else fitted), x to the right. Robot view
    (``robot_frame=True``): centred on the robot with its heading up and its left to the left, the layout
    of the observation grids (``extent`` defaults to their 16 m).
    """
    seg = state["segments"][index][state["seg_mask"][index]].cpu()
    pose0 = state["pose"][index].cpu().tolist()
    if robot_frame:
        c0, s0 = float(np.cos(pose0[2])), float(np.sin(pose0[2]))
        centre = torch.zeros(2)
        span = float(extent or 16.0)
    else:
        pts = torch.cat([seg[:, :2], seg[:, 2:]], dim=0) if seg.numel() else torch.zeros(1, 2)
        lo, hi = pts.min(0).values, pts.max(0).values
        centre = (lo + hi) / 2
        span = float(extent or (hi - lo).max().item() + 1.0)
    scale = size / span

    def px(x: float, y: float) -> tuple[float, float]:
        if robot_frame:  # robot frame (xr forward, yr left) drawn as (X, Y) = (-yr, xr)
            dx, dy = x - pose0[0], y - pose0[1]
            xr, yr = c0 * dx + s0 * dy, -s0 * dx + c0 * dy
            x, y = -yr, xr
        return ((x - float(centre[0])) * scale + size / 2, size / 2 - (y - float(centre[1])) * scale)

    img = Image.new("RGB", (size, size), (255, 255, 255))
    draw = ImageDraw.Draw(img)
    path = planned_path(state, index, cfg.planner)
    if len(path) > 1:
        draw.line([px(*p) for p in path], fill=(170, 200, 240), width=3)
    for x1, y1, x2, y2 in seg.tolist():
        draw.line([px(x1, y1), px(x2, y2)], fill=(0, 0, 0), width=2)
    circ = state["circles"][index][state["circ_mask"][index]].cpu()
    for x, y, r in circ.tolist():
        _disc(draw, px(x, y), r * scale, (140, 140, 140))
    pose = state["pose"][index].cpu().tolist()
    scan = obs["scan"][index].cpu()
    ang = pose[2] + torch.arange(scan.numel()) * (2 * torch.pi / scan.numel())
    ok = torch.isfinite(scan)
    ex = pose[0] + scan[ok] * torch.cos(ang[ok])
    ey = pose[1] + scan[ok] * torch.sin(ang[ok])
    for x, y in zip(ex.tolist(), ey.tolist(), strict=True):
        cx, cy = px(x, y)
        draw.rectangle([cx - 1, cy - 1, cx + 1, cy + 1], fill=(220, 30, 30))
    mask = state["ped_mask"][index].cpu()
    for (x, y), (vx, vy), r in zip(
        state["ped_pos"][index][mask].tolist(),
        state["ped_vel"][index][mask].tolist(),
        state["ped_radius"][index][mask].tolist(),
        strict=True,
    ):
        _disc(draw, px(x, y), r * scale, (245, 150, 40))
        draw.line([px(x, y), px(x + vx, y + vy)], fill=(120, 60, 0), width=2)
    gx, gy = state["goal"][index].tolist()
    _disc(draw, px(gx, gy), cfg.goal_tolerance * scale, (40, 180, 60))
    lx, ly = state["local_goal_w"][index].tolist()
    _disc(draw, px(lx, ly), 0.08 * scale, (30, 80, 230))
    _disc(draw, px(pose[0], pose[1]), max(cfg.robot.radius * scale, 3), (20, 30, 120))
    hx, hy = pose[0] + 0.3 * np.cos(pose[2]), pose[1] + 0.3 * np.sin(pose[2])
    draw.line([px(pose[0], pose[1]), px(hx, hy)], fill=(20, 30, 120), width=2)
    return np.asarray(img, dtype=np.uint8)


def _disc(draw: ImageDraw.ImageDraw, c: tuple[float, float], r: float, fill: tuple[int, int, int]) -> None:
    draw.ellipse([c[0] - r, c[1] - r, c[0] + r, c[1] + r], fill=fill)


def write_gif(frames: Sequence[np.ndarray], path: str | Path, fps: int = 10) -> Path:
    """Write RGB frames to an animated GIF (atomically: temp file, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    images = [Image.fromarray(f) for f in frames]
    tmp = path.with_suffix(".tmp.gif")
    images[0].save(tmp, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    tmp.replace(path)
    return path
