"""Smoke test for the VMAS peer simulator (skipped when vmas is not installed)."""

from __future__ import annotations

import pytest

pytest.importorskip("vmas")

from dugmr.speed import vmas_peer  # noqa: E402


def test_run_vmas_returns_positive_rates() -> None:
    result = vmas_peer.run_vmas(num_envs=2, steps=3, warmup=1)
    assert result["env_steps_per_s"] > 0
    assert result["batched_steps_per_s"] > 0
    assert result["num_envs"] == 2
    assert result["num_segments"] == 50
    assert result["num_moving"] == 5
    assert result["lidar_rays"] == 360
    assert isinstance(result["vmas_version"], str) and result["vmas_version"]


def test_lidar_observation_has_360_rays_in_range() -> None:
    env = vmas_peer.make_vmas_env(num_envs=2)
    env.reset()
    obs = env.step(vmas_peer._RandomActions(env, 2)())[0]
    lidar = obs[0][:, -vmas_peer.LIDAR_RAYS :]
    assert lidar.shape == (2, 360)
    assert float(lidar.min()) >= 0.0
    assert float(lidar.max()) <= vmas_peer.LIDAR_RANGE
    # The robot starts 1 m from the corridor's end cap: walls must be seen,
    # and some rays run down the corridor to the 8 m range.
    assert float(lidar.min()) < 2.5
    assert float(lidar.max()) == pytest.approx(vmas_peer.LIDAR_RANGE)
