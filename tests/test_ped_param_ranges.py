"""Per-pedestrian perception parameters (PedestrianConfig.animated_ranges / reactive_ranges, issue 19): the draw
(in range, per pedestrian, by seed), a zero-width range stepping exactly as the scalar, the torch reference
against the numba kernel with ranges on, world files keeping the scalars, and the config errors."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

from dugmr.config import ConfigError, from_dict
from dugmr.sim import kernels
from dugmr.sim.config import EnvConfig, PedestrianConfig
from dugmr.sim.env import NavEnv
from dugmr.sim.pedestrians import draw_traits, step_pedestrians
from dugmr.sim.worlds import ProceduralCorridors, make_generator

DT = 0.1
ROBOT_R = 0.089
needs_numba = pytest.mark.skipif(not kernels.AVAILABLE, reason="no numba")
ANIMATED, REACTIVE = 1, 0

# every ranged field: trait column -> (section, field, [low, high], an angle stored as cos(angle / 2))
RANGES = {
    "animated_strength": ("animated_ranges", "robot_strength", (0.5, 4.0), False),
    "animated_range": ("animated_ranges", "robot_range", (0.3, 0.6), False),
    "animated_cos_half_fov": ("animated_ranges", "fov", (90.0, 200.0), True),
    "animated_view_range": ("animated_ranges", "view_range", (2.0, 5.0), False),
    "animated_delay": ("animated_ranges", "reaction_delay", (0.0, 1.0), False),
    "animated_stop_distance": ("animated_ranges", "stop_distance", (0.0, 1.5), False),
    "animated_cos_half_stop": ("animated_ranges", "stop_angle", (60.0, 150.0), True),
    "animated_notice_speed": ("animated_ranges", "notice_below_speed", (0.05, 0.3), False),
    "robot_strength": ("reactive_ranges", "robot_strength", (2.0, 6.0), False),
    "robot_range": ("reactive_ranges", "robot_range", (0.45, 0.8), False),
}
MIX = {"reactive": 0.3, "animated": 0.5, "unaware": 0.2}


def env_data(ranges=None, **peds) -> dict:
    """A plain env mapping: procedural corridors, the three modes mixed, ``ranges`` {trait column: pair}."""
    p: dict = {"modes": MIX, **peds}
    for col, pair in (ranges or {}).items():
        section, fld = RANGES[col][:2]
        p.setdefault(section, {})[fld] = list(pair)
    return {"pedestrians": p}


def cfg_of(ranges=None, **peds) -> EnvConfig:
    return from_dict(EnvConfig, env_data(ranges, **peds))


def as_field(col: str, values: torch.Tensor) -> torch.Tensor:
    """A trait column back in the config's units (angles in degrees from their cos(angle / 2))."""
    return torch.rad2deg(2 * torch.acos(values.double().clamp(-1, 1))) if RANGES[col][3] else values.double()


def test_sampled_values_lie_in_their_ranges_and_differ_between_pedestrians():
    cfg = cfg_of({c: r[2] for c, r in RANGES.items()})
    w = ProceduralCorridors(cfg).sample(64, torch.Generator().manual_seed(3))
    tr, m = w["ped_traits"], w["ped_mask"]
    assert tr.shape == (*m.shape, len(kernels.PED_TRAITS)) and tr.dtype == torch.float32
    for j, col in enumerate(kernels.PED_TRAITS):
        lo, hi = RANGES[col][2]
        v = as_field(col, tr[..., j][m])
        tol = 1e-3 if RANGES[col][3] else 1e-6 * max(1.0, hi)  # float32 cosines, turned back into degrees
        assert float(v.min()) >= lo - tol and float(v.max()) <= hi + tol, col
        assert float(v.max() - v.min()) > 0.5 * (hi - lo), col  # ~300 draws spread over the range
        # pedestrians of one world differ (every world with at least two pedestrians)
        x = tr[..., j]
        vmax, vmin = x.masked_fill(~m, -math.inf).amax(1), x.masked_fill(~m, math.inf).amin(1)
        assert bool((vmax > vmin)[m.sum(1) >= 2].all()), col


def test_a_field_without_range_keeps_the_scalar_and_no_range_draws_nothing():
    cfg = cfg_of({"animated_strength": (0.5, 4.0)}, animated={"fov": 150.0, "stop_angle": 100.0})
    tr = ProceduralCorridors(cfg).sample(8, torch.Generator().manual_seed(0))["ped_traits"]
    j = kernels.PED_TRAITS.index
    assert bool((tr[..., j("animated_cos_half_fov")] == torch.tensor(math.cos(math.radians(75.0)))).all())
    assert bool((tr[..., j("animated_cos_half_stop")] == torch.tensor(math.cos(math.radians(50.0)))).all())
    assert bool((tr[..., j("robot_strength")] == 4.0).all()) and bool((tr[..., j("animated_range")] == 0.3).all())
    # all null (the default): no ped_traits, and the same worlds as a config without the sections
    a = ProceduralCorridors(cfg_of()).sample(8, torch.Generator().manual_seed(0))
    assert "ped_traits" not in a.keys()
    b = ProceduralCorridors(from_dict(EnvConfig, {"pedestrians": {"modes": MIX}})).sample(
        8, torch.Generator().manual_seed(0)
    )
    assert all(torch.equal(a[k], b[k]) for k in b.keys())


def test_the_draw_is_deterministic_by_seed():
    cfg = cfg_of({c: r[2] for c, r in RANGES.items()})
    cfg = dataclasses.replace(cfg, world_pool=1)  # only the worlds the reset needs
    e1, e2, e3 = (NavEnv(cfg, num_envs=4, seed=s) for s in (5, 5, 6))
    for e in (e1, e2, e3):
        e.reset()
    t1, t2, t3 = (e.world_state()["ped_traits"] for e in (e1, e2, e3))
    assert torch.equal(t1, t2) and not torch.equal(t1, t3)
    g1, g2 = torch.Generator().manual_seed(9), torch.Generator().manual_seed(9)
    assert torch.equal(draw_traits(cfg.pedestrians, 4, 5, g1), draw_traits(cfg.pedestrians, 4, 5, g2))


def initial_state(world) -> dict[str, torch.Tensor]:
    s = {k: world[k].clone() for k in world.keys()}
    k, p = s["ped_mask"].shape
    s.update(
        ped_pos=s["ped_start"].clone(),
        ped_vel=torch.zeros(k, p, 2),
        ped_wp=s["ped_start_wp"].clone(),
        ped_dir=torch.ones(k, p, dtype=torch.long),
        ped_timer=s["ped_start_delay"].clone(),
        ped_seen=torch.zeros(k, p),
    )
    return s


def rollout(s, cfg: PedestrianConfig, backend: str, steps: int) -> list[torch.Tensor]:
    """Pedestrian positions over ``steps`` steps with the robot driving from its start towards the goal at a
    speed that crosses 0.1 m/s (so a notice_below_speed between takes effect part of the time); the longest
    sight timer on the way in ``s["max_seen"]``."""
    start, goal = s["start"][:, :2], s["goal"]
    heading = (goal - start) / torch.linalg.vector_norm(goal - start, dim=-1, keepdim=True)
    out, xy = [], start.clone()
    for t in range(steps):
        v = 0.05 + 0.2 * ((t // 10) % 2)  # 0.05 and 0.25 m/s, 10 steps each
        s["command"] = torch.tensor([[v, 0.0]]).expand(xy.shape[0], 2).clone()
        step_pedestrians(s, xy, ROBOT_R, cfg, DT, backend)
        xy = xy + DT * v * heading
        out.append(s["ped_pos"].clone())
        s["max_seen"] = torch.maximum(s.get("max_seen", torch.zeros_like(s["ped_seen"])), s["ped_seen"])
    return out


def test_a_zero_width_range_steps_exactly_as_the_scalar():
    """[x, x] for every field against the scalar x (torch path): the same positions, bit for bit."""
    an = {
        "robot_strength": 2.5,
        "robot_range": 0.45,
        "fov": 170.0,
        "view_range": 3.5,
        "reaction_delay": 0.3,
        "stop_distance": 1.2,
        "stop_angle": 120.0,
        "notice_below_speed": 0.1,
    }
    scalar = cfg_of(animated=an, robot_strength=3.0, robot_range=0.5)
    reactive = {"robot_strength": 3.0, "robot_range": 0.5}
    zero = {c: (an if sec == "animated_ranges" else reactive)[f] for c, (sec, f, _, _) in RANGES.items()}
    ranged = cfg_of({c: (x, x) for c, x in zero.items()}, animated=an, **reactive)
    world = ProceduralCorridors(ranged).sample(16, torch.Generator().manual_seed(1))
    assert "ped_traits" in world.keys()
    s_r = initial_state(world)
    s_s = {k: v.clone() for k, v in s_r.items() if k != "ped_traits"}
    a = rollout(s_r, ranged.pedestrians, "torch", 80)
    b = rollout(s_s, scalar.pedestrians, "torch", 80)
    for t, (x, y) in enumerate(zip(a, b, strict=True)):
        assert torch.equal(x, y), t
    # the robot was seen past the delay: the animated terms were exercised
    assert float(s_r["max_seen"].max()) >= 0.3 and torch.equal(s_r["max_seen"], s_s["max_seen"])
    assert not torch.equal(a[-1], a[0])


def test_per_pedestrian_values_change_the_motion():
    """The per-pedestrian values are read: the same world with the traits of another seed moves differently."""
    cfg = cfg_of({c: r[2] for c, r in RANGES.items()})
    world = ProceduralCorridors(cfg).sample(16, torch.Generator().manual_seed(1))
    s1 = initial_state(world)
    s2 = {k: v.clone() for k, v in s1.items()}
    s2["ped_traits"] = draw_traits(cfg.pedestrians, 16, s1["ped_mask"].shape[1], torch.Generator().manual_seed(77))
    a = rollout(s1, cfg.pedestrians, "torch", 40)
    b = rollout(s2, cfg.pedestrians, "torch", 40)
    assert not torch.equal(a[-1], b[-1])


@needs_numba
@pytest.mark.parametrize("seed", [0, 1])
def test_ranges_torch_equals_numba_on_random_states(seed):
    """One step of the fused kernel against the torch reference, every mode, every parameter per pedestrian."""
    from test_pedestrians import random_state

    base = random_state(seed, b=8)
    g = torch.Generator().manual_seed(seed + 50)
    b, p = base["ped_mask"].shape
    base["ped_mode"] = torch.randint(0, 3, (b, p), generator=g)
    base["ped_party"] = torch.full((b, p), -1, dtype=torch.long)
    base["ped_pause"] = torch.zeros(b, p, 3)
    base["ped_seen"] = torch.randint(0, 12, (b, p), generator=g).float() * DT + 0.05  # off the delay's grid
    base["command"] = torch.stack([torch.rand(b, generator=g) * 0.3, torch.zeros(b)], dim=-1)
    cfg = cfg_of({c: r[2] for c, r in RANGES.items()}).pedestrians
    base["ped_traits"] = draw_traits(cfg, b, p, g)
    robot = torch.rand(b, 2, generator=torch.Generator().manual_seed(seed + 100)) * 4 - 2
    # keep the per-pedestrian decisions away from their thresholds (random data: checked, not assumed)
    tr, j = base["ped_traits"], kernels.PED_TRAITS.index
    d = torch.linalg.vector_norm(base["ped_pos"] - robot[:, None], dim=-1)
    m = base["ped_mask"]
    for col in ("animated_view_range", "animated_stop_distance"):
        assert bool(((d - tr[..., j(col)]).abs() > 1e-3)[m].all()), col
    assert bool(((base["command"][:, :1] - tr[..., j("animated_notice_speed")]).abs() > 1e-4)[m].all())
    out = {}
    for backend in ("torch", "numba"):
        s = {k: v.clone() for k, v in base.items()}
        step_pedestrians(s, robot, ROBOT_R, cfg, DT, backend)
        out[backend] = s
    for key in ("ped_wp", "ped_dir"):
        assert torch.equal(out["torch"][key][m], out["numba"][key][m]), key
    torch.testing.assert_close(out["numba"]["ped_seen"][m], out["torch"]["ped_seen"][m], rtol=1e-5, atol=1e-5)
    for key in ("ped_pos", "ped_vel"):
        torch.testing.assert_close(out["numba"][key], out["torch"][key], rtol=1e-4, atol=1e-4, msg=key)
    # the animated robot term acted somewhere (noticed: seen past its own delay, in view)
    assert bool(((out["torch"]["ped_seen"] >= tr[..., j("animated_delay")]) & (base["ped_mode"] == ANIMATED) & m).any())


@needs_numba
def test_ranges_torch_equals_numba_over_a_rollout():
    """80 steps of procedural worlds with every parameter per pedestrian: the two paths within float32
    tolerance (not bit for bit: two implementations)."""
    cfg = cfg_of({c: r[2] for c, r in RANGES.items()})
    world = ProceduralCorridors(cfg).sample(12, torch.Generator().manual_seed(2))
    s_t = initial_state(world)
    s_n = {k: v.clone() for k, v in s_t.items()}
    a = rollout(s_t, cfg.pedestrians, "torch", 40)
    b = rollout(s_n, cfg.pedestrians, "numba", 40)
    for x, y in zip(a, b, strict=True):
        torch.testing.assert_close(y, x, atol=2e-3, rtol=0)


def test_world_files_keep_the_scalars():
    data = env_data({c: r[2] for c, r in RANGES.items()})
    cfg = from_dict(EnvConfig, {**data, "world_file": "clinical.yaml"})
    w = make_generator(cfg).sample(2, torch.Generator().manual_seed(0))
    assert "ped_traits" not in w.keys()


@pytest.mark.parametrize(
    ("section", "fld", "value", "message"),
    [
        (
            "animated_ranges",
            "fov",
            [200.0, 90.0],
            r"pedestrians\.animated_ranges\.fov=\[200\.0, 90\.0\]: low must not exceed high",
        ),
        (
            "animated_ranges",
            "fov",
            [90.0, 400.0],
            r"pedestrians\.animated_ranges\.fov\[1\]=400\.0 is outside the allowed range \[0\.0, 360\.0\]",
        ),
        (
            "animated_ranges",
            "robot_range",
            [0.0, 0.5],
            r"pedestrians\.animated_ranges\.robot_range\[0\]=0\.0 is outside the allowed range \[0\.001, 10\.0\]",
        ),
        (
            "animated_ranges",
            "reaction_delay",
            [-1.0, 1.0],
            r"pedestrians\.animated_ranges\.reaction_delay\[0\]=-1\.0 is outside",
        ),
        (
            "animated_ranges",
            "stop_angle",
            [60.0],
            r"pedestrians\.animated_ranges\.stop_angle must be a \[low, high\] pair",
        ),
        (
            "animated_ranges",
            "stop_distance",
            ["a", "b"],
            r"pedestrians\.animated_ranges\.stop_distance must be null or a \[low, high\] pair",
        ),
        (
            "reactive_ranges",
            "robot_strength",
            [1.0, 200.0],
            r"pedestrians\.reactive_ranges\.robot_strength\[1\]=200\.0 is outside the allowed range \[0\.0, 100\.0\]",
        ),
        (
            "reactive_ranges",
            "robot_range",
            [0.6, 0.5],
            r"pedestrians\.reactive_ranges\.robot_range=\[0\.6, 0\.5\]: low must not exceed high",
        ),
    ],
)
def test_bad_ranges_are_refused_by_name(section, fld, value, message):
    with pytest.raises(ConfigError, match=message):
        from_dict(EnvConfig, {"pedestrians": {section: {fld: value}}})


def test_unknown_range_field_is_refused():
    with pytest.raises(ConfigError, match=r"pedestrians\.animated_ranges\.tau"):
        from_dict(EnvConfig, {"pedestrians": {"animated_ranges": {"tau": [0.1, 0.2]}}}, prefix="")
