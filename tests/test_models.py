"""The grid-scalar networks: shapes for every observation layout, bounded actions, deterministic mode,
independent instances, float16 input, the config file equal to the dataclass defaults."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import torch
import yaml
from tensordict import TensorDict
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs.utils import ExplorationType, set_exploration_type

from dugmr.config import ConfigError
from dugmr.models import (
    GridScalarConfig,
    GridScalarNetwork,
    count_parameters,
    make_actor,
    make_critic,
    make_rvf,
    model_config,
    observation_layout,
)

CONF = Path(__file__).resolve().parents[1] / "conf"
LAYOUTS = {"grid2": ("grid", (2, 64, 64)), "grid4": ("grid", (4, 64, 64)), "history": ("history", (8, 360))}


def _spec(kind: str, shape: tuple[int, ...], b: int = 3) -> Composite:
    return Composite(
        observation=Composite(
            {kind: Bounded(0.0, 1.0, shape=(b, *shape), dtype=torch.float16), "scalars": Unbounded(shape=(b, 4))},
            shape=(b,),
        ),
        shape=(b,),
    )


def _obs(kind: str, shape: tuple[int, ...], batch: tuple[int, ...], seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    arr = (torch.rand(*batch, *shape, generator=g) < 0.2).to(torch.float16)
    q = torch.rand(*batch, 4, generator=g) * 2 - 1
    return TensorDict({"observation": {kind: arr, "scalars": q}}, batch_size=batch)


ACTION = Bounded(-1.0, 1.0, shape=(3, 2))


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
@pytest.mark.parametrize("batch", [(3,), (2, 5)])
def test_heads_have_the_right_shapes(layout, batch):
    kind, shape = LAYOUTS[layout]
    spec = _spec(kind, shape)
    td = _obs(kind, shape, batch)
    make_actor(spec, ACTION)(td)
    make_critic(spec)(td)
    make_rvf(spec)(td)
    assert td["action"].shape == (*batch, 2)
    assert td["state_value"].shape == (*batch, 1)
    assert td["rvf_logit"].shape == (*batch, 1)
    assert td["action_log_prob"].shape == batch
    assert td["state_value"].dtype == torch.float32  # float16 grid cast inside the encoder


def test_actions_are_bounded_and_deterministic_mode_is_tanh_of_the_mean():
    spec = _spec("grid", (2, 64, 64))
    actor = make_actor(spec, ACTION, {"head_init_scale": 5.0, "init_log_std": 1.5})
    td = _obs("grid", (2, 64, 64), (256,))
    with set_exploration_type(ExplorationType.RANDOM):  # what the collector uses
        actor(td)
    assert td["action"].abs().max() <= 1.0
    assert td["action"].std() > 0.1  # wide distribution: the bound is what keeps it inside
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        a1 = actor(td.clone())["action"]
        a2 = actor(td.clone())["action"]
    torch.testing.assert_close(a1, a2)
    torch.testing.assert_close(a1, torch.tanh(td["loc"]))


def test_networks_share_no_parameters():
    spec = _spec("grid", (2, 64, 64))
    nets = [make_actor(spec, ACTION), make_critic(spec), make_rvf(spec)]
    ptrs = [{p.data_ptr() for p in n.parameters()} for n in nets]
    assert not (ptrs[0] & ptrs[1]) and not (ptrs[0] & ptrs[2]) and not (ptrs[1] & ptrs[2])
    # changing the critic leaves the actor untouched
    before = [p.clone() for p in nets[0].parameters()]
    with torch.no_grad():
        for p in nets[1].parameters():
            p.add_(1.0)
    assert all(torch.equal(a, b) for a, b in zip(before, nets[0].parameters(), strict=True))


def test_leading_batch_dims_are_independent():
    kind, shape = LAYOUTS["grid2"]
    net = GridScalarNetwork(kind, shape, 4, 1, GridScalarConfig())
    td = _obs(kind, shape, (2, 3))
    out = net(td["observation", "grid"], td["observation", "scalars"])
    flat = net(td["observation", "grid"].reshape(6, *shape), td["observation", "scalars"].reshape(6, 4))
    torch.testing.assert_close(out.reshape(6, 1), flat)


def test_history_encoder_is_circular_in_the_beam_angle():
    """Rotating the scan by whole conv strides rotates the features: no edge at beam 0 / 359."""
    from dugmr.models.encoders import HistoryEncoder

    enc = HistoryEncoder(8, 360, (4,), (7,), (3,), 16)
    x = torch.rand(1, 8, 360)
    y1 = enc.conv(x)
    y2 = enc.conv(torch.roll(x, 3, dims=-1))
    torch.testing.assert_close(torch.roll(y1, 1, dims=-1), y2)


def test_observation_layout_reads_the_env_spec():
    kind, key, shape, q = observation_layout(_spec("history", (8, 360)))
    assert (kind, key, shape, q) == ("history", ("observation", "history"), (8, 360), 4)
    with pytest.raises(ValueError, match="neither"):
        observation_layout(Composite(observation=Composite(scalars=Unbounded(shape=(4,)))))


def test_model_config_validates_names():
    with pytest.raises(ConfigError, match="trunkk"):
        model_config({"trunkk": [64]})
    with pytest.raises(ValueError, match="activation"):
        GridScalarNetwork("grid", (2, 64, 64), 4, 1, model_config({"activation": "nope"}))


def _tuples_to_lists(x):
    if isinstance(x, dict):
        return {k: _tuples_to_lists(v) for k, v in x.items()}
    if isinstance(x, (tuple, list)):
        return [_tuples_to_lists(v) for v in x]
    return x


def test_model_yaml_equals_dataclass_defaults():
    on_disk = yaml.safe_load((CONF / "model" / "grid_scalar.yaml").read_text())
    on_disk.pop("name")
    assert on_disk == _tuples_to_lists(dataclasses.asdict(GridScalarConfig()))


def test_default_network_is_small():
    """The speed floor (docs/training.md) assumes networks of this size."""
    spec = _spec("grid", (2, 64, 64))
    assert count_parameters(make_actor(spec, ACTION)) < 200_000
    assert count_parameters(make_critic(spec)) < 200_000
