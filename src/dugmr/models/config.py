"""Sizes of the grid-scalar networks (``conf/model/grid_scalar.yaml`` mirrors these defaults)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from dugmr.config import from_dict


@dataclass(frozen=True)
class ConvConfig:
    """One CNN: per-layer output channels, kernel sizes and strides, then a linear layer of width ``out``."""

    channels: tuple[int, ...] = (16, 32, 32)
    kernels: tuple[int, ...] = (4, 3, 3)
    strides: tuple[int, ...] = (4, 2, 2)
    out: int = 128


@dataclass(frozen=True)
class GridScalarConfig:
    """Blocks 1-4 of the paper's template and the heads' initialisation.

    Attributes:
        grid: block 1 for grid observations (2-D CNN over [C, 64, 64]).
        history: block 1 for the LiDAR history (1-D CNN over [8, 360], circular in the beam angle).
        scalar: block 2, hidden widths of the MLP on q_t.
        fusion: block 3, width of the linear layer on [grid features, scalar features].
        trunk: block 4, hidden widths of the MLP after fusion.
        activation: relu, elu, tanh or silu.
        init_log_std: the actor's initial state-independent log standard deviation (pre-tanh).
        head_init_scale: the output layers' weights are scaled by this at initialisation (small policy
            outputs at the start keep the tanh away from saturation).
    """

    grid: ConvConfig = field(default_factory=ConvConfig)
    history: ConvConfig = field(default_factory=lambda: ConvConfig((16, 32, 32), (7, 5, 3), (3, 2, 2), 128))
    scalar: tuple[int, ...] = (32,)
    fusion: int = 128
    trunk: tuple[int, ...] = (128,)
    activation: str = "relu"
    init_log_std: float = -0.5
    head_init_scale: float = 0.01


def model_config(data: GridScalarConfig | Mapping[str, Any] | None) -> GridScalarConfig:
    """A validated :class:`GridScalarConfig` from a mapping (a Hydra ``model`` node); ``name`` is ignored."""
    if isinstance(data, GridScalarConfig):
        return data
    if hasattr(data, "_metadata"):  # an OmegaConf node: plain containers for the type checks
        from omegaconf import OmegaConf

        data = OmegaConf.to_container(data, resolve=True)  # type: ignore[assignment]
    fields = {k: v for k, v in dict(data or {}).items() if k not in ("name", "_target_")}
    return from_dict(GridScalarConfig, fields, prefix="model.")
