"""Networks of the grid-scalar template: actor, critic and RVF, independent instances (docs/training.md)."""

from dugmr.models.config import ConvConfig, GridScalarConfig, model_config
from dugmr.models.encoders import GridEncoder, HistoryEncoder, ScalarEncoder
from dugmr.models.factory import LOGIT_KEY, make_actor, make_critic, make_rvf, observation_layout
from dugmr.models.networks import (
    ActorNetwork,
    CriticNetwork,
    GridScalarNetwork,
    RiskValueNetwork,
    count_parameters,
)

__all__ = [
    "LOGIT_KEY",
    "ActorNetwork",
    "ConvConfig",
    "CriticNetwork",
    "GridEncoder",
    "GridScalarConfig",
    "GridScalarNetwork",
    "HistoryEncoder",
    "RiskValueNetwork",
    "ScalarEncoder",
    "count_parameters",
    "make_actor",
    "make_critic",
    "make_rvf",
    "model_config",
    "observation_layout",
]
