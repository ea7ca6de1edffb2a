"""The soft safety constraints of the robust MPC variant."""

from __future__ import annotations

import dataclasses
import math

import gymnasium as gym
import numpy as np
import pytest
from scene_episodes import first_contact

import accompany_gym  # noqa: F401
from accompany_gym.compiled import blas_like_haswell
from accompany_gym.config_base import ConfigError
from accompany_gym.geometry import relative_pose, unicycle_step
from accompany_gym.interaction import robot_pose_from_zeta
from agents import make_policy
from agents.mpc.model import augment, operating_point
from agents.mpc.problem import Condenser
from agents.mpc.safety import SafetyConfig, SafetyRows


def _axle(zeta_op, e, person0, u_h, i, tau, d):
    hx, hy, hyaw = unicycle_step(*person0, u_h[0], u_h[1], i * tau)
    rho, alpha, beta = (zeta_op[k] + e[k] for k in range(3))
    phi, th_r = hyaw + alpha, hyaw - beta
    return np.array(
        [
            hx + rho * math.cos(phi) - d * math.cos(th_r),
            hy + rho * math.sin(phi) - d * math.sin(th_r),
        ]
    )


def _fd_gradient(n, op, theta, f, person0, u_h, tau, d, n_c, eps=1e-6):
    """d (n . x_10) / dU by central differences of the predicted axle position at step 10."""
    num = np.zeros(2 * n_c)
    for j in range(2 * n_c):
        e_j = np.zeros(2 * n_c)
        e_j[j] = eps
        xp = _axle(op.zeta_op, (theta @ e_j + f)[27:30], person0, u_h, 10, tau, d)
        xm = _axle(op.zeta_op, (theta @ -e_j + f)[27:30], person0, u_h, 10, tau, d)
        num[j] = n @ (xp - xm) / (2 * eps)
    return num


def _problem(u_h, alongside_m):
    """A condensed MPC problem at a perturbed state, and safety rows checking step 10."""
    tau, d, n_p, n_c = 1 / 30, 0.2, 20, 5
    op = operating_point(1.0, math.pi / 2, u_h, d, tau)
    a_bar, b_bar, c_bar = augment(op.A, op.B, op.c)
    theta, phi, g = Condenser(n_p, n_c).condense(a_bar, b_bar, c_bar)
    delta = np.array([0.05, 0.1, -0.05, 0.0, 0.0])
    f = phi @ delta + g
    zeta_now = tuple(np.array(op.zeta_op) + delta[:3])
    cfg = SafetyConfig(check_steps=(10,), max_obstacles=1, alongside_m=alongside_m)
    rows = SafetyRows(cfg, n_p, n_c, 0.25, 0.2, d, 1.0, math.pi / 2, tau)
    person0 = relative_pose((0.0, 0.0, 0.0), robot_pose_from_zeta((0.0, 0.0, 0.0), zeta_now, d))
    return tau, d, n_c, op, theta, f, zeta_now, cfg, rows, person0, np.zeros(2 * n_c)


def test_linearised_rows_match_finite_differences_of_the_predicted_position():
    u_h = (1.0, 0.2)
    tau, d, n_c, op, theta, f, zeta_now, cfg, rows, person0, du0 = _problem(u_h, 10.0)
    x0 = _axle(op.zeta_op, (theta @ du0 + f)[27:30], person0, u_h, 10, tau, d)
    q = (x0[0] + 0.05, x0[1] - 0.4)  # an obstacle beside the predicted position
    g_rows, lo, _ = rows.build(theta, f, op.zeta_op, zeta_now, u_h, [q], du0)
    # The obstacle row is n . (x(dU) - q) + eps_s >= r: its coefficients must be the gradient
    # of n . x with respect to dU (n the side normal of the predicted heading).
    coeff = g_rows[1]
    assert np.isfinite(lo[1]) and np.any(coeff != 0)
    # Exact check: the row equals n . J Theta for the side normal n of the predicted heading.
    n_side = _side_normal(op.zeta_op, (theta @ du0 + f)[27:30], person0, u_h, tau, d, q, x0)
    num = _fd_gradient(n_side, op, theta, f, person0, u_h, tau, d, n_c)
    assert np.allclose(coeff, num, atol=1e-6)
    # And the bound: n . (x0 - q) >= R_robot + margin, moved to the right-hand side at dU0 = 0.
    assert lo[1] == pytest.approx(0.25 + cfg.margin_m - n_side @ (x0 - np.array(q)), abs=1e-12)


def _side_normal(zeta_op, e, person0, u_h, tau, d, q, x0):
    _hx, _hy, hyaw = unicycle_step(*person0, u_h[0], u_h[1], 10 * tau)
    th_r = hyaw - (zeta_op[2] + e[2])
    left = np.array([-math.sin(th_r), math.cos(th_r)])
    lat = left @ (x0 - np.array(q))
    return left * math.copysign(1.0, lat)


def test_robust_mpc_passes_an_obstacle_on_its_path_on_the_far_side():
    env = gym.make(
        "SideBySideLine-v0",
        noise_free=True,
        scenario={"obstacles": {"on_path": ((8.0, 1.0, 0.3),)}},
    )
    pol = make_policy("mpc-soft", env)
    obs, info = env.reset(seed=0)
    y_at_pass, clearance = None, math.inf
    while True:
        obs, _, term, trunc, info = env.step(pol.predict(obs)[0])
        clearance = min(clearance, info["min_obstacle_distance_m"])
        if abs(info["robot_pose"][0] - 8.0) < 0.05:
            y_at_pass = info["robot_pose"][1]
        if term or trunc:
            break
    assert not term and clearance > 0.1
    assert (
        y_at_pass is not None and y_at_pass > 1.0 + 0.3
    )  # left of the obstacle: away from the person
    assert abs(info["zeta_error"][0]) < 0.05  # back in formation at the end


def test_lane_behind_row_keeps_the_robot_ahead_of_a_passed_obstacle():
    """An obstacle just passed, in the robot's own lane: the row is t . (x(dU) - q) >= r with
    t the predicted heading (checked against finite differences); farther behind, or off the
    lane, it is no row at all."""
    u_h = (1.0, 0.0)
    tau, d, n_c, op, theta, f, zeta_now, cfg, rows, person0, du0 = _problem(u_h, 0.3)
    e0 = (theta @ du0 + f)[27:30]
    x0 = _axle(op.zeta_op, e0, person0, u_h, 10, tau, d)
    _hx, _hy, hyaw = unicycle_step(*person0, u_h[0], u_h[1], 10 * tau)
    th_r = hyaw - (op.zeta_op[2] + e0[2])
    t = np.array([math.cos(th_r), math.sin(th_r)])
    r_safe = 0.25 + cfg.margin_m

    def row_for(q):
        g_rows, lo, _ = rows.build(theta, f, op.zeta_op, zeta_now, u_h, [tuple(q)], du0)
        return g_rows[1], lo[1]

    q = x0 - t * (r_safe + 0.1)  # 0.1 m beyond the safety radius, behind, in the lane
    coeff, lo = row_for(q)
    num = _fd_gradient(t, op, theta, f, person0, u_h, tau, d, n_c)
    assert np.allclose(coeff, num, atol=1e-6) and np.any(coeff != 0)
    assert lo == pytest.approx(r_safe - t @ (x0 - q), abs=1e-12)  # = -0.1: satisfied at dU0
    # Far behind (beyond the alongside window) or off the lane: no constraint.
    _, lo_far = row_for(x0 - t * (r_safe + cfg.alongside_m + 0.05))
    left = np.array([-t[1], t[0]])
    _, lo_off = row_for(x0 - t * (r_safe + 0.1) + left * (r_safe + 0.05))
    assert lo_far == -np.inf and lo_off == -np.inf


def test_round_past_keeps_a_plan_past_a_point_off_a_disc_round_it():
    """``round_past``: at a step where the nominal position has passed an obstacle's point
    (beside it, the point behind along the heading) on the side asked for, the row is
    n . (x(dU) - q) >= r with n the unit vector from q to the nominal position (checked
    against finite differences), so the bound is r - |x0 - q| at dU0; a point still ahead
    keeps the row along the heading, and so does every row while the formation is behind the
    person (single file); without the option every beside row is along the heading."""
    import dataclasses

    u_h = (1.0, 0.2)
    tau, d, n_c, op, theta, f, zeta_now, cfg, _, person0, du0 = _problem(u_h, 0.3)
    e0 = (theta @ du0 + f)[27:30]
    x0 = _axle(op.zeta_op, e0, person0, u_h, 10, tau, d)
    _hx, _hy, hyaw = unicycle_step(*person0, u_h[0], u_h[1], 10 * tau)
    th_r = hyaw - (op.zeta_op[2] + e0[2])
    t = np.array([math.cos(th_r), math.sin(th_r)])
    left = np.array([-t[1], t[0]])
    r_safe = 0.25 + cfg.margin_m

    def row(round_past, q):
        c = dataclasses.replace(cfg, round_past=round_past)
        rows = SafetyRows(c, 20, n_c, 0.25, 0.2, d, 1.0, math.pi / 2, tau)
        g_rows, lo, _ = rows.build(theta, f, op.zeta_op, zeta_now, u_h, [tuple(q)], du0)
        return g_rows[1], lo[1]

    def grad(n):
        return _fd_gradient(n, op, theta, f, person0, u_h, tau, d, n_c)

    q_past = x0 - 0.2 * t - 0.4 * left  # passed, on the robot's right (the side asked: left)
    coeff, lo = row(True, q_past)
    n = (x0 - q_past) / np.linalg.norm(x0 - q_past)
    assert np.allclose(coeff, grad(n), atol=1e-6) and np.any(coeff != 0)
    assert lo == pytest.approx(r_safe - np.linalg.norm(x0 - q_past), abs=1e-12)
    coeff_line, lo_line = row(False, q_past)
    assert np.allclose(coeff_line, grad(left), atol=1e-6)
    assert lo_line == pytest.approx(r_safe - 0.4, abs=1e-12) and lo_line > lo
    # Behind the person (single file): lines, with the option or not.
    c = dataclasses.replace(cfg, round_past=True)
    behind = SafetyRows(c, 20, n_c, 0.25, 0.2, d, 1.0, math.pi / 2, tau)
    behind.set_side(math.pi)
    g_b, lo_b, _ = behind.build(theta, f, op.zeta_op, zeta_now, u_h, [tuple(q_past)], du0)
    assert np.array_equal(g_b[1], coeff_line) and lo_b[1] == lo_line
    behind.set_side(math.pi / 2)  # beside again: the disc
    assert np.array_equal(behind.build(theta, f, op.zeta_op, zeta_now, u_h, [tuple(q_past)], du0)[0][1], coeff)
    # A point still ahead: along the heading with or without the option.
    q_ahead = x0 + 0.2 * t - 0.4 * left
    assert np.array_equal(row(True, q_ahead)[0], row(False, q_ahead)[0])
    assert row(True, q_ahead)[1] == row(False, q_ahead)[1]


@pytest.mark.parametrize("own_slack", [False, True])
def test_an_obstacle_row_that_cannot_be_met_lets_the_persons_rows_go_only_with_one_slack(own_slack):
    """``person_slack``: the person's rows (rho_i >= rho_min) have a slack of their own. Made
    to conflict with the tracking (each person row asks rho >= 1.05 m where the formation is
    at 1.0 m) while one obstacle row cannot be met at all (0 . dU >= 0.3): with one shared
    slack the obstacle row pays eps_s = 0.3 m and the person's rows take it for free (the plan
    stays at the formation, every person row 0.05 m short); with their own slack the rows
    hold from the third check step on (the first two cannot be reached that fast) and their
    slack is only what the first one lacks. Measured on the QP's solution against the rows
    the QP was given."""
    import dataclasses

    from agents import _safety_config

    env = gym.make("SideBySideLine-v0", noise_free=True)
    cfg = dataclasses.replace(_safety_config("mpc-adaptive"), person_slack=own_slack)
    pol = make_policy("mpc-adaptive", env, safety=cfg)
    seen: dict = {}
    build, solve = pol.safety.build, pol.qp.solve

    def conflicting_build(*args, **kwargs):
        rows, lo, hi = build(*args, **kwargs)
        mine = pol.safety.person_rows
        f, zeta_op = args[1], args[2]
        steps = np.array(pol.safety.steps)
        lo = lo.copy()
        lo[mine] = 1.05 - zeta_op[0] - f[3 * (steps - 1)]  # rho_i >= 1.05 m
        rows = rows.copy()
        obstacle_row = np.flatnonzero(~mine)[0]
        rows[obstacle_row] = 0.0
        lo[obstacle_row] = 0.3  # 0 . dU + eps_s >= 0.3: met only by the slack
        seen["rows"] = (rows, lo, mine)
        return rows, lo, hi

    def capture(*args, **kwargs):
        res = solve(*args, **kwargs)
        seen["x"] = res.x
        return res

    pol.safety.build, pol.qp.solve = conflicting_build, capture
    obs, _ = env.reset(seed=0)
    pol.reset(0)
    for _ in range(5):
        obs, *_ = env.step(pol.predict(obs)[0])
    assert pol.stats.mode == "mpc"
    rows, lo, mine = seen["rows"]
    n = 2 * pol.cfg.horizon_ctrl
    x = seen["x"]
    assert len(x) == n + (3 if own_slack else 2)
    short = lo - rows @ x[:n]  # what each row lacks before its slack
    assert short[~mine].max() == pytest.approx(0.3, abs=1e-6)  # the unmeetable row
    assert x[n + 1] == pytest.approx(0.3, abs=1e-4)  # eps_s pays for it
    if own_slack:
        assert short[mine][2:].max() < 0.002  # held from the third check step on
        assert 0.0 < short[mine][0] < 0.05
        assert x[n + 2] == pytest.approx(short[mine].max(), abs=1e-4)  # eps_p: the first's lack
    else:
        assert short[mine].min() > 0.04  # every person row let go: the shared 0.3 m


def test_a_moving_obstacle_constrains_where_it_will_be_with_a_growing_radius():
    """With ``motion`` an obstacle at q moving at v gives, at check step i, the rows of a
    static obstacle at q + v t_i (the prediction), its safety radius grown by
    min(k sigma_v t_i, max_inflation); without motion the rows are the static ones."""
    u_h = (1.0, 0.2)
    tau, d, n_c, op, theta, f, zeta_now, cfg, rows, person0, du0 = _problem(u_h, 10.0)
    x0 = _axle(op.zeta_op, (theta @ du0 + f)[27:30], person0, u_h, 10, tau, d)
    v = (-0.9, 0.3)
    t10 = 10 * tau
    q_later = (x0[0] + 0.05, x0[1] - 0.4)  # beside the predicted position at step 10
    q_now = (q_later[0] - v[0] * t10, q_later[1] - v[1] * t10)
    moving = rows.build(theta, f, op.zeta_op, zeta_now, u_h, [q_now], du0, [(*v, 0.0)])
    static = rows.build(theta, f, op.zeta_op, zeta_now, u_h, [q_later], du0)
    assert np.allclose(moving[0], static[0], atol=1e-12) and np.any(moving[0][1] != 0)
    assert np.allclose(moving[1], static[1], atol=1e-12)
    # Where it is now (no motion given) is a different constraint.
    now = rows.build(theta, f, op.zeta_op, zeta_now, u_h, [q_now], du0)
    assert not np.allclose(now[1][1], static[1][1])
    # Uncertainty: the bound rises by k sigma_v t_i, capped.
    sv = 0.6
    unsure = rows.build(theta, f, op.zeta_op, zeta_now, u_h, [q_now], du0, [(*v, sv)])
    grow = min(cfg.uncertainty_sigmas * sv * t10, cfg.max_inflation_m)
    assert unsure[1][1] == pytest.approx(static[1][1] + grow, abs=1e-12)
    with pytest.raises(ValueError, match="motion has 2 entries for 1 obstacles"):
        rows.build(theta, f, op.zeta_op, zeta_now, u_h, [q_now], du0, [(*v, 0.0)] * 2)


def test_a_passer_by_gets_the_passer_margin_and_every_other_obstacle_the_margin():
    """A cluster flagged as a passer-by (a fourth ``motion`` entry, nonzero) asks for
    ``R_robot + passer_margin_m``: its bound is a static obstacle's lowered by exactly
    ``margin_m - passer_margin_m``, its coefficients the same; unflagged clusters beside it keep
    the whole margin, and without ``passer_margin_m`` the flag changes nothing."""
    u_h = (1.0, 0.2)
    tau, d, n_c, op, theta, f, zeta_now, cfg, rows, person0, du0 = _problem(u_h, 10.0)
    x0 = _axle(op.zeta_op, (theta @ du0 + f)[27:30], person0, u_h, 10, tau, d)
    q = (x0[0] + 0.05, x0[1] - 0.4)  # beside the predicted position at step 10
    q2 = (x0[0] + 0.1, x0[1] + 0.5)  # beside it on the other side
    cfg_p = dataclasses.replace(cfg, max_obstacles=2, passer_margin_m=0.1)
    rows_p = SafetyRows(cfg_p, 20, n_c, 0.25, 0.2, d, 1.0, math.pi / 2, tau)
    static = rows_p.build(theta, f, op.zeta_op, zeta_now, u_h, [q, q2], du0)
    passer = rows_p.build(
        theta, f, op.zeta_op, zeta_now, u_h, [q, q2], du0, [(0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0, 0.0)]
    )
    assert np.array_equal(passer[0], static[0])
    near = 0 if math.hypot(*q) < math.hypot(*q2) else 1  # the rows' order: nearest first
    blk = cfg_p.max_obstacles + 1
    used = np.isfinite(static[1]) & ~rows_p.person_rows
    mine = used & (np.arange(len(static[1])) % blk == 1 + near)
    other = used & ~mine
    assert mine.sum() >= 1 and other.sum() >= 1
    np.testing.assert_allclose(passer[1][mine], static[1][mine] - (cfg.margin_m - 0.1), atol=1e-12)
    assert np.array_equal(passer[1][other], static[1][other])
    assert np.array_equal(passer[1][rows_p.person_rows], static[1][rows_p.person_rows])
    # Without passer_margin_m the flag is read but changes nothing.
    rows_m = SafetyRows(
        dataclasses.replace(cfg, max_obstacles=2), 20, n_c, 0.25, 0.2, d, 1.0, math.pi / 2, tau
    )
    flagged = rows_m.build(theta, f, op.zeta_op, zeta_now, u_h, [q, q2], du0, [(0.0, 0.0, 0.0, 1.0)] * 2)
    plain = rows_m.build(theta, f, op.zeta_op, zeta_now, u_h, [q, q2], du0)
    assert np.array_equal(flagged[0], plain[0]) and np.array_equal(flagged[1], plain[1])
    with pytest.raises(ConfigError, match="passer_margin_m must be >= 0"):
        SafetyConfig(passer_margin_m=-0.1)


def test_recover_rate_asks_for_the_clearance_the_robot_has_plus_a_rate_not_the_whole_radius():
    """``recover_rate_mps``: an obstacle nearer the robot now than the safety radius r gives
    a side row asking for min(r, c_now + k t_i), c_now the robot's clearance now on the row's
    normal; off (0) or with the robot clear, the whole radius."""
    from agents.mpc.safety import SafetyRows

    u_h = (1.0, 0.2)
    tau, d, n_c, op, theta, f, zeta_now, cfg, rows, person0, du0 = _problem(u_h, 10.0)
    e = (theta @ du0 + f)[27:30]
    x0 = _axle(op.zeta_op, e, person0, u_h, 10, tau, d)
    r_safe = 0.25 + cfg.margin_m
    t10 = 10 * tau
    for k in (0.3, 3.0):
        fast = SafetyConfig(check_steps=(10,), max_obstacles=1, alongside_m=10.0, recover_rate_mps=k)
        rec = SafetyRows(fast, 20, n_c, 0.25, 0.2, d, 1.0, math.pi / 2, tau)
        for q in ((x0[0] + 0.05, x0[1] - 0.4), (0.1, -0.3), (x0[0], x0[1] + 0.45)):
            n_side = _side_normal(op.zeta_op, e, person0, u_h, tau, d, q, x0)
            c_now = float(n_side @ (np.zeros(2) - np.array(q)))
            full = rows.build(theta, f, op.zeta_op, zeta_now, u_h, [q], du0)
            got = rec.build(theta, f, op.zeta_op, zeta_now, u_h, [q], du0)
            assert np.isfinite(full[1][1]) and np.any(full[0][1] != 0)  # a side row is built
            assert np.array_equal(got[0], full[0])  # the same rows, only the bound moves
            want = full[1][1] - r_safe + min(r_safe, max(c_now, 0.0) + k * t10)
            assert got[1][1] == pytest.approx(want, abs=1e-12)
    # One case each way: the robot nearer than r now (the bound drops), and clear of it.
    n_side = _side_normal(op.zeta_op, e, person0, u_h, tau, d, (0.1, -0.3), x0)
    assert float(n_side @ -np.array((0.1, -0.3))) + 0.3 * t10 < r_safe
    with pytest.raises(ValueError, match="recover_rate_mps must be >= 0"):
        SafetyConfig(recover_rate_mps=-0.1)
    for bad in (-1.0, 90.0, 120.0):
        with pytest.raises(ValueError, match=r"predict_crossing_deg must be in \[0, 90\)"):
            SafetyConfig(predict_crossing_deg=bad)


def test_the_tracking_mpc_estimates_a_moving_obstacles_velocity():
    """mpc-track on a scene with one disc shuttling across the path: the velocity it gives the
    constraints for that disc's cluster is the disc's true velocity (robot frame)."""
    env = gym.make(
        "SideBySideLine-v0",
        scenario={"obstacles": {"random_moving": 1, "moving_speed_mps": 0.6}},
    )
    policy = make_policy("mpc-track", env)
    assert policy.policy_name == "mpc-track" and policy.safety_cfg.predict_motion
    obs, _ = env.reset(seed=2)
    world = env.unwrapped.world
    errs = []
    captured = {}
    original = policy._obstacle_motion

    def spy(o, points):
        out = original(o, points)
        captured["points"], captured["motion"] = points, out
        return out

    policy._obstacle_motion = spy
    for _ in range(400):
        action, _ = policy.predict(obs)
        motion = captured.get("motion")
        motion = [] if motion is None else motion
        moving = [m for m in motion if m[0] or m[1]]
        if moving:
            i = int(np.flatnonzero(world.obstacles.moving)[0])
            h = 1e-4  # the shuttle's velocity by central differences of its position
            a, b = world.obstacles.shuttle_position(i, world.t + h), world.obstacles.shuttle_position(i, world.t - h)
            true_world = (np.asarray(a) - np.asarray(b)) / (2 * h)
            yaw = env.unwrapped.world.robot_pose()[2]
            c, s = math.cos(yaw), math.sin(yaw)
            true_robot = np.array([c * true_world[0] + s * true_world[1],
                                   -s * true_world[0] + c * true_world[1]])
            errs.append(min(np.hypot(*(np.array(m[:2]) - true_robot)) for m in moving))
        obs, _, term, trunc, _ = env.step(action)
        if term or trunc:
            break
    # Measured: 115 steps with a moving track, median error 0.054 m/s, 90th percentile 0.29
    # (just after the shuttle turns round).
    assert len(errs) > 30
    assert float(np.median(errs)) < 0.2


def _fake_track(pose, point_robot, heading_rel_rad, speed_mps, t_s):
    """A confirmed track at a cluster point given in the robot frame, moving at
    ``heading_rel_rad`` from the robot's heading (the tracker's fields the MPC reads)."""
    from types import SimpleNamespace

    from accompany_gym.geometry import body_to_world

    wx, wy = body_to_world(point_robot[0], point_robot[1], *pose)
    a = pose[2] + heading_rel_rad
    vx, vy = speed_mps * math.cos(a), speed_mps * math.sin(a)
    return SimpleNamespace(
        t_s=t_s, x=np.array([wx, wy, vx, vy]), radius_m=0.3, velocity=(vx, vy),
        velocity_std_mps=0.05,
    )


@pytest.mark.parametrize("crossing_deg", [None, 0.0])
def test_the_scene_expert_predicts_only_movers_crossing_its_heading(crossing_deg):
    """mpc-adaptive gives its soft constraints the velocity of a track that crosses the robot's
    heading more steeply than ``predict_crossing_deg`` and counts one moving along it
    (oncoming, or the same way) where it is, flagged as a passer-by (the fourth column, which
    the rows give ``passer_margin_m``); with 0 every mover is predicted. No growth of the
    radius with the velocity's uncertainty."""
    env = gym.make("SideBySide-v0")
    kwargs = {}
    if crossing_deg is not None:
        kwargs["safety"] = SafetyConfig(predict_motion=True, uncertainty_sigmas=0.0,
                                        predict_crossing_deg=crossing_deg)
    policy = make_policy("mpc-adaptive", env, **kwargs)
    cfg = policy.safety_cfg
    assert cfg.predict_motion and cfg.uncertainty_sigmas == 0.0
    limit = cfg.predict_crossing_deg
    if crossing_deg is None:
        assert 0.0 < limit < 90.0  # the expert's default
    obs, _ = env.reset(seed=0)
    policy.reset(0)
    pose = (1.0, 2.0, 0.3)  # the robot in the tracks' (odometry) frame
    t_s = policy.stats.steps * policy.dt
    cases = [  # point (robot frame), heading from the robot's [deg], predicted?
        ((2.0, 0.0), 180.0, False),  # oncoming
        ((-2.0, 0.0), 0.0, False),  # walking the same way
        ((0.0, 2.0), -90.0, True),  # crossing
        ((0.0, -2.0), limit + 5.0, True),
        ((3.0, 1.0), limit - 5.0, False),
        ((-1.0, 3.0), 180.0 - limit - 5.0, True),
        ((1.0, -3.0), -(180.0 - limit + 5.0), False),
    ]
    tracks = [_fake_track(pose, p, math.radians(h), 0.8, t_s) for p, h, _ in cases]
    policy._tracks = lambda o: (tracks, pose)
    motion = policy._obstacle_motion(obs, [p for p, _, _ in cases])
    for (p, h, predicted), m in zip(cases, motion):
        if predicted or limit == 0.0:
            want = (0.8 * math.cos(math.radians(h)), 0.8 * math.sin(math.radians(h)))
            assert tuple(m[:2]) == pytest.approx(want, abs=1e-12), (p, h)
            assert m[2] == 0.05 and m[3] == 0.0
        else:
            assert tuple(m) == (0.0, 0.0, 0.0, 1.0), (p, h)
    if crossing_deg is None:
        assert cfg.passer_margin_m is not None and cfg.passer_margin_m < cfg.margin_m


def _first_contact(seed, steps, **policy_kwargs):
    return first_contact("SideBySide-v0", seed, steps, **policy_kwargs)


def test_the_scene_expert_lets_a_disc_crossing_its_path_go_by():
    """`SideBySide-v0` seed 1034: the shuttling disc, which never avoids anybody, crosses the
    pair's path and hits the robot from the side 6.5 s in while the expert counts it where it
    is (the motion check off, as before 2026-12-21); predicting it, the expert lets it pass:
    no contact in the first 20 s. (The comparison runs without the formation's cut-off from
    the slot, which came later and changes this episode's path: with static rows and the
    cut-off the disc happens to miss.)"""
    from agents.base import ControllerSpec
    from agents.formation import FormationConfig, FormationSupervisor

    spec = ControllerSpec.from_env(gym.make("SideBySide-v0"))
    before = FormationSupervisor(
        FormationConfig(cutoff_after_s=0.0), spec.rho_d_m, spec.alpha_d_rad, spec.ctrl_dt_s,
        spec.robot_radius_m,
    )
    k, what, mover = _first_contact(1034, 600, safety=SafetyConfig(), supervisor=before)
    assert what == "obstacle" and mover == "obstacle" and 150 < k < 250
    assert _first_contact(1034, 600) is None


def _rows_python(sr, theta, f, zeta_op, zeta_now, u_h, obs, vel, du0):
    """The rows as :meth:`SafetyRows.build` computed them in plain Python and numpy before its
    loop was compiled (``obs``, ``vel``: the obstacles in use, nearest first): the reference
    the compiled rows must reproduce bit for bit."""
    cfg = sr.cfg
    rows = np.zeros((sr.n_rows, 2 * sr.n_c))
    lo = np.full(sr.n_rows, -np.inf)
    if obs:
        person0 = relative_pose((0.0, 0.0, 0.0), robot_pose_from_zeta((0.0, 0.0, 0.0), zeta_now, sr.d))
        e0 = theta @ du0 + f
    passer = cfg.margin_m if cfg.passer_margin_m is None else cfg.passer_margin_m
    k = 0
    for i in sr.steps:
        th_i = theta[3 * (i - 1) : 3 * i]
        rows[k] = th_i[0]
        lo[k] = cfg.rho_min_m - zeta_op[0] - f[3 * (i - 1)]
        k += 1
        if not obs:
            k += cfg.max_obstacles
            continue
        hx, hy, hyaw = unicycle_step(*person0, u_h[0], u_h[1], i * sr.tau)
        rho, alpha, beta = (zeta_op[m] + e0[3 * (i - 1) + m] for m in range(3))
        phi, th_r = hyaw + alpha, hyaw - beta
        px = hx + rho * math.cos(phi) - sr.d * math.cos(th_r)
        py = hy + rho * math.sin(phi) - sr.d * math.sin(th_r)
        jt = None
        tx, ty = math.cos(th_r), math.sin(th_r)
        lx, ly = -ty, tx
        t_i = i * sr.tau
        for j in range(cfg.max_obstacles):
            if j < len(obs):
                qx, qy = obs[j]
                vx, vy, sv = vel[j][:3]
                r_safe0 = sr.r_robot + (passer if len(vel[j]) > 3 and vel[j][3] else cfg.margin_m)
                r_safe = r_safe0
                if vx or vy or sv:
                    qx, qy = qx + vx * t_i, qy + vy * t_i
                    r_safe = r_safe0 + min(cfg.uncertainty_sigmas * sv * t_i, cfg.max_inflation_m)
                along = tx * (qx - px) + ty * (qy - py)
                lat = lx * (px - qx) + ly * (py - qy)
                behind = -r_safe - cfg.alongside_m <= along < -r_safe and abs(lat) < r_safe
                beside = -r_safe <= along <= r_safe + cfg.alongside_m
                if jt is None and (behind or beside):
                    jac = np.array([[math.cos(phi), -rho * math.sin(phi), -sr.d * math.sin(th_r)],
                                    [math.sin(phi), rho * math.cos(phi), sr.d * math.cos(th_r)]])
                    jt = jac @ th_i
                if behind:
                    coeff = tx * jt[0] + ty * jt[1]
                    rows[k] = coeff
                    lo[k] = r_safe + along + coeff @ du0
                elif beside:
                    side = math.copysign(1.0, lat) if abs(lat) > 0.05 else sr.s
                    if side != sr.s and math.hypot(qx - hx, qy - hy) - sr.r_person < (
                        2 * sr.r_robot + cfg.squeeze_margin_m
                    ):
                        side = sr.s
                    nx, ny = side * lx, side * ly
                    if cfg.round_past and along < 0.0 and side * lat > 0.0:
                        dist = math.hypot(px - qx, py - qy)
                        nx, ny = (px - qx) / dist, (py - qy) / dist
                    coeff = nx * jt[0] + ny * jt[1]
                    rows[k] = coeff
                    need = r_safe
                    if cfg.recover_rate_mps > 0.0:
                        ox, oy = obs[j]
                        need = min(r_safe, max(-(nx * ox + ny * oy), 0.0) + cfg.recover_rate_mps * t_i)
                    lo[k] = need - (nx * (px - qx) + ny * (py - qy)) + coeff @ du0
            k += 1
    return rows, lo


@pytest.mark.parametrize(
    "variant", ["static", "moving", "recover", "round past", "passers", "no obstacles"]
)
def test_the_compiled_rows_are_the_python_rows_bit_for_bit(variant):
    """Random problems (the expert's 40-step horizon and 10 control steps) with obstacles
    scattered round the predicted path, static, moving with an uncertainty, or with the
    recovery rate, or with the disc rows past a point, or some of them passers-by with their
    own margin, against the rows computed in plain Python and numpy: the same rows and bounds
    to the bit where numpy's BLAS is OpenBLAS's Haswell kernels (the compiled loop reproduces
    numpy's products as they round there), else within 1e-12 (the same rows that are used,
    the same bounds that are finite)."""
    exact = blas_like_haswell()
    rng = np.random.default_rng(len(variant))
    tau, d, n_p, n_c = 1 / 30, 0.2, 40, 10
    cfg = SafetyConfig(
        check_steps=(1, 3, 5, 10, 15, 20, 30, 40), max_obstacles=6,
        recover_rate_mps=0.5 if variant == "recover" else 0.0,
        uncertainty_sigmas=2.0 if variant == "moving" else 0.0,
        round_past=variant == "round past",
        passer_margin_m=0.1 if variant == "passers" else None,
    )  # fmt: skip
    built = behind_or_beside = 0
    for _ in range(150):
        u_h = (float(rng.uniform(0.0, 1.5)), float(rng.uniform(-0.8, 0.8)))
        op = operating_point(1.0, math.pi / 2 * rng.choice([-1, 1]), u_h, d, tau)
        theta, phi, g = Condenser(n_p, n_c).condense(*augment(op.A, op.B, op.c))
        delta = rng.normal(0, 0.1, 5)
        f = phi @ delta + g
        zeta_now = tuple((np.array(op.zeta_op) + delta[:3]).tolist())
        du0 = rng.normal(0, 0.05, 2 * n_c)
        sr = SafetyRows(cfg, n_p, n_c, 0.25, 0.2, d, 1.0, op.zeta_op[1], tau)
        sr.set_side(float(rng.choice([-1, 1]) * math.pi / 2))
        m = 0 if variant == "no obstacles" else int(rng.integers(1, 9))
        obs = [tuple(rng.uniform(-1.0, 4.0, 2).tolist()) for _ in range(m)]
        vel = [
            (*rng.normal(0, 0.5, 2).tolist(), float(rng.uniform(0, 0.3))) if variant == "moving"
            else (0.0, 0.0, 0.0, float(rng.random() < 0.5)) if variant == "passers"
            else (0.0, 0.0, 0.0)
            for _ in range(m)
        ]  # fmt: skip
        got = sr.build(theta, f, op.zeta_op, zeta_now, u_h, obs, du0, vel)
        order = sorted(range(m), key=lambda j: math.hypot(*obs[j]))
        order = [j for j in order if math.hypot(*obs[j]) < cfg.consider_within_m][: cfg.max_obstacles]
        ref = _rows_python(sr, theta, f, op.zeta_op, zeta_now, u_h, [obs[j] for j in order],
                           [vel[j] for j in order], du0)
        if exact:
            assert np.array_equal(got[0], ref[0]) and np.array_equal(got[1], ref[1])
        else:
            assert np.array_equal(np.isfinite(got[1]), np.isfinite(ref[1]))
            np.testing.assert_allclose(got[0], ref[0], rtol=0, atol=1e-12)
            fin = np.isfinite(ref[1])
            np.testing.assert_allclose(got[1][fin], ref[1][fin], rtol=0, atol=1e-12)
        built += 1
        behind_or_beside += int(np.isfinite(ref[1]).sum() - len(sr.steps))
    assert built == 150 and (behind_or_beside > 200 or variant == "no obstacles"), behind_or_beside


def _overtaken(safety):
    """``SideBySideOvertaking-v0`` seed 1000's first 9 s under ``mpc-adaptive`` (with
    ``safety``, or the expert's own): the largest |rho - rho_d| [m] and the nearest distance to
    a bystander [m] while a walker comes up from behind, aimed between the robot and the
    person (4.5-9 s), and whether anything was touched."""
    env = gym.make("SideBySideOvertaking-v0")
    policy = make_policy("mpc-adaptive", env, **({"safety": safety} if safety else {}))
    obs, info = env.reset(seed=1000)
    policy.reset(1000)
    worst, nearest, touched = 0.0, math.inf, False
    for _ in range(270):
        obs, _, term, trunc, info = env.step(policy.predict(obs)[0])
        touched |= info["collision"]
        if info["t_s"] >= 4.5:
            worst = max(worst, abs(float(info["zeta_error"][0])))
            nearest = min(nearest, info["bystander_distance_m"])
        assert not (term or trunc)
    return worst, nearest, touched


def test_the_scene_expert_holds_its_slot_while_a_walker_comes_up_between_it_and_the_person():
    """Closed loop: a walker overtaking the pair at 1.8 m/s aims for the gap between the robot
    and the person. Keeping the whole 0.25 m margin from it, the expert is pushed out of its
    slot (rho more than 0.3 m off); with the passer-by's 0.15 m it holds rho within the
    env's 0.2 m tolerance, the walker stays behind the gap, and nothing is touched."""
    from agents import _safety_config

    held, near_held, touched = _overtaken(None)
    pushed, _, _ = _overtaken(dataclasses.replace(_safety_config("mpc-adaptive"), passer_margin_m=None))
    assert held < 0.2 and not touched
    assert pushed > 0.3
    assert near_held > 0.05  # the walker kept off the robot, not pressed against it
