"""Replay acceptance in the manner of Nav2's collision-monitor bag tests.

A recorded session (a real ROS 2 bag file): the robot drives at 0.8 m/s beside the person,
passing obstacles beside its path; a disc crosses its path ahead. The scans and the odometry
agree (what stands still in the world comes back at the robot's speed), as on a robot: the
safety layer places late returns by the odometry. Replayed through the
pipeline and the safety layer, the command must stop within 0.6 s of the hazard, hold the
stop for >= 90 % of it, resume within 0.6 s after, and stop falsely for <= 5 % of the
hazard-free time. The hazard intervals come from the geometry, not from the scan.
"""

from __future__ import annotations

import pytest
from deploy_session import ConstPolicy

from accompany_gym.config import LidarConfig
from accompany_gym.deploy.bag import read_bag
from accompany_gym.deploy.replay import shadow
from accompany_gym.deploy.safety import SafetyConfig
from accompany_gym.deploy.synthetic import Session, stop_acceptance, zone_hazard

CFG = SafetyConfig()


def crossing(t0, speed, x_ahead=0.75, r=0.2, v=0.8):
    """A disc walking across the robot's path at ``speed`` from 3 m to its right, straight
    ahead at ``x_ahead`` when it crosses; it keeps its place along the path in the world, so
    in the robot frame (the robot drives at ``v``) it comes back at the robot's speed."""
    t_cross = t0 + 3.0 / speed
    return lambda t: (x_ahead + v * (t_cross - t), -3.0 + speed * (t - t0), r)


def passing(x0, y, v=0.8, r=0.15):
    """A static obstacle beside the path: in the robot frame it moves back at the robot's speed."""
    return lambda t: (x0 - v * t, y, r)


@pytest.mark.parametrize("speed, seed, ros1", [(0.4, 0, False), (0.8, 1, False), (0.4, 2, True)])
def test_replayed_crossing_obstacle_stops_holds_and_resumes(tmp_path, speed, seed, ros1):
    cross = crossing(2.0, speed)
    s = Session(
        duration_s=16.0,
        v_mps=0.8,
        obstacles=[cross, passing(3.0, -0.62), passing(6.0, -0.7), passing(9.0, 0.62 - 1.6)],
        range_noise_std_m=0.01,
        dropout_prob=0.01,
        seed=seed,
    )
    path = tmp_path / ("session.bag" if ros1 else "session")
    s.write_bag(path, ros1=ros1)
    session = read_bag(path)
    lidar = LidarConfig(num_beams=360)
    cfg = s.env_config()
    assert cfg.lidar == lidar
    run = shadow(session, ConstPolicy((0.8 / 1.5, 0.0)), cfg, safety=CFG)
    hazards = zone_hazard(
        cross,
        s.duration_s,
        cfg.robot.radius_m,
        CFG.stop_margin_m,
        CFG.stop_length_m,
        CFG.stop_half_width_m,
    )
    assert len(hazards) == 1
    acc = stop_acceptance(run.results, hazards)
    print(acc)
    assert acc.time_to_zero_speed_s[0] <= 0.6
    assert acc.stop_held_fraction[0] >= 0.9
    assert acc.time_to_resume_s[0] <= 0.6
    assert acc.false_stop_fraction <= 0.05
    assert acc.passed()
