import json

import pytest

from accompany_gym.config import EnvConfig, LidarConfig, RewardConfig
from accompany_gym.config_base import ConfigError


def test_round_trip_is_json_safe():
    cfg = EnvConfig()
    data = json.loads(json.dumps(cfg.to_dict()))
    assert EnvConfig.from_dict(data) == cfg


def test_unknown_keys_are_rejected_with_suggestion():
    with pytest.raises(ConfigError, match=r"unknown key 'num_beam'.*Did you mean 'num_beams'"):
        EnvConfig().merged({"lidar": {"num_beam": 3}})
    with pytest.raises(ConfigError, match="unknown key 'lidr'"):
        EnvConfig.from_dict({"lidr": {}})
    with pytest.raises(ConfigError, match="unknown key 'speed'"):
        EnvConfig().merged({"scenario": {"motion": "line", "motion_params": {"speed": 1.0}}})


def test_bad_values_name_the_field_and_the_rule():
    with pytest.raises(ConfigError, match=r"RobotConfig.radius_m must be a finite number > 0"):
        EnvConfig().merged({"robot": {"radius_m": -0.1}})
    with pytest.raises(ConfigError, match="must be one of 'left', 'right'"):
        EnvConfig().merged({"formation": {"side": "up"}})
    with pytest.raises(ConfigError, match="expected a number"):
        LidarConfig.from_dict({"max_range_m": "far"})
    with pytest.raises(ConfigError, match="num_beams must be in 1..8192"):
        LidarConfig(num_beams=0)
    with pytest.raises(ConfigError, match="unknown person motion 'moonwalk'"):
        EnvConfig().merged({"scenario": {"motion": "moonwalk"}})


def test_merge_is_deep_and_frozen():
    cfg = EnvConfig().merged({"lidar": {"num_beams": 64}})
    assert cfg.lidar.num_beams == 64
    assert cfg.lidar.max_range_m == LidarConfig().max_range_m
    with pytest.raises(AttributeError):
        cfg.lidar.num_beams = 3  # type: ignore[misc]


def test_plain_mappings_merge_deep_without_touching_either_side():
    from accompany_gym.config_base import merge_mappings

    base = {"robot": {"max_speed_mps": 1.5, "radius_m": 0.3}, "random_track": True}
    new = {"robot": {"max_speed_mps": 2.0}, "crowd": {"count": 5}, "random_track": False}
    got = merge_mappings(base, new)
    assert got == {
        "robot": {"max_speed_mps": 2.0, "radius_m": 0.3},
        "crowd": {"count": 5},
        "random_track": False,
    }
    assert base == {"robot": {"max_speed_mps": 1.5, "radius_m": 0.3}, "random_track": True}
    assert new["robot"] == {"max_speed_mps": 2.0}
    # A value that is not a mapping replaces a mapping, and the other way round.
    assert merge_mappings({"a": {"b": 1}}, {"a": 3}) == {"a": 3}
    assert merge_mappings({"a": 3}, {"a": {"b": 1}}) == {"a": {"b": 1}}


def test_reward_fields_are_the_reward_term_keys():
    assert set(RewardConfig().to_dict()) == {
        "alive",
        "rho",
        "alpha",
        "beta",
        "v",
        "w",
        "smoothness",
        "collision",
        "lost",
    }
