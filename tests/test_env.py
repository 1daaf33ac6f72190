"""``NavEnv``: TorchRL specs, determinism, partial resets, terminations, rewards and observations."""

from __future__ import annotations

import copy
import math

import pytest
import torch
from torchrl.envs.utils import check_env_specs

from dugmr import rewards
from dugmr.sim import geometry, kernels
from dugmr.sim.config import EnvConfig, PedestrianConfig, ProceduralWorldConfig
from dugmr.sim.env import NavEnv

EMPTY_STRAIGHT = dict(
    world=ProceduralWorldConfig(kinds=("straight",), kind_probs=(1.0,), obstacles=(0, 0)),
    pedestrians=PedestrianConfig(count=(0, 0)),
)
OBS_KEYS = {
    "scan",
    "odom",
    "local_goal",
    "local_path",
    "final_goal",
    "prev_command",
    "clearance",
    "success",
    "collision",
    "timeout",
    "reward_terms",
    "truth",
    "done",
    "terminated",
    "truncated",
}


def actions(n, b, seed=0):
    g = torch.Generator().manual_seed(seed)
    return [torch.rand(b, 2, generator=g) * 2 - 1 for _ in range(n)]


def run(env, acts):
    td = env.reset()
    outs = []
    for a in acts:
        td["action"] = a
        td = env.step(td)["next"]
        outs.append(td.clone())
    return outs


def live(env, acts):
    """Yield each step's output while the env's state still belongs to it."""
    td = env.reset()
    for a in acts:
        td["action"] = a
        td = env.step(td)["next"]
        yield td


def step(env, td, action):
    td["action"] = action
    return env.step(td)["next"]


# --- TorchRL contract -----------------------------------------------------------------------------


@pytest.mark.parametrize("num_envs", [1, 4])
def test_check_env_specs(num_envs):
    env = NavEnv(EnvConfig(), num_envs=num_envs, seed=0)
    check_env_specs(env)


def test_rollout_shapes():
    env = NavEnv(EnvConfig(), num_envs=3, seed=0)
    td = env.rollout(5, break_when_any_done=False)
    assert td.batch_size == (3, 5)
    assert td["next", "scan"].shape == (3, 5, 360)
    assert td["next", "reward"].shape == (3, 5, 1)
    assert td["next", "truth", "ped_pos"].shape == (3, 5, 5, 2)


def test_bad_num_envs():
    with pytest.raises(ValueError, match="num_envs"):
        NavEnv(EnvConfig(), num_envs=0)


# --- determinism ----------------------------------------------------------------------------------


def test_same_seed_same_trajectory():
    acts = actions(15, 3)
    a = run(NavEnv(EnvConfig(), num_envs=3, seed=42), acts)
    b = run(NavEnv(EnvConfig(), num_envs=3, seed=42), acts)
    for x, y in zip(a, b, strict=True):
        for key in ("scan", "odom", "reward", "local_goal", "clearance", ("truth", "ped_pos")):
            assert torch.equal(x[key], y[key]), key


def test_different_seed_differs():
    acts = actions(2, 3)
    a = run(NavEnv(EnvConfig(), num_envs=3, seed=1), acts)
    b = run(NavEnv(EnvConfig(), num_envs=3, seed=2), acts)
    assert not torch.equal(a[-1]["scan"], b[-1]["scan"])
    assert not torch.equal(a[-1]["odom"], b[-1]["odom"])


def test_set_seed_restarts_sequence():
    env = NavEnv(EnvConfig(), num_envs=2, seed=9)
    first = env.reset()["scan"].clone()
    env.set_seed(9)
    again = env.reset()["scan"]
    assert torch.equal(first, again)


# --- partial reset --------------------------------------------------------------------------------


def test_partial_reset_only_touches_masked_envs():
    env = NavEnv(EnvConfig(), num_envs=4, seed=0)
    td = env.reset()
    for a in actions(3, 4):
        td = step(env, td, a)
    s = env.world_state()
    pose_before = s["pose"].clone()
    odom_before = td["odom"].clone()
    goal_before = s["goal"].clone()
    assert s["steps"].tolist() == [3, 3, 3, 3]
    mask = torch.tensor([True, False, True, False])
    td["_reset"] = mask[:, None]
    out = env.reset(td)
    s = env.world_state()
    keep = ~mask
    assert torch.equal(s["pose"][keep], pose_before[keep])
    assert torch.equal(out["odom"][keep], odom_before[keep])
    assert torch.equal(s["goal"][keep], goal_before[keep])
    assert s["steps"].tolist() == [0, 3, 0, 3]
    # reset envs start afresh: at their start pose, at rest
    torch.testing.assert_close(s["pose"][mask], s["start"][mask])
    assert (out["odom"][mask][:, 3:] == 0).all()
    assert not torch.equal(s["pose"][mask], pose_before[mask])
    assert not out["done"].any()
    td = step(env, out, torch.zeros(4, 2))
    assert env.world_state()["steps"].tolist() == [1, 4, 1, 4]


# --- terminations ---------------------------------------------------------------------------------


def _side_wall_pose(s, b, dist):
    """A pose ``dist`` m from the longest wall of world ``b`` (inside the corridor), heading along it."""
    segs = s["segments"][b][s["seg_mask"][b]]
    lengths = torch.linalg.vector_norm(segs[:, 2:] - segs[:, :2], dim=-1)
    seg = segs[lengths.argmax()]
    mid = (seg[:2] + seg[2:]) / 2
    t = (seg[2:] - seg[:2]) / lengths.max()
    n = torch.stack([-t[1], t[0]])
    if (n * (s["start"][b, :2] - mid)).sum() < 0:
        n = -n
    xy = mid + dist * n
    return torch.tensor([xy[0], xy[1], math.atan2(t[1], t[0])])


BACKENDS = ["torch", pytest.param("numba", marks=pytest.mark.skipif(not kernels.AVAILABLE, reason="no numba"))]


@pytest.fixture(scope="module", params=BACKENDS)
def _empty_env_built(request):
    env = NavEnv(EnvConfig(backend=request.param, **EMPTY_STRAIGHT), num_envs=2, seed=4)
    return env, env.reset()


@pytest.fixture
def empty_env(_empty_env_built):
    """Two empty straight corridors, on the torch reference step and on the fused numba step: a fresh deep copy
    of one built env per test (building the worlds on the torch path takes seconds; a test moves the robot)."""
    env, td = _empty_env_built
    return copy.deepcopy(env), td.clone()


@pytest.mark.parametrize("dist,collides", [(0.15, True), (0.185, True), (0.195, False), (0.25, False)])
def test_collision_next_to_wall(empty_env, dist, collides):
    env, td = empty_env
    s = env.world_state()
    s["pose"][0] = _side_wall_pose(s, 0, dist)
    out = step(env, td, torch.zeros(2, 2))
    assert out["collision"][0].item() is collides
    assert out["terminated"][0].item() is collides and out["done"][0].item() is collides
    assert not out["truncated"][0].item()
    assert out["reward_terms", "collision"][0].item() == (-100.0 if collides else 0.0)
    assert out["reward_terms", "goal"][0].item() == 0.0
    assert out["clearance"][0].item() == pytest.approx(dist - 0.089, abs=1e-4)
    # the other env is untouched and fine
    assert not out["done"][1].item()


def test_success_on_goal(empty_env):
    env, td = empty_env
    s = env.world_state()
    s["pose"][1, :2] = s["goal"][1]
    out = step(env, td, torch.zeros(2, 2))
    assert out["success"][1].item() and out["terminated"][1].item() and out["done"][1].item()
    assert not out["collision"][1].item() and not out["truncated"][1].item()
    assert out["reward_terms", "goal"][1].item() == 60.0
    assert out["reward_terms", "collision"][1].item() == 0.0
    assert not out["success"][0].item()


@pytest.mark.parametrize("backend", BACKENDS)
def test_timeout_after_max_steps(backend):
    cfg = EnvConfig(max_steps=3, backend=backend, **EMPTY_STRAIGHT)
    env = NavEnv(cfg, num_envs=2, seed=0)
    td = env.reset()
    for i in range(3):
        td = step(env, td, torch.tensor([[-1.0, 0.0], [-1.0, 0.0]]))  # stand still
        last = i == 2
        assert td["truncated"].all().item() is last and td["timeout"].all().item() is last
        assert not td["terminated"].any()
        assert td["done"].all().item() is last
        expected = -40.0 if last else 0.0
        assert (td["reward_terms", "timeout"] == expected).all()


def test_reward_is_sum_of_terms():
    env = NavEnv(EnvConfig(), num_envs=4, seed=3)
    for td in run(env, actions(20, 4, seed=5)):
        total = sum(td["reward_terms", name] for name in rewards.NOMINAL_TERMS)
        torch.testing.assert_close(td["reward"], total)
        assert set(td["reward_terms"].keys()) == set(rewards.NOMINAL_TERMS)
        assert torch.isfinite(td["reward"]).all()


def test_reward_terms_hand_computed_first_step(empty_env):
    env, td = empty_env
    s = env.world_state()
    pose0, lg0, c0 = s["pose"].clone(), s["local_goal_w"].clone(), s["clearance"].clone()
    out = step(env, td, torch.tensor([[1.0, 1.0], [1.0, -1.0]]))
    s = env.world_state()
    # executed command after one rate-limited step from rest
    torch.testing.assert_close(out["prev_command"], torch.tensor([[0.06, 0.75], [0.06, -0.75]]))
    d0 = torch.linalg.vector_norm(pose0[:, :2] - lg0, dim=-1)
    d1 = torch.linalg.vector_norm(s["pose"][:, :2] - lg0, dim=-1)
    torch.testing.assert_close(out["reward_terms", "progress"][:, 0], 4.0 * (d0 - d1))
    # reg: -0.04, no turn excess (0.75 < 1.2), not slow (0.06 > 0.05), dv = 0.06 -> -0.05, dw = 0.75 -> -0.05
    torch.testing.assert_close(out["reward_terms", "reg"][:, 0], torch.full((2,), -0.14))
    c1 = out["clearance"][:, 0]
    near = -0.125 * ((1.2 - c1) / (1.2 - 0.101)).clamp(0, 1)
    torch.testing.assert_close(out["reward_terms", "near"][:, 0], near)
    close = -0.1 * ((c0 - c1).clamp(min=0) / 0.022).clamp(0, 1)
    torch.testing.assert_close(out["reward_terms", "close"][:, 0], close)


# --- observations ---------------------------------------------------------------------------------


def test_scan_validity_and_noise():
    env = NavEnv(EnvConfig(), num_envs=4, seed=8)
    lid = env.cfg.lidar
    for td in live(env, actions(5, 4)):
        scan = td["scan"]
        assert scan.shape == (4, 360) and scan.dtype == torch.float32
        assert not torch.isnan(scan).any()
        fin = torch.isfinite(scan)
        assert fin.float().mean() > 0.3
        assert (scan[~fin] == math.inf).all()
        assert (scan[fin] >= lid.range_min).all() and (scan[fin] <= lid.range_max).all()
        s = env.world_state()
        circles = torch.cat([s["circles"], torch.cat([s["ped_pos"], s["ped_radius"][..., None]], -1)], 1)
        cmask = torch.cat([s["circ_mask"], s["ped_mask"]], 1)
        true = geometry.raycast(
            s["pose"][:, :2],
            s["pose"][:, 2],
            360,
            s["segments"],
            s["seg_mask"],
            circles,
            cmask,
            lid.range_max,
            backend="torch",
        )
        assert (torch.isfinite(true) | ~fin).all()  # never a return where nothing is
        assert ((scan - true).abs()[fin] < 5 * lid.noise_std[1]).all()
        # dropout is at most 3 %: nearly every true in-range return comes back
        valid_true = torch.isfinite(true) & (true > lid.range_min + 0.1) & (true < lid.range_max - 0.1)
        assert (fin & valid_true).sum() >= 0.9 * valid_true.sum()


@pytest.mark.skipif(not kernels.AVAILABLE, reason="no numba")
def test_scan_noise_kernel_equals_the_torch_branch(monkeypatch):
    """kernels.scan_noise (NavEnv._scan's numba path) against _scan's torch branch on the same true ranges and
    random draws: ranges around both limits, no returns (inf), noise up to 0.1 m, dropout up to 50 %."""
    b = 16
    env = NavEnv(EnvConfig(backend="numba"), num_envs=b, seed=1)
    env.reset()
    lid, s = env.cfg.lidar, env.world_state()
    g = torch.Generator().manual_seed(4)
    r = lid.num_beams
    lo, hi = lid.range_min - 0.1, lid.range_max + 0.4
    true = lo + (hi - lo) * torch.rand(b, r, generator=g)
    true[torch.rand(b, r, generator=g) < 0.1] = math.inf
    s["noise_std"] = 0.1 * torch.rand(b, generator=g)
    s["dropout"] = 0.5 * torch.rand(b, generator=g)
    monkeypatch.setattr(geometry, "raycast", lambda *args, **kwargs: true.clone())  # only the noise differs
    rng = env._rng.get_state()
    out = {}
    for fused in (False, True):
        env._use_numba = fused
        env._rng.set_state(rng)
        out[fused] = env._scan(None)
    env._rng.set_state(rng)  # the draws of _scan (it draws noise, then the dropout uniforms)
    noisy = true + torch.randn(b, r, generator=env._rng) * s["noise_std"][:, None]
    dropped = torch.rand(b, r, generator=env._rng) < s["dropout"][:, None]
    fin = torch.isfinite(true)
    assert (fin & dropped).any() and (fin & (noisy < lid.range_min)).any() and (fin & (noisy > lid.range_max)).any()
    # A float32 sum on both paths; the limits are compared in float32 (torch) and float64 (numba), so a value
    # within rounding of a limit may fall either way: only those may disagree on validity.
    edge = ((noisy - lid.range_min).abs() < 1e-5) | ((noisy - lid.range_max).abs() < 1e-5)
    t, n = out[False], out[True]
    assert ((torch.isfinite(t) == torch.isfinite(n)) | edge).all()
    assert torch.isfinite(n).float().mean() > 0.3
    both = torch.isfinite(t) & torch.isfinite(n)
    torch.testing.assert_close(n[both], t[both], rtol=0, atol=2e-6)  # 2 ulps at 8 m
    for x in (t, n):
        assert (x[~torch.isfinite(x)] == math.inf).all()  # an invalid beam reads +inf, never NaN


def test_odom_goals_and_clearance_consistent_with_state():
    env = NavEnv(EnvConfig(), num_envs=4, seed=6)
    for td in live(env, actions(5, 4)):
        s = env.world_state()
        pose, cmd = s["pose"], s["command"]
        torch.testing.assert_close(td["odom"], torch.cat([pose, cmd], -1))
        torch.testing.assert_close(td["truth", "robot_pose"], pose)
        c, sn = torch.cos(pose[:, 2]), torch.sin(pose[:, 2])
        for key, world in (("final_goal", s["goal"]), ("local_goal", s["local_goal_w"])):
            d = world - pose[:, :2]
            exp = torch.stack([c * d[:, 0] + sn * d[:, 1], -sn * d[:, 0] + c * d[:, 1]], -1)
            torch.testing.assert_close(td[key], exp, atol=1e-5, rtol=1e-5)
            # frame change preserves distance
            torch.testing.assert_close(td[key].norm(dim=-1), d.norm(dim=-1), atol=1e-5, rtol=1e-5)
        # clearance: independent minimum over walls, circles and pedestrians, minus the robot radius
        for b in range(4):
            p = pose[b, :2].double()
            best = math.inf
            for x1, y1, x2, y2 in s["segments"][b][s["seg_mask"][b]].double().tolist():
                a = torch.tensor([x1, y1], dtype=torch.float64)
                e = torch.tensor([x2 - x1, y2 - y1], dtype=torch.float64)
                u = float(((p - a) @ e) / max(float(e @ e), 1e-12))
                best = min(best, float((p - (a + min(1, max(0, u)) * e)).norm()))
            for cx, cy, r in s["circles"][b][s["circ_mask"][b]].tolist():
                best = min(best, math.hypot(p[0] - cx, p[1] - cy) - r)
            for (px, py), r in zip(
                s["ped_pos"][b][s["ped_mask"][b]].tolist(), s["ped_radius"][b][s["ped_mask"][b]].tolist(), strict=True
            ):
                best = min(best, math.hypot(p[0] - px, p[1] - py) - r)
            assert td["clearance"][b, 0].item() == pytest.approx(best - 0.089, abs=1e-4)


def test_truth_only_under_truth():
    env = NavEnv(EnvConfig(), num_envs=2, seed=0)
    td = env.reset()
    assert set(td.keys()) == OBS_KEYS | {"task_id"}  # the reset request key, consumed (-1)
    assert td["task_id"].tolist() == [-1, -1]
    out = step(env, td, torch.zeros(2, 2))
    assert set(out.keys()) == OBS_KEYS | {"reward"}
    assert set(out["truth"].keys()) == {"ped_pos", "ped_vel", "ped_radius", "ped_mask", "robot_pose", "task_id"}
    s = env.world_state()
    torch.testing.assert_close(out["truth", "ped_pos"], s["ped_pos"])
    # the observation spec lists truth as its own sub-composite
    assert "truth" in env.observation_spec.keys()
    for key in ("ped_pos", "ped_vel", "plan_dist", "segments", "pose", "goal"):
        assert key not in out.keys()


@pytest.mark.parametrize("backend", BACKENDS)
def test_nan_action_raises(backend):
    env = NavEnv(EnvConfig(backend=backend), num_envs=2, seed=0)
    td = env.reset()
    before = {k: env.world_state()[k].clone() for k in ("pose", "ped_pos", "ped_vel", "steps", "command")}
    td["action"] = torch.tensor([[0.0, 0.0], [math.nan, 0.0]])
    with pytest.raises(ValueError, match=r"finite.*environment\(s\) \[1\]"):
        env.step(td)
    for k, v in before.items():  # nothing moved: robots, pedestrians, counters
        assert torch.equal(env.world_state()[k], v), k


@pytest.mark.skipif(not kernels.AVAILABLE, reason="no numba")
def test_fused_step_equals_torch_step():
    """The compiled robot step (kernels.robot_step) against the torch code it replaces, term by term, with
    collisions, goals and timeouts forced into the batch."""
    envs = [NavEnv(EnvConfig(backend=b, max_steps=25), num_envs=12, seed=5) for b in ("torch", "numba")]
    tds = [e.reset() for e in envs]
    for e in envs:  # env 0 starts at its goal, env 1 against a wall, env 2 next to the goal
        s = e.world_state()
        s["pose"][0, :2] = s["goal"][0]
        s["pose"][1] = _side_wall_pose(s, 1, 0.17)
        s["pose"][2, :2] = s["goal"][2] + torch.tensor([0.3, 0.0])
    seen = torch.zeros(3, dtype=torch.bool)
    # Two float32 implementations, a few ulps apart per step (the poses are compared to 2e-5 below), not bit for
    # bit. The termination flags are compared exactly only because no step of this rollout ends within `margin`
    # (5 x that pose tolerance) of a threshold (the collision distance, the goal tolerance): checked on the
    # torch path, so no rounding difference can flip a flag. (timeout counts steps: exact on both paths.)
    margin = 1e-4
    cfg = envs[0].cfg
    for a in actions(40, 12, seed=9):
        outs = [step(e, td, a.clone()) for e, td in zip(envs, tds, strict=True)]
        t, n = outs
        s = envs[0].world_state()
        centre_to_surface = s["clearance"].reshape(-1) + cfg.robot.radius
        assert ((centre_to_surface - cfg.collision_distance).abs() > margin).all()
        to_goal = torch.linalg.vector_norm(s["pose"][:, :2] - s["goal"], dim=-1)
        assert ((to_goal - cfg.goal_tolerance).abs() > margin).all()
        for key in ("success", "collision", "timeout", "done", "terminated", "truncated"):
            assert torch.equal(t[key], n[key]), key
        for name in rewards.NOMINAL_TERMS:
            torch.testing.assert_close(n["reward_terms", name], t["reward_terms", name], atol=2e-5, rtol=1e-5)
        for key in ("odom", "local_goal", "final_goal", "prev_command", "clearance"):
            torch.testing.assert_close(n[key], t[key], atol=2e-5, rtol=1e-5, msg=key)
        seen |= torch.stack([t["success"].any(), t["collision"].any(), t["timeout"].any()])
        tds = []
        for e, o in zip(envs, outs, strict=True):
            o["_reset"] = o["done"]
            tds.append(e.reset(o) if o["done"].any() else o)
    assert seen.all(), seen  # every termination kind went through both paths


@pytest.mark.skipif(not kernels.AVAILABLE, reason="no numba")
def test_fused_step_term_rows_are_the_nominal_terms():
    """kernels.robot_step writes one reward-term row per rewards.NOMINAL_TERMS entry, in that order: row i
    equals the rewards function of term i on the kernel's own pose, flags, clearance and command."""
    env = NavEnv(EnvConfig(backend="numba", max_steps=1), num_envs=4, seed=2)
    env.reset()
    s, cfg = env.world_state(), env.cfg
    s["pose"][0, :2] = s["goal"][0]  # reaches its goal
    s["pose"][1] = _side_wall_pose(s, 1, 0.15)  # collides; 2 and 3 time out (max_steps=1)
    s["clearance"] = s["clearance"] + 0.05  # a clearance decrease for the close term
    out = kernels.robot_step(s, torch.tensor([[1.0, 0.3]]).expand(4, 2), kernels.robot_step_params(cfg))
    rc, dt, lg = cfg.reward, cfg.dt, s["local_goal_w"]
    reached, collided, timed_out = out["flags"]
    assert reached.tolist() == [True, False, False, False] and collided.tolist() == [False, True, False, False]
    assert timed_out.tolist() == [False, False, True, True]
    d_before = torch.linalg.vector_norm(s["pose"][:, :2] - lg, dim=-1)
    expected = {
        "progress": rewards.progress(d_before, torch.linalg.vector_norm(out["pose"][:, :2] - lg, dim=-1), rc),
        "goal": rewards.goal(reached, rc),
        "collision": rewards.collision(collided, rc),
        "timeout": rewards.timeout(timed_out, rc),
        "near": rewards.near(out["clearance"], rc),
        "close": rewards.close(s["clearance"], out["clearance"], dt, rc),
        "reg": rewards.regularization(out["command"], s["command"], dt, rc),
    }
    assert out["terms"].shape == (len(rewards.NOMINAL_TERMS), 4)
    rows = torch.stack([expected[name] for name in rewards.NOMINAL_TERMS])
    # every row differs from every other one: a misplaced row cannot match by accident
    assert all(not torch.allclose(rows[i], rows[j], atol=1e-3) for i in range(len(rows)) for j in range(i))
    for i, name in enumerate(rewards.NOMINAL_TERMS):
        torch.testing.assert_close(out["terms"][i], rows[i], atol=2e-5, rtol=1e-5, msg=name)


def test_out_of_range_action_is_clipped():
    env = NavEnv(EnvConfig(**EMPTY_STRAIGHT), num_envs=1, seed=0)
    td = env.reset()
    for _ in range(6):
        td = step(env, td, torch.tensor([[5.0, -7.0]]))
    torch.testing.assert_close(td["prev_command"], torch.tensor([[0.22, -2.84]]))


def test_render_rgb():
    env = NavEnv(EnvConfig(), num_envs=2, seed=0)
    td = env.reset()
    step(env, td, torch.zeros(2, 2))
    img = env.render(index=1, size=64)
    assert img.shape == (64, 64, 3) and img.dtype.name == "uint8"
    assert img.min() < 100 and img.max() == 255  # walls drawn on white


def test_outputs_are_not_mutated_by_later_steps_or_resets():
    """Collectors keep step outputs without copying: later steps and partial resets must not alter them.

    (TorchRL's ``reset(td)`` writes into the tensordict it is given, so the reset gets a copy here.)
    """
    env = NavEnv(EnvConfig(), num_envs=3, seed=5)
    td = env.reset()
    kept = []
    for i, a in enumerate(actions(6, 3, seed=2)):
        td = step(env, td, a)
        kept.append((td, td.clone()))
        if i == 2:
            r = td.clone()
            r["_reset"] = torch.tensor([[True], [False], [True]])
            td = env.reset(r)
            kept.append((td, td.clone()))
    for out, snap in kept:
        for key in snap.keys(include_nested=True, leaves_only=True):
            assert torch.equal(out[key], snap[key]), key


def test_terminal_reward_terms_survive_partial_reset(empty_env):
    env, td = empty_env
    s = env.world_state()
    s["pose"][0] = _side_wall_pose(s, 0, 0.15)
    out = step(env, td, torch.zeros(2, 2))
    assert out["reward_terms", "collision"][0].item() == -100.0
    r = out.clone()
    r["_reset"] = out["done"].clone()
    env.reset(r)  # what a collector does after a done step
    assert out["reward_terms", "collision"][0].item() == -100.0
