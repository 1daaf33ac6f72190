"""TrackerConfig: the YAML mirrors the defaults, validation names the field, the env's dt is enforced."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import torch
import yaml
from tensordict import TensorDict
from torchrl.envs import TransformedEnv

from dugmr import make_env
from dugmr.config import ConfigError
from dugmr.perception import Tracker, TrackerConfig, tracker_config
from dugmr.perception.config import ENV_FIELDS

CONF = Path(__file__).resolve().parents[1] / "conf" / "perception"


def _lists(x):
    if isinstance(x, dict):
        return {k: _lists(v) for k, v in x.items()}
    if isinstance(x, (tuple, list)):
        return [_lists(v) for v in x]
    return x


def test_yaml_equals_dataclass_defaults():
    # every field but the env's (ENV_FIELDS: make_env fills them in from env.lidar and env.dt)
    on_disk = yaml.safe_load((CONF / "tracker.yaml").read_text())
    defaults = _lists(dataclasses.asdict(TrackerConfig()))
    assert on_disk == {k: v for k, v in defaults.items() if k not in ENV_FIELDS}
    assert set(ENV_FIELDS) <= set(defaults)


def test_the_env_fields_come_from_the_env():
    env = make_env(1, observation="dugm", config={"dt": 0.05, "lidar": {"num_beams": 180, "range_max": 6.0}})
    tracker = env.transform[0]
    assert (tracker.cfg.num_beams, tracker.cfg.range_max, tracker.cfg.dt) == (180, 6.0, 0.05)
    # a saved run config that still carries them: equal values pass, a different one is refused by name
    make_env(1, observation="dugm", tracker_config={"num_beams": 360, "range_max": 8.0, "dt": 0.1})
    with pytest.raises(ConfigError, match=r"perception\.dt=0\.2 differs from env\.dt=0\.1"):
        make_env(1, observation="dugm", tracker_config={"dt": 0.2})


def _merged(base, over):
    return {k: _merged(v, over.get(k, {})) if isinstance(v, dict) else over.get(k, v) for k, v in base.items()}


@pytest.mark.parametrize("path", sorted(CONF.glob("*.yaml")), ids=lambda p: p.stem)
def test_every_perception_yaml_builds_a_tracker(path):
    # The truth is the file itself: the built tracker (and its core) carries every value the YAML sets, the
    # defaults elsewhere, and its outputs have the shapes those values ask for.
    # The file as it is, and with two values moved off it (tracker.yaml equals the defaults, so the second
    # build is what shows that the values come from the mapping).
    data = yaml.safe_load(path.read_text())
    moved = {**data, "max_tracks": 7, "kalman": {**data.get("kalman", {}), "accel_std": 1.1}}
    for d in (data, moved):
        tracker = Tracker(d)
        expected = _merged(_lists(dataclasses.asdict(TrackerConfig())), d)
        assert _lists(dataclasses.asdict(tracker.cfg)) == expected
        assert tracker.core.cfg == tracker.cfg
        n = d.get("num_beams", TrackerConfig().num_beams)
        td = tracker(TensorDict({"scan": torch.full((2, n), 3.0), "odom": torch.zeros(2, 5)}, batch_size=[2]))
        m = d.get("max_tracks", TrackerConfig().max_tracks)
        assert td["tracks", "mean"].shape == (2, m, 4) and td["tracks", "valid"].shape == (2, m)
    assert tracker.cfg.max_tracks == 7 and tracker.cfg.kalman.accel_std == 1.1


def test_there_is_a_perception_yaml():
    assert sorted(p.name for p in CONF.glob("*.yaml")), CONF


def test_unknown_field_is_named():
    with pytest.raises(ConfigError, match="gate_chi"):
        tracker_config({"association": {"gate_chi": 3.0}})


@pytest.mark.parametrize(
    ("override", "name"),
    [
        ({"kalman": {"accel_std": -1.0}}, r"kalman\.accel_std"),
        ({"max_tracks": 0}, "max_tracks"),
        ({"static_map": {"size": 100}}, r"static_map\.size"),
        ({"clustering": {"min_points": 0}}, r"clustering\.min_points"),
        ({"association": {"method": "auction"}}, r"association\.method"),
        ({"clustering": {"lambda_deg": 0.5}}, r"clustering\.lambda_deg"),
        ({"kalman": {"manoeuvre_accel_std": 0.1}}, r"kalman\.manoeuvre_accel_std.*\[0\.15, 100"),  # below the quiet
        ({"kalman": {"manoeuvre_enter": 0.0}}, r"kalman\.manoeuvre_enter"),
        ({"kalman": {"manoeuvre_leave": 1.0}}, r"kalman\.manoeuvre_leave"),
        ({"kalman": {"turn_rate": -10.0}}, r"kalman\.turn_rate.*\[0(\.0)?, 720"),
        ({"kalman": {"turn_rate": 1000.0}}, r"kalman\.turn_rate"),
        ({"kalman": {"turn_accel_std": 0.0}}, r"kalman\.turn_accel_std"),
        ({"kalman": {"turn_enter": 0.5}}, r"kalman\.turn_enter"),
        ({"kalman": {"turn_leave": 0.0}}, r"kalman\.turn_leave"),
        (
            {"kalman": {"turn_rate": 90.0, "manoeuvre_enter": 0.5, "turn_enter": 0.25}},
            r"kalman\.manoeuvre_enter \+ 2 \* kalman\.turn_enter",
        ),
        ({"association": {"hidden_gate_max_dist": 0.0}}, r"association\.hidden_gate_max_dist"),
        ({"association": {"reacquire_keep_velocity": "yes"}}, r"association\.reacquire_keep_velocity"),
    ],
)
def test_out_of_range_is_named(override, name):
    with pytest.raises(ConfigError, match=name):
        tracker_config(override)


def test_overrides_on_a_config():
    cfg = tracker_config(TrackerConfig(), max_tracks=8)
    assert cfg.max_tracks == 8 and cfg.kalman.accel_std == TrackerConfig().kalman.accel_std


def test_dt_and_range_must_match_the_env():
    with pytest.raises(ConfigError, match="dt"):
        TransformedEnv(make_env(1, seed=0), Tracker({"dt": 0.05})).observation_spec  # noqa: B018 - the spec check is the test
    with pytest.raises(ConfigError, match="range_max"):
        TransformedEnv(make_env(1, seed=0), Tracker({"range_max": 6.0})).observation_spec  # noqa: B018 - the spec check is the test


def test_beam_count_must_match_the_env():
    env = make_env(1, seed=0, config={"lidar": {"num_beams": 180}})
    with pytest.raises(ValueError, match="360"):
        TransformedEnv(env, Tracker()).observation_spec  # noqa: B018 - the spec check is the test
    TransformedEnv(make_env(1, seed=0, config={"lidar": {"num_beams": 180}}), Tracker({"num_beams": 180})).rollout(3)


def test_hungarian_without_scipy_names_the_extra(monkeypatch):
    import importlib.util

    from dugmr.perception.config import AssociationConfig

    AssociationConfig(method="hungarian").validate()  # scipy is installed here (dev extra)
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "scipy" else real(name, *a))
    with pytest.raises(ConfigError, match=r"dugmr\[hungarian\]"):
        AssociationConfig(method="hungarian").validate()
    AssociationConfig(method="greedy").validate()
