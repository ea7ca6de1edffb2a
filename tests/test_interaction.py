"""The interaction model against independent computations: simulated unicycles, finite
differences, the paper's printed matrices and long brute-force rollouts."""

from __future__ import annotations

import math

import numpy as np
import pytest

from accompany_gym.geometry import unicycle_step, wrap_angle
from accompany_gym.interaction import (
    discretize,
    equilibrium,
    jacobians,
    robot_pose_from_zeta,
    zeta_dot,
    zeta_error,
    zeta_from_poses,
)


def _random_case(rng: np.random.Generator):
    person = (rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-math.pi, math.pi))
    zeta = (rng.uniform(0.5, 3.0), rng.uniform(-math.pi, math.pi), rng.uniform(-1.2, 1.2))
    d = rng.uniform(0.0, 0.4)
    u_r = (rng.uniform(-1.5, 1.5), rng.uniform(-2.0, 2.0))
    u_h = (rng.uniform(0.0, 2.0), rng.uniform(-1.5, 1.5))
    return person, zeta, d, u_r, u_h


def _zeta_after(person, robot, u_h, u_r, d, t):
    p = unicycle_step(*person, *u_h, t)
    r = unicycle_step(*robot, *u_r, t)
    return np.array(zeta_from_poses(p, r, d))


def test_pose_zeta_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(200):
        person, zeta, d, _, _ = _random_case(rng)
        robot = robot_pose_from_zeta(person, zeta, d)
        back = zeta_from_poses(person, robot, d)
        assert np.allclose(zeta_error(back, zeta), 0.0, atol=1e-12)


def test_side_convention_alpha_plus_half_pi_is_left():
    # Person at the origin facing +x; robot 1 m to the left (+y), facing the same way.
    zeta = zeta_from_poses((0.0, 0.0, 0.0), (0.0, 1.0, 0.0), d=0.0)
    assert zeta == pytest.approx((1.0, math.pi / 2, 0.0))
    zeta = zeta_from_poses((0.0, 0.0, 0.0), (0.0, -1.0, 0.0), d=0.0)
    assert zeta[1] == pytest.approx(-math.pi / 2)


def test_eq3_matches_finite_differences_of_simulated_motion():
    """Eq. 3 against a central difference of zeta computed from two simulated unicycles."""
    rng = np.random.default_rng(1)
    h = 1e-5
    worst = 0.0
    for _ in range(500):
        person, zeta, d, u_r, u_h = _random_case(rng)
        robot = robot_pose_from_zeta(person, zeta, d)
        z_plus = _zeta_after(person, robot, u_h, u_r, d, h)
        z_minus = _zeta_after(person, robot, u_h, u_r, d, -h)
        diff = z_plus - z_minus
        diff[1:] = [wrap_angle(x) for x in diff[1:]]
        fd = diff / (2 * h)
        model = np.array(zeta_dot(zeta, u_r, u_h, d))
        worst = max(worst, float(np.max(np.abs(fd - model))))
    assert worst < 1e-5


def test_eq3_integrated_matches_geometry_over_seconds():
    """RK4 integration of eq. 3 tracks the geometric zeta of the simulated pair for 5 s."""
    rng = np.random.default_rng(2)
    dt = 1e-3
    for _ in range(5):
        person, zeta, d, u_r, u_h = _random_case(rng)
        zeta = (2.0 + zeta[0], zeta[1], zeta[2])  # keep rho away from the singularity
        robot = robot_pose_from_zeta(person, zeta, d)
        u_r = (0.5 * u_r[0], 0.3 * u_r[1])
        u_h = (0.5 * u_h[0], 0.3 * u_h[1])
        z = np.array(zeta)
        for _k in range(2000):
            k1 = np.array(zeta_dot(tuple(z), u_r, u_h, d))
            k2 = np.array(zeta_dot(tuple(z + 0.5 * dt * k1), u_r, u_h, d))
            k3 = np.array(zeta_dot(tuple(z + 0.5 * dt * k2), u_r, u_h, d))
            k4 = np.array(zeta_dot(tuple(z + dt * k3), u_r, u_h, d))
            z = z + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        geo = _zeta_after(person, robot, u_h, u_r, d, 2.0)
        err = np.array(zeta_error(tuple(z), tuple(geo)))
        assert np.max(np.abs(err)) < 1e-8


def test_jacobians_match_numerical_jacobians():
    rng = np.random.default_rng(3)
    eps = 1e-6
    for _ in range(300):
        _, zeta, d, u_op, u_h = _random_case(rng)
        a_c, b_c = jacobians(zeta, u_op, u_h, d)
        num_a = np.zeros((3, 3))
        for j in range(3):
            e = np.zeros(3)
            e[j] = eps
            fp = np.array(zeta_dot(tuple(np.array(zeta) + e), u_op, u_h, d))
            fm = np.array(zeta_dot(tuple(np.array(zeta) - e), u_op, u_h, d))
            num_a[:, j] = (fp - fm) / (2 * eps)
        num_b = np.zeros((3, 2))
        for j in range(2):
            e = np.zeros(2)
            e[j] = eps
            fp = np.array(zeta_dot(zeta, tuple(np.array(u_op) + e), u_h, d))
            fm = np.array(zeta_dot(zeta, tuple(np.array(u_op) - e), u_h, d))
            num_b[:, j] = (fp - fm) / (2 * eps)
        assert np.allclose(a_c, num_a, atol=1e-7)
        assert np.allclose(b_c, num_b, atol=1e-7)


def _printed_eq4(rho_d, alpha_d, beta_d, v_d, w_d, v_h, d, tau):
    """The matrices exactly as printed in the paper (eq. 4), for comparison only."""
    g = alpha_d + beta_d
    a12 = tau * (-v_d * math.sin(g) + v_h * math.sin(alpha_d) + d * w_d * math.cos(g))
    a13 = -tau * (-v_d * math.sin(g) + d * w_d * math.cos(g))
    a21 = -tau / rho_d**2 * (v_h * math.sin(alpha_d) - v_d * math.sin(g) + d * w_d * math.cos(g))
    a22 = tau / rho_d * (v_h * math.cos(alpha_d) - v_d * math.cos(g) - d * w_d * math.sin(g)) + 1
    a23 = -tau / rho_d * (v_d * math.cos(g) + d * w_d * math.sin(g))
    a = np.array([[1, a12, a13], [a21, a22, a23], [0, 0, 1]])
    b = np.array(
        [
            [tau * math.cos(g), tau * d * math.sin(g)],
            [-tau / rho_d * math.sin(g), tau / rho_d * d * math.cos(g)],
            [0, -tau],
        ]
    )
    return a, b


def test_discretization_agrees_with_paper_except_the_a13_sign():
    rng = np.random.default_rng(4)
    tau = 1 / 30
    for _ in range(100):
        _, zeta, d, u_op, u_h = _random_case(rng)
        model = discretize(zeta, u_op, u_h, d, tau)
        a_p, b_p = _printed_eq4(*zeta, *u_op, u_h[0], d, tau)
        assert np.allclose(model.B, b_p, atol=1e-14)
        mask = np.ones((3, 3), bool)
        mask[0, 2] = False
        assert np.allclose(model.A[mask], a_p[mask], atol=1e-14)
        assert model.A[0, 2] == pytest.approx(-a_p[0, 2], abs=1e-14)


def test_discrete_model_one_step_prediction_error_is_second_order():
    """e(k+1) = A e + B u~ + c predicts the simulated pair with O(tau^2) error."""
    rng = np.random.default_rng(5)
    errs = []
    for tau in (0.02, 0.01):
        worst = 0.0
        for _ in range(50):
            person, zeta_op, d, u_op, u_h = _random_case(rng)
            zeta_op = (zeta_op[0] + 1.0, zeta_op[1], zeta_op[2])
            de = rng.normal(scale=1e-3, size=3)
            du = rng.normal(scale=1e-3, size=2)
            zeta = tuple(np.array(zeta_op) + de)
            u = tuple(np.array(u_op) + du)
            robot = robot_pose_from_zeta(person, zeta, d)
            z_next = _zeta_after(person, robot, u_h, u, d, tau)
            model = discretize(zeta_op, u_op, u_h, d, tau)
            pred = model.A @ de + model.B @ du + model.c
            truth = np.array(zeta_error(tuple(z_next), zeta_op))
            worst = max(worst, float(np.max(np.abs(pred - truth))))
        errs.append(worst)
    # Halving tau divides the local error by ~4 (second order); allow slack for the sampling.
    assert errs[1] < errs[0] / 2.5


@pytest.mark.parametrize("alpha_d", [math.pi / 2, -math.pi / 2, 2.0, -1.0])
def test_equilibrium_is_a_fixed_point_of_eq3(alpha_d):
    rng = np.random.default_rng(6)
    for _ in range(200):
        rho_d = rng.uniform(0.6, 2.0)
        d = rng.uniform(0.0, 0.3)
        v_h = rng.uniform(0.2, 2.0)
        # Turning radius at least 2 rho_d keeps the slot away from the centre of rotation.
        w_h = rng.uniform(-0.5, 0.5) * v_h / rho_d
        eq = equilibrium(rho_d, alpha_d, v_h, w_h, d)
        assert eq.exact
        f = zeta_dot((rho_d, alpha_d, eq.beta_d), (eq.v_d, eq.w_d), (v_h, w_h), d)
        assert np.allclose(f, 0.0, atol=1e-12)


def test_equilibrium_closed_forms():
    # d = 0, left side: v_d = v_h - rho_d w_h sin(alpha_d); beta_d = 0.
    eq = equilibrium(1.0, math.pi / 2, 1.0, 0.3, 0.0)
    assert eq.v_d == pytest.approx(1.0 - 0.3)
    assert eq.beta_d == pytest.approx(0.0, abs=1e-15)
    # The outer partner walks faster: person turning right (w < 0), robot on the left.
    eq = equilibrium(1.0, math.pi / 2, 1.0, -1 / 3, 0.0)
    assert eq.v_d == pytest.approx(1.0 * (3 + 1) / 3)
    # d > 0: beta_d = atan(d w_h / v_d) with v_d = sqrt(c^2 - d^2 w_h^2); docs/model.md example.
    eq = equilibrium(1.0, math.pi / 2, 1.0, 0.3, 0.2)
    c = 1.0 - 1.0 * 0.3
    assert eq.v_d == pytest.approx(math.sqrt(c**2 - (0.2 * 0.3) ** 2))
    assert eq.beta_d == pytest.approx(math.atan(0.2 * 0.3 / eq.v_d))
    assert eq.beta_d == pytest.approx(0.0859, abs=1e-3)
    # A person at rest: the robot stands beside them facing the same way.
    eq = equilibrium(1.0, math.pi / 2, 0.0, 0.0, 0.2)
    assert (eq.beta_d, eq.v_d, eq.w_d, eq.exact) == (0.0, 0.0, 0.0, True)
    # No equilibrium when the slot is at the centre of rotation and d > 0.
    eq = equilibrium(1.0, math.pi / 2, 0.3, 0.3, 0.2)
    assert not eq.exact


def test_equilibrium_holds_in_a_long_brute_force_rollout():
    """Two unicycles started in formation stay in formation on a circle for 20 s."""
    tau = 1 / 30
    for d in (0.0, 0.2):
        for w_h in (0.3, -0.3):
            eq = equilibrium(1.0, math.pi / 2, 1.0, w_h, d)
            person = (0.0, 0.0, 0.3)
            robot = robot_pose_from_zeta(person, (1.0, math.pi / 2, eq.beta_d), d)
            for _ in range(600):
                person = unicycle_step(*person, 1.0, w_h, tau)
                robot = unicycle_step(*robot, eq.v_d, eq.w_d, tau)
            z = zeta_from_poses(person, robot, d)
            assert np.allclose(zeta_error(z, (1.0, math.pi / 2, eq.beta_d)), 0, atol=1e-9)


def test_the_compiled_formation_state_is_the_interpreted_model_bit_for_bit():
    """The env's one compiled call (zeta, the equilibrium, the error) against the same
    functions run by the interpreter, on random poses and walks: standing and turning on the
    spot, both roots, the inexact case (|T| < d |w_h|), d = 0, the person on the robot."""
    from accompany_gym.interaction import (
        equilibrium,
        formation_state,
        formation_state_flat,
        zeta_error,
        zeta_from_poses,
    )

    rng = np.random.default_rng(11)
    inexact = 0
    for k in range(20_000):
        person = (*rng.uniform(-5, 5, 2).tolist(), float(rng.uniform(-4, 4)))
        robot = (*rng.uniform(-5, 5, 2).tolist(), float(rng.uniform(-4, 4)))
        if k % 50 == 0:
            robot = person  # rho = 0 at d = 0
        v_h = [0.0, float(rng.uniform(-0.2, 2.0))][k % 7 != 0]
        w_h = [0.0, float(rng.uniform(-3, 3))][k % 5 != 0]
        d = [0.0, 0.2, float(rng.uniform(0, 1.0))][k % 3]
        rho_d, alpha_d = float(rng.uniform(0.3, 1.5)), float(rng.choice([-1, 1]) * math.pi / 2)
        got = formation_state_flat(*person, v_h, w_h, *robot, d, rho_d, alpha_d)
        zeta = zeta_from_poses(person, robot, d)
        eq = equilibrium(rho_d, alpha_d, v_h, w_h, d)
        zeta_d = (rho_d, alpha_d, eq.beta_d)
        ref = (zeta, zeta_d, (eq.v_d, eq.w_d), zeta_error(zeta, zeta_d), eq.exact)
        assert got == ref, (person, robot, v_h, w_h, d, got, ref)
        assert formation_state(person, v_h, w_h, robot, d, rho_d, alpha_d) == ref
        inexact += not eq.exact
    assert inexact > 100
