"""Batched 2-D navigation simulator: geometry, worlds, pedestrians, robot, LiDAR, planner, env."""
