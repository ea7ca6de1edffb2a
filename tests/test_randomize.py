"""Domain randomisation: drawn per reset from the seed on its own stream, within the ranges,
reproducible, harmless to the other streams, and refused cleanly when a draw could be
invalid."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import accompany_gym  # noqa: F401
from accompany_gym.config import EnvConfig, RandomizeConfig
from accompany_gym.config_base import ConfigError

RANGES = {
    "emtm_latency_s": (0.0, 0.1),
    "lidar_noise_scale": (0.5, 2.0),
    "robot_max_speed_scale": (0.8, 1.2),
    "actuation_delay_s": (0.0, 0.05),
    "person_speed_scale": (0.7, 1.3),
    "crowd_count": (5, 15),
}


def _episode(env, seed, steps=120):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for _ in range(steps):
        obs, r, term, trunc, info = env.step(np.array([0.3, 0.1], np.float32))
        out.append((obs, r, info["person_pose"], info["robot_pose"]))
        if term or trunc:
            break
    return out


def _same(a, b):
    import pickle

    return pickle.dumps(a) == pickle.dumps(b)


def test_draws_are_per_reset_in_range_and_reproducible():
    env = gym.make("SideBySideCrossing-v0", randomize=RANGES).unwrapped
    drawn = []
    for seed in range(40):
        env.reset(seed=seed)
        c = env.episode_cfg
        drawn.append((c.emtm.latency_s, c.robot.max_speed_mps, c.person.speed_scale, c.crowd.count))
        assert c.randomize == RandomizeConfig() and env.cfg.randomize.enabled
        assert len(env.crowd.positions) == c.crowd.count
        assert env.drive.cfg.max_speed_mps == c.robot.max_speed_mps
    d = np.array(drawn)
    lo = [0.0, 0.8 * 1.5, 0.7, 5]
    hi = [0.1, 1.2 * 1.5, 1.3, 15]
    assert np.all(d >= np.array(lo) - 1e-12) and np.all(d <= np.array(hi) + 1e-12)
    span = (d.max(axis=0) - d.min(axis=0)) / (np.array(hi) - np.array(lo))
    assert np.all(span > 0.7), span  # the draws cover the ranges
    assert set(d[:, 3].astype(int)) >= {5, 15}  # both ends of the integer range occur
    a = _episode(gym.make("SideBySideCrossing-v0", randomize=RANGES), seed=4)
    b = _episode(gym.make("SideBySideCrossing-v0", randomize=RANGES), seed=4)
    assert _same(a, b)


def test_a_point_range_at_the_configured_value_changes_nothing():
    """The randomisation stream is separate: the walk, obstacles and noise stay bit for bit."""
    plain = _episode(gym.make("SideBySide-v0"), seed=2)
    point = _episode(
        gym.make("SideBySide-v0", randomize={"robot_max_speed_scale": (1.0, 1.0), "emtm_noise_scale": (1.0, 1.0)}),
        seed=2,
    )
    assert _same(plain, point)


def test_the_action_keeps_its_scale_and_the_drive_its_episode_limit():
    env = gym.make(
        "SideBySideLine-v0", randomize={"robot_max_speed_scale": (0.5, 0.5)}, rho_lost_m=100.0
    )
    env.reset(seed=0)
    for _ in range(60):
        *_, info = env.step(np.array([1.0, 0.0], np.float32))
    assert info["robot_velocity"][0] == pytest.approx(0.5 * 1.5)
    assert env.unwrapped.cfg.robot.max_speed_mps == 1.5  # the nominal config is untouched


def test_the_person_speed_scale_scales_the_walk():
    dist = {}
    for scale in (1.0, 1.5):
        env = gym.make(
            "SideBySideLine-v0", randomize={"person_speed_scale": (scale, scale)}, rho_lost_m=100.0
        )
        _, info = env.reset(seed=0)
        x0 = info["person_pose"][0]
        for _ in range(150):
            *_, info = env.step(np.zeros(2, np.float32))
        dist[scale] = info["person_pose"][0] - x0
    assert dist[1.5] / dist[1.0] == pytest.approx(1.5, rel=0.03)


def test_bad_ranges_are_refused_with_what_is_allowed():
    with pytest.raises(ConfigError, match="emtm_latency_s must be"):
        EnvConfig().merged({"randomize": {"emtm_latency_s": (0.2, 0.1)}})
    with pytest.raises(ConfigError, match="robot_max_speed_scale must be"):
        EnvConfig().merged({"randomize": {"robot_max_speed_scale": (0.0, 1.0)}})
    # A draw at the high end would let the robot tunnel through walls: refused up front.
    with pytest.raises(ConfigError, match="high end .* sim_substeps"):
        EnvConfig().merged(
            {"robot": {"max_speed_mps": 5.0}, "randomize": {"robot_max_speed_scale": (1.0, 2.0)}}
        )
    with pytest.raises(ConfigError, match="unknown key"):
        EnvConfig().merged({"randomize": {"gravity": (0, 1)}})
