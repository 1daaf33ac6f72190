"""Blocks 1-2 of the grid-scalar template (paper, network-structure figure): the grid and scalar encoders.

Each encoder maps one part of the observation to a feature vector and accepts any number of leading batch
dimensions (a collector passes [B], a loss [minibatch], an advantage module [B, T]).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import torch
from torch import nn

Activation = Literal["relu", "elu", "tanh", "silu"]
_ACTIVATIONS: dict[str, type[nn.Module]] = {"relu": nn.ReLU, "elu": nn.ELU, "tanh": nn.Tanh, "silu": nn.SiLU}


def activation(name: str) -> nn.Module:
    """The activation module called ``name`` (relu, elu, tanh, silu)."""
    if name not in _ACTIVATIONS:
        raise ValueError(f"activation={name!r} is not one of {sorted(_ACTIVATIONS)}")
    return _ACTIVATIONS[name]()


def mlp(in_dim: int, sizes: Sequence[int], act: str) -> tuple[nn.Sequential, int]:
    """Linear layers of ``sizes``, each followed by ``act``; returns the module and its output width."""
    layers: list[nn.Module] = []
    for h in sizes:
        layers += [nn.Linear(in_dim, int(h)), activation(act)]
        in_dim = int(h)
    return nn.Sequential(*layers), in_dim


def _flatten_batch(x: torch.Tensor, event_dims: int) -> tuple[torch.Tensor, torch.Size]:
    batch = x.shape[: x.dim() - event_dims]
    return x.reshape(-1, *x.shape[x.dim() - event_dims :]), batch


class GridEncoder(nn.Module):
    """2-D CNN over the robot-centric grid [..., C, N, N] (float16 on input, cast to float32).

    Args:
        in_channels: grid channels (2 for OGM/DDGM/DDGM+FI/DUGM, 4 for OGM-V2).
        size: grid side N (64).
        channels, kernels, strides: one entry per conv layer; padding ``(k - s + 1) // 2`` makes a layer of
            stride s map N cells to N / s (for N divisible by s).
        out: width of the linear layer after flattening.
        act: activation name.
    """

    def __init__(
        self,
        in_channels: int,
        size: int,
        channels: Sequence[int],
        kernels: Sequence[int],
        strides: Sequence[int],
        out: int,
        act: str = "relu",
    ) -> None:
        super().__init__()
        if not (len(channels) == len(kernels) == len(strides)):
            raise ValueError("grid encoder: channels, kernels and strides need one entry per layer")
        layers: list[nn.Module] = []
        c = in_channels
        for ch, k, s in zip(channels, kernels, strides, strict=True):
            pad = max(0, (int(k) - int(s) + 1) // 2)
            layers += [nn.Conv2d(c, int(ch), int(k), stride=int(s), padding=pad), activation(act)]
            c = int(ch)
        self.conv = nn.Sequential(*layers)
        with torch.no_grad():
            flat = self.conv(torch.zeros(1, in_channels, size, size)).numel()
        self.head = nn.Sequential(nn.Flatten(), nn.Linear(flat, out), activation(act))
        self.in_channels, self.size, self.out_dim = in_channels, size, out

    # With gradients on (the PPO/RVF updates) the input goes channels-last: oneDNN's weight gradient of the
    # 4 x 4 / 4 patch convolution over [512, C, 64, 64] is 2-3x faster in that layout (a whole DUGM PPO
    # update 1.4-2x on a shared machine: docs/training.md, "Throughput"; scripts/bench_update.py). The
    # function is the same up to the order of float sums; inference (collection, evaluation, deployment)
    # keeps NCHW, which is as fast there.
    channels_last_backward: bool = True

    def forward(self, grid: torch.Tensor) -> torch.Tensor:
        x, batch = _flatten_batch(grid, 3)
        if self.channels_last_backward and torch.is_grad_enabled() and x.shape[0] > 1:
            x = x.to(torch.float32, memory_format=torch.channels_last)
        else:
            x = x.float()
        return self.head(self.conv(x)).reshape(*batch, self.out_dim)


class HistoryEncoder(nn.Module):
    """1-D CNN over beams for the LiDAR history [..., F, R] (F = 2 x frames channels, R beams).

    Padding is circular: beam 0 and beam R-1 are neighbours.
    """

    def __init__(
        self,
        in_channels: int,
        length: int,
        channels: Sequence[int],
        kernels: Sequence[int],
        strides: Sequence[int],
        out: int,
        act: str = "relu",
    ) -> None:
        super().__init__()
        if not (len(channels) == len(kernels) == len(strides)):
            raise ValueError("history encoder: channels, kernels and strides need one entry per layer")
        layers: list[nn.Module] = []
        c = in_channels
        for ch, k, s in zip(channels, kernels, strides, strict=True):
            pad = max(0, (int(k) - int(s) + 1) // 2)
            conv = nn.Conv1d(c, int(ch), int(k), stride=int(s), padding=pad, padding_mode="circular")
            layers += [conv, activation(act)]
            c = int(ch)
        self.conv = nn.Sequential(*layers)
        with torch.no_grad():
            flat = self.conv(torch.zeros(1, in_channels, length)).numel()
        self.head = nn.Sequential(nn.Flatten(), nn.Linear(flat, out), activation(act))
        self.in_channels, self.length, self.out_dim = in_channels, length, out

    def forward(self, history: torch.Tensor) -> torch.Tensor:
        x, batch = _flatten_batch(history, 2)
        return self.head(self.conv(x.float())).reshape(*batch, self.out_dim)


class ScalarEncoder(nn.Module):
    """MLP on the scalar state q_t [..., 4] (goal distance, goal bearing, previous v, previous w)."""

    def __init__(self, in_dim: int, hidden: Sequence[int], act: str = "relu") -> None:
        super().__init__()
        self.net, self.out_dim = mlp(in_dim, hidden, act)
        if not hidden:
            self.out_dim = in_dim

    def forward(self, scalars: torch.Tensor) -> torch.Tensor:
        return self.net(scalars.float())
