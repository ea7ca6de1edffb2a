import itertools
import math

import numpy as np
import pytest

from accompany_gym.geometry import (
    compose_pose,
    relative_pose,
    unicycle_step,
    wrap_angle,
    wrap_angles,
)


def test_wrap_angle_range_and_identity():
    rng = np.random.default_rng(0)
    for a in rng.uniform(-50, 50, 2000):
        w = wrap_angle(a)
        assert -math.pi <= w < math.pi
        assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)
        assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)
    assert wrap_angle(math.pi) == -math.pi  # [-pi, pi): +pi maps to -pi
    assert np.allclose(wrap_angles([0.0, 2 * math.pi, -3 * math.pi]), [0.0, 0.0, -math.pi])


def test_relative_and_compose_are_inverse():
    rng = np.random.default_rng(1)
    for _ in range(500):
        ref = tuple(rng.uniform(-5, 5, 3))
        pose = tuple(rng.uniform(-5, 5, 3))
        back = compose_pose(ref, relative_pose(pose, ref))
        assert np.allclose(back[:2], pose[:2], atol=1e-12)
        assert abs(wrap_angle(back[2] - pose[2])) < 1e-12


def test_relative_pose_convention_y_left():
    # A point 1 m ahead-left of a robot facing +y is at x=1 (ahead), y=+1 (left) in its frame.
    x, y, yaw = relative_pose((-1.0, 1.0, math.pi / 2), (0.0, 0.0, math.pi / 2))
    assert (x, y, yaw) == pytest.approx((1.0, 1.0, 0.0))


@pytest.mark.parametrize("w", [0.0, 1e-9, 0.7, -2.0])
def test_unicycle_step_is_exact_zoh(w):
    """Exact ZOH against a fine Euler integration of the same constant input."""
    x, y, yaw, v, dt = 0.3, -0.2, 0.4, 1.3, 0.5
    exact = unicycle_step(x, y, yaw, v, w, dt)
    n = 200000
    h = dt / n
    xe, ye, th = x, y, yaw
    for _ in range(n):
        xe += v * math.cos(th) * h
        ye += v * math.sin(th) * h
        th += w * h
    assert exact[0] == pytest.approx(xe, abs=2e-5)
    assert exact[1] == pytest.approx(ye, abs=2e-5)
    assert exact[2] == pytest.approx(wrap_angle(th), abs=1e-9)


def _euler_pose(pose, twists, t_from, t_to, n=2_000):
    """Brute force: the unicycle integrated with small midpoint-rule steps (``n`` in each
    piece) from ``t_from`` to ``t_to`` under the piecewise-constant ``twists``
    [(t_start, t_end, v, w)]."""
    x, y, yaw = pose
    for a, b, v, w in twists:
        a, b = max(a, t_from), min(b, t_to)
        if b <= a:
            continue
        h = (b - a) / n
        for _ in range(n):
            mid = yaw + 0.5 * w * h
            x += v * math.cos(mid) * h
            y += v * math.sin(mid) * h
            yaw += w * h
    return x, y, yaw


def test_odometry_path_poses_between_samples_match_a_brute_force_integration():
    from accompany_gym.geometry import OdometryPath, relative_pose, unicycle_step

    rng = np.random.default_rng(7)
    path = OdometryPath(maxlen=50)
    with pytest.raises(ValueError, match="no sample"):
        path.pose_at(0.0)
    assert path.origin(0.1) is None
    # Irregular ticks, the twist of each step held from the previous tick.
    times = np.cumsum(rng.uniform(0.02, 0.05, 12))
    pose, twists = (1.0, -2.0, 0.3), []
    path.append(float(times[0]), pose, (0.0, 0.0))
    for t0, t1 in itertools.pairwise(times):
        v, w = rng.uniform(-1.5, 1.5), rng.uniform(-2.0, 2.0)
        twists.append((t0, t1, v, w))
        pose = unicycle_step(*pose, v, w, t1 - t0)
        path.append(float(t1), pose, (v, w))
    for t in rng.uniform(times[0], times[-1], 8):
        want = _euler_pose(path.samples[0][1], twists, times[0], t)
        got = path.pose_at(float(t))
        assert got[:2] == pytest.approx(want[:2], abs=1e-6)
        assert math.cos(got[2] - want[2]) == pytest.approx(1.0, abs=1e-10)
        # origin(): that pose seen from the newest one.
        age = float(times[-1] - t)
        assert path.origin(age) == pytest.approx(relative_pose(got, pose), abs=1e-12)
    assert path.pose_at(float(times[-1]) + 1.0) == pose  # the newest for a later time
    assert path.origin(0.0) is None and path.origin(math.nan) is None
    # Before the oldest sample: back along the oldest sample's twist.
    small = OdometryPath(maxlen=2)
    small.append(0.0, (0.0, 0.0, 0.0), (1.0, 0.0))
    small.append(0.1, (0.1, 0.0, 0.0), (1.0, 0.0))
    assert small.pose_at(-0.2) == pytest.approx((-0.2, 0.0, 0.0), abs=1e-12)
    with pytest.raises(ValueError, match="at least 1"):
        OdometryPath(maxlen=0)
