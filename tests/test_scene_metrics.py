"""The scene metrics against independent computations: the slot distance against Cartesian
positions, who moved into whom on real contacts in the env, a bystander between the pair,
intrusions charged both ways, time to rejoin and the formation score on constructed logs."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import accompany_gym  # noqa: F401
from accompany_gym.interaction import controlled_point, robot_pose_from_zeta
from accompany_gym.metrics import (
    INTIMATE_M,
    SCORE_INNER_M,
    SCORE_OUTER_M,
    EpisodeLog,
    episode_metrics,
    formation_score,
    rejoin_times,
    slot_distance,
)


def test_slot_distance_equals_the_cartesian_distance_of_the_controlled_point():
    rng = np.random.default_rng(0)
    d = 0.2
    zeta = np.column_stack([rng.uniform(0.3, 3, 50), rng.uniform(-3, 3, 50), rng.uniform(-1, 1, 50)])
    zd = np.column_stack([np.full(50, 1.0), np.full(50, math.pi / 2), rng.uniform(-0.2, 0.2, 50)])
    person = (1.0, -2.0, 0.7)
    want = []
    for z, z_d in zip(zeta, zd):
        p = controlled_point(*robot_pose_from_zeta(person, tuple(z), d), d)
        q = controlled_point(*robot_pose_from_zeta(person, tuple(z_d), d), d)
        want.append(math.hypot(p[0] - q[0], p[1] - q[1]))
    np.testing.assert_allclose(slot_distance(zeta, zd), want, atol=1e-9)


def test_formation_score_is_one_inside_zero_outside_and_linear_between():
    d = np.array([0.0, SCORE_INNER_M, 0.5 * (SCORE_INNER_M + SCORE_OUTER_M), SCORE_OUTER_M, 5.0])
    np.testing.assert_allclose(formation_score(d), [1.0, 1.0, 0.5, 0.0, 0.0])


def test_rejoin_times_start_where_the_formation_fits_again():
    t = np.arange(0, 10, 0.1)
    fits = ~((t >= 2) & (t < 4))  # a narrow place from 2 s to 4 s
    ok = t >= 5.0  # back in formation at 5 s
    (rejoin,) = rejoin_times(t, fits, ok, hold_s=0.5)
    assert rejoin == pytest.approx(1.0, abs=1e-9)
    assert rejoin_times(t, fits, np.zeros_like(ok)) == [math.inf]
    assert rejoin_times(t, np.ones_like(fits), ok) == []


def _log(by, closing, between=None, collision=None, mover=None):
    log = EpisodeLog()
    n = len(by)
    for k in range(n):
        log.append(
            {
                "t_s": 0.1 * k,
                "zeta": (1.0, math.pi / 2, 0.0),
                "zeta_desired": (1.0, math.pi / 2, 0.0),
                "robot_velocity": (1.0, 0.0),
                "person_velocity": (1.0, 0.0),
                "u_desired": (1.0, 0.0),
                "robot_pose": (0.0, 0.0, 0.0),
                "person_pose": (0.0, 0.0, 0.0),
                "min_obstacle_distance_m": 5.0,
                "person_distance_m": 0.5,
                "collision": bool(collision[k]) if collision is not None else False,
                "collision_mover": mover[k] if mover is not None else None,
                "in_formation": True,
                "bystander_distance_m": by[k],
                "bystander_closing_mps": closing[k],
                "bystander_between": bool(between[k]) if between is not None else False,
            }
        )
    return episode_metrics(log, 1.0, math.pi / 2)


def test_intrusions_are_charged_to_who_closed_in_and_counted_once_per_entry():
    far, near = 2.0, 0.5 * INTIMATE_M
    by = [far, near, near, far, near, far, near, near]
    # entry 1: robot closes faster; entry 2: the bystander does; entry 3: a tie -> robot.
    closing = [(0, 0), (1.0, 0.2), (0, 0), (0, 0), (0.1, 0.8), (0, 0), (0.5, 0.5), (0, 0)]
    m = _log(by, closing)
    assert (m["intimate_entries_robot"], m["intimate_entries_bystander"]) == (2.0, 1.0)
    assert m["intimate_fraction"] == pytest.approx(5 / 8)


def test_cut_throughs_and_collisions_by_mover_count_onsets():
    n = 6
    m = _log(
        [3.0] * n,
        [(0, 0)] * n,
        between=[0, 1, 1, 0, 1, 0],
        collision=[0, 1, 1, 0, 1, 0],
        mover=[None, "bystander", "bystander", None, "robot", None],
    )
    assert m["cut_throughs"] == 2.0
    assert (m["collisions_robot_caused"], m["collisions_other_caused"]) == (1.0, 1.0)


def test_a_standing_robot_is_hit_by_a_bystander_and_a_driving_one_hits_the_wall():
    # People who do not see the robot walk through where it stands: their fault.
    env = gym.make(
        "SideBySideCrossing-v0",
        crowd={"count": 40, "see_robot": False},
        scenario={"start_moving": False},
        rho_lost_m=100.0,  # the person walks on; the robot stays among the crossing people
    )
    env.reset(seed=0)
    for _ in range(900):
        *_, term, trunc, info = env.step(np.zeros(2, np.float32))
        if term or trunc:
            break
    assert term and info["collision_with"] == "bystander"
    assert info["collision_mover"] == "bystander"
    # Full speed at a wall ahead: the robot's fault.
    env = gym.make("SideBySideDoorway-v0")
    env.reset(seed=0)
    for _ in range(900):
        *_, term, trunc, info = env.step(np.array([1.0, 0.0], np.float32))
        if term or trunc:
            break
    assert term and info["collision_with"] == "obstacle"
    assert info["collision_mover"] == "robot"


def test_a_bystander_between_the_person_and_the_robot_is_seen():
    env = gym.make("SideBySideCrowd-v0")
    env.reset(seed=1)
    u = env.unwrapped
    k = int(u._bystanders[0])
    person = u.world.person
    rx, ry, _ = u.world.robot_pose()
    centres = u.world.obstacles.centres
    centres[k] = (0.5 * (person.x + rx), 0.5 * (person.y + ry))
    state = u._step_state((0.0, 0.0), (0.0, 0.0), (0.0, 0.0))
    assert state.bystander_between
    # Moved 1 m off the line (along the person's heading): not between.
    centres[k] += 1.0 * np.array([math.cos(person.yaw), math.sin(person.yaw)])
    centres[k] += 0.0
    others = [int(i) for i in u._bystanders[1:]]
    centres[others] = (1e3, 1e3)
    assert not u._step_state((0.0, 0.0), (0.0, 0.0), (0.0, 0.0)).bystander_between


def test_a_person_pushed_sideways_into_a_standing_robot_is_charged_to_the_person():
    """Who moved into whom goes by how each moved over the step: a walker sliding along a
    wall moves sideways while they walk straight on (room entrance, seed 1036: the person,
    heading along the robot, slid 0.12 m into it as it stood); the walk's own velocity
    would have put the contact on the robot."""
    env = gym.make("SideBySideLine-v0")
    env.reset(seed=0)
    u = env.unwrapped
    person = u.world.person
    rx, ry, ryaw = u.world.robot_pose()
    # The person beside the robot, walking along its heading, came 0.1 m closer sideways.
    dx, dy = person.x - rx, person.y - ry
    n = math.hypot(dx, dy)
    u._person_before = (person.x + 0.1 * dx / n, person.y + 0.1 * dy / n)
    assert u._collision_mover("person", (rx, ry, ryaw), person, 0.0) == "person"
    # The same contact with the person standing and the robot driving at them.
    u._person_before = (person.x, person.y)
    heading_to_person = math.atan2(dy, dx)
    assert u._collision_mover("person", (rx, ry, heading_to_person), person, 0.5) == "robot"
