"""Finite-horizon labels (paper, Eq. risk-finite-horizon-return) against a brute-force reading of the definition:
the window's edges t + H (positive) and t + H + 1 (negative), timeouts, episodes shorter than H, collisions in
the middle of a sequence; and the per-step hash that splits episodes and draws negatives."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dugmr.risk.dataset import episode_split, hash_uniform
from dugmr.risk.labels import episode_labels, finite_horizon_labels


def brute(collision: list[bool], horizon: int) -> list[bool]:
    """G_t = 1 iff c_u = 1 for some u in [t, min(t + H, T)], states c_0 .. c_T, steps t = 0 .. T - 1."""
    big_t = len(collision) - 1
    return [any(collision[u] for u in range(t, min(t + horizon, big_t) + 1)) for t in range(big_t)]


def terminal(length: int, collided: bool) -> torch.Tensor:
    c = torch.zeros(length + 1, dtype=torch.bool)
    c[-1] = collided
    return c


def test_collision_at_the_window_edge_t_plus_h_is_positive_and_t_plus_h_plus_1_is_not():
    h, length = 40, 50  # collision observed at state 50
    g = finite_horizon_labels(terminal(length, True), h)
    assert g.shape == (length,)
    assert bool(g[length - h])  # t = 10: the collision is at u = t + H
    assert not bool(g[length - h - 1])  # t = 9: the collision is at u = t + H + 1
    assert g.tolist() == [t >= length - h for t in range(length)]
    assert int(g.sum()) == h  # exactly the last H observations


def test_timeout_is_never_positive():
    for length in (5, 40, 41, 300):
        assert not finite_horizon_labels(terminal(length, False), 40).any()
        label, ttc = episode_labels(torch.arange(length), length, False, 40)
        assert not label.any() and (ttc == -1).all()


@pytest.mark.parametrize("length", [1, 7, 39, 40])
def test_an_episode_shorter_than_the_horizon_is_all_positive_when_it_collides(length):
    assert finite_horizon_labels(terminal(length, True), 40).all()
    label, ttc = episode_labels(torch.arange(length), length, True, 40)
    assert label.all()
    assert ttc.tolist() == [length - t for t in range(length)]


def test_general_sequences_match_the_definition():
    rng = np.random.default_rng(0)
    for _ in range(200):
        n, h = int(rng.integers(1, 30)), int(rng.integers(0, 12))
        c = [False] + (rng.random(n) < 0.1).tolist()
        assert finite_horizon_labels(torch.tensor(c), h).tolist() == brute(c, h), (c, h)
    batch = torch.tensor(rng.random((4, 21)) < 0.1)
    batch[:, 0] = False
    want = [brute(row.tolist(), 5) for row in batch]
    assert finite_horizon_labels(batch, 5).tolist() == want


def test_episode_labels_equal_the_sequence_labels_for_terminal_collisions():
    for length in (1, 3, 40, 41, 42, 97):
        for collided in (False, True):
            for h in (1, 10, 40):
                label, ttc = episode_labels(torch.arange(length), length, collided, h)
                assert label.tolist() == brute(terminal(length, collided).tolist(), h)
                if collided:
                    assert ttc.tolist() == list(range(length, 0, -1))
    with pytest.raises(ValueError, match="T_e"):
        episode_labels(torch.tensor([5]), 5, True, 40)  # step 5 of a 5-step episode does not exist


def test_hash_draws_depend_only_on_seed_and_keys():
    ep = np.array([3, 1, 4, 1, 5, 9, 2, 6])
    st = np.array([0, 7, 2, 7, 1, 8, 2, 8])
    a = hash_uniform(7, ep, st)
    assert a[1] == a[3]  # same (episode, step), same draw, wherever it sits in the batch
    perm = np.array([7, 6, 5, 4, 3, 2, 1, 0])
    np.testing.assert_array_equal(hash_uniform(7, ep[perm], st[perm]), a[perm])
    assert not np.array_equal(hash_uniform(8, ep, st), a)
    u = hash_uniform(0, np.arange(20000), np.zeros(20000))
    assert ((u >= 0) & (u < 1)).all() and abs(u.mean() - 0.5) < 0.01 and abs((u < 0.1).mean() - 0.1) < 0.01
    split = episode_split(np.arange(20000), seed=3, val_fraction=0.2)
    assert abs(float(split.float().mean()) - 0.2) < 0.01
    assert torch.equal(episode_split(np.arange(20000)[::-1].copy(), 3, 0.2), split.flip(0))
