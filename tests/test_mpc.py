"""The MPC against independent computations: brute-force rollouts, closed forms, KKT, SLSQP."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from scipy.optimize import minimize

import accompany_gym  # noqa: F401
from agents import make_policy
from agents.mpc import MpcConfig, MpcPolicy
from agents.mpc.model import augment, operating_point
from agents.mpc.problem import Condenser, bounds, constraint_matrix, cost
from agents.mpc.qp import DenseUpperQP, QpResult

TAU = 1 / 30
U_MAX = np.array([1.5, 2.0])


def _random_problem(rng, n_p=12, n_c=4):
    u_h = (rng.uniform(0.3, 1.5), rng.uniform(-0.4, 0.4))
    op = operating_point(
        1.0, math.pi / 2, u_h, 0.2, TAU, "exact" if rng.random() < 0.5 else "paper"
    )
    a_bar, b_bar, c_bar = augment(op.A, op.B, op.c)
    delta = np.concatenate([rng.normal(scale=[0.2, 0.3, 0.2]), rng.normal(scale=0.2, size=2)])
    return op, a_bar, b_bar, c_bar, delta, Condenser(n_p, n_c)


@pytest.mark.parametrize(("n_p", "n_c"), [(1, 1), (7, 2), (12, 4), (40, 10)])
def test_condensed_prediction_equals_brute_force_rollout(n_p, n_c):
    rng = np.random.default_rng(0)
    for _ in range(50):
        op, a_bar, b_bar, c_bar, delta, cond = _random_problem(rng, n_p, n_c)
        theta, phi, g = cond.condense(a_bar, b_bar, c_bar)
        du = rng.normal(scale=0.1, size=(cond.n_c, 2))
        x = delta.copy()
        pred = []
        for k in range(cond.n_p):
            x = a_bar @ x + b_bar @ (du[k] if k < cond.n_c else np.zeros(2)) + c_bar
            pred.append(x[:3])
        assert np.allclose(
            theta @ du.reshape(-1) + phi @ delta + g, np.concatenate(pred), atol=1e-12
        )


def test_unconstrained_osqp_solution_equals_closed_form():
    rng = np.random.default_rng(1)
    cfg = MpcConfig(horizon_pred=12, horizon_ctrl=4)
    qp = DenseUpperQP(constraint_matrix(4), 1e-9, 1e-9, 20000)
    for _ in range(30):
        _op, a_bar, b_bar, c_bar, delta, cond = _random_problem(rng)
        theta, phi, g = cond.condense(a_bar, b_bar, c_bar)
        p, q = cost(cfg, theta, phi, g, delta)
        n = 8
        lo = np.concatenate([np.full(n, -np.inf), np.full(n, -1e6), np.full(n, -1e3), [0.0]])
        hi = np.concatenate([np.full(n, 1e6), np.full(n, np.inf), np.full(n, 1e3), [5.0]])
        res = qp.solve(p, q, lo, hi)
        assert res.ok
        qd = np.tile(cfg.q, 12)
        h = theta.T @ (theta * qd[:, None]) + np.diag(np.tile(cfg.r, 4))
        closed = -np.linalg.solve(h, theta.T @ (qd * (phi @ delta + g)))
        assert np.allclose(res.x[:n], closed, atol=1e-6)
        assert abs(res.x[n]) < 1e-8  # the slack is idle without active input bounds


def test_constrained_solution_satisfies_kkt_and_matches_slsqp():
    rng = np.random.default_rng(2)
    cfg = MpcConfig(horizon_pred=12, horizon_ctrl=4, du_max=(0.05, 0.05))
    a_con = constraint_matrix(4)
    qp = DenseUpperQP(a_con, 1e-9, 1e-9, 20000)
    active_seen = 0
    compared = 0
    for _ in range(15):
        op, a_bar, b_bar, c_bar, delta, cond = _random_problem(rng)
        delta[:3] *= 3  # large errors: increment bounds become active
        theta, phi, g = cond.condense(a_bar, b_bar, c_bar)
        p, q = cost(cfg, theta, phi, g, delta)
        lo, hi = bounds(cfg, op.u_d, delta[3:], -U_MAX, U_MAX)
        res = qp.solve(p, q, lo, hi)
        assert res.ok
        x = res.x
        ax = a_con @ x
        assert np.all(ax >= lo - 1e-7) and np.all(ax <= hi + 1e-7)
        active_seen += int(np.sum(np.isclose(np.abs(x[:8]), 0.05, atol=1e-7)))
        # KKT certificate from OSQP's duals (y > 0: upper bound active, y < 0: lower).
        y = qp.solver.solve(raise_error=False).y
        assert np.allclose(p @ x + q + a_con.T @ y, 0.0, atol=1e-5)
        assert np.all((y <= 1e-6) | np.isclose(ax, hi, atol=1e-6))
        assert np.all((y >= -1e-6) | np.isclose(ax, lo, atol=1e-6))
        # An independent solver: with the slack idle the QP is over dU alone (no sigma scaling).
        if abs(x[8]) > 1e-7:
            continue  # the slack is in use: the KKT certificate above is the check
        compared += 1
        a_u = a_con[:, :8]
        pu, qu = p[:8, :8], q[:8]
        fl, fh = np.isfinite(lo), np.isfinite(hi)

        def ineq(z, a_u=a_u, lo=lo, hi=hi, fl=fl, fh=fh):
            return np.concatenate([a_u[fl] @ z - lo[fl], hi[fh] - a_u[fh] @ z])

        ref = minimize(
            lambda z, pu=pu, qu=qu: 0.5 * z @ pu @ z + qu @ z,
            np.zeros(8),
            jac=lambda z, pu=pu, qu=qu: pu @ z + qu,
            constraints=[{"type": "ineq", "fun": ineq}],
            method="SLSQP",
            options={"ftol": 1e-15, "maxiter": 1000},
        )
        # SLSQP often stops at its line-search precision ("positive directional derivative");
        # its point must still be feasible, and OSQP's no worse and (strictly convex) close.
        assert np.all(a_u @ ref.x >= lo - 1e-6) and np.all(a_u @ ref.x <= hi + 1e-6)
        assert 0.5 * x[:8] @ pu @ x[:8] + qu @ x[:8] <= ref.fun + 1e-7
        assert np.allclose(x[:8], ref.x, atol=1e-3)
    assert active_seen > 0  # the cases do exercise active constraints
    assert compared >= 5


def test_qp_rejects_wrong_sizes_instead_of_printing():
    qp = DenseUpperQP(constraint_matrix(3), 1e-6, 1e-6, 100)
    with pytest.raises(ValueError, match="wrong size"):
        qp.solve(np.eye(6), np.zeros(7), np.zeros(19), np.zeros(19))


def test_incremental_law_and_plan_respect_bounds():
    env = gym.make("SideBySideSpeedSteps-v0", noise_free=True)
    pol = make_policy("mpc-exact", env)
    obs, info = env.reset(seed=0)
    u_prev = None
    max_jump = np.zeros(2)
    for _ in range(630):
        u_tilde_before = None if pol.u_tilde is None else pol.u_tilde.copy()
        v, w = pol.command(obs)
        u = np.array([v, w])
        if pol.stats.mode == "mpc" and u_tilde_before is not None:
            plan = pol.last_plan.reshape(-1, 2)
            # Eq. 10: u(k) = u_d(k) + u~(k-1) + du*(k) (no saturation was needed here).
            assert np.allclose(u, np.array(pol.u_d_prev) + u_tilde_before + plan[0], atol=1e-9)
            # Anti-windup bookkeeping: u~(k) = u(k) - u_d(k).
            assert np.allclose(pol.u_tilde, u - np.array(pol.u_d_prev), atol=1e-12)
            assert np.all(np.abs(plan[1:]) <= np.array(pol.cfg.du_max) + 1e-6)
            if u_prev is not None:
                max_jump = np.maximum(max_jump, np.abs(u - u_prev))
        assert np.all(np.abs(u) <= U_MAX + 1e-12)
        u_prev = u
        obs, _, term, trunc, info = env.step(np.array([v / 1.5, w / 2.0], np.float32))
        if term or trunc:
            break
    # The first-step shift makes the *real* command rate-limited, also through the speed steps.
    assert np.all(max_jump <= np.array(pol.cfg.du_max) + 1e-5), max_jump


def test_fallback_on_failed_solves_then_safe_stop():
    env = gym.make("SideBySideLine-v0", noise_free=True)
    pol = make_policy("mpc-exact", env)
    obs, _ = env.reset(seed=0)
    for _ in range(30):
        obs, *_ = env.step(pol.predict(obs)[0])
    real_solve = pol.qp.solve
    pol.qp.solve = lambda *a, **k: QpResult(None, "injected failure", False, 0, 0.0)
    modes, speeds = [], []
    for _ in range(40):
        action, _ = pol.predict(obs)
        assert np.all(np.isfinite(action))
        modes.append(pol.stats.mode)
        speeds.append(pol.u_prev[0])
        obs, *_ = env.step(action)
    n_c = pol.cfg.horizon_ctrl
    assert modes[: n_c - 1] == ["fallback-plan"] * (n_c - 1)
    assert set(modes[n_c - 1 :]) == {"fallback-stop"}
    assert pol.stats.fallbacks == 40
    # It decelerates at the increment bound, to a standstill.
    assert speeds[-1] == 0.0 and np.all(np.diff(speeds[n_c:]) <= 1e-12)
    pol.qp.solve = real_solve
    pol.predict(obs)
    assert pol.stats.mode == "mpc"


def test_never_returns_non_finite_commands_on_hostile_observations():
    env = gym.make("SideBySideLine-v0")
    pol = make_policy("mpc-exact", env)
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    for k in range(300):
        bad = {key: val.copy() for key, val in obs.items()}
        if k % 3 == 0:
            key = list(bad)[rng.integers(len(bad))]
            bad[key][rng.integers(bad[key].size)] = [np.nan, np.inf, -np.inf, 1e12][rng.integers(4)]
        action, _ = pol.predict(bad)
        assert action.shape == (2,) and np.all(np.isfinite(action)) and np.all(np.abs(action) <= 1)
        obs, _, term, trunc, _ = env.step(action)
        if term or trunc:
            obs, _ = env.reset()
            pol.reset()


@pytest.mark.parametrize(
    ("env_id", "rho_max", "alpha_max"),
    [("SideBySideLine-v0", 0.005, 0.0215), ("SideBySideFigure8-v0", 0.005, 0.02)],
)
def test_table1_mpc_exact_feedforward_noise_free(env_id, rho_max, alpha_max):
    """Table I conditions (docs/model.md section 7): our MPC with the exact feed-forward on ideal
    sensors. Paper row: rho 0.00 / 0.03 m, alpha 0.02 / 0.04 rad (line / 8)."""
    from eval.common import rollout

    m = rollout(env_id, "mpc", 0, {"noise_free": True}).metrics
    assert m["rmse_rho_m"] <= rho_max
    assert m["rmse_alpha_rad"] <= alpha_max
    assert m["collisions"] == 0


def test_printed_a13_sign_breaks_the_closed_loop():
    """With the paper's printed a13 the same MPC loses the formation (alpha RMSE of about 2.4 rad on the line)."""
    import agents.mpc.model as model

    env = gym.make("SideBySideLine-v0", noise_free=True)
    pol = MpcPolicy.for_env(env, config=MpcConfig(operating_point="paper"))
    original = model.operating_point

    def printed(*args, **kwargs):
        op = original(*args, **kwargs)
        a = op.A.copy()
        a[0, 2] = -a[0, 2]
        return type(op)(op.zeta_op, op.u_d, a, op.B, op.c, op.exact)

    import agents.mpc.controller as ctrl

    ctrl.operating_point = printed
    try:
        obs, info = env.reset(seed=0)
        errs = []
        for _ in range(600):
            obs, _, term, trunc, info = env.step(pol.predict(obs)[0])
            errs.append(info["zeta_error"])
            if term or trunc:
                break
    finally:
        ctrl.operating_point = original
    rmse_alpha = float(np.sqrt(np.mean(np.square(np.array(errs)[:, 1]))))
    assert rmse_alpha > 0.3 or term


def test_direct_extension_path_equals_the_public_osqp_api():
    rng = np.random.default_rng(3)
    cfg = MpcConfig(horizon_pred=12, horizon_ctrl=4)
    fast = DenseUpperQP(constraint_matrix(4), 1e-9, 1e-9, 20000)
    slow = DenseUpperQP(constraint_matrix(4), 1e-9, 1e-9, 20000)
    assert fast._ext is not None
    slow._ext = None  # force the wrapper's public update()/solve()
    for _ in range(10):
        op, a_bar, b_bar, c_bar, delta, cond = _random_problem(rng)
        theta, phi, g = cond.condense(a_bar, b_bar, c_bar)
        p, q = cost(cfg, theta, phi, g, delta)
        lo, hi = bounds(cfg, op.u_d, delta[3:], -U_MAX, U_MAX)
        a, b = fast.solve(p, q, lo, hi), slow.solve(p, q, lo, hi)
        assert a.ok and b.ok and a.status == b.status
        assert np.allclose(a.x, b.x, atol=1e-9)


def test_reachable_input_bounds():
    """A previous command beyond a limit: the increments cannot bring it back faster than
    du_max a step, so the corrected soft bound is violated by force. With the reachable bounds the
    plan returns at the fastest rate with no slack, and the other channel keeps its own limit
    (with the printed rows, one shared slack let it exceed its limit too)."""
    rng = np.random.default_rng(5)
    n_c, n = 4, 8
    a_con = constraint_matrix(n_c)
    iters_reach = iters_printed = 0
    for _ in range(10):
        op, a_bar, b_bar, c_bar, delta, cond = _random_problem(rng, n_c=n_c)
        theta, phi, g = cond.condense(a_bar, b_bar, c_bar)
        reach = MpcConfig(horizon_pred=12, horizon_ctrl=n_c)
        printed = MpcConfig(horizon_pred=12, horizon_ctrl=n_c, reachable_input_bounds=False)
        # Inside the limits the two formulations are the same rows.
        lo_r, hi_r = bounds(reach, op.u_d, delta[3:], -U_MAX, U_MAX)
        lo_p, hi_p = bounds(printed, op.u_d, delta[3:], -U_MAX, U_MAX)
        assert np.array_equal(lo_r, lo_p) and np.array_equal(hi_r, hi_p)
        # The turn-rate part of the previous command 0.3 rad/s beyond its limit.
        u_tilde = np.array([0.0, U_MAX[1] + 0.3 - op.u_d[1]])
        delta = np.concatenate([delta[:3], u_tilde])
        p, q = cost(reach, theta, phi, g, delta)
        lo_r, hi_r = bounds(reach, op.u_d, u_tilde, -U_MAX, U_MAX)
        lo_p, hi_p = bounds(printed, op.u_d, u_tilde, -U_MAX, U_MAX)
        # Loosened exactly to the reachable path plus the margin, and only in that channel.
        reach_lo = np.cumsum(lo_r[2 * n : 3 * n].reshape(n_c, 2), axis=0)[:, 1]
        assert np.allclose(hi_r[1:n:2], np.maximum(hi_p[1:n:2], reach_lo + 0.01))
        assert np.array_equal(hi_r[0:n:2], hi_p[0:n:2])
        qp = DenseUpperQP(a_con, 1e-9, 1e-9, 50000)
        res = qp.solve(p, q, lo_r, hi_r)
        # No forced slack; what is left is a violation the optimiser chooses (sigma = 1e5).
        assert res.ok and res.x[n] < 1e-3
        inputs = (np.asarray(op.u_d) + u_tilde) + np.cumsum(res.x[:n].reshape(n_c, 2), axis=0)
        # The turn rate comes back at least as fast as the bounds allow, to within the margin.
        limit = np.maximum(U_MAX[1], U_MAX[1] + 0.3 + reach_lo + 0.01)
        assert np.all(inputs[:, 1] <= limit + res.x[n] + 1e-6)
        assert np.all(np.abs(inputs[:, 0]) <= U_MAX[0] + res.x[n] + 1e-6)
        iters_reach += res.iters
        # The printed rows: the slack takes the forced violation, and OSQP struggles (two
        # nearly opposite active rows with multipliers ~ 2 sigma eps).
        res_p = DenseUpperQP(a_con, 1e-9, 1e-9, 50000).solve(p, q, lo_p, hi_p)
        assert not res_p.ok or res_p.x[n] > 0.05
        iters_printed += res_p.iters
    assert iters_printed > 10 * iters_reach, (iters_printed, iters_reach)


def test_relinearized_model_is_exact_at_the_current_state_and_better_far_away():
    """relinearize_beyond: the one-step prediction at the current (e, u~) is the Euler step
    of eq. 3 itself, and over 10 steps from a far state it tracks the nonlinear rollout better
    than the model linearised at the formation."""
    from accompany_gym.interaction import zeta_dot, zeta_error
    from agents.mpc.model import relinearize

    rng = np.random.default_rng(11)
    d = 0.2
    better = 0
    for _ in range(20):
        u_h = (rng.uniform(0.6, 1.4), rng.uniform(-0.3, 0.3))
        op = operating_point(1.0, math.pi / 2, u_h, d, TAU)
        e = rng.uniform([-0.5, -0.8, -0.6], [0.8, 0.8, 0.6])
        zeta = tuple(np.asarray(op.zeta_op) + e)
        u_t = rng.normal(scale=0.3, size=2)
        a, b, c = relinearize(op, zeta, e, u_t, u_h, d, TAU)
        u = np.asarray(op.u_d) + u_t
        euler = np.asarray(zeta) + TAU * np.asarray(zeta_dot(zeta, tuple(u), u_h, d))
        assert np.allclose(a @ e + b @ u_t + c, zeta_error(tuple(euler), op.zeta_op), atol=1e-12)
        # 10 steps at a constant command: nonlinear Euler rollout against both linear models.
        z = np.asarray(zeta, dtype=np.float64)
        e_ltv, e_op = e.copy(), e.copy()
        for _k in range(10):
            z = z + TAU * np.asarray(zeta_dot(tuple(z), tuple(u), u_h, d))
            e_ltv = a @ e_ltv + b @ u_t + c
            e_op = op.A @ e_op + op.B @ u_t + op.c
        truth = np.asarray(zeta_error(tuple(z), op.zeta_op))
        better += np.linalg.norm(e_ltv - truth) < np.linalg.norm(e_op - truth)
    assert better >= 18, better
    for bad in (-0.1, float("nan")):
        with pytest.raises(Exception, match="relinearize_beyond"):
            MpcConfig(relinearize_beyond=bad)


def _bounds_numpy(builder, u_d, u_tilde_prev, du_d):
    """``BoundsBuilder.__call__`` as it was in numpy (the reference of its compiled rows)."""
    from agents.mpc.problem import BoundsBuilder

    ref = BoundsBuilder(builder.cfg, builder.u_min, builder.u_max)
    n, n_c = ref.n, ref.n_c
    hi_u = ref.hi[:n].reshape(n_c, 2)
    lo_u = ref.lo[n : 2 * n].reshape(n_c, 2)
    b = np.array((u_d[0] + u_tilde_prev[0], u_d[1] + u_tilde_prev[1]))
    np.subtract(ref.u_max, b, out=hi_u)
    np.subtract(ref.u_min, b, out=lo_u)
    shift = np.zeros(2)
    if ref.cfg.rate_limit_command:
        shift = np.array((-du_d[0], -du_d[1]))
        np.subtract(shift, ref.du_max, out=ref.lo[2 * n : 2 * n + 2])
        np.add(shift, ref.du_max, out=ref.hi[2 * n : 2 * n + 2])
    if ref.cfg.reachable_input_bounds:
        m = ref._margin
        np.maximum(hi_u, shift - ref._reach + m, out=hi_u)
        np.minimum(lo_u, shift + ref._reach - m, out=lo_u)
    return ref.lo.copy(), ref.hi.copy()


def test_the_compiled_bounds_are_the_numpy_bounds():
    """The QP's rows of ``BoundsBuilder`` (compiled) against the numpy expressions they
    replaced, bit for bit, on 3,000 random steps: both flags on and off, previous commands
    beyond the limits (the reachable bound decides), exact ties of the two bounds (signed
    zeros), a NaN and infinities in the inputs."""
    from agents.mpc.problem import BoundsBuilder

    rng = np.random.default_rng(23)
    decided = 0
    for k in range(3000):
        cfg = MpcConfig(
            horizon_pred=12, horizon_ctrl=int(rng.integers(1, 7)),
            rate_limit_command=bool(k % 2), reachable_input_bounds=bool((k // 2) % 2),
            du_max=tuple(rng.uniform(0.01, 0.5, 2)), reachable_bound_margin=float(rng.choice([0.0, 0.01])),
        )  # fmt: skip
        u_max = rng.uniform(0.5, 2.0, 2)
        builder = BoundsBuilder(cfg, -u_max, u_max)
        u_d = tuple(float(v) for v in rng.normal(size=2))
        u_tilde = rng.normal(scale=2.0, size=2)
        du_d = tuple(float(v) for v in rng.normal(scale=0.1, size=2))
        if k % 7 == 0:  # the previous command exactly at the limit: zero rows, ties
            u_tilde = u_max - np.asarray(u_d)
            du_d = (0.0, -0.0)
        if k % 97 == 0:
            u_tilde[int(rng.integers(2))] = rng.choice([np.nan, np.inf, -np.inf])
        want = _bounds_numpy(builder, u_d, u_tilde, du_d)
        got = builder(u_d, u_tilde, du_d)
        for w, g in zip(want, got):
            assert np.array_equal(w.view(np.int64), g.view(np.int64)), (k, w, g)
        plain = np.tile(u_max - np.array((u_d[0] + u_tilde[0], u_d[1] + u_tilde[1])), cfg.horizon_ctrl)
        decided += int(np.sum(got[1][: builder.n] != plain))
    assert decided > 300  # the reachable bound decided many rows


def test_the_compiled_elementwise_max_and_min_are_numpys():
    """``_np_maximum`` / ``_np_minimum`` against ``np.maximum`` / ``np.minimum`` bit for bit
    on signed zeros, ties, infinities and NaNs in either place (numpy keeps the second of two
    equal values: a first-wins tie fails it)."""
    from agents.mpc.problem import _np_maximum, _np_minimum

    vals = [0.0, -0.0, 1.0, -1.0, 1.5, np.inf, -np.inf, np.nan, 5e-324]
    for a in vals:
        for b in vals:
            for mine, ref in ((_np_maximum, np.maximum), (_np_minimum, np.minimum)):
                want = np.array([ref(a, b)]).view(np.int64)
                got = np.array([mine(a, b)]).view(np.int64)
                if np.isnan(ref(a, b)):
                    assert np.isnan(mine(a, b))
                else:
                    assert np.array_equal(got, want), (mine.__name__, a, b)
