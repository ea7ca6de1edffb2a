"""Config fuzz: NaN, infinities, 1e300 and wrong types in every field of the env's and the
deployment's configs give a clean ConfigError (never a hang, a crash at reset or NaN in an
episode); what is accepted runs."""

from __future__ import annotations

import dataclasses
import math
import signal
import typing

import gymnasium as gym
import numpy as np
import pytest

import accompany_gym  # noqa: F401
from accompany_gym.config import EnvConfig
from accompany_gym.config_base import ConfigBase, ConfigError
from accompany_gym.deploy.config import DeployConfig

HOSTILE = [math.nan, math.inf, -math.inf, 1e300, -1e300, "x", [], {}]


def leaf_paths(cls: type, prefix: tuple[str, ...] = ()) -> list[tuple[tuple[str, ...], object]]:
    out = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        hint = hints[f.name]
        if isinstance(hint, type) and issubclass(hint, ConfigBase):
            out += leaf_paths(hint, (*prefix, f.name))
        else:
            out.append(((*prefix, f.name), hint))
    return out


def nested(path: tuple[str, ...], value: object) -> dict:
    d: object = value
    for key in reversed(path):
        d = {key: d}
    return d  # type: ignore[return-value]


class Hang(Exception):
    pass


def _alarm(*_):
    raise Hang


def _accepts_none(hint) -> bool:
    return type(None) in typing.get_args(hint)


def test_every_env_config_field_refuses_hostile_values_cleanly():
    signal.signal(signal.SIGALRM, _alarm)
    refused = 0
    accepted: list[tuple[str, object]] = []
    for path, hint in leaf_paths(EnvConfig):
        if path[-1] == "motion_params":  # checked by each motion's own config
            continue
        values = [*HOSTILE, *([] if _accepts_none(hint) else [None])]
        for value in values:
            signal.alarm(10)
            try:
                env = gym.make("SideBySideLine-v0", **nested(path, value))
                obs, _ = env.reset(seed=0)
                for _ in range(3):
                    obs, reward, *_ = env.step(np.zeros(2, np.float32))
                    assert np.isfinite(reward), (path, value)
                    assert all(np.isfinite(v).all() for v in obs.values()), (path, value)
                accepted.append((".".join(path), value))
            except ConfigError:
                refused += 1
            except Hang:
                pytest.fail(f"{'.'.join(path)} = {value!r} hangs")
            finally:
                signal.alarm(0)
    # Only an empty list for a list field (obstacles, crowd routes) is a legal hostile value.
    assert accepted and all(
        value == [] and typing.get_origin(dict(leaf_paths(EnvConfig))[tuple(p.split("."))]) is tuple
        for p, value in accepted
    ), accepted
    assert refused > 600


def test_every_deploy_config_field_refuses_hostile_values_cleanly():
    refused = 0
    for path, hint in leaf_paths(DeployConfig):
        if path[-1] in ("env_overrides", "direct"):
            continue
        for value in [*HOSTILE, *([] if _accepts_none(hint) else [None])]:
            try:
                DeployConfig.from_dict(nested(path, value))
            except ConfigError:
                refused += 1
            else:  # a string is a legal topic name, folder or policy name; [] an empty list
                assert (value == "x" and hint is str) or (value == [] and hint is not float), (
                    path,
                    value,
                )
    assert refused > 300


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"ctrl_dt_s": 0.5}, "could pass through walls: set sim_substeps to at least 6"),
        ({"robot": {"max_speed_mps": 5.0}, "ctrl_dt_s": 0.25}, "sim_substeps to at least 6"),
        ({"scenario": {"obstacles": {"random_boxes": 1_000_000}}}, "at most 100"),
        ({"lidar": {"rate_hz": 1e300}}, "at most 1e\\+06 in magnitude"),
        ({"scenario": {"obstacles": {"circles_world": {}}}}, "expected a sequence"),
    ],
)
def test_values_that_used_to_tunnel_or_hang_are_refused(overrides, message):
    with pytest.raises(ConfigError, match=message):
        gym.make("SideBySide-v0", **overrides)


def test_coarse_control_with_enough_substeps_does_not_tunnel_through_a_wall():
    """0.5 s control periods at 1.5 m/s with the substeps the error asks for: driving straight
    at a wall is a collision, never a crossing."""
    walls = {"segments_world": ((2.0, -5.0, 2.0, 5.0),)}
    for substeps in (6, 12):
        env = gym.make(
            "SideBySideLine-v0",
            ctrl_dt_s=0.5,
            sim_substeps=substeps,
            scenario={"obstacles": walls, "start_offset_low": (0, 0, 0), "start_offset_high": (0, 0, 0)},
            formation={"rho_d_m": 1.0},
        )
        env.reset(seed=0)
        for _ in range(20):
            *_, term, trunc, info = env.step(np.array([1.0, 0.0], np.float32))
            assert info["robot_pose"][0] < 2.0 + 1e-6  # never beyond the wall
            if term or trunc:
                break
        assert term and info["collision_with"] == "obstacle"
