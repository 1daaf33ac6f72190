"""The gymnasium view of the navigation env (``gymnasium.make("dugmr/Corridor-v0")``)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")
pytest.importorskip("dugmr.sim.gym")

import dugmr  # noqa: E402,F401  (registers the env)


@pytest.fixture
def env():
    e = gym.make("dugmr/Corridor-v0", render_mode="rgb_array")
    yield e
    e.close()


def test_registered():
    assert "dugmr/Corridor-v0" in gym.registry


def test_env_checker(env):
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env.unwrapped, skip_render_check=False)


def test_reset_step_contract(env):
    obs, info = env.reset(seed=3)
    assert set(obs) == {"scan", "odom", "local_goal", "final_goal", "prev_command"}
    assert env.observation_space.contains(obs)
    assert obs["scan"].shape == (360,) and obs["scan"].dtype == np.float32
    assert "clearance" in info
    obs, reward, terminated, truncated, info = env.step(np.zeros(2, dtype=np.float32))
    assert env.observation_space.contains(obs)
    assert isinstance(reward, float) and isinstance(terminated, bool) and isinstance(truncated, bool)
    assert set(info["reward_terms"]) == {"progress", "goal", "collision", "timeout", "near", "close", "reg"}
    assert reward == pytest.approx(sum(info["reward_terms"].values()), abs=1e-5)
    # ground truth stays out of observations and info
    assert not any("ped" in k or "truth" in k for k in list(obs) + list(info))


def test_seeded_reset_is_deterministic(env):
    a, _ = env.reset(seed=11)
    b, _ = env.reset(seed=11)
    c, _ = env.reset(seed=12)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    assert not np.array_equal(a["odom"], c["odom"])


def test_render_returns_rgb(env):
    env.reset(seed=0)
    img = env.render()
    assert isinstance(img, np.ndarray) and img.dtype == np.uint8
    assert img.ndim == 3 and img.shape[2] == 3 and img.shape[0] > 16
    assert img.min() < 128 and img.max() == 255


def test_config_passthrough():
    e = gym.make("dugmr/Corridor-v0", config={"max_steps": 2, "lidar": {"num_beams": 90}})
    obs, _ = e.reset(seed=0)
    assert obs["scan"].shape == (90,)
    truncated = False
    for _ in range(2):
        _, _, terminated, truncated, info = e.step(np.array([-1.0, 0.0], dtype=np.float32))
    assert truncated or terminated
    e.close()
