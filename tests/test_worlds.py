"""Procedural corridors (layout invariants over many sampled worlds) and YAML world files."""

from __future__ import annotations

import math
import textwrap

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from dugmr.sim.config import EnvConfig, PedestrianConfig, PlannerConfig, ProceduralWorldConfig
from dugmr.sim.env import NavEnv
from dugmr.sim.worlds import FileWorld, ProceduralCorridors, WorldFileError, WorldSpec, make_generator

CFG = EnvConfig()
N_WORLDS = 200


@pytest.fixture(scope="module")
def worlds():
    return ProceduralCorridors(CFG).sample(N_WORLDS, torch.Generator().manual_seed(0))


# --- independent numpy geometry -------------------------------------------------------------------


def point_seg_dist(p, segs):
    """Distances [N, S] from points [N, 2] to segments [S, 4]."""
    a, b = segs[None, :, :2], segs[None, :, 2:]
    e = b - a
    len2 = np.maximum((e * e).sum(-1), 1e-12)
    u = np.clip(((p[:, None] - a) * e).sum(-1) / len2, 0, 1)
    q = a + u[..., None] * e
    return np.linalg.norm(p[:, None] - q, axis=-1)


def ray_hit(o, d, segs, circs):
    """First hit distance of one ray against segments [S, 4] and circles [C, 3] (outside all circles)."""
    best = math.inf
    for x1, y1, x2, y2 in segs:
        ex, ey = x2 - x1, y2 - y1
        det = -d[0] * ey + ex * d[1]
        if abs(det) < 1e-12:
            continue
        wx, wy = x1 - o[0], y1 - o[1]
        tt = (-wx * ey + ex * wy) / det
        u = (d[0] * wy - d[1] * wx) / det
        if tt >= 0 and 0 <= u <= 1:
            best = min(best, tt)
    for cx, cy, r in circs:
        f = np.array([o[0] - cx, o[1] - cy])
        b = d @ f
        disc = b * b - (f @ f - r * r)
        if disc >= 0 and -b - math.sqrt(disc) >= 0:
            best = min(best, -b - math.sqrt(disc))
    return best


def static_geometry(w, i):
    segs = w["segments"][i][w["seg_mask"][i]].double().numpy()
    circs = w["circles"][i][w["circ_mask"][i]].double().numpy()
    return segs, circs


def clearance(p, segs, circs):
    d = point_seg_dist(p, segs).min(-1)
    if len(circs):
        d = np.minimum(d, (np.linalg.norm(p[:, None] - circs[None, :, :2], axis=-1) - circs[None, :, 2]).min(-1))
    return d


def kind_of(w, i):
    """straight / L / T from the end walls (segment 3 d + 2 is direction d's end wall when it has an arm)."""
    ends = [3 * d + 2 for d in range(4) if w["seg_mask"][i, 3 * d + 2]]
    mids = [(w["segments"][i, j, :2] + w["segments"][i, j, 2:]).double().numpy() / 2 for j in ends]
    dirs = [m / np.linalg.norm(m) for m in mids]
    if len(dirs) == 3:
        return "T"
    assert len(dirs) == 2
    return "straight" if dirs[0] @ dirs[1] < -0.99 else "L"


# --- procedural worlds ----------------------------------------------------------------------------


def test_layout_shapes(worlds):
    k = N_WORLDS
    g = ProceduralCorridors(CFG)
    assert worlds["segments"].shape == (k, g.num_segments, 4)
    assert worlds["circles"].shape == (k, g.num_circles, 3)
    assert worlds["ped_route"].shape == (k, g.num_pedestrians, g.num_waypoints, 2)
    assert worlds["start"].shape == (k, 3) and worlds["goal"].shape == (k, 2)
    for key in worlds.keys():
        assert torch.isfinite(worlds[key].float()).all(), key


def test_same_seed_same_worlds():
    a = ProceduralCorridors(CFG).sample(16, torch.Generator().manual_seed(5))
    b = ProceduralCorridors(CFG).sample(16, torch.Generator().manual_seed(5))
    c = ProceduralCorridors(CFG).sample(16, torch.Generator().manual_seed(6))
    assert all(torch.equal(a[k], b[k]) for k in a.keys())
    assert not torch.equal(a["segments"], c["segments"])


def test_geometry_inside_planner_grid(worlds):
    res, (rows, cols) = CFG.planner.resolution, CFG.planner.size
    lo = worlds["origin"]
    hi = lo + torch.tensor([cols * res, rows * res])
    for i in range(N_WORLDS):
        segs, circs = static_geometry(worlds, i)
        pts = np.concatenate([segs[:, :2], segs[:, 2:]])
        assert (pts >= lo[i].numpy() + res).all() and (pts <= hi[i].numpy() - res).all()
        if len(circs):
            assert (circs[:, :2] - circs[:, 2:] >= lo[i].numpy()).all()
            assert (circs[:, :2] + circs[:, 2:] <= hi[i].numpy()).all()


def test_start_and_goal_clear_of_geometry(worlds):
    margin = 0.3
    for i in range(N_WORLDS):
        segs, circs = static_geometry(worlds, i)
        pts = np.stack([worlds["start"][i, :2].double().numpy(), worlds["goal"][i].double().numpy()])
        c = clearance(pts, segs, circs)
        assert (c > CFG.collision_distance + margin).all(), (i, c)
        # obstacles keep start_clearance from start and goal
        if len(circs):
            d = np.linalg.norm(pts[:, None] - circs[None, :, :2], axis=-1) - circs[None, :, 2]
            assert (d > CFG.world.start_clearance - 1e-4).all()


def test_start_goal_route_length_and_distinct(worlds):
    d = torch.linalg.vector_norm(worlds["start"][:, :2] - worlds["goal"], dim=-1)
    assert (d > CFG.goal_tolerance).all()
    # along the centreline route_length <= 10, so the straight distance is at most that plus lateral jitter
    assert (d <= CFG.world.route_length[1] + 1.0).all()


def test_start_inside_corridor_bounds(worlds):
    for i in range(N_WORLDS):
        segs, _ = static_geometry(worlds, i)
        pts = np.concatenate([segs[:, :2], segs[:, 2:]])
        lo, hi = pts.min(0), pts.max(0)
        for p in (worlds["start"][i, :2].numpy(), worlds["goal"][i].numpy()):
            assert (p > lo).all() and (p < hi).all()


def test_all_kinds_appear(worlds):
    kinds = [kind_of(worlds, i) for i in range(N_WORLDS)]
    counts = {k: kinds.count(k) for k in ("straight", "L", "T")}
    assert all(c > N_WORLDS / 6 for c in counts.values()), counts  # weights 1:1:1


def test_kind_restriction():
    cfg = EnvConfig(world=ProceduralWorldConfig(kinds=("L",), kind_probs=(1.0,)))
    w = ProceduralCorridors(cfg).sample(40, torch.Generator().manual_seed(1))
    assert {kind_of(w, i) for i in range(40)} == {"L"}


def test_pedestrian_counts_and_routes(worlds):
    n = worlds["ped_mask"].sum(-1)
    assert n.min() >= 3 and n.max() <= 5
    assert set(n.tolist()) == {3, 4, 5}
    m = worlds["ped_mask"]
    assert (worlds["ped_route_len"][m] >= 2).all()
    r, s = worlds["ped_radius"][m], worlds["ped_speed"][m]
    assert (r >= 0.2).all() and (r <= 0.28).all() and (s >= 0.3).all() and (s <= 0.9).all()
    # route waypoints are clear of walls by the body radius
    for i in range(N_WORLDS):
        segs, circs = static_geometry(worlds, i)
        for j in torch.nonzero(worlds["ped_mask"][i]).flatten().tolist():
            route = worlds["ped_route"][i, j].double().numpy()
            assert (clearance(route, segs, circs) >= worlds["ped_radius"][i, j].item() - 1e-4).all()


def test_pedestrian_start_clear_of_walls(worlds):
    for i in range(N_WORLDS):
        walls = worlds["segments"][i, :12][worlds["seg_mask"][i, :12]].double().numpy()
        m = worlds["ped_mask"][i]
        p = worlds["ped_start"][i][m].double().numpy()
        assert (point_seg_dist(p, walls).min(-1) >= worlds["ped_radius"][i][m].numpy() - 1e-4).all()


def test_pedestrian_start_clear_of_obstacles(worlds):
    bad = 0
    for i in range(N_WORLDS):
        segs, circs = static_geometry(worlds, i)
        m = worlds["ped_mask"][i]
        c = clearance(worlds["ped_start"][i][m].double().numpy(), segs, circs)
        bad += int((c < worlds["ped_radius"][i][m].numpy() - 1e-4).sum())
    assert bad == 0, f"{bad} pedestrians start inside static obstacles"


def test_obstacles_leave_min_gap(worlds):
    """From each obstacle, a lateral ray to the other geometry finds at least min_gap on one side."""
    min_gap = CFG.world.min_gap
    m = CFG.world.max_obstacles
    checked = 0
    for i in range(N_WORLDS):
        seg_all = worlds["segments"][i].double().numpy()
        seg_m = worlds["seg_mask"][i].numpy()
        circ_all = worlds["circles"][i].double().numpy()
        circ_m = worlds["circ_mask"][i].numpy()
        for j in range(m):
            own = list(range(12 + 4 * j, 16 + 4 * j))
            is_box = bool(seg_m[own].all())
            if not (is_box or circ_m[j]):
                continue
            if is_box:
                centre = seg_all[own, :2].mean(0)
            else:
                centre = circ_all[j, :2]
            lateral = np.array([0.0, 1.0]) if abs(centre[0]) > abs(centre[1]) else np.array([1.0, 0.0])
            others_s = seg_all[[s for s in range(len(seg_m)) if seg_m[s] and s not in own]]
            others_c = circ_all[[c for c in range(m) if circ_m[c] and c != j]]
            gaps = []
            for d in (lateral, -lateral):
                extent = ray_hit(centre, d, seg_all[own], []) if is_box else circ_all[j, 2]
                gaps.append(ray_hit(centre, d, others_s, others_c) - extent)
            assert max(gaps) >= min_gap - 1e-4, (i, j, gaps)
            checked += 1
    assert checked > N_WORLDS  # on average 2.5 obstacles per world


def test_obstacle_count_within_config_mostly(worlds):
    n = worlds["circ_mask"].sum(-1) + worlds["seg_mask"][:, 12:].sum(-1) // 4
    assert n.max() <= CFG.world.obstacles[1]
    assert (n >= CFG.world.obstacles[0]).float().mean() > 0.98


def test_obstacle_count_at_least_lower_bound():
    w = ProceduralCorridors(CFG).sample(2000, torch.Generator().manual_seed(0))
    n = w["circ_mask"].sum(-1) + w["seg_mask"][:, 12:].sum(-1) // 4
    assert (n >= CFG.world.obstacles[0]).all(), int((n < CFG.world.obstacles[0]).sum())


def _unreachable(cfg, seed=3, resets=3):
    env = NavEnv(cfg, num_envs=64, seed=seed)
    bad = []
    for _ in range(resets):
        env.reset()
        ok = env.planner.reachable(env.world_state())
        assert ok.shape == (64,)
        bad += torch.nonzero(~ok).flatten().tolist()
    return bad


def test_routes_reachable_by_planner():
    assert _unreachable(EnvConfig()) == []


def test_routes_reachable_with_finer_blocking():
    """The generator's geometry itself always leaves a route (planner band wider than one cell)."""
    cfg = EnvConfig(planner=PlannerConfig(blocked_distance=0.2))
    assert _unreachable(cfg) == []


def test_oversized_arm_rejected():
    cfg = EnvConfig(world=ProceduralWorldConfig(arm_length=(4.0, 12.0)))
    with pytest.raises(ValueError, match="planner"):
        make_generator(cfg)


# --- world files ----------------------------------------------------------------------------------

VALID = """
name: test_box
segments:
  - [0, 0, 6, 0]
  - [6, 0, 6, 2]
  - [6, 2, 0, 2]
  - [0, 2, 0, 0]
boxes:
  - {center: [3.0, 0.3], size: [0.4, 0.4], yaw: 0.0}
circles:
  - [4.5, 1.7, 0.15]
pedestrians:
  - {route: [[4.5, 1.4], [1.5, 1.4]], speed: 0.8, radius: 0.25}
  - {route: [[1.5, 0.8], [3.0, 1.0], [4.5, 0.8]], group: dense, wait: 1.0}
tasks:
  - {start: [0.5, 1.0, 0.0], goal: [5.5, 1.0]}
  - {start: [5.5, 1.0, 3.14], goal: [0.5, 1.0], group: dense, seed: 7}
"""


def write(tmp_path, text, name="world.yaml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def test_valid_world_file_loads(tmp_path):
    spec = WorldSpec.load(write(tmp_path, VALID))
    assert spec.name == "test_box"
    assert spec.segments.shape == (4 + 4, 4)  # walls + box edges
    assert spec.circles.shape == (1, 3)
    assert len(spec.routes) == 2 and spec.routes[1].shape == (3, 2)
    assert spec.tasks.shape == (2, 5)
    assert spec.task_seed.tolist() == [0, 7]
    assert spec.ped_group == ["", "dense"]
    assert spec.bounds == pytest.approx((0.0, 0.0, 6.0, 2.0))
    # box edges: a 0.4 x 0.4 square around (3, 0.3)
    box = spec.segments[4:]
    assert box[:, 0].min().item() == pytest.approx(2.8) and box[:, 0].max().item() == pytest.approx(3.2)
    assert box[:, 1].min().item() == pytest.approx(0.1) and box[:, 1].max().item() == pytest.approx(0.5)


def test_env_runs_on_world_file(tmp_path):
    path = write(tmp_path, VALID)
    env = NavEnv(EnvConfig(world_file=str(path)), num_envs=2, seed=0)
    assert isinstance(env.generator, FileWorld)
    td = env.reset(TensorDict({"task_id": torch.tensor([0, 1])}, batch_size=[2]))
    s = env.world_state()
    torch.testing.assert_close(s["pose"], torch.tensor([[0.5, 1.0, 0.0], [5.5, 1.0, 3.14]]))
    torch.testing.assert_close(s["goal"], torch.tensor([[5.5, 1.0], [0.5, 1.0]]))
    assert s["ped_mask"].tolist() == [[True, False], [True, True]]  # group "dense" only in dense tasks
    torch.testing.assert_close(s["ped_pos"][0, 0], torch.tensor([4.5, 1.4]))  # first waypoint
    assert env.planner.reachable(s).all()
    for _ in range(5):
        td["action"] = torch.tensor([[1.0, 0.0], [1.0, 0.0]])
        td = env.step(td)["next"]
    assert td["scan"].shape == (2, 360)
    assert torch.isfinite(td["scan"]).any(dim=-1).all()  # the walls are within range
    assert not td["collision"].any()
    assert td["truth", "ped_pos"].shape == (2, 2, 2)


def test_world_file_without_pedestrians_or_circles(tmp_path):
    text = """
    segments: [[0, 0, 4, 0], [4, 0, 4, 2], [4, 2, 0, 2], [0, 2, 0, 0]]
    tasks: [{start: [0.5, 1.0, 0.0], goal: [3.5, 1.0]}]
    """
    env = NavEnv(EnvConfig(world_file=str(write(tmp_path, text))), num_envs=2, seed=0)
    td = env.reset()
    td["action"] = torch.zeros(2, 2)
    out = env.step(td)["next"]
    assert out["truth", "ped_pos"].shape == (2, 0, 2)
    assert torch.isfinite(out["reward"]).all()


def test_file_world_bad_task_id(tmp_path):
    gen = make_generator(EnvConfig(world_file=str(write(tmp_path, VALID))))
    with pytest.raises(ValueError, match="task_id"):
        gen.sample(1, torch.Generator().manual_seed(0), task_id=torch.tensor([5]))


@pytest.mark.parametrize(
    "text,needle",
    [
        ("segments: [[0, 0, 1, 0]]\n", "tasks"),
        ("segments: [[0, 0, 1, 0]]\ntasks: []\n", "tasks"),
        ("segments: [[0, 0, 1]]\ntasks: [{start: [0.5, 1, 0], goal: [1, 1.5]}]\n", "segments[0]"),
        ("segments: [[0, 0, 1, 0], [0, 0, x, 1]]\ntasks: [{start: [0.5, 1, 0], goal: [1, 1.5]}]\n", "segments[1]"),
        (
            "segments: [[0, 0, 1, 0]]\npedestrians: [{route: [[0, 0]]}]\n"
            "tasks: [{start: [0.5, 1, 0], goal: [1, 1.5]}]\n",
            "pedestrians[0].route",
        ),
        (
            "segments: [[0, 0, 1, 0]]\npedestrians: [{speed: 1.0}]\ntasks: [{start: [0.5, 1, 0], goal: [1, 1.5]}]\n",
            "route",
        ),
        (
            "segments: [[0, 0, 1, 0]]\npedestrians: [{route: [[0, 0], [1, 1]], speed: 9}]\n"
            "tasks: [{start: [0.5, 1, 0], goal: [1, 1.5]}]\n",
            "pedestrians[0].speed",
        ),
        ("segments: [[0, 0, 1, 0]]\ntasks: [{start: [0, 0], goal: [1, 1]}]\n", "tasks[0].start"),
        ("segments: [[0, 0, 1, 0]]\ntasks: [{goal: [1, 1]}]\n", "start"),
        ("segments: [[0, 0, 1, 0]]\nwalls: []\ntasks: [{start: [0.5, 1, 0], goal: [1, 1.5]}]\n", "walls"),
        (
            "segments: [[0, 0, 1, 0]]\ncircles: [[1, 1, -0.5]]\ntasks: [{start: [0.5, 1, 0], goal: [1, 1.5]}]\n",
            "circles[0]",
        ),
        ("boxes: [{center: [1, 1], size: [0, 1]}]\ntasks: [{start: [0.5, 1, 0], goal: [1, 1.5]}]\n", "boxes[0].size"),
        ("tasks: [{start: [0.5, 1, 0], goal: [1, 1.5]}]\n", "segments"),
        ("segments: [[0, 0, 1, 0]\ntasks: [\n", "not valid YAML"),
        ("- just\n- a list\n", "top level"),
        ("segments: [[0, 0, 40, 0]]\ntasks: [{start: [1, 1, 0], goal: [2, 1]}]\n", "planner.size"),
        ("segments: [[0, 0, 4, 0]]\ntasks: [{start: [1, 0.1, 0], goal: [2, 1]}]\n", "tasks[0].start"),
        ("segments: [[0, 0, 4, 0]]\ntasks: [{start: [1, 1, 0], goal: [2, 0.05]}]\n", "tasks[0].goal"),
        (
            "segments: [[0, 0, 4, 0]]\ncircles: [[2, 1, 0.3]]\ntasks: [{start: [1, 1, 0], goal: [2, 1.4]}]\n",
            "tasks[0].goal",
        ),
        (
            "segments: [[0, 0, 4, 0]]\npedestrians: [{route: [[1.2, 1], [3, 1]]}]\n"
            "tasks: [{start: [1, 1, 0], goal: [3, 1]}]\n",
            "pedestrians[0].route[0]",
        ),
    ],
)
def test_malformed_world_files(tmp_path, text, needle):
    path = write(tmp_path, text)
    with pytest.raises(WorldFileError) as info:
        make_generator(EnvConfig(world_file=str(path)))
    assert needle in str(info.value)


def test_missing_world_file(tmp_path):
    with pytest.raises(WorldFileError, match="not found"):
        WorldSpec.load(tmp_path / "nope.yaml")
    with pytest.raises(WorldFileError, match="not found"):
        NavEnv(EnvConfig(world_file=str(tmp_path / "nope.yaml")), num_envs=1)


def test_world_file_error_is_value_error():
    assert issubclass(WorldFileError, ValueError)


def test_pedestrian_config_count_zero_gives_no_pedestrians():
    cfg = EnvConfig(pedestrians=PedestrianConfig(count=(0, 0)))
    w = ProceduralCorridors(cfg).sample(8, torch.Generator().manual_seed(0))
    assert not w["ped_mask"].any()


@pytest.mark.slow
def test_routes_reachable_with_finer_blocking_many_worlds():
    cfg = EnvConfig(planner=PlannerConfig(blocked_distance=0.2))
    assert _unreachable(cfg, seed=17, resets=16) == []
