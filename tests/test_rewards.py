"""Each term of the nominal reward against hand-computed values from the paper's constants."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from dugmr import rewards
from dugmr.rewards import RewardConfig

CFG = RewardConfig()
DT = 0.1


def t(*xs):
    return torch.tensor(xs, dtype=torch.float64)


def test_paper_constants():
    paper = dict(
        progress=4.0,
        goal=60.0,
        collision=-100.0,
        timeout=-40.0,
        near=-0.125,
        near_range=1.2,
        near_anchor=0.101,
        close=-0.1,
        close_speed=0.22,
        reg_const=-0.04,
        reg_turn=-0.1,
        reg_turn_free=1.2,
        reg_slow=-0.02,
        reg_slow_speed=0.05,
        reg_dv=-0.05,
        reg_dv_scale=0.60,
        reg_dw=-0.05,
        reg_dw_scale=7.50,
    )
    assert dataclasses.asdict(CFG) == paper
    assert CFG.near_anchor == pytest.approx(0.19 - 0.089)
    assert rewards.NOMINAL_TERMS == ("progress", "goal", "collision", "timeout", "near", "close", "reg")


def test_progress():
    out = rewards.progress(t(2.0, 1.0, 3.0), t(1.9, 1.25, 3.0), CFG)
    assert out.tolist() == pytest.approx([0.4, -1.0, 0.0])


def test_terminal_terms():
    flags = torch.tensor([True, False])
    assert rewards.goal(flags, CFG).tolist() == [60.0, 0.0]
    assert rewards.collision(flags, CFG).tolist() == [-100.0, 0.0]
    assert rewards.timeout(flags, CFG).tolist() == [-40.0, 0.0]


@pytest.mark.parametrize(
    "c,expected",
    [
        (0.65, -0.125 * 0.55 / 1.099),  # = -0.06256
        (1.2, 0.0),
        (5.0, 0.0),
        (0.101, -0.125),
        (0.0, -0.125),
        (-0.3, -0.125),
        (1.2 - 0.5 * 1.099, -0.0625),
    ],
)
def test_near(c, expected):
    assert rewards.near(t(c), CFG).item() == pytest.approx(expected, abs=1e-12)


def test_near_example_is_about_half():
    assert rewards.near(t(0.65), CFG).item() == pytest.approx(-0.0625, abs=2e-4)


@pytest.mark.parametrize(
    "c0,c1,expected",
    [
        (1.0, 0.99, -0.1 * 0.01 / 0.022),
        (1.0, 1.01, 0.0),  # clearance grows: no penalty
        (1.0, 1.0, 0.0),
        (1.0, 0.978, -0.1),  # decrease of exactly v_max * dt
        (1.0, 0.5, -0.1),  # clipped
    ],
)
def test_close(c0, c1, expected):
    assert rewards.close(t(c0), t(c1), DT, CFG).item() == pytest.approx(expected, abs=1e-9)


def test_regularization_concrete_case():
    # v=0.03 (slow), w=2.0 (0.8 above the free band), dv=0.03, dw=0.5
    out = rewards.regularization(t(0.03, 2.0)[None], t(0.0, 1.5)[None], DT, CFG).item()
    exp = -0.04 - 0.1 * 0.8 - 0.02 - 0.05 * 0.03 / 0.06 - 0.05 * 0.5 / 0.75
    assert exp == pytest.approx(-0.198333, abs=1e-6)
    assert out == pytest.approx(exp, abs=1e-7)  # the slow indicator is float32


@pytest.mark.parametrize(
    "cmd,prev,expected",
    [
        ((0.2, 0.0), (0.2, 0.0), -0.04),  # cruising: constant term only
        ((0.2, -1.2), (0.2, -1.2), -0.04),  # |w| at the free band edge
        ((0.2, -2.2), (0.2, -2.2), -0.04 - 0.1),  # 1 rad/s above the band
        ((0.05, 0.0), (0.05, 0.0), -0.06),  # v <= 0.05 counts as slow
        ((0.0501, 0.0), (0.0501, 0.0), -0.04),
        ((0.22, 0.0), (0.16, 0.0), -0.04 - 0.05),  # largest feasible dv costs the weight
        ((0.2, 0.75), (0.2, 0.0), -0.04 - 0.05),  # largest feasible dw costs the weight
    ],
)
def test_regularization_terms(cmd, prev, expected):
    assert rewards.regularization(t(*cmd)[None], t(*prev)[None], DT, CFG).item() == pytest.approx(expected, abs=1e-9)


def test_regularization_float32_slow_threshold():
    out = rewards.regularization(torch.tensor([[0.05, 0.0]]), torch.tensor([[0.05, 0.0]]), DT, CFG)
    assert out.item() == pytest.approx(-0.06, abs=1e-6)


def test_custom_constants_are_used():
    cfg = RewardConfig(progress=2.0, goal=10.0, near=-1.0, near_range=2.0, near_anchor=0.0)
    assert rewards.progress(t(1.0), t(0.5), cfg).item() == 1.0
    assert rewards.goal(torch.tensor([True]), cfg).item() == 10.0
    assert rewards.near(t(1.0), cfg).item() == pytest.approx(-0.5)
