"""Action scaling, rate limits and unicycle kinematics of the robot."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dugmr.sim.config import RobotConfig
from dugmr.sim.robot import action_to_command, command_to_action, integrate, rate_limit

CFG = RobotConfig()
DT = 0.1


@pytest.mark.parametrize(
    "action,expected",
    [
        ((-1.0, 0.0), (0.0, 0.0)),
        ((1.0, 0.0), (0.22, 0.0)),
        ((0.0, 1.0), (0.11, 2.84)),
        ((0.0, -1.0), (0.11, -2.84)),
        ((0.5, 0.25), (0.165, 0.71)),
        ((5.0, -7.0), (0.22, -2.84)),  # clipped
        ((-3.0, 2.0), (0.0, 2.84)),
    ],
)
def test_action_to_command(action, expected):
    cmd = action_to_command(torch.tensor([action]), CFG)
    assert cmd.shape == (1, 2)
    assert cmd[0, 0].item() == pytest.approx(expected[0], abs=1e-6)
    assert cmd[0, 1].item() == pytest.approx(expected[1], abs=1e-6)


def test_action_batch_shape():
    assert action_to_command(torch.zeros(4, 7, 2), CFG).shape == (4, 7, 2)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_action_raises(bad):
    a = torch.zeros(3, 2)
    a[1, 0] = bad
    with pytest.raises(ValueError, match="finite"):
        action_to_command(a, CFG)


@settings(max_examples=50, deadline=None)
@given(st.floats(-1, 1), st.floats(-1, 1))
def test_command_to_action_inverts(av, aw):
    a = torch.tensor([[av, aw]], dtype=torch.float64)
    back = command_to_action(action_to_command(a, CFG), CFG)
    torch.testing.assert_close(back, a, atol=1e-9, rtol=0)


def test_rate_limit_caps_change_per_step():
    prev = torch.zeros(1, 2)
    out = rate_limit(torch.tensor([[0.22, 2.84]]), prev, CFG, DT)
    torch.testing.assert_close(out, torch.tensor([[0.06, 0.75]]))
    out = rate_limit(torch.tensor([[0.0, -2.84]]), torch.tensor([[0.22, 2.84]]), CFG, DT)
    torch.testing.assert_close(out, torch.tensor([[0.16, 2.09]]))
    # a request within the limits is executed as is
    req = torch.tensor([[0.05, -0.5]])
    torch.testing.assert_close(rate_limit(req, prev, CFG, DT), req)


def test_rate_limit_reaches_target_in_ceil_steps():
    prev, target = torch.zeros(1, 2), torch.tensor([[0.22, 2.84]])
    vs, ws = [], []
    for _ in range(5):
        prev = rate_limit(target, prev, CFG, DT)
        vs.append(prev[0, 0].item())
        ws.append(prev[0, 1].item())
    assert vs == pytest.approx([0.06, 0.12, 0.18, 0.22, 0.22], abs=1e-6)  # ceil(0.22 / 0.06) = 4
    assert ws == pytest.approx([0.75, 1.5, 2.25, 2.84, 2.84], abs=1e-5)  # ceil(2.84 / 0.75) = 4


@settings(max_examples=50, deadline=None)
@given(st.floats(-1, 1), st.floats(-1, 1), st.floats(0, 0.22), st.floats(-2.84, 2.84))
def test_rate_limit_property(av, aw, pv, pw):
    prev = torch.tensor([[pv, pw]], dtype=torch.float64)
    req = action_to_command(torch.tensor([[av, aw]], dtype=torch.float64), CFG)
    out = rate_limit(req, prev, CFG, DT)
    assert abs(out[0, 0] - pv) <= CFG.acc_v * DT + 1e-12
    assert abs(out[0, 1] - pw) <= CFG.acc_w * DT + 1e-12
    # moves towards the request, never past it
    for j in range(2):
        lo, hi = sorted([prev[0, j].item(), req[0, j].item()])
        assert lo - 1e-12 <= out[0, j].item() <= hi + 1e-12


def _yaw_close(a, b, tol):
    return abs(math.remainder(a - b, 2 * math.pi)) < tol


def test_integrate_straight_line():
    pose = torch.tensor([[1.0, 2.0, math.pi / 4]], dtype=torch.float64)
    out = integrate(pose, torch.tensor([[0.2, 0.0]], dtype=torch.float64), 0.5)
    exp = [1.0 + 0.1 / math.sqrt(2), 2.0 + 0.1 / math.sqrt(2), math.pi / 4]
    assert out[0].tolist() == pytest.approx(exp, abs=1e-12)


def test_integrate_pure_rotation():
    pose = torch.tensor([[1.0, -1.0, 3.0]], dtype=torch.float64)
    out = integrate(pose, torch.tensor([[0.0, 2.0]], dtype=torch.float64), 0.1)
    assert out[0, :2].tolist() == pytest.approx([1.0, -1.0], abs=1e-12)
    assert _yaw_close(out[0, 2].item(), 3.2, 1e-12)
    assert -math.pi <= out[0, 2].item() < math.pi  # 3.2 wrapped


def test_integrate_quarter_circle():
    zero = torch.zeros(1, 3, dtype=torch.float64)
    out = integrate(zero, torch.tensor([[1.0, math.pi / 2]], dtype=torch.float64), 1.0)
    assert out[0].tolist() == pytest.approx([2 / math.pi, 2 / math.pi, math.pi / 2], abs=1e-12)
    # and clockwise: mirror image
    out = integrate(zero, torch.tensor([[1.0, -math.pi / 2]], dtype=torch.float64), 1.0)
    assert out[0].tolist() == pytest.approx([2 / math.pi, -2 / math.pi, -math.pi / 2], abs=1e-12)


def _euler(x, y, yaw, v, w, dt, n=4000):
    h = dt / n
    for _ in range(n):
        # midpoint heading: second-order accurate, exact for the straight line
        ym = yaw + 0.5 * w * h
        x += v * h * math.cos(ym)
        y += v * h * math.sin(ym)
        yaw += w * h
    return x, y, yaw


@settings(max_examples=25, deadline=None)
@given(
    st.floats(-3, 3),
    st.floats(-3, 3),
    st.floats(-math.pi, math.pi),
    st.floats(0, 1.0),
    st.one_of(st.floats(-3, 3), st.floats(-1e-7, 1e-7)),
    st.sampled_from([0.1, 0.5]),
)
def test_integrate_matches_fine_euler(x, y, yaw, v, w, dt):
    out = integrate(torch.tensor([[x, y, yaw]], dtype=torch.float64), torch.tensor([[v, w]], dtype=torch.float64), dt)
    ex, ey, eyaw = _euler(x, y, yaw, v, w, dt)
    assert out[0, 0].item() == pytest.approx(ex, abs=1e-6)
    assert out[0, 1].item() == pytest.approx(ey, abs=1e-6)
    assert _yaw_close(out[0, 2].item(), eyaw, 1e-9)
    assert -math.pi <= out[0, 2].item() <= math.pi


def test_integrate_batched_and_float32():
    pose = torch.zeros(5, 3)
    cmd = torch.tensor([[0.22, w] for w in (-2.84, -1.0, 0.0, 1.0, 2.84)])
    out = integrate(pose, cmd, DT)
    assert out.dtype == torch.float32 and out.shape == (5, 3)
    # symmetric in w: y flips, x equal
    torch.testing.assert_close(out[:, 0], out.flip(0)[:, 0])
    torch.testing.assert_close(out[:, 1], -out.flip(0)[:, 1])
    assert out[2].tolist() == pytest.approx([0.022, 0.0, 0.0], abs=1e-7)
