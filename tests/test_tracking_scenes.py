"""The scripted tracking situations: what each scene holds, and that scoring finds a working tracker good."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from dugmr.benchmark import tracking_scenes as ts


def test_groups_walk_0_4_to_0_6_m_apart():
    sc = ts.make_scene("groups", 2, 30, seed=0)
    d = np.linalg.norm(sc.pos[:, :, :, None] - sc.pos[:, :, None], axis=-1)
    d[:, :, np.arange(d.shape[2]), np.arange(d.shape[2])] = np.inf
    nn = d.min(-1)
    assert nn.min() > 0.38 and np.median(nn) < 0.62  # centre to centre, plus the gait sway


def test_a_crowd_has_20_to_60_people_in_view():
    sc = ts.make_scene("crowd", 2, 5, seed=0)
    gen = torch.Generator().manual_seed(0)
    pose = torch.zeros(2, 3, dtype=torch.float64)
    peds = torch.cat([torch.from_numpy(sc.pos[0]), torch.from_numpy(sc.radius)[..., None]], -1)
    _, hit = ts._scan(pose, peds, torch.from_numpy(sc.furniture), torch.full((2,), 0.01, dtype=torch.float64),
                      torch.zeros(2, dtype=torch.float64), gen)
    p = peds.shape[1]
    beams = torch.stack([(hit == j).sum(1) for j in range(p)], 1)
    in_view = (beams >= 3).sum(1)
    assert bool(((in_view >= 20) & (in_view <= 60)).all()), in_view


def test_stop_go_people_stand_and_turns_turn():
    sc = ts.make_scene("stop_go", 2, 200, seed=1)
    speed = np.linalg.norm(ts.truth_velocity(sc.pos), axis=-1)
    assert (speed < 0.05).mean() > 0.15 and (speed > 0.5).mean() > 0.3
    tr = ts.make_scene("turns", 2, 200, seed=1)
    w = ts.turn_rate(ts.truth_velocity(tr.pos))
    assert (w > math.radians(60)).mean() > 0.05


def test_unknown_scene_is_named():
    with pytest.raises(ValueError, match="scene='park'"):
        ts.make_scene("park", 1, 10, seed=0)


def test_the_default_tracker_follows_walkers_and_leaves_furniture_alone():
    row, cond = ts.score_scene(ts.make_scene("walk", 2, 60, seed=3), ts.tracker_config(None), seed=4)
    s = row.summary()
    assert s["recall"] > 0.85 and s["precision"] > 0.85 and 1.0 < s["nees_pos_mean"] < 4.0
    # an always-empty tracker (nothing is a pedestrian-sized cluster) finds no one
    none = ts.tracker_config({"clustering": {"min_points": 200}})
    assert ts.score_scene(ts.make_scene("walk", 2, 60, seed=3), none, seed=4)[0].summary()["recall"] == 0.0
