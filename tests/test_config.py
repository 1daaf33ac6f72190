"""Configuration defaults, range checks and ``from_dict``."""

from __future__ import annotations

import dataclasses
import math

import pytest

from dugmr.config import ConfigError, from_dict
from dugmr.rewards import RewardConfig
from dugmr.sim.config import EnvConfig, LidarConfig, PedestrianConfig, PlannerConfig, ProceduralWorldConfig, RobotConfig


def test_defaults_validate():
    cfg = EnvConfig()
    cfg.validate()
    assert cfg.dt == 0.1 and cfg.goal_tolerance == 0.25 and cfg.collision_distance == 0.19
    assert (cfg.robot.radius, cfg.robot.v_max, cfg.robot.w_max) == (0.089, 0.22, 2.84)
    assert (cfg.lidar.num_beams, cfg.lidar.range_min, cfg.lidar.range_max) == (360, 0.16, 8.0)
    assert cfg.pedestrians.count == (3, 5)
    assert cfg.world.kinds == ("straight", "L", "T")


def test_config_error_is_value_error():
    assert issubclass(ConfigError, ValueError)


@pytest.mark.parametrize(
    "kwargs,field",
    [
        (dict(robot=RobotConfig(radius=-1.0)), "robot.radius"),
        (dict(robot=RobotConfig(radius=0.0)), "robot.radius"),  # open lower bound
        (dict(robot=RobotConfig(v_max=math.nan)), "robot.v_max"),
        (dict(robot=RobotConfig(acc_w=0.0)), "robot.acc_w"),
        (dict(lidar=LidarConfig(range_min=1.0, range_max=0.5)), "lidar.range_max"),
        (dict(lidar=LidarConfig(range_max=1.0, range_min=1.0)), "lidar.range_max"),
        (dict(lidar=LidarConfig(num_beams=4)), "lidar.num_beams"),
        (dict(lidar=LidarConfig(noise_std=(0.02, 0.01))), "lidar.noise_std"),
        (dict(lidar=LidarConfig(dropout=(0.0, 1.0))), "lidar.dropout[1]"),
        (dict(pedestrians=PedestrianConfig(count=(4, 2))), "pedestrians.count"),
        (dict(pedestrians=PedestrianConfig(count=(3, 6))), "pedestrians.count"),
        (dict(pedestrians=PedestrianConfig(radius=(0.01, 0.2))), "pedestrians.radius[0]"),
        (dict(pedestrians=PedestrianConfig(tau=0.0)), "pedestrians.tau"),
        (dict(pedestrians=PedestrianConfig(speed=(0.3, 3.0))), "radius[0]"),  # would tunnel through walls
        (dict(world=ProceduralWorldConfig(kinds=("X",), kind_probs=(1.0,))), "world.kinds"),
        (dict(world=ProceduralWorldConfig(kind_probs=(1.0, 1.0))), "world.kind_probs"),
        (dict(world=ProceduralWorldConfig(obstacles=(2, 5))), "world.obstacles"),
        (dict(world=ProceduralWorldConfig(width=(1.0, 3.0))), "world.width[0]"),  # leaves less than min_gap
        (dict(world=ProceduralWorldConfig(route_length=(9.0, 10.0))), "world.route_length[0]"),
        (dict(planner=PlannerConfig(blocked_distance=0.1)), "planner.blocked_distance"),
        (dict(planner=PlannerConfig(size=(4, 96))), "planner.size"),
        (dict(planner=PlannerConfig(lookahead=0.1)), "planner.lookahead"),
        (dict(reward=RewardConfig(near_range=0.05)), "reward.near_range"),
        (dict(reward=RewardConfig(goal=math.inf)), "reward.goal"),
        (dict(dt=0.0), "env.dt"),
        (dict(dt=0.1, max_steps=0), "env.max_steps"),
        (dict(collision_distance=0.05), "env.collision_distance"),  # below the robot radius
        (dict(goal_tolerance=-1.0), "env.goal_tolerance"),
        (dict(backend="cuda"), "env.backend"),
    ],
)
def test_out_of_range_names_field(kwargs, field):
    with pytest.raises(ConfigError, match=field.replace("[", r"\[").replace("]", r"\]").replace(".", r"\.")):
        EnvConfig(**kwargs)


def test_validate_catches_mutation():
    cfg = EnvConfig()
    cfg.robot.radius = -1.0
    with pytest.raises(ConfigError, match=r"robot\.radius"):
        cfg.validate()


def test_from_dict_unknown_top_level_key():
    with pytest.raises(ConfigError, match="robt") as info:
        from_dict(EnvConfig, {"robt": {}})
    assert "robot" in str(info.value)  # lists the allowed fields


def test_from_dict_unknown_nested_key_names_path():
    with pytest.raises(ConfigError, match=r"lidar\.") as info:
        from_dict(EnvConfig, {"lidar": {"beams": 10}})
    assert "beams" in str(info.value)


def test_from_dict_nested_lists_become_tuples():
    cfg = from_dict(
        EnvConfig,
        {
            "dt": 0.05,
            "lidar": {"num_beams": 90, "noise_std": [0.0, 0.01]},
            "pedestrians": {"count": [1, 2], "radius": [0.2, 0.25]},
            "world": {"kinds": ["L"], "kind_probs": [1.0]},
            "planner": {"size": [100, 100]},
            "robot": {"v_max": 0.3},
        },
    )
    assert isinstance(cfg, EnvConfig)
    assert cfg.dt == 0.05 and cfg.robot.v_max == 0.3 and cfg.robot.w_max == 2.84
    assert cfg.lidar.noise_std == (0.0, 0.01) and isinstance(cfg.lidar.noise_std, tuple)
    assert cfg.pedestrians.count == (1, 2) and isinstance(cfg.pedestrians.count, tuple)
    assert cfg.world.kinds == ("L",) and cfg.planner.size == (100, 100)
    assert cfg.lidar.num_beams == 90 and cfg.lidar.range_max == 8.0  # untouched defaults kept


def test_from_dict_empty_and_none_give_defaults():
    assert dataclasses.asdict(from_dict(EnvConfig, {})) == dataclasses.asdict(EnvConfig())
    assert dataclasses.asdict(from_dict(EnvConfig, None)) == dataclasses.asdict(EnvConfig())


def test_from_dict_validates_values():
    with pytest.raises(ConfigError, match=r"robot\.radius"):
        from_dict(EnvConfig, {"robot": {"radius": -1}})
    with pytest.raises(ConfigError, match=r"pedestrians\.count"):
        from_dict(EnvConfig, {"pedestrians": {"count": [4, 2]}})


def test_from_dict_roundtrip_asdict():
    cfg = EnvConfig(dt=0.05, max_steps=100)
    again = from_dict(EnvConfig, dataclasses.asdict(cfg))
    assert dataclasses.asdict(again) == dataclasses.asdict(cfg)


@pytest.mark.parametrize(
    "data,field",
    [
        pytest.param(
            {"robot": 3},
            "robot",
        ),
        pytest.param(
            {"dt": "fast"},
            "dt",
        ),
        pytest.param(
            {"lidar": {"num_beams": 360.5}},
            "lidar.num_beams",
        ),
        pytest.param(
            {"pedestrians": {"count": [1, 2, 3]}},
            "pedestrians.count",
        ),
    ],
)
def test_from_dict_wrong_types_raise_config_error(data, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        from_dict(EnvConfig, data)
