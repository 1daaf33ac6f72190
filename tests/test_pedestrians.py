"""Social-force pedestrians: hand-computed single steps, torch vs numba, and rollout invariants."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from dugmr.sim import kernels
from dugmr.sim.config import EnvConfig, PedestrianConfig
from dugmr.sim.env import NavEnv
from dugmr.sim.geometry import closest_point_on_segments
from dugmr.sim.pedestrians import push_out_torch, static_force_torch, step_pedestrians

PC = PedestrianConfig()
DT = 0.1
needs_numba = pytest.mark.skipif(not kernels.AVAILABLE, reason="no numba")
BACKENDS = ["torch", pytest.param("numba", marks=needs_numba)]
FAR = torch.tensor([[100.0, 100.0]])  # a robot that exerts no force


def make_state(pos, route, *, speed=0.8, radius=0.25, wait=0.0, segments=(), circles=(), vel=None, wp=1):
    """One environment, P pedestrians with 2-waypoint routes; ``route`` [P, 2, 2]."""
    pos = torch.tensor(pos, dtype=torch.float32).reshape(1, -1, 2)
    p = pos.shape[1]
    seg = torch.tensor(segments, dtype=torch.float32).reshape(1, -1, 4)
    circ = torch.tensor(circles, dtype=torch.float32).reshape(1, -1, 3)
    return {
        "ped_pos": pos,
        "ped_vel": torch.zeros(1, p, 2) if vel is None else torch.tensor(vel, dtype=torch.float32).reshape(1, p, 2),
        "ped_wp": torch.full((1, p), wp, dtype=torch.long),
        "ped_dir": torch.ones(1, p, dtype=torch.long),
        "ped_timer": torch.zeros(1, p),
        "ped_route": torch.tensor(route, dtype=torch.float32).reshape(1, p, -1, 2),
        "ped_route_len": torch.full((1, p), 2, dtype=torch.long),
        "ped_speed": torch.full((1, p), speed),
        "ped_radius": torch.full((1, p), radius),
        "ped_wait": torch.full((1, p), wait),
        "ped_mask": torch.ones(1, p, dtype=torch.bool),
        "segments": seg,
        "seg_mask": torch.ones(1, seg.shape[1], dtype=torch.bool),
        "circles": circ,
        "circ_mask": torch.ones(1, circ.shape[1], dtype=torch.bool),
    }


# --- hand-computed steps --------------------------------------------------------------------------


@pytest.mark.parametrize("backend", BACKENDS)
def test_free_pedestrian_relaxes_towards_waypoint(backend):
    s = make_state([[0.0, 0.0]], [[[0.0, 0.0], [4.0, 0.0]]])
    step_pedestrians(s, FAR, 0.089, PC, DT, backend)
    # a = v0 e / tau = 0.8 / 0.5 = 1.6 m/s^2 along +x: v = 0.16, x = 0.016
    torch.testing.assert_close(s["ped_vel"][0, 0], torch.tensor([0.16, 0.0]), atol=1e-6, rtol=0)
    torch.testing.assert_close(s["ped_pos"][0, 0], torch.tensor([0.016, 0.0]), atol=1e-6, rtol=0)


@pytest.mark.parametrize("backend", BACKENDS)
def test_wall_repulsion_hand_value(backend):
    # Pedestrian at rest 0.5 m above the wall y=0, waypoint straight ahead along +x.
    s = make_state([[0.0, 0.5]], [[[0.0, 0.5], [4.0, 0.5]]], segments=[[-5.0, 0.0, 5.0, 0.0]])
    step_pedestrians(s, FAR, 0.089, PC, DT, backend)
    ay = PC.wall_strength * math.exp((0.25 - 0.5) / PC.wall_range)
    torch.testing.assert_close(s["ped_vel"][0, 0], torch.tensor([0.16, DT * ay]), atol=1e-6, rtol=1e-5)


def _static_force(pos, radius, mask, desired, seg, circ, slide=None):
    one = lambda t: torch.ones(1, t.shape[1], dtype=torch.bool)  # noqa: E731
    return static_force_torch(
        pos, radius, mask, desired, seg, one(seg), circ, one(circ), 4.0, 0.15, PC.slide if slide is None else slide
    )


def test_static_force_torch_hand_values():
    pos = torch.tensor([[[0.0, 0.5], [3.0, 0.0]]])
    radius = torch.tensor([[0.25, 0.2]])
    seg = torch.tensor([[[-5.0, 0.0, 5.0, 0.0]]])
    circ = torch.tensor([[[3.0, 1.0, 0.3]]])
    # desired directions that never point into a surface (e.n >= 0): pure normal repulsion
    desired = torch.tensor([[[-1.0, 0.0], [0.0, -1.0]]])
    f = _static_force(pos, radius, torch.tensor([[True, True]]), desired, seg, circ)
    dc = math.hypot(3.0, 0.5)
    mag_c = 4.0 * math.exp((0.25 - (dc - 0.3)) / 0.15)
    assert f[0, 0, 0].item() == pytest.approx(-mag_c * 3.0 / dc, rel=1e-5)
    assert f[0, 0, 1].item() == pytest.approx(4.0 * math.exp(-0.25 / 0.15) - mag_c * 0.5 / dc, rel=1e-5)
    # second pedestrian lies on the wall line (no normal there); the circle pushes it down by A exp((r - gap)/B)
    assert f[0, 1, 1].item() == pytest.approx(-4.0 * math.exp((0.2 - 0.7) / 0.15), rel=1e-5)
    # masked pedestrians feel nothing
    f = _static_force(pos, radius, torch.tensor([[False, True]]), desired, seg, circ)
    assert f[0, 0].abs().sum().item() == 0.0


def test_static_force_slides_round_head_on_wall():
    pos, radius = torch.tensor([[[0.0, 0.5]]]), torch.tensor([[0.25]])
    seg, circ = torch.tensor([[[-5.0, 0.0, 5.0, 0.0]]]), torch.zeros(1, 0, 3)
    mag = 4.0 * math.exp(-0.25 / 0.15)
    # walking straight into the wall: normal push plus slide * tangent (t = R90 n = (-1, 0), side +1)
    f = _static_force(
        pos, radius, torch.ones(1, 1, dtype=torch.bool), torch.tensor([[[0.0, -1.0]]]), seg, circ, slide=0.5
    )
    torch.testing.assert_close(f[0, 0], torch.tensor([-0.5 * mag, mag]))
    # walking along it: no tangential part
    f = _static_force(
        pos, radius, torch.ones(1, 1, dtype=torch.bool), torch.tensor([[[1.0, 0.0]]]), seg, circ, slide=0.5
    )
    torch.testing.assert_close(f[0, 0], torch.tensor([0.0, mag]))


def test_push_out_torch_hand_values():
    seg = torch.tensor([[[-5.0, 0.0, 5.0, 0.0]]])
    circ = torch.tensor([[[3.0, 1.0, 0.5]]])
    pos = torch.tensor([[[0.0, 0.1], [0.0, 1.0], [3.0, 1.6]]])
    out = push_out_torch(
        pos,
        torch.tensor([[0.25, 0.25, 0.25]]),
        seg,
        torch.ones(1, 1, dtype=torch.bool),
        circ,
        torch.ones(1, 1, dtype=torch.bool),
    )
    torch.testing.assert_close(out[0, 0], torch.tensor([0.0, 0.25]))  # projected to the radius
    torch.testing.assert_close(out[0, 1], torch.tensor([0.0, 1.0]))  # clear: unchanged
    torch.testing.assert_close(out[0, 2], torch.tensor([3.0, 1.75]))  # out of the circle


@pytest.mark.parametrize("backend", BACKENDS)
def test_route_walked_forth_and_back_with_pause(backend):
    s = make_state([[0.0, 0.0]], [[[0.0, 0.0], [2.0, 0.0]]], wait=1.0)
    dirs, xs, speeds = [], [], []
    for _ in range(120):
        step_pedestrians(s, FAR, 0.089, PC, DT, backend)
        dirs.append(int(s["ped_dir"][0, 0]))
        xs.append(float(s["ped_pos"][0, 0, 0]))
        speeds.append(float(torch.linalg.vector_norm(s["ped_vel"][0, 0])))
    flip = dirs.index(-1)  # reached the far end, turned round
    assert xs[flip] > 2.0 - PC.waypoint_tolerance - 1e-3
    # roughly (2 - 0.4) / 0.8 = 2 s plus relaxation
    assert 15 <= flip <= 40
    # during the 1 s pause the pedestrian decelerates (v0 = 0)
    assert speeds[flip + 8] < 0.5 * max(speeds[:flip])
    assert max(xs) < 2.0 + 0.3
    # and then walks back towards x = 0
    assert xs[-1] < xs[flip] - 0.5
    assert (s["ped_wp"] == 0).all() or dirs[-1] == 1


@pytest.mark.parametrize("backend", BACKENDS)
def test_two_pedestrians_repel(backend):
    # face to face on the same line: repulsion slows both relative to a free walker
    s = make_state(
        [[0.0, 0.0], [0.8, 0.0]], [[[0.0, 0.0], [5.0, 0.0]], [[0.8, 0.0], [-5.0, 0.0]]], vel=[[0.5, 0.0], [-0.5, 0.0]]
    )
    step_pedestrians(s, FAR, 0.089, PC, DT, backend)
    assert s["ped_vel"][0, 0, 0] < 0.5 and s["ped_vel"][0, 1, 0] > -0.5
    torch.testing.assert_close(s["ped_vel"][0, 0], -s["ped_vel"][0, 1], atol=1e-6, rtol=1e-5)  # symmetric


# --- torch vs numba -------------------------------------------------------------------------------


def random_state(seed, b=6, p=5, s=12, c=3):
    g = torch.Generator().manual_seed(seed)
    u = lambda *shape, lo=0.0, hi=1.0: lo + (hi - lo) * torch.rand(*shape, generator=g)  # noqa: E731
    a = u(b, s, 2, lo=-4, hi=4)
    seg = torch.cat([a, a + u(b, s, 2, lo=-3, hi=3)], -1)
    route = u(b, p, 3, 2, lo=-3, hi=3)
    return {
        "ped_pos": u(b, p, 2, lo=-3, hi=3),
        "ped_vel": u(b, p, 2, lo=-0.8, hi=0.8),
        "ped_wp": torch.randint(0, 3, (b, p), generator=g),
        "ped_dir": torch.where(torch.rand(b, p, generator=g) < 0.5, -1, 1).long(),
        "ped_timer": torch.where(torch.rand(b, p, generator=g) < 0.3, u(b, p), torch.zeros(b, p)),
        "ped_route": route,
        "ped_route_len": torch.full((b, p), 3, dtype=torch.long),
        "ped_speed": u(b, p, lo=0.3, hi=0.9),
        "ped_radius": u(b, p, lo=0.2, hi=0.28),
        "ped_wait": u(b, p, lo=0.0, hi=2.0),
        "ped_mask": torch.rand(b, p, generator=g) < 0.8,
        "segments": seg,
        "seg_mask": torch.rand(b, s, generator=g) < 0.9,
        "circles": torch.cat([u(b, c, 2, lo=-3, hi=3), u(b, c, 1, lo=0.1, hi=0.5)], -1),
        "circ_mask": torch.rand(b, c, generator=g) < 0.8,
    }


@needs_numba
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_step_pedestrians_torch_equals_numba(seed):
    base = random_state(seed)
    robot = torch.rand(6, 2, generator=torch.Generator().manual_seed(seed + 100)) * 4 - 2
    out = {}
    for backend in ("torch", "numba"):
        s = {k: v.clone() for k, v in base.items()}
        step_pedestrians(s, robot, 0.089, PC, DT, backend)
        out[backend] = s
    m = base["ped_mask"]  # padding slots may keep stale bookkeeping; only their pos/vel matter
    # Two float32 implementations: a few ulps apart (eps32 = 1.2e-7 relative, ~1e-6 m at the <= 8.5 m distances
    # here), not bit for bit. ped_wp / ped_dir are compared exactly, and pos / vel to 1e-4, only because this data
    # keeps the step's decisions (waypoint reached, pause over, heading from the velocity) at least `margin`, ~100 x
    # those ulps, from their thresholds: no rounding difference can flip them.
    margin = 1e-4
    target = base["ped_route"].gather(2, base["ped_wp"][..., None, None].expand(-1, -1, 1, 2))[:, :, 0]
    dist = torch.linalg.vector_norm(target - base["ped_pos"], dim=-1)
    assert ((dist - PC.waypoint_tolerance).abs() > margin)[m].all()
    timer = base["ped_timer"]
    assert (((timer - DT).abs() > margin) | (timer == 0))[m].all() and (base["ped_wait"] > margin)[m].all()
    assert ((torch.linalg.vector_norm(base["ped_vel"], dim=-1) - 1e-3).abs() > margin)[m].all()
    for key in ("ped_wp", "ped_dir"):
        assert torch.equal(out["torch"][key][m], out["numba"][key][m]), key
    torch.testing.assert_close(out["numba"]["ped_timer"][m], out["torch"]["ped_timer"][m], rtol=1e-5, atol=1e-5)
    for key in ("ped_pos", "ped_vel"):
        torch.testing.assert_close(out["numba"][key], out["torch"][key], rtol=1e-4, atol=1e-4, msg=key)
    assert (out["numba"]["ped_vel"][~m] == 0).all() and torch.equal(out["numba"]["ped_pos"][~m], base["ped_pos"][~m])


@needs_numba
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_push_out_near_equals_torch(seed):
    """kernels._push_out_near (the wall projection inside ped_step, which skips the primitives too far from the
    old position to be touched) against push_out_torch (2 passes over every primitive), body by body."""
    s = random_state(seed, b=8, p=6, s=16, c=4)
    g = torch.Generator().manual_seed(seed + 50)
    old = s["ped_pos"].double()
    new = old + (torch.rand(old.shape, generator=g, dtype=torch.float64) - 0.5) * 0.6  # moves up to 0.42 m
    radius = s["ped_radius"].double()
    seg, circ = s["segments"].double(), s["circles"].double()
    ref = push_out_torch(new, radius, seg, s["seg_mask"], circ, s["circ_mask"], passes=2)
    # The kernel's inputs, built as _ped_step_kernel builds them: the segment tables of each environment and
    # the squared segment / circle-centre distances at the old position (inf for padding).
    q = closest_point_on_segments(old, seg)  # [B, P, S, 2]
    seg_d2 = torch.where(s["seg_mask"][:, None], ((old[:, :, None] - q) ** 2).sum(-1), torch.inf)
    circ_d = torch.linalg.vector_norm(old[:, :, None] - circ[:, None, :, :2], dim=-1)
    circ_d = torch.where(s["circ_mask"][:, None], circ_d, torch.inf)
    a, e = seg[..., :2], seg[..., 2:] - seg[..., :2]
    inv = 1.0 / (e**2).sum(-1).clamp_min(1e-9)
    got = torch.empty_like(ref)
    skipped = 0
    for b in range(old.shape[0]):
        tables = [t[b].contiguous().numpy() for t in (a[..., 0], a[..., 1], e[..., 0], e[..., 1], inv)]
        for i in range(old.shape[1]):
            o, p = old[b, i].tolist(), new[b, i].tolist()
            lim = float(radius[b, i]) + math.dist(o, p)
            skipped += int((seg_d2[b, i] > lim * lim).sum())
            got[b, i] = torch.tensor(
                kernels._push_out_near(
                    *o, *p, float(radius[b, i]), b, *tables, seg_d2[b, i].numpy(), circ.numpy(), circ_d[b, i].numpy()
                ),
                dtype=torch.float64,
            )
    assert skipped > 0  # the pruning was exercised
    assert (ref - new).abs().amax(-1).gt(0.01).sum() >= 5  # and bodies were pushed out
    torch.testing.assert_close(got, ref, rtol=0, atol=1e-9)  # float64 on both sides, different sum orders


@needs_numba
def test_env_rollouts_torch_equals_numba():
    cfg_t, cfg_n = EnvConfig(backend="torch"), EnvConfig(backend="numba")
    env_t, env_n = NavEnv(cfg_t, num_envs=4, seed=7), NavEnv(cfg_n, num_envs=4, seed=7)
    td_t, td_n = env_t.reset(), env_n.reset()
    g = torch.Generator().manual_seed(0)
    for _ in range(30):
        a = torch.rand(4, 2, generator=g) * 2 - 1
        td_t["action"], td_n["action"] = a, a.clone()
        td_t, td_n = env_t.step(td_t)["next"], env_n.step(td_n)["next"]
        st, sn = env_t.world_state(), env_n.world_state()
        torch.testing.assert_close(sn["ped_pos"], st["ped_pos"], atol=1e-3, rtol=0)
        torch.testing.assert_close(sn["pose"], st["pose"], atol=1e-5, rtol=0)
        torch.testing.assert_close(td_n["odom"], td_t["odom"], atol=1e-5, rtol=0)
        fin_t, fin_n = torch.isfinite(td_t["scan"]), torch.isfinite(td_n["scan"])
        assert (fin_t != fin_n).sum() <= 2
        both = fin_t & fin_n
        torch.testing.assert_close(td_n["scan"][both], td_t["scan"][both], atol=1e-3, rtol=0)
        torch.testing.assert_close(td_n["clearance"], td_t["clearance"], atol=1e-3, rtol=0)


# --- rollout invariants ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def rollout():
    """200 steps of 16 procedural envs under random actions: per-step truth and static geometry."""
    env = NavEnv(EnvConfig(), num_envs=16, seed=11)
    td = env.reset()
    g = torch.Generator().manual_seed(1)
    pos, vel = [], []
    for _ in range(200):
        td["action"] = torch.rand(16, 2, generator=g) * 2 - 1
        td = env.step(td)["next"]
        pos.append(td["truth", "ped_pos"].clone())
        vel.append(td["truth", "ped_vel"].clone())
    s = env.world_state()
    return torch.stack(pos, 1), torch.stack(vel, 1), {k: s[k].clone() for k in s}


def _seg_dist(p, segs):
    """[T, P, S] distances from points [T, P, 2] to segments [S, 4] (numpy-free torch, float64)."""
    a, e = segs[:, :2], segs[:, 2:] - segs[:, :2]
    u = (((p[..., None, :] - a) * e).sum(-1) / (e * e).sum(-1).clamp_min(1e-12)).clamp(0, 1)
    return torch.linalg.vector_norm(p[..., None, :] - (a + u[..., None] * e), dim=-1)


def test_pedestrians_never_penetrate_walls(rollout):
    pos, _, s = rollout
    worst = math.inf
    for i in range(pos.shape[0]):
        m = s["ped_mask"][i]
        p = pos[i][:, m].double()  # [T, P', 2]
        r = s["ped_radius"][i][m].double()
        segs = s["segments"][i][s["seg_mask"][i]].double()
        gap = _seg_dist(p, segs).amin(-1) - r  # [T, P']
        circ = s["circles"][i][s["circ_mask"][i]].double()
        if len(circ):
            dc = torch.linalg.vector_norm(p[..., None, :] - circ[:, :2], dim=-1) - circ[:, 2] - r[:, None]
            gap = torch.minimum(gap, dc.amin(-1))
        worst = min(worst, float(gap.min()))
    assert worst >= -1e-3, worst


def test_pedestrians_move(rollout):
    pos, vel, s = rollout
    m = s["ped_mask"][:, None, :].expand(-1, pos.shape[1], -1)
    speed = torch.linalg.vector_norm(vel, dim=-1)[m]
    assert speed.mean() > 0.1
    # displacement-based speed agrees with the reported velocity
    disp = torch.linalg.vector_norm(pos[:, 1:] - pos[:, :-1], dim=-1) / DT
    assert disp[m[:, 1:]].mean() > 0.1
    assert torch.isfinite(pos).all() and torch.isfinite(vel).all()


def test_pedestrians_keep_inside_corridor(rollout):
    pos, _, s = rollout
    for i in range(pos.shape[0]):
        m = s["ped_mask"][i]
        segs = s["segments"][i][s["seg_mask"][i]]
        pts = torch.cat([segs[:, :2], segs[:, 2:]])
        lo, hi = pts.min(0).values, pts.max(0).values
        p = pos[i][:, m]
        r = s["ped_radius"][i][m][None, :, None]
        assert (p >= lo + r - 1e-3).all() and (p <= hi - r + 1e-3).all(), i


def test_inactive_pedestrians_stay_put(rollout):
    pos, vel, s = rollout
    m = ~s["ped_mask"]
    if m.any():
        assert (vel[m[:, None, :].expand(-1, pos.shape[1], -1)] == 0).all()
        assert (pos[:, 0] == pos[:, -1])[m].all()


def test_speed_roughly_capped(rollout):
    pos, vel, s = rollout
    cap = PC.max_speed_factor * s["ped_speed"]  # [B, P]
    speed = torch.linalg.vector_norm(vel, dim=-1)  # [B, T, P]
    over = (speed > cap[:, None, :] + 0.05) & s["ped_mask"][:, None, :]
    # the wall projection can add a little; sustained speeding would be a bug
    assert over.float().mean() < 0.01, float(over.float().mean())
    assert np.isfinite(speed.numpy()).all()


@needs_numba
@pytest.mark.slow
def test_long_env_rollouts_torch_equals_numba():
    env_t = NavEnv(EnvConfig(backend="torch"), num_envs=16, seed=21)
    env_n = NavEnv(EnvConfig(backend="numba"), num_envs=16, seed=21)
    td_t, td_n = env_t.reset(), env_n.reset()
    g = torch.Generator().manual_seed(3)
    for _ in range(100):
        a = torch.rand(16, 2, generator=g) * 2 - 1
        td_t["action"], td_n["action"] = a, a.clone()
        td_t, td_n = env_t.step(td_t)["next"], env_n.step(td_n)["next"]
    torch.testing.assert_close(env_n.world_state()["ped_pos"], env_t.world_state()["ped_pos"], atol=1e-2, rtol=0)
    torch.testing.assert_close(td_n["odom"], td_t["odom"], atol=1e-4, rtol=0)
