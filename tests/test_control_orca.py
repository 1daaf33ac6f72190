"""ORCA: agreement with RVO2 (pyrvo), head-on passing, LP properties, the controller's neighbours."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from dugmr.control.orca import ORCAConfig, ORCAController, orca_lines, orca_velocity
from dugmr.sim.config import RobotConfig

R = 360


def solve(pos, vel, pref, rad, tau, vmax, dt, me=0):
    """Our new velocity of agent ``me`` among the others (all reciprocal), neighbours nearest first."""
    others = [j for j in range(len(pos)) if j != me]
    rp = pos[others] - pos[me]
    order = np.argsort((rp**2).sum(-1), kind="stable")
    o = np.array(others)[order]
    t = lambda a: torch.tensor(np.asarray(a), dtype=torch.float64)[None]  # noqa: E731
    k = len(o)
    return orca_velocity(
        t(vel[me]),
        t(pref[me]),
        float(vmax),
        t(pos[o] - pos[me]),
        t(vel[o]),
        t(rad[me] + rad[o]),
        torch.full((1, k), 0.5, dtype=torch.float64),
        torch.full((1, k), float(tau), dtype=torch.float64),
        torch.ones(1, k, dtype=torch.bool),
        dt,
    )[0].numpy()


def random_scene(rng, dense: bool):
    k = int(rng.integers(1, 7))
    spread = 0.8 if dense else 3.0
    pos = rng.uniform(-spread, spread, size=(k + 1, 2))
    vel = rng.uniform(-1, 1, size=(k + 1, 2))
    pref = rng.uniform(-1.5, 1.5, size=(k + 1, 2))
    rad = rng.uniform(0.2, 0.5, size=k + 1)
    return pos, vel, pref, rad, float(rng.uniform(1, 6)), float(rng.uniform(0.5, 2.0))


@pytest.mark.parametrize("dense", [False, True])
def test_agrees_with_rvo2(dense):
    pyrvo = pytest.importorskip("pyrvo")
    rng = np.random.default_rng(1 if dense else 0)
    dt = 0.1
    worst = 0.0
    for _ in range(120):
        pos, vel, pref, rad, tau, vmax = random_scene(rng, dense)
        sim = pyrvo.RVOSimulator(dt, 100.0, 20, tau, tau, 0.3, vmax)
        for j in range(len(pos)):
            sim.add_agent(tuple(pos[j]), 100.0, 20, tau, tau, float(rad[j]), vmax, tuple(vel[j]))
            sim.set_agent_pref_velocity(j, tuple(pref[j]))
        sim.do_step()
        ref = np.array(sim.get_agent_velocity(0).to_tuple())
        worst = max(worst, float(np.abs(solve(pos, vel, pref, rad, tau, vmax, dt) - ref).max()))
    assert worst < 1e-3  # RVO2 computes in float32


def test_free_agent_takes_its_preferred_velocity_clipped_to_max_speed():
    pos = np.array([[0.0, 0.0], [10.0, 10.0]])
    vel = np.zeros((2, 2))
    rad = np.array([0.3, 0.3])
    pref = np.array([[0.3, 0.4], [0.0, 0.0]])
    assert solve(pos, vel, pref, rad, 5.0, 1.0, 0.1) == pytest.approx([0.3, 0.4])
    pref = np.array([[3.0, 4.0], [0.0, 0.0]])
    assert solve(pos, vel, pref, rad, 5.0, 1.0, 0.1) == pytest.approx([0.6, 0.8])


def test_result_satisfies_every_feasible_half_plane():
    rng = np.random.default_rng(5)
    for _ in range(50):
        pos, vel, pref, rad, tau, vmax = random_scene(rng, dense=False)
        v = solve(pos, vel, pref, rad, tau, vmax, 0.1)
        assert np.linalg.norm(v) <= vmax + 1e-9
        rp = torch.tensor(pos[1:] - pos[0])[None]
        point, direction = orca_lines(
            rp,
            torch.tensor(vel[0] - vel[1:])[None],
            torch.tensor(rad[0] + rad[1:])[None],
            torch.full((1, len(rp[0])), 0.5, dtype=torch.float64),
            torch.full((1, len(rp[0])), tau, dtype=torch.float64),
            torch.tensor(vel[0])[None],
            0.1,
        )
        d, p = direction[0].numpy(), point[0].numpy()

        def violation(u, d=d, p=p):  # largest signed distance into the infeasible (right) side of the lines
            return float((d[:, 0] * (p[:, 1] - u[1]) - d[:, 1] * (p[:, 0] - u[0])).max())

        pv = pref[0] * min(1.0, vmax / max(np.linalg.norm(pref[0]), 1e-12))
        # Feasible: every constraint holds. Infeasible: LP3 minimised the largest violation over the disc, so
        # it is no worse than two candidate velocities in it.
        assert violation(v) <= max(1e-6, min(violation(np.zeros(2)), violation(pv)) + 1e-6)


def test_head_on_agents_pass_without_collision():
    # Two reciprocal agents swap places on (nearly) one line. An exactly symmetric start deadlocks, in RVO2 too
    # (both stop at x = -+0.4505: checked with pyrvo); 5 cm of offset is enough to pass.
    pos = np.array([[-2.0, 0.0], [2.0, 0.05]])
    goals = pos[::-1].copy()
    vel = np.zeros((2, 2))
    rad = np.array([0.3, 0.3])
    dt, vmax = 0.1, 1.0
    min_gap = math.inf
    for _ in range(120):
        pref = goals - pos
        n = np.linalg.norm(pref, axis=1, keepdims=True)
        pref = np.where(n > 1.0, pref / np.maximum(n, 1e-12), pref)
        new = np.stack([solve(pos, vel, pref, rad, 5.0, vmax, dt, me=i) for i in range(2)])
        vel = new
        pos = pos + vel * dt
        min_gap = min(min_gap, float(np.linalg.norm(pos[0] - pos[1])))
    assert min_gap >= 0.6 - 1e-3  # never overlapped (combined radius 0.6)
    assert np.linalg.norm(pos - goals, axis=1).max() < 0.05  # both arrived


def tracks_td(scan, tracks_xyv, prev=(0.0, 0.0), goal=(3.0, 0.0)):
    m = 4
    mean = torch.zeros(1, m, 4)
    valid = torch.zeros(1, m, dtype=torch.bool)
    for i, t in enumerate(tracks_xyv):
        mean[0, i] = torch.tensor(t)
        valid[0, i] = True
    g = torch.tensor([goal])
    return TensorDict(
        {
            "scan": scan,
            "local_goal": g,
            "final_goal": g,
            "prev_command": torch.tensor([prev]),
            "tracks": {"mean": mean, "valid": valid, "confirmed": valid.clone()},
        },
        batch_size=[1],
    )


def test_scan_points_on_a_track_are_not_static_obstacles():
    scan = torch.full((1, R), math.inf)
    scan[0, 0] = 0.76  # the front of a pedestrian tracked at (1.0, 0)
    scan[0, 90] = 0.8  # a wall point to the left
    ctrl = ORCAController(ORCAConfig(), RobotConfig())
    nb = ctrl.neighbours(tracks_td(scan, [(1.0, 0.0, -0.5, 0.0)]))
    m = nb["mask"][0]
    pts = nb["rel_pos"][0][m]
    resp = nb["resp"][0][m]
    assert m.sum() == 2
    assert pts.tolist()[0] == pytest.approx([0.0, 0.8], abs=1e-5)  # nearest first: the wall point (static)
    assert resp.tolist() == [1.0, 0.5]


def test_robot_yields_to_an_oncoming_pedestrian():
    # A pedestrian walks straight at the robot: the ORCA velocity must step off the collision course.
    scan = torch.full((1, R), math.inf)
    scan[0, 180] = 6.0
    ctrl = ORCAController(ORCAConfig(), RobotConfig())
    out = ctrl.plan(tracks_td(scan, [(1.5, 0.0, -0.8, 0.0)], prev=(0.2, 0.0)))
    vh = out["v_h"][0]
    assert abs(float(vh[1])) > 0.01  # sidesteps
    assert float(out["command"][0, 0]) <= 0.22 + 1e-6
