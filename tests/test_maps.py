"""Narrow places: the corridor and the doorway, where the formation fits (info), and a person
who slides along walls instead of walking through them."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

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


@pytest.mark.parametrize(
    ("left_wall_m", "right_wall_m", "sides"),
    [
        (0.6, 2.0, (False, True)),  # the person beside the left wall: only the right fits
        (2.0, 0.6, (True, False)),
        (1.34, 1.34, (False, False)),  # rho_d + robot radius + 0.1 m margin = 1.35 m a side
        (1.36, 1.36, (True, True)),
    ],
)
def test_the_formation_fits_where_either_side_has_room(left_wall_m, right_wall_m, sides):
    """``formation_fits`` is whether a side-by-side formation fits at all (either side: the
    controllers choose their side and are judged against it); ``formation_fits_sides`` says
    which, (left, right), each side needing rho_d + the robot's radius + 0.1 m of room."""
    walls = ((-10.0, left_wall_m, 60.0, left_wall_m), (-10.0, -right_wall_m, 60.0, -right_wall_m))
    env = gym.make("SideBySideLine-v0", scenario={"obstacles": {"segments_world": walls}})
    _, info = env.reset(seed=0)
    assert tuple(info["person_pose"][:2]) == (0.0, 0.0)  # on the hallway's line, facing +x
    assert info["formation_fits_sides"] == sides
    assert info["formation_fits"] == any(sides)
    assert info["free_width_m"] == pytest.approx(left_wall_m + right_wall_m)


def test_without_walls_the_formation_always_fits():
    infos = _walk("SideBySideLine-v0", 60)
    assert all(i["formation_fits"] and i["free_width_m"] == float("inf") for i in infos)
    assert all(i["formation_fits_sides"] == (True, True) for i in infos)


def _person_track(env_id, steps, **kw):
    """The person's poses with the robot held still (the person is indifferent to it)."""
    env = gym.make(env_id, rho_lost_m=100.0, crowd={"count": 0}, **kw)
    env.reset(seed=0)
    poses = []
    for _ in range(steps):
        *_, term, trunc, info = env.step(np.zeros(2, np.float32))
        poses.append(info["person_pose"])
        if term or trunc:
            break
    return np.array(poses), env.unwrapped


def test_the_person_walks_round_the_blind_corner_inside_the_hallway():
    poses, env = _person_track("SideBySideCorner-v0", 1050)
    x, y = poses[:, 0], poses[:, 1]
    r = env.cfg.person.radius_m
    first = x < 9.9 - r  # in the first leg: between its walls
    assert np.all((y[first] >= -0.9 + r - 1e-6) & (y[first] <= 2.1 - r + 1e-6))
    second = y > 2.1 + r  # in the second leg
    assert second.any()
    assert np.all((x[second] >= 9.9 + r - 1e-6) & (x[second] <= 12.9 - r + 1e-6))
    # It keeps to the polyline (0,0) -> (12,0) -> (12,24) within the rounding of the corner.
    motion = env.walker.motion
    off = [
        np.hypot(px - motion.point_at(motion.progress(px, py))[0], py - motion.point_at(motion.progress(px, py))[1])
        for px, py in zip(x, y)
    ]
    assert max(off) < 0.5
    assert y[-1] > 20.0  # round the corner and up the second leg


def test_the_person_enters_the_room_through_the_door_and_stops_at_the_end():
    poses, env = _person_track("SideBySideRoomEntrance-v0", 900)
    x, y = poses[:, 0], poses[:, 1]
    r = env.cfg.person.radius_m
    crossing = (y > 1.3) & (y < 2.3)  # through the wall's line: only within the door
    assert crossing.any()
    assert np.all((x[crossing] >= 11.4 + r - 1e-6) & (x[crossing] <= 12.6 - r + 1e-6))
    end = np.array(env.walker.motion.cfg.points[-1])
    assert np.hypot(x[-1] - end[0], y[-1] - end[1]) < 0.3  # stands at its destination
    assert env.walker.state.v < 0.05


def test_the_formation_does_not_fit_in_the_room_door():
    env = gym.make("SideBySideRoomEntrance-v0", rho_lost_m=100.0)
    env.reset(seed=0)
    infos = [env.step(np.zeros(2, np.float32))[-1] for _ in range(600)]
    # The person in the door (centre just past the wall's line): the robot cannot be beside.
    in_door = [i["formation_fits"] for i in infos if 1.85 <= i["person_pose"][1] <= 2.1]
    hallway = [i["formation_fits"] for i in infos if i["person_pose"][0] < 9.0]
    assert in_door and not any(in_door)
    assert hallway and all(hallway)


def test_walls_agree_with_the_lidar_ray_caster_and_the_obstacle_distances():
    """Walls.across and Walls.clear against independent computations: the LiDAR's ray caster
    and ObstacleSet.min_distance, on random walls and points."""
    import math

    from accompany_gym.sensors.lidar import RayCaster
    from accompany_gym.world.obstacles import ObstacleSet
    from accompany_gym.world.walls import Walls

    rng = np.random.default_rng(0)
    none_c, none_r = np.zeros((0, 2)), np.zeros(0)
    side_rays = RayCaster(np.array([0.5 * math.pi, -0.5 * math.pi]), 10.0)
    checked_clear = checked_blocked = 0
    for _ in range(300):
        seg = rng.uniform(-5, 5, (6, 4))
        walls = Walls(seg)
        obs = ObstacleSet()
        for s in seg:
            obs.add_segment(*s)
        x, y, yaw = *rng.uniform(-3, 3, 2), float(rng.uniform(-math.pi, math.pi))
        left, right = walls.across(x, y, yaw, 10.0)
        want = side_rays.cast((x, y, yaw), none_c, none_r, seg)
        assert left == pytest.approx(min(want[0], 10.0), abs=1e-9)
        assert right == pytest.approx(min(want[1], 10.0), abs=1e-9)
        b = (x + rng.uniform(-2, 2), y + rng.uniform(-2, 2))
        clearance = 0.3
        far_enough = obs.min_distance(b[0], b[1], 0.0) >= clearance
        length = math.hypot(b[0] - x, b[1] - y)
        to_b = RayCaster(np.array([0.0]), length + 1.0).cast(
            (x, y, math.atan2(b[1] - y, b[0] - x)), none_c, none_r, seg
        )[0]
        crosses = to_b <= length
        assert walls.clear((x, y), b, clearance) == (far_enough and not crosses)
        checked_clear += far_enough and not crosses
        checked_blocked += not (far_enough and not crosses)
    assert checked_clear > 20 and checked_blocked > 20
