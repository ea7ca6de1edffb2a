"""Narrow places: the corridor and the doorway, where the formation fits (info), and a person
who slides along walls instead of walking through them."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

import accompany_gym  # noqa: F401


def _walk(env_id, steps, **kw):
    env = gym.make(env_id, **kw)
    env.reset(seed=0)
    out = []
    for _ in range(steps):
        *_, term, trunc, info = env.step(np.array([0.66, 0.0], np.float32))
        out.append(info)
        if term or trunc:
            break
    return out


def test_the_formation_does_not_fit_in_the_doorway_and_fits_before_it():
    infos = _walk("SideBySideDoorway-v0", 400)
    before = [i["formation_fits"] for i in infos if i["person_pose"][0] < 10.0]
    at_door = [i["formation_fits"] for i in infos if 11.95 <= i["person_pose"][0] <= 12.05]
    assert before and all(before)
    assert at_door and not any(at_door)
    # A robot that keeps driving straight at the wall beside the door hits it.
    assert infos[-1]["collision_with"] == "obstacle"


def test_the_corridor_reports_its_width_and_the_person_never_crosses_a_wall():
    infos = _walk("SideBySideCorridor-v0", 900)
    widths = [i["free_width_m"] for i in infos]
    assert abs(np.median(widths) - 2.4) < 1e-6  # the hallway, wall to wall
    ys = np.array([i["person_pose"][1] for i in infos])
    r = 0.2
    assert ys.min() >= -0.6 + r - 1e-6 and ys.max() <= 1.8 - r + 1e-6  # inside the hallway
    assert any(i["formation_fits"] for i in infos)


def test_without_walls_the_formation_always_fits():
    infos = _walk("SideBySideLine-v0", 60)
    assert all(i["formation_fits"] and i["free_width_m"] == float("inf") for i in infos)
