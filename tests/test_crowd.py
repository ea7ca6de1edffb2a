"""Bystanders on navground: they avoid the robot only when they see it, never overlap walls
or obstacles, never stay frozen, are seen by the LiDAR and not by the EMTM, and the crowd
scenes are reproducible."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import accompany_gym  # noqa: F401
from accompany_gym.config import CrowdConfig
from accompany_gym.config_base import ConfigError
from accompany_gym.humans.crowd import Crowd
from accompany_gym.world.obstacles import ObstacleSet

DT = 1 / 30


def _stream_through(robot_xy, see_robot, steps=420):
    """Six bystanders walking along a 12 m line through a standing robot at its middle."""
    cfg = CrowdConfig(count=6, goals="streams", margin_m=0.3, see_robot=see_robot,
                      speed_std_mps=0.0, keep_clear_m=0.0)
    path = np.array([[0.0, 0.0], [12.0, 0.0]])
    crowd = Crowd(cfg, np.random.default_rng(3), path, ObstacleSet(), (0.0, 30.0, 0.2),
                  (*robot_xy, 0.25), DT)
    nearest = math.inf
    for _ in range(steps):
        pos = crowd.step(DT, (0.0, 30.0, 0.0, 0.0), (*robot_xy, 0.0, 0.0))
        nearest = min(nearest, float(np.min(np.hypot(*(pos - robot_xy).T))))
    return nearest


def test_bystanders_avoid_a_standing_robot_only_when_they_see_it():
    robot = (6.0, 0.0)
    seen = _stream_through(robot, see_robot=True)
    unseen = _stream_through(robot, see_robot=False)
    contact = 0.25 + 0.25
    assert seen >= contact - 0.02, seen  # they walk around it
    assert unseen < 0.5 * contact, unseen  # they walk through where it stands


def test_bystanders_keep_off_walls_and_obstacles_and_never_freeze():
    walls = ((-2.0, 3.5, 30.0, 3.5), (-2.0, -3.5, 30.0, -3.5))
    env = gym.make(
        "SideBySideCrossing-v0",
        scenario={"obstacles": {"segments_world": walls, "circles_world": ((12.0, 2.0, 0.5),)}},
        crowd={"count": 12, "goals": "mixed", "margin_m": 3.0, "stall_s": 2.0},
    )
    env.reset(seed=0)
    u = env.unwrapped
    crowd, obstacles = u.crowd, u.world.obstacles
    r = crowd.cfg.radius_m
    still = np.zeros(crowd.cfg.count)
    worst_still = worst_overlap = 0.0
    for _ in range(600):
        *_, term, trunc, _ = env.step(np.zeros(2, np.float32))
        pos, vel = crowd.positions, crowd.velocities
        for x, y in pos:  # static geometry only: the ObstacleSet also holds the bystanders
            for x0, y0, x1, y1 in walls:
                t = np.clip(((x - x0) * (x1 - x0) + (y - y0) * (y1 - y0)) / ((x1 - x0) ** 2 + (y1 - y0) ** 2), 0, 1)
                d = math.hypot(x - (x0 + t * (x1 - x0)), y - (y0 + t * (y1 - y0))) - r
                worst_overlap = max(worst_overlap, -d)
            worst_overlap = max(worst_overlap, -(math.hypot(x - 12.0, y - 2.0) - 0.5 - r))
        still = np.where(np.hypot(vel[:, 0], vel[:, 1]) < 0.05, still + DT, 0.0)
        worst_still = max(worst_still, float(still.max()))
        if term or trunc:
            break
    assert worst_overlap < 0.02, worst_overlap
    assert worst_still <= crowd.cfg.stall_s + 1.0, worst_still  # the stall detector acts
    assert obstacles.driven.sum() == crowd.cfg.count


def test_the_lidar_sees_bystanders_and_the_emtm_only_the_person():
    env = gym.make("SideBySideCrowd-v0", noise_free=True)
    obs, _ = env.reset(seed=2)
    u = env.unwrapped
    for _ in range(6):  # a fresh scan
        obs, *_ = env.step(np.zeros(2, np.float32))
    x, y, yaw = u.world.robot_pose()
    angles = u.cfg.lidar.angle_min_rad + u.cfg.lidar.fov_rad / u.cfg.lidar.num_beams * np.arange(u.cfg.lidar.num_beams)
    seen = 0
    for bx, by in u.crowd.positions:
        d = math.hypot(bx - x, by - y)
        if d > 8.0:
            continue
        bearing = math.atan2(by - y, bx - x) - yaw
        k = int(np.argmin(np.abs(np.angle(np.exp(1j * (angles - bearing))))))
        seen += abs(float(obs["lidar_ranges"][k]) - (d - u.cfg.crowd.radius_m)) < 0.15
    assert seen >= 1
    p = u.world.person
    rel = obs["emtm_pose"]
    assert math.hypot(rel[0], rel[1]) == pytest.approx(math.hypot(p.x - x, p.y - y), abs=0.05)


def test_collisions_with_bystanders_are_named():
    """A robot that pursues its slot with no avoidance, through 40 people who do not see it."""
    from agents import make_policy

    env = gym.make("SideBySideCrossing-v0", crowd={"count": 40, "see_robot": False})
    policy = make_policy("scripted", env)
    obs, _ = env.reset(seed=0)
    for _ in range(900):
        obs, _, term, trunc, info = env.step(policy.predict(obs)[0])
        if term or trunc:
            break
    assert term and info["collision_with"] == "bystander"
    assert info["bystander_distance_m"] <= 1e-3


def test_crowd_config_is_checked():
    with pytest.raises(ConfigError, match="goals"):
        CrowdConfig(goals="chaos")
    with pytest.raises(ConfigError, match="count must be at most 200"):
        gym.make("SideBySideCrowd-v0", crowd={"count": 10_000})
    with pytest.raises(ConfigError, match="no free place"):
        gym.make("SideBySideCrossing-v0", crowd={"count": 200, "margin_m": 0.1}).reset(seed=0)


def _run_crowd(env_id, steps, action=(0.0, 0.0), **kw):
    env = gym.make(env_id, rho_lost_m=100.0, **kw)
    env.reset(seed=2)
    crowd = env.unwrapped.crowd
    start = crowd.positions.copy()
    track = [start]
    for _ in range(steps):
        *_, term, trunc, _ = env.step(np.array(action, np.float32))
        track.append(crowd.positions.copy())
        if term or trunc:
            break
    return env.unwrapped, np.array(track)


def test_the_stubborn_oncoming_bystander_keeps_its_line_and_the_others_give_way():
    env, track = _run_crowd("SideBySideFrontal-v0", 600, scenario={"start_moving": False})
    area = env.crowd.area
    lat = np.array([[area.local(*p)[1] for p in step] for step in track])  # (T, n)
    s0 = np.array([area.local(*p)[0] for p in track[0]])
    # Bystander 0 comes down the robot's line and never leaves it until it meets the robot
    # (navground then separates the overlapping discs).
    rx, ry = env.world.robot_pose()[:2]
    robot_lat = area.local(rx, ry)[1]
    assert abs(lat[0, 0] - robot_lat) < 1e-9
    near = np.hypot(track[:, 0, 0] - rx, track[:, 0, 1] - ry) < 1.0
    meet = int(np.argmax(near)) if near.any() else len(track)
    assert meet > 100 and np.ptp(lat[:meet, 0]) < 0.1  # (others brushing it shift it a little)
    assert near.any()  # it comes within 1 m of the robot's centre: it did not give way
    others = np.hypot(track[:, 1:, 0] - rx, track[:, 1:, 1] - ry)
    assert others.min() > 0.25 + 0.25  # the others never touch the standing robot
    assert s0.min() > 0.0  # everybody starts ahead of the pair
    s_5 = np.array([area.local(*p)[0] for p in track[150]])
    assert np.all(s_5 < s0 - 3.0)  # and walks towards it (5 s in)
    assert np.max(np.ptp(lat[:, 1:], axis=0)) > 0.1  # the others step aside somewhere


def test_overtaking_slow_walkers_ahead_and_fast_ones_from_behind():
    env, track = _run_crowd("SideBySideOvertaking-v0", 1200, scenario={"start_moving": False})
    crowd = env.crowd
    area = crowd.area
    s = np.array([[area.local(*p)[0] for p in step] for step in track])
    slow, fast = np.arange(0, crowd.cfg.count, 2), np.arange(1, crowd.cfg.count, 2)
    assert np.all(s[0, slow] > 0.0) and np.all(s[0, fast] < 0.0)
    v = (s[-1] - s[0]) / (env.t)
    assert np.all(v[slow] < 0.9) and np.all(v[fast] > 1.2)  # along the way, m/s
    person_s = area.local(*env.world.person.pose[:2])[0]
    assert np.all(s[-1, slow] < person_s)  # the person has passed every slow walker


def test_standing_groups_stand_in_groups_and_stay():
    env, track = _run_crowd("SideBySideRoomEntrance-v0", 300, scenario={"start_moving": False})
    moved = np.hypot(*(track[-1] - track[0]).T)
    assert np.all(moved < 0.2)
    p = track[0]
    d = np.hypot(p[:, None, 0] - p[None, :, 0], p[:, None, 1] - p[None, :, 1]) + 10 * np.eye(len(p))
    assert np.all(d.min(axis=1) < 1.2)  # each has a group-mate within 1.2 m
    x0, y0, x1, y1 = env.cfg.crowd.area_world
    assert np.all((p[:, 0] >= x0) & (p[:, 0] <= x1) & (p[:, 1] >= y0) & (p[:, 1] <= y1))


def test_route_walkers_go_round_the_corner_without_touching_a_wall():
    env, track = _run_crowd("SideBySideCorner-v0", 900, crowd={"count": 3})
    obstacles = env.world.obstacles
    r = env.cfg.crowd.radius_m
    walls = obstacles.segments
    worst = min(
        _segment_distance(walls, x, y) - r for step in track for x, y in step
    )
    assert worst > -0.02
    # Someone who started in the second leg (y > 3) reaches the first leg (x < 8).
    started_up = track[0, :, 1] > 3.0
    reached = (track[:, :, 0] < 8.0).any(axis=0)
    assert np.any(started_up & reached)


def _segment_distance(seg, x, y):
    ex, ey = seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1]
    t = np.clip(((x - seg[:, 0]) * ex + (y - seg[:, 1]) * ey) / (ex * ex + ey * ey), 0, 1)
    return float(np.min(np.hypot(x - seg[:, 0] - t * ex, y - seg[:, 1] - t * ey)))


def test_replayed_bystanders_are_where_the_recording_says_at_its_timestamps():
    from accompany_gym.humans.replay import load_tracks

    env = gym.make("SideBySideCrowdReplay-v0", recording="students003", rho_lost_m=100.0)
    env.reset(seed=0)
    u = env.unwrapped
    crowd = u.crowd
    dt = u.cfg.sim_dt_s
    seen = {}
    for k in range(450):
        seen[k] = crowd.positions.copy()
        env.step(np.zeros(2, np.float32))
    rc = u.walker.motion.cfg
    tracks = load_tracks(rc.source, all_parts=True)
    checked = 0
    for tr in tracks:
        if tr.person_id not in crowd.person_ids:
            continue
        j = [i for i, pid in enumerate(crowd.person_ids) if pid == tr.person_id]
        for t, xy in zip(tr.t0_s + tr.t, tr.xy):
            k = (t - crowd.t0_s) / dt
            if abs(k - round(k)) > 1e-6 or not 0 <= round(k) < 450:
                continue
            pos = seen[int(round(k))][j]
            assert np.min(np.hypot(*(pos - xy).T)) < 1e-9, (tr.person_id, t)
            checked += 1
    assert checked > 100
    assert crowd.count > 10 and set(crowd.companions).isdisjoint(crowd.person_ids)
    assert u.walker.motion.track.person_id not in crowd.person_ids


def test_replayed_bystanders_react_to_nobody_and_are_parked_when_absent():
    from accompany_gym.humans.replay_crowd import PARK_M

    runs = []
    for action in ((0.0, 0.0), (0.5, 0.3)):
        env = gym.make("SideBySideCrowdReplay-v0", recording="students003", rho_lost_m=100.0)
        env.reset(seed=0)
        crowd = env.unwrapped.crowd
        pos = []
        for _ in range(60):
            *_, term, trunc, _ = env.step(np.array(action, np.float32))
            pos.append(crowd.positions.copy())
            if term or trunc:
                break
        runs.append(np.array(pos))
    n = min(len(runs[0]), len(runs[1]))
    assert n > 30 and np.array_equal(runs[0][:n], runs[1][:n])
    on = crowd.active()
    assert not on.all() and on.any()
    assert np.all(crowd.positions[~on, 0] == PARK_M)


def test_a_replayed_crowd_needs_a_replayed_person():
    with pytest.raises(ConfigError, match="SideBySideCrowdReplay-v0"):
        gym.make("SideBySideLine-v0", crowd={"replay": True})


def test_with_legs_the_lidar_sees_two_legs_per_bystander_where_the_gait_puts_them():
    kw = dict(
        crowd={"legs": True, "count": 12},
        lidar={"num_beams": 720, "range_noise_std_m": 0.0, "dropout_prob": 0.0, "rate_hz": 30.0},
        rho_lost_m=100.0,
    )
    env = gym.make("SideBySideCrossing-v0", **kw)
    env.reset(seed=1)
    u = env.unwrapped
    cfg = u.cfg
    angles = cfg.lidar.angle_min_rad + np.arange(720) * cfg.lidar.fov_rad / 720
    on_leg = 0
    for _ in range(150):
        obs, *_ = env.step(np.zeros(2, np.float32))
        centres, radii = u.scan_circles()
        body = u.world.obstacles.centres[u._bystanders]
        n = len(body)
        legs = centres[-2 * n :]
        assert np.allclose(radii[-2 * n :], cfg.crowd.leg_radius_m)
        # The pair is symmetric about the body's centre, spacing apart across, within the swing.
        np.testing.assert_allclose(0.5 * (legs[:n] + legs[n:]), body, atol=1e-12)
        gap = np.hypot(*(legs[:n] - legs[n:]).T)
        c = cfg.crowd
        assert np.all(gap >= c.leg_spacing_m - 1e-12)
        assert np.all(gap <= np.hypot(c.leg_spacing_m, 2 * c.leg_swing_m) + 1e-12)
        # Every return near a bystander lies on a leg, none on its body's outline.
        scan, _ = u.lidar.read(u.t)
        x, y, yaw = u.world.robot_pose()
        r = scan.ranges
        hit = r < cfg.lidar.max_range_m - 1e-9
        px = x + r[hit] * np.cos(yaw + angles[hit])
        py = y + r[hit] * np.sin(yaw + angles[hit])
        d_body = np.min(np.hypot(px[:, None] - body[None, :, 0], py[:, None] - body[None, :, 1]), axis=1)
        near = d_body < c.radius_m + 0.01
        d_leg = np.min(np.hypot(px[near, None] - legs[None, :, 0], py[near, None] - legs[None, :, 1]), axis=1)
        np.testing.assert_allclose(d_leg, c.leg_radius_m, atol=1e-6)
        on_leg += int(near.sum())
    assert on_leg > 50
    # Walking bystanders swing their legs: the pairs are not always side by side.
    assert np.max(gap) > c.leg_spacing_m + 0.05
