"""The two QP backends (DAQP, OSQP) on the MPC's own problems, against independent checks:
an active-set KKT certificate from a dense solve, and each other."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from scipy.optimize import nnls

import accompany_gym  # noqa: F401
from accompany_gym.config_base import ConfigError
from agents.mpc import MpcConfig
from agents.mpc.model import augment, operating_point
from agents.mpc.problem import Condenser, bounds, constraint_matrix, cost
from agents.mpc.qp import DaqpQP, DenseUpperQP, make_qp

TAU = 1 / 30
U_MAX = np.array([1.5, 2.0])


def _mpc_qp(rng, n_p=12, n_c=4, scale=3.0, du_max=0.05):
    """A condensed MPC QP with large errors (so increment and input bounds become active)."""
    cfg = MpcConfig(horizon_pred=n_p, horizon_ctrl=n_c, du_max=(du_max, du_max))
    u_h = (rng.uniform(0.3, 1.5), rng.uniform(-0.4, 0.4))
    op = operating_point(1.0, math.pi / 2, u_h, 0.2, TAU, "exact")
    a_bar, b_bar, c_bar = augment(op.A, op.B, op.c)
    delta = np.concatenate(
        [scale * rng.normal(scale=[0.2, 0.3, 0.2]), rng.normal(scale=0.8, size=2)]
    )
    theta, phi, g = Condenser(n_p, n_c).condense(a_bar, b_bar, c_bar)
    p, q = cost(cfg, theta, phi, g, delta)
    lo, hi = bounds(cfg, op.u_d, delta[3:], -U_MAX, U_MAX)
    return p, q, lo, hi


def _kkt_certificate(p, q, a, lo, hi, x, tol=1e-7):
    """Optimality of ``x`` checked independently: feasible, and multipliers of the rows active
    at x with the right signs (>= 0 on upper, <= 0 on lower bounds) that make the gradient of
    the Lagrangian ``P x + q + A_act' y`` vanish. Found by non-negative least squares on the
    signed rows (active sets here can be degenerate: more active rows than variables)."""
    ax = a @ x
    assert np.all(ax >= lo - 1e-6) and np.all(ax <= hi + 1e-6)
    up = np.isclose(ax, hi, rtol=0, atol=tol) & np.isfinite(hi)
    dn = np.isclose(ax, lo, rtol=0, atol=tol) & np.isfinite(lo) & ~up
    act = np.flatnonzero(up | dn)
    grad = p @ x + q
    if len(act) == 0:
        assert np.allclose(grad, 0.0, atol=1e-6)
        return 0
    sign = np.where(up[act], 1.0, -1.0)
    z, _ = nnls((a[act] * sign[:, None]).T, -grad, maxiter=1000)
    residual = (a[act] * sign[:, None]).T @ z + grad
    assert np.abs(residual).max() <= 1e-5 * max(1.0, np.abs(grad).max()), residual
    return len(act)


def test_daqp_solutions_carry_a_kkt_certificate_and_match_osqp():
    rng = np.random.default_rng(0)
    a_con = constraint_matrix(4)
    daqp_qp = DaqpQP(a_con, max_iter=1000)
    active = 0
    for _ in range(40):
        p, q, lo, hi = _mpc_qp(rng)
        res = daqp_qp.solve(p, q, lo, hi)
        assert res.ok, res.status
        active += _kkt_certificate(p, q, a_con, lo, hi, res.x)
        ref = DenseUpperQP(a_con, 1e-10, 1e-10, 200000).solve(p, q, lo, hi)
        assert ref.ok
        assert np.allclose(res.x, ref.x, atol=1e-4), np.abs(res.x - ref.x).max()
        f = lambda z, p=p, q=q: 0.5 * z @ p @ z + q @ z  # noqa: E731
        assert f(res.x) <= f(ref.x) + 1e-6 * max(1.0, abs(f(ref.x)))
    assert active > 40  # the problems do exercise active constraints


def test_daqp_with_a_changing_constraint_matrix():
    """The robust MPC's layout: extra rows whose entries change every solve (a_mask)."""
    rng = np.random.default_rng(1)
    base = constraint_matrix(3)
    m0, n = base.shape[0], 6
    k = 5
    a = np.zeros((m0 + k + 1, n + 2))
    a[:m0, : n + 1] = base
    a[m0 : m0 + k, n + 1] = 1.0
    a[m0 + k, n + 1] = 1.0
    mask = np.zeros_like(a, dtype=bool)
    mask[m0 : m0 + k, :n] = True
    qp = DaqpQP(a, max_iter=1000, a_mask=mask)
    osqp_qp = DenseUpperQP(a, 1e-10, 1e-10, 200000, a_mask=mask)
    for _ in range(20):
        p0, q0, lo0, hi0 = _mpc_qp(rng, n_c=3)
        p = np.zeros((n + 2, n + 2))
        p[: n + 1, : n + 1] = p0
        p[n + 1, n + 1] = 2e4
        q = np.concatenate([q0, [0.0]])
        a[m0 : m0 + k, :n] = rng.normal(size=(k, n))
        lo = np.concatenate([lo0, np.full(k, -np.inf), [0.0]])
        hi = np.concatenate([hi0, rng.uniform(-0.05, 0.05, k), [10.0]])
        res = qp.solve(p, q, lo, hi, a)
        assert res.ok, res.status
        _kkt_certificate(p, q, a, lo, hi, res.x)
        ref = osqp_qp.solve(p, q, lo, hi, a)
        assert ref.ok and np.allclose(res.x, ref.x, atol=1e-4)
    with pytest.raises(ValueError, match="constant A"):
        DaqpQP(a, 100).solve(p, q, lo, hi, a)


def test_daqp_failures_are_reported_not_raised():
    a_con = constraint_matrix(2)
    qp = DaqpQP(a_con, max_iter=1000)
    p, q, lo, hi = _mpc_qp(np.random.default_rng(2), n_c=2)
    bad_lo = lo.copy()
    bad_lo[8:12] = 1.0  # increment rows (2n..3n): >= 1 but <= du_max = 0.05, infeasible
    res = qp.solve(p, q, bad_lo, hi)
    assert not res.ok and res.x is None and "infeasible" in res.status
    q_nan = q.copy()
    q_nan[0] = np.nan
    res = qp.solve(p, q_nan, lo, hi)
    assert not res.ok and "non-finite" in res.status
    lo_nan = lo.copy()
    lo_nan[0] = np.nan
    assert not qp.solve(p, q, lo_nan, hi).ok
    with pytest.raises(ValueError, match="wrong size"):
        qp.solve(p[:-1, :-1], q, lo, hi)
    # The iteration cap is honoured and reported.
    res = DaqpQP(a_con, max_iter=1).solve(p, q, lo, hi)
    assert not res.ok and "iteration limit" in res.status


def test_solver_choice_and_validation():
    a_con = constraint_matrix(2)
    assert isinstance(make_qp(MpcConfig(), a_con), DaqpQP)
    assert isinstance(make_qp(MpcConfig(solver="osqp"), a_con), DenseUpperQP)
    with pytest.raises(ConfigError, match="'daqp' or 'osqp'"):
        MpcConfig(solver="quadprog")
    with pytest.raises(ConfigError, match="max_iter"):
        MpcConfig(max_iter=0)


@pytest.mark.parametrize(("name", "atol"), [("mpc-bd", 1e-4), ("mpc", 5e-3)])
def test_closed_loop_is_the_same_controller_with_either_backend(name, atol):
    """Same states, both backends: the commands agree to OSQP's tolerance (eps 1e-6 for
    mpc-bd, 1e-5 for the robust mpc), and DAQP never fails where OSQP solves (OSQP hits its
    iteration cap, or stops "inaccurate", on a few of the robust problems DAQP solves)."""
    import dataclasses

    from agents import make_policy

    env = gym.make("SideBySideFigure8Obstacles-v0")
    pols = {}
    for solver in ("daqp", "osqp"):
        base = make_policy(name, env).cfg
        pols[solver] = make_policy(name, env, config=dataclasses.replace(base, solver=solver))
    obs, _ = env.reset(seed=3)
    worst, both = 0.0, 0
    for _ in range(600):
        a_d = pols["daqp"].predict(obs)[0]
        a_o = pols["osqp"].predict(obs)[0]
        m_d, m_o = pols["daqp"].stats.mode, pols["osqp"].stats.mode
        if m_d != m_o:
            # OSQP failed (its iteration cap, or "solved inaccurate") where DAQP solved.
            assert m_d == "mpc" and pols["osqp"].stats.status in (
                "maximum iterations reached",
                "solved inaccurate",
            )
        elif m_d == "mpc":
            both += 1
            worst = max(worst, float(np.abs(a_d - a_o).max()))
        pols["osqp"].observe_action(a_d)  # both follow the same applied command
        obs, _, term, trunc, _ = env.step(a_d)
        if term or trunc:
            break
    assert both >= 590
    assert worst < atol, worst


def test_daqp_time_limit_stops_a_solve_and_reports_it():
    """The deployment caps each solve in wall time. With a limit no solve can meet, every
    solve that runs long enough for DAQP to check its clock stops and says so; the others are
    the unlimited answer."""
    rng = np.random.default_rng(0)
    a_con = constraint_matrix(10)
    stopped = 0
    for _ in range(30):
        p, q, lo, hi = _mpc_qp(rng, n_p=40, n_c=10, scale=6.0, du_max=0.02)
        free = DaqpQP(a_con, 1000).solve(p, q, lo, hi)
        capped = DaqpQP(a_con, 1000, time_limit_s=1e-12).solve(p, q, lo, hi)
        assert free.ok
        if capped.ok:
            np.testing.assert_array_equal(capped.x, free.x)
        else:
            assert capped.status == "time limit reached" and capped.x is None
            stopped += 1
    assert stopped >= 5
