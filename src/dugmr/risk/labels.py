"""Finite-horizon collision labels (paper, Sec. Finite-Horizon RVF, Eq. risk-finite-horizon-return).

Indexing used everywhere in the risk stages: an episode of length ``T_e`` has observations o_0 .. o_{T_e - 1}
(the ones the policy acts on) and states s_0 .. s_{T_e}; ``c_u`` is the collision indicator of state s_u
(``c_0 = 0``: a reset state is collision-free). Step t's label is

    G_t = 1  iff  exists u in [t, min(t + H, T_e)] with c_u = 1,

so a collision reached by the action of step T_e - 1 (observed at s_{T_e}) makes steps t >= T_e - H positive:
exactly the last H observations (all of them when T_e <= H). A timeout is a terminal state with c = 0: it
is never positive by itself. The time to collision of step t is ``T_e - t`` steps (``-1`` for an episode
that does not end in a collision; in this simulator a collision always ends the episode).
"""

from __future__ import annotations

import torch


def finite_horizon_labels(collision: torch.Tensor, horizon: int) -> torch.Tensor:
    """G_t for t = 0 .. T - 1 from the state collision flags ``c_0 .. c_T`` (last dim ``T + 1``).

    General form of the definition: collisions may sit anywhere in the sequence (not only at its end).
    Works on any leading batch dims; returns bool ``[..., T]``.
    """
    c = collision.to(torch.bool)
    n = c.shape[-1] - 1
    if n < 0:
        raise ValueError("collision needs at least one state (c_0)")
    # running "any" over the window [t, t + H] through a reversed cumulative count of collisions
    counts = torch.flip(torch.cumsum(torch.flip(c.long(), [-1]), -1), [-1])  # counts[u] = sum_{v >= u} c_v
    t = torch.arange(n, device=c.device)
    end = torch.clamp(t + int(horizon) + 1, max=n + 1)  # exclusive end of [t, min(t + H, T)]
    tail = torch.cat([counts, torch.zeros((*c.shape[:-1], 1), dtype=counts.dtype, device=c.device)], -1)
    return (counts[..., :n] - tail[..., end]) > 0


def episode_labels(
    steps: torch.Tensor, length: torch.Tensor, collided: torch.Tensor, horizon: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """(label, time to collision) of step ``steps`` in episodes that end at ``length`` (collision or not).

    All arguments broadcast (one entry per stored step: its step index, its episode's length ``T_e`` and
    whether that episode ended in a collision). ``label = collided & (T_e - t <= H)``; ``ttc = T_e - t`` for
    collision episodes, else ``-1``. Equal to :func:`finite_horizon_labels` on an episode whose only
    collision is its terminal state (tests/test_rvf_labels.py).
    """
    steps, length = torch.as_tensor(steps).long(), torch.as_tensor(length).long()
    collided = torch.as_tensor(collided).bool()
    if bool(((steps < 0) | (steps >= length)).any()):
        raise ValueError("every step must lie in [0, T_e)")
    ttc = length - steps
    label = collided & (ttc <= int(horizon))
    return label, torch.where(collided, ttc, torch.full_like(ttc, -1))
