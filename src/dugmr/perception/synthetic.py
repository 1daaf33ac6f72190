"""Synthetic LiDAR scans of hand-placed circles and walls, for tests and examples of the tracker.

The same ray caster as the simulator (:func:`dugmr.sim.geometry.raycast_torch`), without the simulator: a
scene is a list of circles (pedestrians or round furniture) and wall segments in the odometry frame, and a
robot pose.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from dugmr.sim import geometry


def scan_of(
    pose: Sequence[float],
    circles: Sequence[Sequence[float]] = (),
    segments: Sequence[Sequence[float]] = (),
    num_beams: int = 360,
    range_max: float = 8.0,
    noise_std: float = 0.0,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """One scan [R] (float32, ``inf`` where nothing is within ``range_max``) from ``pose`` = (x, y, yaw).

    Args:
        pose: robot pose in the odometry frame.
        circles: (x, y, radius) of each circle.
        segments: (x1, y1, x2, y2) of each wall.
        num_beams: R; beam i at ``yaw + 2 pi i / R``.
        range_max: returns beyond this read ``inf``.
        noise_std: Gaussian range noise (m).
        generator: for the noise.
    """
    p = torch.tensor([list(pose)], dtype=torch.float64)
    circ = torch.tensor([list(c) for c in circles], dtype=torch.float64).reshape(1, -1, 3)
    segs = torch.tensor([list(s) for s in segments], dtype=torch.float64).reshape(1, -1, 4)
    angles = geometry.beam_angles(p[:, 2], num_beams)
    r = geometry.raycast_torch(
        p[:, :2], angles, segs, torch.ones(segs.shape[:2], dtype=torch.bool), circ,
        torch.ones(circ.shape[:2], dtype=torch.bool), range_max,
    )[0]
    if noise_std > 0:
        r = r + noise_std * torch.randn(r.shape, generator=generator, dtype=torch.float64)
    return r.to(torch.float32)


def odom_of(pose: Sequence[float]) -> torch.Tensor:
    """Odometry [5] (x, y, yaw, v, w) for a pose, with zero velocities (the tracker reads only the pose)."""
    return torch.tensor([*pose, 0.0, 0.0], dtype=torch.float32)
