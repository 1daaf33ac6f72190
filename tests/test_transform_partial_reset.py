"""Stateful observation transforms at a partial reset: the environments that are not reset lose nothing.

Independent truth: the scans themselves. With 2 envs stepped 5 times, then env 0 reset alone and one more
step, env 1's LiDAR history must hold its last four scans in order (steps 3, 4, 5, 6), not [4, 5, 5, 6] (a
frame appended by the reset, the bug of eb738e6), and env 0's must hold four copies of its fresh scan and
then the new one. The same check runs for every observation: an env not reset must see exactly what a
twin env that was never partially reset sees.
"""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from dugmr import make_env
from dugmr.envs import observation_names


def _frames(td: TensorDict, env: int) -> torch.Tensor:
    """Env ``env``'s history as [K, R] normalised ranges (the even channels)."""
    return td["observation", "history"][env, 0::2].float()


def _norm_scan(td: TensorDict, env: int, range_max: float) -> torch.Tensor:
    scan = td["scan"][env]
    return torch.where(torch.isfinite(scan), scan / range_max, torch.ones_like(scan)).clamp(0, 1)


def test_lidar_history_keeps_the_other_envs_frames_in_order():
    env = make_env(2, observation="lidar_history", seed=0)
    rmax = env.base_env.cfg.lidar.range_max
    td = env.reset()
    scans = {0: [], 1: []}
    action = torch.tensor([[0.5, 0.3], [0.8, -0.2]])
    for _ in range(5):
        td["action"] = action
        td = env.step(td)["next"]
        for e in (0, 1):
            scans[e].append(_norm_scan(td, e, rmax))
    reset = env.reset(td.clone().set("_reset", torch.tensor([[True], [False]])))
    fresh0 = _norm_scan(reset, 0, rmax)
    td = td.clone()
    td["observation", "history"][0] = reset["observation", "history"][0]  # what a collector merges
    td["action"] = action
    td = env.step(td)["next"]
    s6 = _norm_scan(td, 1, rmax)
    # float16 storage: 3 decimal digits of a value in [0, 1]
    tol = dict(rtol=0, atol=1e-3)
    torch.testing.assert_close(_frames(td, 1), torch.stack([scans[1][2], scans[1][3], scans[1][4], s6]), **tol)
    expect0 = torch.stack([fresh0, fresh0, fresh0, _norm_scan(td, 0, rmax)])
    torch.testing.assert_close(_frames(td, 0), expect0, **tol)


@pytest.mark.parametrize("observation", [o for o in observation_names() if o != "none"])
def test_a_partial_reset_does_not_change_the_other_envs_observation(observation):
    """Env 1 of a batch whose env 0 is reset sees, one step later, what env 1 of a twin batch that was never
    partially reset sees. Noise-free LiDAR makes env 1's scans independent of the generator draws that env
    0's reset makes, so the two env 1s are the same simulation; the same code runs twice: same bits."""
    quiet = {"lidar": {"noise_std": [0.0, 0.0], "dropout": [0.0, 0.0]}}
    action = torch.tensor([[0.4, 0.2], [0.6, -0.1]])
    key = ("observation", "history") if observation == "lidar_history" else ("observation", "grid")
    outs = []
    for partial in (True, False):
        env = make_env(2, observation=observation, seed=3, config=quiet)
        td = env.reset()
        for _ in range(4):
            td["action"] = action
            td = env.step(td)["next"]
        if partial:
            r = env.reset(td.clone().set("_reset", torch.tensor([[True], [False]])))
            td = td.clone()
            td[key][0] = r[key][0]
        for _ in range(2):
            td["action"] = action
            td = env.step(td)["next"]
        outs.append(td[key][1].clone())
    torch.testing.assert_close(outs[0], outs[1], rtol=0, atol=0)
