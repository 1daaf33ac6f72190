"""The grid-scalar template (paper, network-structure figure) and the three networks built on it.

    grid / history ──► block 1: grid encoder (2-D CNN; 1-D CNN over beams for the LiDAR history) ─┐
    scalars q_t    ──► block 2: scalar encoder (MLP) ─────────────────────────────────────────────┤
                       block 3: fusion (linear on the concatenation) ◄─────────────────────────────┘
                       block 4: trunk (MLP) ──► head (linear)

Every network (actor, critic, RVF) is its own :class:`GridScalarNetwork`; nothing is shared (paper: "each
network has an independent instance of blocks 1-4 and its corresponding output heads").
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import nn

from dugmr.models.config import GridScalarConfig
from dugmr.models.encoders import GridEncoder, HistoryEncoder, ScalarEncoder, activation, mlp

ArrayKind = Literal["grid", "history"]


class GridScalarNetwork(nn.Module):
    """Blocks 1-4 and a linear head: ``(array, scalars) -> [..., out_dim]``.

    Args:
        kind: ``"grid"`` for ``("observation", "grid")`` [..., C, N, N], ``"history"`` for
            ``("observation", "history")`` [..., F, R].
        array_shape: the array's event shape, (C, N, N) or (F, R).
        scalar_dim: width of q_t (4).
        out_dim: head width (2 for the actor's location, 1 for a value or a logit).
        cfg: sizes.

    Examples:
        >>> net = GridScalarNetwork("grid", (2, 64, 64), 4, 1, GridScalarConfig())
        >>> net(torch.zeros(3, 2, 64, 64, dtype=torch.float16), torch.zeros(3, 4)).shape
        torch.Size([3, 1])
    """

    def __init__(
        self, kind: ArrayKind, array_shape: tuple[int, ...], scalar_dim: int, out_dim: int, cfg: GridScalarConfig
    ) -> None:
        super().__init__()
        act = cfg.activation
        if kind == "grid":
            c, n, n2 = array_shape
            if n != n2:
                raise ValueError(f"grid must be square, got {array_shape}")
            g = cfg.grid
            self.grid_encoder: nn.Module = GridEncoder(c, n, g.channels, g.kernels, g.strides, g.out, act)
        elif kind == "history":
            f, r = array_shape
            h = cfg.history
            self.grid_encoder = HistoryEncoder(f, r, h.channels, h.kernels, h.strides, h.out, act)
        else:
            raise ValueError(f"kind={kind!r}; expected 'grid' or 'history'")
        self.scalar_encoder = ScalarEncoder(scalar_dim, cfg.scalar, act)
        width = self.grid_encoder.out_dim + self.scalar_encoder.out_dim
        self.fusion = nn.Sequential(nn.Linear(width, cfg.fusion), activation(act))
        self.trunk, trunk_out = mlp(cfg.fusion, cfg.trunk, act)
        self.head = nn.Linear(trunk_out, out_dim)
        with torch.no_grad():
            self.head.weight.mul_(cfg.head_init_scale)
            self.head.bias.zero_()
        self.kind, self.array_shape, self.out_dim = kind, tuple(array_shape), out_dim

    def features(self, array: torch.Tensor, scalars: torch.Tensor) -> torch.Tensor:
        """Output of block 4 (the trunk) [..., trunk width]."""
        z = torch.cat([self.grid_encoder(array), self.scalar_encoder(scalars)], dim=-1)
        return self.trunk(self.fusion(z))

    def forward(self, array: torch.Tensor, scalars: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(array, scalars))


class ActorNetwork(GridScalarNetwork):
    """Policy network: the pre-tanh location of the Gaussian over a in [-1, 1]^2 (out_dim = action dim)."""


class CriticNetwork(GridScalarNetwork):
    """State-value network V(o) (out_dim = 1)."""

    def __init__(self, kind: ArrayKind, array_shape: tuple[int, ...], scalar_dim: int, cfg: GridScalarConfig):
        super().__init__(kind, array_shape, scalar_dim, 1, cfg)


class RiskValueNetwork(GridScalarNetwork):
    """Finite-horizon risk value function (RVF) for the risk stage: one logit of P(collision within H | o).

    The sigmoid of its output is the risk; training with a logit keeps the loss numerically stable
    (``BCEWithLogits``).
    """

    def __init__(self, kind: ArrayKind, array_shape: tuple[int, ...], scalar_dim: int, cfg: GridScalarConfig):
        super().__init__(kind, array_shape, scalar_dim, 1, cfg)


def count_parameters(module: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)
