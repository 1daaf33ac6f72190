"""The building features of the procedural worlds (conf/env/building.yaml; BuildingConfig, EncounterConfig).

Checked against independent geometry (numpy distances, ray casts and a scipy flood fill over a fine grid),
not against the generator's own bookkeeping: doorway widths, a free corridor of a doorway's width from start
to goal past all furniture, dead ends off the planner's path, start and goal in free space, the behaviour
mix per pedestrian, the encounter scripts, determinism, TorchRL's spec check, and the config errors.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from scipy import ndimage
from torchrl.envs.utils import check_env_specs

from dugmr.config import ConfigError, from_dict
from dugmr.sim.config import PEDESTRIAN_MODES, EnvConfig
from dugmr.sim.env import NavEnv
from dugmr.sim.planner import Planner, planned_path
from dugmr.sim.world_checks import segments_intersect
from dugmr.sim.worlds import BUILDING_SEGMENTS, FURNITURE_WALL_GAP, ProceduralCorridors
from dugmr.stages.common import config_hash
from dugmr.stages.nominal_ppo import build_env, validation_config

ROOT = Path(__file__).resolve().parents[1]
N = 96  # worlds per property check


def compose_cfg(*overrides: str):
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        return compose(config_name="config", overrides=list(overrides))


def env_cfg(name: str = "building", **changes) -> EnvConfig:
    data = OmegaConf.to_container(compose_cfg(f"env={name}").env, resolve=True)
    for path, value in changes.items():  # "pedestrians__encounters__head_on_prob" -> nested key
        node = data
        *parents, leaf = path.split("__")
        for p in parents:
            node = node[p]
        node[leaf] = value
    return from_dict(EnvConfig, data)


CFG = env_cfg()


@pytest.fixture(scope="module")
def worlds():
    return ProceduralCorridors(CFG).sample(N, torch.Generator().manual_seed(0))


@pytest.fixture(scope="module")
def env():
    e = NavEnv(CFG, num_envs=N, seed=1)
    e.reset()
    return e


# --- independent numpy geometry ---------------------------------------------------------------------


def point_seg_dist(p: np.ndarray, segs: np.ndarray) -> np.ndarray:
    a, b = segs[None, :, :2], segs[None, :, 2:]
    e = b - a
    u = np.clip(((p[:, None] - a) * e).sum(-1) / np.maximum((e * e).sum(-1), 1e-12), 0, 1)
    return np.linalg.norm(p[:, None] - (a + u[..., None] * e), axis=-1)


def clearance(p: np.ndarray, segs: np.ndarray, circs: np.ndarray) -> np.ndarray:
    d = point_seg_dist(p, segs).min(-1)
    if len(circs):
        d = np.minimum(d, (np.linalg.norm(p[:, None] - circs[None, :, :2], axis=-1) - circs[None, :, 2]).min(-1))
    return d


def ray_hit(o: np.ndarray, d: np.ndarray, segs: np.ndarray) -> float:
    best = math.inf
    for x1, y1, x2, y2 in segs:
        ex, ey = x2 - x1, y2 - y1
        det = -d[0] * ey + ex * d[1]
        if abs(det) < 1e-12:
            continue
        wx, wy = x1 - o[0], y1 - o[1]
        t = (-wx * ey + ex * wy) / det
        u = (d[0] * wy - d[1] * wx) / det
        if t >= 0 and -1e-9 <= u <= 1 + 1e-9:
            best = min(best, t)
    return best


def geometry(s, i):
    segs = s["segments"][i][s["seg_mask"][i]].double().numpy()
    circs = s["circles"][i][s["circ_mask"][i]].double().numpy()
    return segs, circs


def extra(s, i, d, j):
    """Segment j (0..15) of direction d's building block, and whether it is on."""
    idx = 12 + BUILDING_SEGMENTS * d + j
    return s["segments"][i, idx].double().numpy(), bool(s["seg_mask"][i, idx])


# --- geometry ----------------------------------------------------------------------------------------


def test_building_config_has_the_features_on_and_the_corridor_config_has_them_off():
    assert ProceduralCorridors(CFG).building
    plain = ProceduralCorridors(EnvConfig())
    assert not plain.building and plain.num_segments == 12 + 4 * 4 and plain.num_waypoints == 3


def test_default_corridors_are_drawn_exactly_as_before_the_building_features():
    """Sums of a seed-123 batch recorded with the generator before this change (commit f4306f7)."""
    w = ProceduralCorridors(EnvConfig()).sample(32, torch.Generator().manual_seed(123))
    before = {
        "circles": 68.71871902048588,
        "goal": 2.2773860013694502,
        "ped_route": 51.82662344886921,
        "ped_speed": 97.32912367582321,
        "ped_start": 3.1210444457829,
        "ped_wait": 163.86694812774658,
        "seg_mask": 394.0,
        "segments": 493.1484879851341,
        "start": 3.7256166134029627,
    }
    assert {k: float(w[k].double().sum()) for k in before} == before


def test_sections_added_later_leave_the_config_hash_alone_at_their_defaults():
    """A config with the building, encounter, notice_below_speed and per-pedestrian range settings at their
    defaults hashes as the same config without them (the form of every run made before they existed, so those
    checkpoints verify); away from their defaults they count."""
    cfg = compose_cfg("stage=nominal", "run_dir=/tmp/unused")
    old = OmegaConf.create(OmegaConf.to_container(cfg, resolve=True))
    del old.env.world["building"]
    del old.env.pedestrians["encounters"]
    del old.env.pedestrians.animated["notice_below_speed"]
    del old.env.pedestrians["animated_ranges"]
    del old.env.pedestrians["reactive_ranges"]
    assert config_hash(old) == config_hash(cfg)
    for override in (
        "env.pedestrians.animated_ranges.fov=[90,200]",
        "env.pedestrians.reactive_ranges.robot_range=[0.5,0.7]",
    ):
        assert config_hash(compose_cfg("stage=nominal", "run_dir=/tmp/unused", override)) != config_hash(cfg), override
    assert config_hash(compose_cfg("stage=nominal", "run_dir=/tmp/unused", "env=building")) != config_hash(cfg)
    slow = compose_cfg("stage=nominal", "run_dir=/tmp/unused", "env.pedestrians.animated.notice_below_speed=0.05")
    assert config_hash(slow) != config_hash(cfg)


def test_doorway_widths_in_range_measured_by_rays(worlds):
    """From each doorway's middle, rays across the arm meet its two sides 0.9-1.2 m apart."""
    lo, hi = CFG.world.building.passage_width
    found = 0
    for i in range(N):
        segs, _ = geometry(worlds, i)
        for d in range(4):
            s14, on = extra(worlds, i, d, 14)
            s15, _ = extra(worlds, i, d, 15)
            if not on:
                continue
            mid = (s14[:2] + s14[2:] + s15[:2] + s15[2:]) / 4
            across = (s15[:2] - s14[:2]) / np.linalg.norm(s15[:2] - s14[:2])
            width = ray_hit(mid, across, segs) + ray_hit(mid, -across, segs)
            assert lo - 1e-4 <= width <= hi + 1e-4, (i, d, width)
            found += 1
    assert found > N / 2  # half of the route arms have one


def test_a_doorway_wide_corridor_joins_start_and_goal_past_all_furniture(worlds):
    """Flood fill (scipy, 8-connected, 5 cm cells) over the points at least 0.40 m from every wall and obstacle:
    start and goal are in one component, so a 0.8 m disc passes every doorway and every piece of furniture
    (the configured minimum, 0.9 m, less two cells of discretisation)."""
    res, need = 0.05, 0.40
    for i in range(N):
        segs, circs = geometry(worlds, i)
        pts = np.concatenate([segs[:, :2], segs[:, 2:]])
        x0, y0 = pts.min(0) - 0.2
        x1, y1 = pts.max(0) + 0.2
        xs, ys = np.arange(x0, x1, res), np.arange(y0, y1, res)
        grid = np.stack(np.meshgrid(xs, ys, indexing="xy"), axis=-1).reshape(-1, 2)
        free = (clearance(grid, segs, circs) >= need).reshape(len(ys), len(xs))
        labels, _ = ndimage.label(free, structure=np.ones((3, 3)))

        def label_at(p, labels=labels, xs=xs, ys=ys):
            return labels[int(round((p[1] - ys[0]) / res)), int(round((p[0] - xs[0]) / res))]

        a, b = label_at(worlds["start"][i, :2].numpy()), label_at(worlds["goal"][i].numpy())
        assert a > 0 and a == b, f"world {i}: start and goal not joined by a {2 * need} m wide free corridor"


def test_start_and_goal_in_free_space_and_clear(worlds):
    for i in range(N):
        segs, circs = geometry(worlds, i)
        pts = np.stack([worlds["start"][i, :2].double().numpy(), worlds["goal"][i].double().numpy()])
        assert (clearance(pts, segs, circs) > CFG.collision_distance + 0.3).all(), i
        # inside the walls: a ray in each of 8 directions meets a wall
        for p in pts:
            for ang in np.linspace(0, 2 * np.pi, 8, endpoint=False):
                assert math.isfinite(ray_hit(p, np.array([math.cos(ang), math.sin(ang)]), segs)), (i, p)


def test_generated_goals_reachable_by_the_planner_without_redraws(worlds):
    planner = Planner(CFG.planner)
    s = {k: worlds[k] for k in worlds.keys()}
    s.update(planner.build(s))
    assert bool(planner.reachable(s).all())


def test_the_env_redraws_a_world_whose_goal_is_sealed(monkeypatch):
    """A world the planner cannot solve never reaches an episode: seal every goal of the first draw."""
    gen = ProceduralCorridors(CFG)
    original = gen.sample
    calls = []

    def sealed(k, g, task_id=None):
        w = original(k, g, task_id)
        if not calls:  # a box of walls round each goal
            x, y = w["goal"][:, 0], w["goal"][:, 1]
            box = torch.stack(
                [
                    torch.stack([x - 0.3, y - 0.3, x + 0.3, y - 0.3], -1),
                    torch.stack([x + 0.3, y - 0.3, x + 0.3, y + 0.3], -1),
                    torch.stack([x + 0.3, y + 0.3, x - 0.3, y + 0.3], -1),
                    torch.stack([x - 0.3, y + 0.3, x - 0.3, y - 0.3], -1),
                ],
                dim=1,
            )
            w["segments"][:, -4:] = box
            w["seg_mask"][:, -4:] = True
        calls.append(k)
        return w

    e = NavEnv(CFG, num_envs=4, seed=0)
    e.generator = gen
    monkeypatch.setattr(gen, "sample", sealed)
    e.reset()
    assert len(calls) >= 2 and bool(e.planner.reachable(e.world_state()).all())


def arm_frames(s, i):
    """Per arm with an end wall: (direction unit u, lateral unit v, half width, junction half-side)."""
    out = []
    for d in range(4):
        if not bool(s["seg_mask"][i, 3 * d + 2]):
            continue
        end = s["segments"][i, 3 * d + 2].double().numpy()
        mid = (end[:2] + end[2:]) / 2
        u = mid / np.linalg.norm(mid)
        v = np.array([-u[1], u[0]])
        half = np.linalg.norm(end[2:] - end[:2]) / 2
        stub, on = extra(s, i, d, 0)
        inner = abs(stub[:2] @ u) if on else half
        out.append((u, v, half, inner))
    return out


def test_dead_ends_are_off_the_planners_path(env):
    """The global path enters neither a dead-end branch (deeper than 0.5 m) nor an arm that holds neither the
    start nor the goal (farther than 0.5 m past the junction): a T's third arm and the dead-end stubs."""
    s, pc = env.world_state(), env.cfg.planner
    branches = stubs = 0
    for i in range(N):
        path = np.array(planned_path(s, i, pc))
        assert len(path) > 1
        for d in range(4):
            for side in (0, 1):
                n1, on = extra(s, i, d, 3 + 4 * side)
                n2, _ = extra(s, i, d, 4 + 4 * side)
                depth = np.linalg.norm(n1[2:] - n1[:2])
                if not on or depth < 1.5:
                    continue
                branches += 1
                mouth, back = n1[:2], n1[2:]
                inward = (back - mouth) / depth
                along = (n2[:2] - n1[:2]) / np.linalg.norm(n2[:2] - n1[:2])
                rel = path - mouth
                inside = ((rel @ along) > 0) & ((rel @ along) < np.linalg.norm(n2[:2] - n1[:2])) & (rel @ inward > 0.5)
                assert not inside.any(), f"world {i}: the path enters a dead-end branch"
        ends = [s["start"][i, :2].double().numpy(), s["goal"][i].double().numpy()]
        for u, v, half, inner in arm_frames(s, i):
            if any(p @ u > inner - 0.3 and abs(p @ v) < half for p in ends):
                continue  # a route arm
            stubs += 1
            deep = (path @ u > inner + 0.5) & (np.abs(path @ v) < half)
            assert not deep.any(), f"world {i}: the path enters a dead-end arm"
    assert branches > 5 and stubs > 5


def test_furniture_of_realistic_sizes_against_walls(worlds):
    """Boxes no larger than a bed, circles within the chair and obstacle radii, edges axis-aligned (long side
    along the arm); furniture (a box longer than the generic obstacles) within FURNITURE_WALL_GAP of a wall."""
    bl, m = CFG.world.building, CFG.world.max_obstacles
    first = 12 + 4 * BUILDING_SEGMENTS
    longest = []
    for i in range(N):
        walls = worlds["segments"][i, :first][worlds["seg_mask"][i, :first]].double().numpy()
        for j in range(m):
            own = worlds["segments"][i, first + 4 * j : first + 4 * j + 4].double().numpy()
            if not bool(worlds["seg_mask"][i, first + 4 * j : first + 4 * j + 4].all()):
                continue
            sides = np.linalg.norm(own[:, 2:] - own[:, :2], axis=-1)
            assert sides.max() <= bl.bed_size[1] + 1e-4 and sides.min() >= 2 * CFG.world.obstacle_size[0] - 1e-4
            assert np.allclose(np.abs(own[:, 2:] - own[:, :2]).min(-1), 0, atol=1e-4)  # axis-aligned edges
            if sides.max() > 2 * CFG.world.obstacle_size[1] + 1e-4:
                assert point_seg_dist(own[:, :2], walls).min() <= FURNITURE_WALL_GAP + 1e-4, (i, j)
            longest.append(sides.max())
        r = worlds["circles"][i][worlds["circ_mask"][i], 2].numpy()
        assert ((r >= CFG.world.obstacle_size[0] - 1e-4) & (r <= bl.chair_radius[1] + 1e-4)).all()
    assert max(longest) > bl.cart_size[1]  # beds and desks do occur


def test_pedestrian_routes_stay_in_the_corridors(worlds):
    """Every waypoint is its radius clear of the geometry's walls and no leg crosses a wall or a doorway's
    side: routes through a doorway pass its opening; companions' offset routes stay inside."""
    walls_end = 12 + 4 * BUILDING_SEGMENTS
    for i in range(N):
        walls = worlds["segments"][i, :walls_end][worlds["seg_mask"][i, :walls_end]]
        for j in worlds["ped_mask"][i].nonzero().flatten().tolist():
            route = worlds["ped_route"][i, j]
            r = float(worlds["ped_radius"][i, j])
            assert (point_seg_dist(route.double().numpy(), walls.double().numpy()).min(-1) >= r - 1e-3).all(), (i, j)
            legs = torch.cat([route[:-1], route[1:]], dim=-1)
            assert not segments_intersect(legs, walls).any(), (i, j)


# --- pedestrians ---------------------------------------------------------------------------------------


def test_modes_drawn_per_pedestrian_with_the_configured_mix():
    w = ProceduralCorridors(CFG).sample(1500, torch.Generator().manual_seed(3))
    modes = w["ped_mode"][w["ped_mask"]]
    n = modes.numel()
    shares = CFG.pedestrians.modes.shares()
    for code, share in enumerate(shares):
        got = float((modes == code).float().mean())
        assert abs(got - share) < 4 * math.sqrt(share * (1 - share) / n) + 1e-9, (PEDESTRIAN_MODES[code], got)
    # per pedestrian, not per world: most worlds mix modes
    mixed = [len(set(w["ped_mode"][i][w["ped_mask"][i]].tolist())) > 1 for i in range(1500)]
    assert np.mean(mixed) > 0.6


def test_head_on_pedestrian_walks_from_the_goal_to_the_start():
    cfg = env_cfg(pedestrians__encounters__head_on_prob=1.0)
    w = ProceduralCorridors(cfg).sample(64, torch.Generator().manual_seed(4))
    assert torch.allclose(w["ped_route"][:, 0, 0], w["goal"]) and torch.allclose(
        w["ped_route"][:, 0, -1], w["start"][:, :2]
    )
    assert torch.allclose(w["ped_start"][:, 0], w["goal"]) and (w["ped_start_wp"][:, 0] == 1).all()
    assert (w["ped_start_delay"][:, 0] == 0).all()


def test_crossing_pedestrian_crosses_the_start_arm_at_the_junction_in_time():
    cfg = env_cfg(pedestrians__encounters__crossing_prob=1.0, pedestrians__encounters__group_prob=0.0)
    w = ProceduralCorridors(cfg).sample(64, torch.Generator().manual_seed(5))
    start = w["start"][:, :2]
    # the start's arm is its larger coordinate's axis once it is past the lateral jitter (<= 0.24 m)
    keep = start.abs().amax(-1) > 0.3
    assert int(keep.sum()) > 40
    e0, e1, start = w["ped_route"][keep, 2, 0], w["ped_route"][keep, 2, -1], start[keep]
    arm = (start.abs()[:, :1] >= start.abs()[:, 1:]).float() * torch.tensor([[1.0, -1.0]]) + torch.tensor([[0.0, 1.0]])
    # the endpoints lie on the axis through the junction perpendicular to the start's arm, on both sides
    assert torch.allclose((e0 * arm).sum(-1), torch.zeros(len(e0)), atol=1e-5)
    assert ((e0 * (1 - arm)).sum(-1) * (e1 * (1 - arm)).sum(-1) < 0).all()
    # it starts walking so as to reach the junction when a 0.2 m/s robot does
    t_robot = (start * arm).sum(-1).abs() / 0.2
    t_ped = torch.linalg.vector_norm(e0, dim=-1) / w["ped_speed"][keep, 2]
    assert torch.allclose(w["ped_start_delay"][keep, 2], (t_robot - t_ped).clamp(min=0), atol=0.05)


def test_walking_pairs_share_speed_and_walk_abreast():
    cfg = env_cfg(pedestrians__encounters__group_prob=1.0, world__building__passage_prob=0.0)
    w = ProceduralCorridors(cfg).sample(64, torch.Generator().manual_seed(6))
    party, m = w["ped_party"], w["ped_mask"]
    pairs = (party[:, 0] >= 0) & (party[:, 0] == party[:, 1])
    assert float(pairs.float().mean()) > 0.6
    lo, hi = cfg.pedestrians.encounters.group_spacing
    for i in pairs.nonzero().flatten().tolist():
        assert m[i, :2].all() and w["ped_speed"][i, 0] == w["ped_speed"][i, 1]
        assert torch.equal(w["ped_pause"][i, 0], w["ped_pause"][i, 1])
        gap = torch.linalg.vector_norm(w["ped_start"][i, 0] - w["ped_start"][i, 1])
        assert gap <= hi * 2 + 1e-4  # the miter of a bend at most doubles it
        assert gap >= 0.2  # side by side, not on top of each other
    # no party of one
    for i in range(64):
        labels = party[i][party[i] >= 0].tolist()
        assert all(labels.count(x) == 2 for x in labels)


def test_pauses_at_the_junction_within_range():
    cfg = env_cfg(pedestrians__encounters__pause_prob=1.0, pedestrians__encounters__group_prob=0.0)
    w = ProceduralCorridors(cfg).sample(64, torch.Generator().manual_seed(7))
    m = w["ped_mask"]
    pz = w["ped_pause"][m]
    lo, hi = cfg.pedestrians.encounters.pause_time
    assert ((pz[:, 3] >= lo) & (pz[:, 3] <= hi)).all()
    assert (pz[:, [0, 1, 2, 4, 5, 6]] == 0).all()


def test_same_seed_same_worlds_other_seed_other_worlds():
    a = ProceduralCorridors(CFG).sample(16, torch.Generator().manual_seed(9))
    b = ProceduralCorridors(CFG).sample(16, torch.Generator().manual_seed(9))
    c = ProceduralCorridors(CFG).sample(16, torch.Generator().manual_seed(10))
    assert all(torch.equal(a[k], b[k]) for k in a.keys())
    assert not torch.equal(a["segments"], c["segments"])
    e1, e2 = NavEnv(CFG, num_envs=4, seed=2), NavEnv(CFG, num_envs=4, seed=2)

    def forward(td):  # a fixed action: the rollouts differ only if the envs do
        return td.set("action", torch.full((4, 2), 0.5))

    r1, r2 = (e.rollout(5, policy=forward, break_when_any_done=False) for e in (e1, e2))
    assert torch.equal(r1["next", "scan"], r2["next", "scan"])


def test_env_with_the_building_config_passes_check_env_specs():
    check_env_specs(NavEnv(CFG, num_envs=3, seed=0))


def test_dense_crowd_curriculum_config():
    cfg = env_cfg("building_dense")
    w = ProceduralCorridors(cfg).sample(32, torch.Generator().manual_seed(0))
    n = w["ped_mask"].sum(-1)
    assert n.min() >= 5 and n.max() <= 8 and w["ped_mask"].shape[1] == 8


# --- validation set and config errors ----------------------------------------------------------------------


def test_validation_distribution_is_chosen_in_config():
    plain = compose_cfg("stage=nominal", "run_dir=/tmp/unused")
    assert validation_config(plain) is plain  # validation=train: the training env itself
    cfg = compose_cfg("stage=nominal", "run_dir=/tmp/unused", "validation=building")
    val = validation_config(cfg)
    assert val.env.world.building.passage_prob > 0 and float(val.env.pedestrians.modes.reactive) == 0.2
    assert cfg.env.world.building.passage_prob == 0  # the training env is untouched
    # only worlds and pedestrians come from the validation distribution: the robot and sensor stay the training's
    odd = compose_cfg("stage=nominal", "run_dir=/tmp/unused", "validation=building", "env.lidar.range_max=6.0")
    assert validation_config(odd).env.lidar.range_max == 6.0
    e = build_env(val, 4, int(cfg.stage.eval.seed), exclude=["scan", "tracks", "truth"])
    base = e.base_env
    assert base.generator.building and base.cfg.pedestrians.modes.unaware == 0.4
    e.close()


def test_invalid_validation_env_names_the_validation_group():
    cfg = compose_cfg(
        "stage=nominal", "run_dir=/tmp/unused", "validation=building", "validation.env.pedestrians.modes.reactive=0.9"
    )
    with pytest.raises(ConfigError, match="validation=building.*pedestrians.modes"):
        validation_config(cfg)


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        (
            {"world__building__passage_prob": 1.5},
            r"world.building.passage_prob=1.5 is outside the allowed range \[0.0, 1.0\]",
        ),
        (
            {"world__building__passage_width": [0.5, 1.2]},
            r"world.building.passage_width\[0\]=0.5 must be >= 2 \* planner",
        ),
        ({"world__building__recess_prob": 0.7, "world__building__dead_end_prob": 0.5}, "must sum to at most 1"),
        ({"world__building__furniture_weights": [1.0, 1.0]}, "furniture_weights=.*one non-negative weight per kind"),
        ({"world__building__dead_end_depth": [1.5, 9.0]}, r"dead_end_depth\[1\]=9.0 plus half of world.width\[1\]"),
        ({"world__building__open_junction_size": [3.0, 14.0]}, r"open_junction_size\[1\]=14.0 leaves less than 2 m"),
        ({"pedestrians__encounters__group_prob": -0.1}, r"pedestrians.encounters.group_prob=-0.1 is outside"),
        (
            {"pedestrians__encounters__pause_time": [5.0, 1.0]},
            r"pedestrians.encounters.pause_time=.*low must not exceed",
        ),
        (
            {"pedestrians__encounters__robot_speed": 0.0},
            r"pedestrians.encounters.robot_speed=0.0 is outside the allowed range \(0.0",
        ),
    ],
)
def test_config_errors_name_the_field_and_range(changes, message):
    with pytest.raises(ConfigError, match=message):
        env_cfg(**changes)


def test_unknown_building_field_is_named():
    data = OmegaConf.to_container(compose_cfg("env=building").env, resolve=True)
    data["world"]["building"]["door_prob"] = 0.5
    with pytest.raises(ConfigError, match=r"world.building.door_prob"):
        from_dict(EnvConfig, data)


def test_a_tiny_nominal_run_on_the_building_worlds_logs_the_building_validation(tmp_path):
    """One update of 2 envs x 16 steps on env=building, validated on validation=building (2 tasks, 5 steps)."""
    from dugmr.stages import nominal_ppo

    tiny = [
        "stage=nominal",
        "experiment=smoke",
        "observation=ogm",
        "env=building",
        "validation=building",
        "stage.num_envs=2",
        "stage.frames_per_batch=32",
        "stage.total_frames=32",
        "stage.ppo.minibatch_size=16",
        "stage.eval.episodes=2",
        "stage.eval.max_steps=5",
        "stage.eval.final=true",
        "stage.log.curve_every=1000",
        "stage.progress=false",
        f"run_dir={tmp_path / 'run'}",
    ]
    out = nominal_ppo.run(compose_cfg(*tiny))
    assert out["eval/episodes"] == 2.0 and 0.0 <= out["eval/SR"] <= 1.0
    rows = [line for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines() if "eval/SR" in line]
    assert rows
    saved = OmegaConf.load(tmp_path / "run" / "config.yaml")
    assert saved.validation.name == "building" and saved.env.world.building.passage_prob > 0


def test_building_worlds_step_alike_on_the_torch_and_numba_paths():
    """The torch reference step and the fused numba step on building worlds (7-waypoint routes, pauses, walking
    pairs, the three modes): the same worlds, and pedestrian and robot states within float32 tolerance over 15
    steps (two float implementations, not bit for bit)."""
    from dugmr.sim import kernels

    if not kernels.AVAILABLE:
        pytest.skip("no numba")
    data = OmegaConf.to_container(compose_cfg("env=building").env, resolve=True)
    envs = [NavEnv(from_dict(EnvConfig, {**data, "backend": b}), num_envs=8, seed=4) for b in ("torch", "numba")]
    tds = [e.reset() for e in envs]
    s_t, s_n = (e.world_state() for e in envs)
    keys = ("segments", "seg_mask", "ped_route", "ped_mode", "ped_party", "ped_pause", "ped_traits", "start", "goal")
    for key in keys:
        assert torch.equal(s_t[key], s_n[key]), key
    assert (s_t["ped_party"] >= 0).any() and len(set(s_t["ped_mode"][s_t["ped_mask"]].tolist())) > 1
    for _ in range(15):
        tds = [e.step(td.set("action", torch.full((8, 2), 0.3))) for e, td in zip(envs, tds, strict=True)]
        tds = [e.step_mdp(td) for e, td in zip(envs, tds, strict=True)]
        s_t, s_n = (e.world_state() for e in envs)
        torch.testing.assert_close(s_n["ped_pos"], s_t["ped_pos"], atol=1e-4, rtol=1e-4)
        torch.testing.assert_close(s_n["pose"], s_t["pose"], atol=1e-4, rtol=1e-4)
