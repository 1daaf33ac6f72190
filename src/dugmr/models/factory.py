"""TorchRL modules around the networks: the actor, the critic and the RVF, each reading ``observation``.

    actor   ProbabilisticActor: ActorNetwork -> loc, state-independent scale -> TanhNormal on [-1, 1]^2;
            random sampling while collecting, ``tanh(loc)`` under ``ExplorationType.DETERMINISTIC`` (evaluation)
    critic  ValueOperator: CriticNetwork -> ``state_value``
    rvf     TensorDictModule: RiskValueNetwork -> ``rvf_logit``
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch
from tensordict.nn import AddStateIndependentNormalScale, TensorDictModule
from torch import nn
from torchrl.data import Composite, TensorSpec
from torchrl.modules import ProbabilisticActor, TanhNormal, ValueOperator

from dugmr.models.config import GridScalarConfig, model_config
from dugmr.models.networks import ActorNetwork, ArrayKind, CriticNetwork, RiskValueNetwork

SCALARS_KEY = ("observation", "scalars")
LOGIT_KEY = "rvf_logit"  # what the RVF module writes: its logit (sigmoid -> uncalibrated risk score)


def observation_layout(observation_spec: Composite) -> tuple[ArrayKind, tuple[str, str], tuple[int, ...], int]:
    """(kind, array key, array event shape, scalar width) read from an env's observation spec."""
    obs = observation_spec["observation"]
    batch = len(observation_spec.shape)
    for kind, event in (("grid", 3), ("history", 2)):
        if kind in obs.keys():
            shape = tuple(obs[kind].shape[batch:])
            if len(shape) != event:
                raise ValueError(f"observation/{kind} has event shape {shape}; expected {event} dimensions")
            return kind, ("observation", kind), shape, int(obs["scalars"].shape[-1])  # type: ignore[return-value]
    raise ValueError(f"observation spec has neither 'grid' nor 'history': {list(obs.keys())}")


class _LocScale(nn.Module):
    """Actor network followed by a learned state-independent scale: ``(array, q) -> (loc, scale)``."""

    def __init__(self, net: ActorNetwork, action_dim: int, init_log_std: float) -> None:
        super().__init__()
        self.net = net
        self.scale = AddStateIndependentNormalScale(action_dim, scale_mapping="exp", init_value=init_log_std)

    def forward(self, array: torch.Tensor, scalars: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.scale(self.net(array, scalars))


def make_actor(
    observation_spec: Composite, action_spec: TensorSpec, cfg: GridScalarConfig | Mapping[str, Any] | None = None
) -> ProbabilisticActor:
    """The nominal (or recovery) policy as a TorchRL ``ProbabilisticActor`` with a ``TanhNormal``.

    The action is bounded in [-1, 1]^2 by the tanh; ``set_exploration_type(ExplorationType.DETERMINISTIC)``
    gives ``tanh(loc)``.
    """
    mcfg = model_config(cfg)
    kind, key, shape, q_dim = observation_layout(observation_spec)
    action_dim = int(action_spec.shape[-1])
    net = ActorNetwork(kind, shape, q_dim, action_dim, mcfg)
    module = TensorDictModule(_LocScale(net, action_dim, mcfg.init_log_std), [key, SCALARS_KEY], ["loc", "scale"])
    return ProbabilisticActor(
        module,
        in_keys=["loc", "scale"],
        spec=action_spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": -1.0, "high": 1.0},
        return_log_prob=True,
    )


def make_critic(
    observation_spec: Composite, cfg: GridScalarConfig | Mapping[str, Any] | None = None
) -> ValueOperator:
    """The state-value critic as a TorchRL ``ValueOperator`` writing ``state_value``."""
    mcfg = model_config(cfg)
    kind, key, shape, q_dim = observation_layout(observation_spec)
    return ValueOperator(CriticNetwork(kind, shape, q_dim, mcfg), in_keys=[key, SCALARS_KEY])


def make_rvf(observation_spec: Composite, cfg: GridScalarConfig | Mapping[str, Any] | None = None) -> TensorDictModule:
    """The RVF (risk stage) as a ``TensorDictModule`` writing ``rvf_logit`` [..., 1]."""
    mcfg = model_config(cfg)
    kind, key, shape, q_dim = observation_layout(observation_spec)
    return TensorDictModule(RiskValueNetwork(kind, shape, q_dim, mcfg), [key, SCALARS_KEY], [LOGIT_KEY])
