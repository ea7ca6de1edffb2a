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
