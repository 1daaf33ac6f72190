"""A reset's ``task_id`` reaches the simulator through every transform stack (the benchmark's fixed tasks).

Independent truth: the world file itself (``WorldSpec``): each environment's start, goal, pedestrians present
and geometry after a reset with ``task_id`` must be the file's task of that id, whatever wraps the env.
At eb738e6 TorchRL's ``TransformedEnv._reset`` dropped the undeclared key and every wrapped env drew random
tasks (this test failed for every observation and for ``tracks=True``).
"""

from __future__ import annotations

import pytest
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict

from dugmr import make_env
from dugmr.envs import observation_names
from dugmr.sim.worlds import WorldSpec
from dugmr.stages.evaluate import resolve_world_file

WORLD = "clinical.yaml"
SPEC = WorldSpec.load(resolve_world_file(WORLD))
STACKS = [(name, False) for name in observation_names()] + [("none", True)]


def _base(env):
    return getattr(env, "base_env", env)


def _check_tasks(env, ids: list[int], rows: list[int] | None = None) -> None:
    """Every env row in ``rows`` (default: all) holds world-file task ``ids[row]``."""
    s = _base(env).world_state()
    rows = list(range(len(ids))) if rows is None else rows
    presence = torch.tensor([[not g or SPEC.task_group[t] in g for g in SPEC.ped_groups] for t in ids])
    for i in rows:
        t = ids[i]
        torch.testing.assert_close(s["pose"][i], SPEC.tasks[t, :3], rtol=0, atol=0)  # a copy of the file's numbers
        torch.testing.assert_close(s["goal"][i], SPEC.tasks[t, 3:5], rtol=0, atol=0)
        assert s["ped_mask"][i].tolist() == presence[i].tolist(), f"row {i}: pedestrians of task {t}"
        assert s["segments"][i].shape == SPEC.segments.shape and torch.equal(s["segments"][i], SPEC.segments)
        assert int(s["task_id"][i]) == t


@pytest.mark.parametrize(("observation", "tracks"), STACKS, ids=[f"{o}{'+tracks' if t else ''}" for o, t in STACKS])
def test_reset_task_id_survives_the_transform_stack(observation: str, tracks: bool) -> None:
    env = make_env(2, observation=observation, tracks=tracks, world_file=WORLD, seed=0)
    for ids in ([5, 40], [5, 40], [89, 0]):  # the same request twice gives the same tasks
        td = env.reset(TensorDict({"task_id": torch.tensor(ids)}, batch_size=[2]))
        _check_tasks(env, ids)
        assert td["task_id"].tolist() == [-1, -1]  # the request is consumed: an auto-reset draws anew
        td.set("action", torch.zeros(2, 2))
        out = env.step(td)
        assert out["next", "truth", "task_id"].tolist() == ids  # what ran, as the step output records it


@pytest.mark.parametrize("observation", ["dugm", "lidar_history", "none"])
def test_partial_reset_keeps_the_other_env_and_takes_the_requested_task(observation: str) -> None:
    env = make_env(2, observation=observation, world_file=WORLD, seed=0)
    env.reset(TensorDict({"task_id": torch.tensor([5, 40])}, batch_size=[2]))
    env.reset(TensorDict({"task_id": torch.tensor([-1, 12]), "_reset": torch.tensor([[False], [True]])}, [2]))
    _check_tasks(env, [5, 12])


def test_training_stack_passes_task_id() -> None:
    """The nominal stage's env (observation + RewardSum + StepCounter + ExcludeTransform) passes it too."""
    from dugmr.stages.nominal_ppo import build_env

    cfg = OmegaConf.create(
        {
            "env": {"world_file": WORLD},
            "observation": {"name": "ogm"},
            "perception": None,
            "device": "cpu",
        }
    )
    env = build_env(cfg, num_envs=2, seed=0, exclude=["truth"])
    env.reset(TensorDict({"task_id": torch.tensor([3, 33])}, batch_size=[2]))
    _check_tasks(env, [3, 33])


def test_minus_one_draws_and_bad_ids_are_refused() -> None:
    env = make_env(3, observation="ogm", world_file=WORLD, seed=0)
    env.reset(TensorDict({"task_id": torch.tensor([-1, 7, -1])}, batch_size=[3]))
    _check_tasks(env, [0, 7, 0], rows=[1])
    with pytest.raises(ValueError, match=r"task_id \[90\] out of range.*0\.\.89"):
        env.reset(TensorDict({"task_id": torch.tensor([0, 90, 1])}, batch_size=[3]))
    proc = make_env(2, observation="ogm", seed=0)
    with pytest.raises(ValueError, match="procedural corridors have no tasks"):
        proc.reset(TensorDict({"task_id": torch.tensor([0, 1])}, batch_size=[2]))
    td = proc.reset(TensorDict({"task_id": torch.tensor([-1, -1])}, batch_size=[2]))
    td.set("action", torch.zeros(2, 2))
    assert proc.step(td)["next", "truth", "task_id"].tolist() == [-1, -1]
