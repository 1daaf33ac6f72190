"""Every controller emits a finite action inside the TurtleBot3 limits whatever its inputs hold: fuzzed scans
(NaN, inf, <= 0, beyond range_max, huge), goals, odometry, previous commands, tracks and observations. Also
the sanitiser's meaning: an invalid beam reads as no return (not an obstacle at 0 m) and a non-finite
odometry or goal stops that environment only.

The default suite fuzzes a few hundred environment-steps per controller (fixed seed); ``-m slow`` ~10^4."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict

from dugmr.control.base import PolicyController, StopController
from dugmr.control.common import GUARD_KEYS, stop_action
from dugmr.control.dwa import DWAConfig, DWAController
from dugmr.control.mppi import MPPIConfig, MPPIController
from dugmr.control.orca import ORCAConfig, ORCAController
from dugmr.control.switching import SwitchingController
from dugmr.sim.config import RobotConfig
from dugmr.sim.robot import action_to_command

ROOT = Path(__file__).resolve().parents[1]
RUN = ROOT / "checkpoints" / "dugm"
B, R, M = 4, 360, 6
ROBOT = RobotConfig()
RANGE_MIN, RANGE_MAX = 0.16, 8.0  # the default LiDAR (sim.config.LidarConfig)
BAD = torch.tensor([math.nan, math.inf, -math.inf, 1e30, -1e30, 0.0, -1.0])


# --- building the controllers ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def learned_env():
    from dugmr.stages.nominal_ppo import build_env

    cfg = OmegaConf.load(RUN / "config.yaml")
    env = build_env(cfg, B, 0)
    yield env
    env.close()


def classical(name: str):
    return {
        "stop": lambda: StopController(robot=ROBOT),
        "dwa": lambda: DWAController(DWAConfig(vx_samples=6, vth_samples=7), robot=ROBOT),
        # a smaller sample table than Nav2's 2000 x 56 (speed); the code path is the same
        "mppi": lambda: MPPIController(MPPIConfig(batch_size=64, time_steps=20), robot=ROBOT),
        "orca": lambda: ORCAController(ORCAConfig(), robot=ROBOT),
    }[name]()


def learned(name: str, env):
    if name == "policy":
        return PolicyController.from_node({}, RUN / "nominal.pt", env, "dugm")
    recovery = RUN / "recovery.pt" if name == "dugm_r" else "stop"
    return SwitchingController.from_artifacts(
        RUN / "nominal.pt", RUN / "rvf.pt", recovery, RUN / "thresholds.json", env, "dugm"
    )


# --- fuzzed inputs --------------------------------------------------------------------------------------


def corrupt(x: torch.Tensor, p: float, g: torch.Generator) -> torch.Tensor:
    """``x`` with each element replaced, with probability ``p``, by one of NaN, +-inf, +-1e30, 0, -1."""
    hit = torch.rand(x.shape, generator=g) < p
    pick = BAD[torch.randint(len(BAD), x.shape, generator=g)]
    return torch.where(hit, pick.to(x.dtype), x)


def fuzz_scan(g: torch.Generator) -> torch.Tensor:
    scan = RANGE_MIN + (RANGE_MAX - RANGE_MIN) * torch.rand(B, R, generator=g)
    scan = torch.where(torch.rand(B, R, generator=g) < 0.2, torch.full_like(scan, math.inf), scan)
    beyond = torch.rand(B, R, generator=g) < 0.05
    scan = torch.where(beyond, RANGE_MAX * (1 + 100 * torch.rand(B, R, generator=g)), scan)
    return corrupt(scan, float(torch.rand(1, generator=g)) * 0.5, g)


def fuzz_raw(g: torch.Generator, p: float) -> dict:
    """The interface keys of a robot (scan, odometry, goals, previous command, tracks), fuzzed."""
    goal = (torch.rand(B, 2, generator=g) - 0.5) * 20
    prev = torch.stack([torch.rand(B, generator=g) * 0.3, (torch.rand(B, generator=g) - 0.5) * 7], dim=-1)
    mean = torch.cat([(torch.rand(B, M, 2, generator=g) - 0.5) * 8, torch.randn(B, M, 2, generator=g)], dim=-1)
    cov = torch.eye(4).expand(B, M, 4, 4) * 0.1
    valid = torch.rand(B, M, generator=g) < 0.7
    return {
        "scan": fuzz_scan(g),
        "odom": corrupt(torch.randn(B, 5, generator=g), p, g),
        "local_goal": corrupt(goal, p, g),
        "final_goal": corrupt(goal * 2, p, g),
        "prev_command": corrupt(prev * (1 + 100 * (torch.rand(B, 1, generator=g) < 0.1)), p, g),
        "tracks": {
            "mean": corrupt(mean, p, g),
            "cov": corrupt(cov, p / 4, g),
            "valid": valid,
            "confirmed": valid | (torch.rand(B, M, generator=g) < 0.5),
        },
    }


def must_stop(raw: dict) -> torch.Tensor:
    """[B] environments whose odometry, goals or previous command are not finite (the guard keys)."""
    bad = torch.zeros(B, dtype=torch.bool)
    for k in GUARD_KEYS:
        bad |= ~torch.isfinite(raw[k]).all(dim=-1)
    return bad


def check_action(action: torch.Tensor, stop: torch.Tensor, name: str, step: int) -> None:
    assert action.shape == (B, 2) and action.dtype == torch.float32, name
    assert torch.isfinite(action).all(), (name, step, action)
    assert (action.abs() <= 1.0).all(), (name, step, action)
    v, w = action_to_command(action, ROBOT).unbind(-1)
    assert ((v >= 0) & (v <= ROBOT.v_max + 1e-6) & (w.abs() <= ROBOT.w_max + 1e-6)).all(), (name, step)
    if bool(stop.any()):
        assert torch.equal(action[stop], stop_action(ROBOT, int(stop.sum()))), (name, step, action[stop])


def run_classical(name: str, steps: int, seed: int) -> None:
    ctrl, g = classical(name), torch.Generator().manual_seed(seed)
    for step in range(steps):
        raw = fuzz_raw(g, p=float(torch.rand(1, generator=g)) * 0.4)
        stop = must_stop(raw)
        out = ctrl(TensorDict(raw, batch_size=[B]))
        check_action(out["action"], stop, name, step)
        if step % 17 == 0:
            ctrl.reset(torch.rand(B, generator=g) < 0.5)


def run_learned(name: str, env, steps: int, seed: int) -> None:
    ctrl, g = learned(name, env), torch.Generator().manual_seed(seed)
    base = env.reset()
    obs_keys = [k for k in base.keys(True, True) if isinstance(k, tuple) and k[0] == "observation"]
    for step in range(steps):
        p = float(torch.rand(1, generator=g)) * 0.4
        td = base.clone()
        raw = fuzz_raw(g, p)
        for k, v in raw.items():
            if k != "tracks":
                td.set(k, v)
        stop = must_stop(raw)
        for k in obs_keys:  # observations: noise of every size, and sprinkled non-finite values
            scale = 10 ** float(torch.randint(-2, 6, (1,), generator=g))
            x = base.get(k) * (1 + scale * torch.randn(base.get(k).shape, generator=g))
            x = corrupt(x, p / 50, g) if step % 3 == 0 else x
            stop |= ~torch.isfinite(x).reshape(B, -1).all(-1)
            td.set(k, x)
        with pytest.warns() if (name != "policy" and bool(stop.any())) else _nothing():
            out = ctrl(td)
        check_action(out["action"], stop, name, step)
        if name != "policy":
            assert out["controller_fault"][stop].all()


class _nothing:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


CLASSICAL = ["stop", "dwa", "mppi", "orca"]
LEARNED = ["policy", "dugm_r", "dugm_stop"]


@pytest.mark.parametrize("name", CLASSICAL)
def test_classical_controllers_are_finite_and_in_limits_under_fuzz(name):
    run_classical(name, steps=60, seed=1)  # 240 environment-steps


@pytest.mark.parametrize("name", LEARNED)
def test_learned_controllers_are_finite_and_in_limits_under_fuzz(name, learned_env):
    run_learned(name, learned_env, steps=50, seed=2)  # 200 environment-steps


@pytest.mark.slow
@pytest.mark.parametrize("name", CLASSICAL)
def test_classical_controllers_long_fuzz(name):
    run_classical(name, steps=2500, seed=11)  # 10^4 environment-steps


@pytest.mark.slow
@pytest.mark.parametrize("name", LEARNED)
def test_learned_controllers_long_fuzz(name, learned_env):
    run_learned(name, learned_env, steps=2500, seed=12)


# --- what the sanitiser means ---------------------------------------------------------------------------


def _scene(b: int = 2) -> dict:
    """A wall of returns 0.6 m ahead, goal 3 m ahead, moving at (0.15, 0)."""
    scan = torch.full((b, R), math.inf)
    for i in range(-25, 26):
        a = math.radians(i)
        scan[:, i % R] = 0.6 / math.cos(a)
    g = torch.tensor([[3.0, 0.4]]).expand(b, 2).clone()
    return {
        "scan": scan,
        "odom": torch.zeros(b, 5),
        "local_goal": g,
        "final_goal": g.clone(),
        "prev_command": torch.tensor([[0.15, 0.0]]).expand(b, 2).clone(),
        "tracks": {
            "mean": torch.tensor([[[1.5, -0.5, 0.0, 0.3]]]).expand(b, 1, 4).clone(),
            "cov": torch.eye(4).expand(b, 1, 4, 4).clone() * 0.1,
            "valid": torch.ones(b, 1, dtype=torch.bool),
            "confirmed": torch.ones(b, 1, dtype=torch.bool),
        },
    }


@pytest.mark.parametrize("name", ["dwa", "mppi", "orca"])
def test_invalid_beams_read_as_no_return(name):
    # Beams behind the robot set to NaN, -inf, 0, negative, below range_min and beyond range_max must act
    # exactly as the sensor model's +inf (no return): the same command as the clean scan.
    clean = _scene()
    dirty = _scene()
    junk = [math.nan, -math.inf, 0.0, -2.0, 0.05, 9.0, 1e30]
    for j, val in enumerate(junk):
        dirty["scan"][:, 150 + j * 5] = val
    a = classical(name)(TensorDict(clean, batch_size=[2]))["action"]
    b = classical(name)(TensorDict(dirty, batch_size=[2]))["action"]
    assert torch.equal(a, b)
    # whereas a real return at those beams (0.3 m behind, inside the costmap) is an obstacle and is seen
    near = _scene()
    near["scan"][:, 170:191] = 0.3
    c = classical(name)(TensorDict(near, batch_size=[2]))["action"]
    assert torch.isfinite(c).all()


@pytest.mark.parametrize("name", ["stop", "dwa", "mppi", "orca"])
@pytest.mark.parametrize("key", ["odom", "local_goal", "final_goal", "prev_command"])
def test_a_non_finite_guard_input_stops_that_environment_only(name, key):
    scene = _scene()
    alone = classical(name)(TensorDict(_scene(1), batch_size=[1]))["action"][0]
    scene[key][1, 0] = math.nan
    ctrl = classical(name)
    out = ctrl(TensorDict(scene, batch_size=[2]))["action"]
    assert torch.equal(out[1], stop_action(ROBOT, 1)[0])  # v = 0, w = 0
    assert torch.allclose(out[0], alone, atol=1e-6)  # the other environment drives as it would alone
    assert ctrl.faults == 1


def test_a_non_finite_track_is_dropped_not_a_fault():
    scene = _scene()
    scene["tracks"]["mean"][1, 0, 2] = math.inf
    no_track = _scene()
    no_track["tracks"]["valid"][:] = False
    ctrl = classical("orca")
    out = ctrl(TensorDict(scene, batch_size=[2]))["action"]
    want = classical("orca")(TensorDict(no_track, batch_size=[2]))["action"]
    assert torch.equal(out[1], want[1]) and ctrl.faults == 0
