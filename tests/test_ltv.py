"""The MPC linearised along its own plan (agents/mpc/ltv.py), against independent computations:
a brute-force rollout of the time-varying system, the LTI condenser, finite differences of the
nonlinear Euler rollout, and an RK4 rollout of eq. 3 far from the formation."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import accompany_gym  # noqa: F401
from accompany_gym.interaction import jacobians, zeta_dot
from agents import make_policy
from agents.mpc import MpcConfig
from agents.mpc.ltv import PlanLinearizer, condense_ltv, nonlinear_rollout, shifted_plan
from agents.mpc.model import augment, operating_point
from agents.mpc.problem import Condenser

TAU = 1 / 30
D = 0.15
RHO_D, ALPHA_D = 1.0, math.pi / 2


def _augmented_ltv(rng, n_p):
    a = np.zeros((n_p, 5, 5))
    b = np.zeros((n_p, 5, 2))
    c = np.zeros((n_p, 5))
    for i in range(n_p):
        a[i], b[i], c[i] = augment(
            np.eye(3) + 0.1 * rng.standard_normal((3, 3)),
            0.1 * rng.standard_normal((3, 2)),
            0.05 * rng.standard_normal(3),
        )
    return a, b, c


def test_ltv_condensing_equals_a_brute_force_rollout():
    rng = np.random.default_rng(0)
    n_p, n_c = 12, 4
    a, b, c = _augmented_ltv(rng, n_p)
    theta, phi, g = condense_ltv(a, b, c, n_c)
    for _ in range(5):
        du = rng.standard_normal(2 * n_c)
        delta0 = rng.standard_normal(5)
        x = delta0.copy()
        want = []
        for i in range(n_p):
            u = du[2 * i : 2 * i + 2] if i < n_c else np.zeros(2)
            x = a[i] @ x + b[i] @ u + c[i]
            want.append(x[:3])
        assert np.allclose(theta @ du + phi @ delta0 + g, np.concatenate(want), atol=1e-12)


def test_ltv_condensing_of_one_repeated_model_is_the_lti_condenser():
    rng = np.random.default_rng(1)
    n_p, n_c = 20, 5
    a, b, c = _augmented_ltv(rng, 1)
    lti = Condenser(n_p, n_c).condense(a[0], b[0], c[0])
    ltv = condense_ltv(np.repeat(a, n_p, 0), np.repeat(b, n_p, 0), np.repeat(c, n_p, 0), n_c)
    for x, y in zip(lti, ltv):
        assert np.allclose(x, y, atol=1e-12)


def _euler_rollout(e0, ut, zeta_op, u_d, u_h):
    """The nominal by its definition: Euler steps of eq. 3 in error coordinates."""
    e = [np.asarray(e0, dtype=np.float64)]
    for u_t in ut:
        z = tuple(np.asarray(zeta_op) + e[-1])
        u = (u_d[0] + u_t[0], u_d[1] + u_t[1])
        e.append(e[-1] + TAU * np.asarray(zeta_dot(z, u, u_h, D)))
    return np.array(e[1:])


def _far_case(rng):
    """A state far from the formation and a walking person."""
    u_h = (rng.uniform(0.6, 1.4), rng.uniform(-0.4, 0.4))
    op = operating_point(RHO_D, ALPHA_D, u_h, D, TAU)
    e0 = np.array([rng.uniform(0.8, 2.0), rng.uniform(-1.2, 1.2), rng.uniform(-1.0, 1.0)])
    u_tilde = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5)])
    return u_h, op, e0, u_tilde


def test_the_plan_model_is_exact_on_its_nominal_and_its_jacobian_matches_finite_differences():
    rng = np.random.default_rng(2)
    n_p, n_c = 20, 5
    lin = PlanLinearizer(n_p, n_c, D, TAU)
    for _ in range(5):
        u_h, op, e0, u_tilde = _far_case(rng)
        du_nom = 0.05 * rng.standard_normal((n_c, 2))
        theta, phi, g = lin.condense(e0, u_tilde, du_nom, op.zeta_op, op.u_d, u_h)
        delta = np.concatenate([e0, u_tilde])

        def predicted(du, theta=theta, phi=phi, delta=delta, g=g):
            return theta @ du.reshape(-1) + phi @ delta + g

        def nonlinear(du, u_tilde=u_tilde, e0=e0, op=op, u_h=u_h):
            ut = lin.nominal_inputs(u_tilde, du.reshape(n_c, 2))
            return _euler_rollout(e0, ut, op.zeta_op, op.u_d, u_h).reshape(-1)

        # On the nominal the linear model is the nonlinear Euler rollout itself.
        assert np.allclose(predicted(du_nom), nonlinear(du_nom), atol=1e-10)
        # Theta is the derivative of the nonlinear rollout with respect to the increments.
        h = 1e-6
        fd = np.empty_like(theta)
        flat = du_nom.reshape(-1)
        for j in range(flat.size):
            step = np.zeros_like(flat)
            step[j] = h
            fd[:, j] = (nonlinear(flat + step) - nonlinear(flat - step)) / (2 * h)
        assert np.allclose(theta, fd, atol=1e-6)


def _numpy_condense(lin, e0, u_tilde, du_nom, zeta_op, u_d, u_h):
    """The plan model by its definition, in numpy: the Euler nominal, ``jacobians`` of eq. 3
    along it (rho held at rho_min or more), augmented, condensed by ``condense_ltv``."""
    ut = lin.nominal_inputs(u_tilde, du_nom)
    n_p = len(ut)
    a_bar, b_bar, c_bar = np.zeros((n_p, 5, 5)), np.zeros((n_p, 5, 2)), np.zeros((n_p, 5))
    e = np.asarray(e0, dtype=np.float64)
    for i in range(n_p):
        z = np.asarray(zeta_op) + e
        z[0] = max(z[0], lin.rho_min)
        u = (u_d[0] + ut[i, 0], u_d[1] + ut[i, 1])
        a_c, b_c = jacobians(tuple(z), u, u_h, D)
        a, b = np.eye(3) + TAU * a_c, TAU * b_c
        e_next = e + TAU * np.asarray(zeta_dot(tuple(z), u, u_h, D))
        a_bar[i], b_bar[i], c_bar[i] = augment(a, b, e_next - a @ e - b @ ut[i])
        e = e_next
    return condense_ltv(a_bar, b_bar, c_bar, lin.n_c)


@pytest.mark.parametrize(("n_p", "n_c"), [(20, 5), (40, 10), (7, 7), (5, 1)])
def test_the_compiled_plan_model_equals_jacobians_and_condensing_in_numpy(n_p, n_c):
    rng = np.random.default_rng(7)
    lin = PlanLinearizer(n_p, n_c, D, TAU)
    for k in range(10):
        u_h, op, e0, u_tilde = _far_case(rng)
        if k == 0:  # the nominal passes the person's centre: rho held at rho_min
            e0 = np.array([-op.zeta_op[0] + 0.02, 0.3, 0.1])
        du_nom = 0.05 * rng.standard_normal((n_c, 2))
        got = lin.condense(e0, u_tilde, du_nom, op.zeta_op, op.u_d, u_h)
        want = _numpy_condense(lin, e0, u_tilde, du_nom, op.zeta_op, op.u_d, u_h)
        for x, y in zip(got, want):
            assert x.shape == y.shape
            assert np.allclose(x, y, rtol=1e-12, atol=1e-12)
        ut = lin.nominal_inputs(u_tilde, du_nom)
        assert np.allclose(lin.e_nominal[1:], _euler_rollout_clamped(e0, ut, op, u_h, lin.rho_min))


def _euler_rollout_clamped(e0, ut, op, u_h, rho_min):
    e = [np.asarray(e0, dtype=np.float64)]
    for u_t in ut:
        z = np.asarray(op.zeta_op) + e[-1]
        z[0] = max(z[0], rho_min)
        u = (op.u_d[0] + u_t[0], op.u_d[1] + u_t[1])
        e.append(e[-1] + TAU * np.asarray(zeta_dot(tuple(z), u, u_h, D)))
    return np.array(e[1:])


def test_a_nominal_that_leaves_the_domain_raises():
    lin = PlanLinearizer(10, 3, D, TAU)
    with pytest.raises(FloatingPointError, match="domain"):
        lin.condense(
            np.array([0.0, 0.0, 0.0]),
            np.zeros(2),
            np.full((3, 2), np.inf),
            (1.0, math.pi / 2, 0.0),
            (1.0, 0.0),
            (1.0, 0.0),
        )
    with pytest.raises(ValueError, match="n_c"):
        PlanLinearizer(5, 6, D, TAU)


def test_far_from_the_formation_the_plan_model_predicts_the_motion_far_better():
    """The prediction of a plan near the nominal (what the QP returns a step after the last
    one) against an RK4 rollout of eq. 3: the operating-point model's error, the plan model's
    error and their ratio over 50 states 0.8-2 m, up to 1.2 rad off the formation."""
    rng = np.random.default_rng(3)
    n_p, n_c = 20, 5
    lin = PlanLinearizer(n_p, n_c, D, TAU)
    lti = Condenser(n_p, n_c)
    err_lti, err_ltv = [], []
    for _ in range(50):
        u_h, op, e0, u_tilde = _far_case(rng)
        du_nom = 0.05 * rng.standard_normal((n_c, 2))
        du = du_nom + 0.02 * rng.standard_normal((n_c, 2))  # the new plan, near the shifted one
        delta = np.concatenate([e0, u_tilde])
        ut = lin.nominal_inputs(u_tilde, du)
        truth = nonlinear_rollout(
            tuple(np.asarray(op.zeta_op) + e0),
            np.asarray(op.u_d) + ut,
            u_h,
            D,
            TAU,
        ) - np.asarray(op.zeta_op)
        theta, phi, g = lin.condense(e0, u_tilde, du_nom, op.zeta_op, op.u_d, u_h)
        pred_ltv = (theta @ du.reshape(-1) + phi @ delta + g).reshape(-1, 3)
        t2, p2, g2 = lti.condense(*augment(op.A, op.B, op.c))
        pred_lti = (t2 @ du.reshape(-1) + p2 @ delta + g2).reshape(-1, 3)
        err_ltv.append(np.sqrt(np.mean((pred_ltv - truth)[:, :2] ** 2)))
        err_lti.append(np.sqrt(np.mean((pred_lti - truth)[:, :2] ** 2)))
    m_lti, m_ltv = float(np.mean(err_lti)), float(np.mean(err_ltv))
    # Measured (this seed): operating point 0.088, plan 0.0013 (mean over the states of the
    # rho [m] / alpha [rad] RMS over the 20-step horizon), 69x; worst state 0.24 vs 0.0038.
    assert m_ltv < 0.005
    assert m_lti > 20 * m_ltv, (m_lti, m_ltv)


def test_shifted_plan_and_the_controller_option():
    plan = np.arange(10, dtype=float)
    assert np.array_equal(shifted_plan(plan, 5), [[2, 3], [4, 5], [6, 7], [8, 9], [0, 0]])
    assert np.array_equal(shifted_plan(None, 5), np.zeros((5, 2)))
    assert np.array_equal(shifted_plan(plan[:4], 5), np.zeros((5, 2)))  # a fallback's remnant
    with pytest.raises(Exception, match="linearization must be one of"):
        MpcConfig(linearization="somewhere")
    with pytest.raises(Exception, match="leave relinearize_beyond"):
        MpcConfig(linearization="plan", relinearize_beyond=0.5)
    with pytest.raises(ValueError, match="rho_min_m must be > 0"):
        PlanLinearizer(20, 5, D, TAU, rho_min_m=0.0)


def test_the_plan_mpc_drives_an_episode_and_its_prediction_follows_the_motion():
    """In closed loop on SideBySideLine-v0 (privileged state, so only the model is judged): the
    plan's predicted zeta, 10 steps ahead, against the zeta the env then reached."""
    env = gym.make("SideBySideLine-v0", observation="privileged")
    policy = make_policy("mpc-exact", env, config=MpcConfig(linearization="plan"))
    obs, _ = env.reset(seed=5)
    preds, zetas = {}, []
    for k in range(300):
        action, _ = policy.predict(obs)
        if policy.stats.mode == "mpc":
            preds[k] = policy.stats.predicted_zeta
        obs, _, term, trunc, info = env.step(action)
        zetas.append(np.asarray(info["zeta"]))
        assert not info["collision"]
        if term or trunc:
            break
    assert len(zetas) == 300
    errs = [abs(preds[k][9, 0] - zetas[k + 9][0]) for k in preds if k + 9 < len(zetas)]
    assert len(errs) > 250 and float(np.median(errs)) < 0.02


@pytest.mark.parametrize("env_id", ["SideBySide-v0", "SideBySideLine-v0"])
def test_each_name_is_one_controller_and_mpc_is_the_robust_one_everywhere(env_id):
    from agents import POLICIES, resolve

    assert resolve("mpc") == "mpc-robust"
    runs = {}
    for name in ("mpc", "mpc-robust"):
        env = gym.make(env_id)
        policy = make_policy(name, env)
        assert policy.policy_name == "mpc-robust"
        obs, _ = env.reset(seed=7)
        actions = []
        for _ in range(120):
            action, _ = policy.predict(obs)
            actions.append(action)
            obs, *_ = env.step(action)
        runs[name] = np.array(actions)
    assert np.array_equal(runs["mpc"], runs["mpc-robust"])  # one controller, bit for bit
    for name in POLICIES:
        if name not in ("bc", "dagger", "mpc"):
            assert make_policy(name, env_id).policy_name == name
    ltv = make_policy("mpc-ltv", env_id)
    assert ltv.cfg.linearization == "plan" and ltv.shield is not None and ltv.safety is not None
    with pytest.raises(ValueError, match="mpc-exact, mpc-robust, mpc-ltv"):
        make_policy("mpc-fancy", env_id)


def test_a_diverging_nominal_falls_back_to_the_operating_point_model_for_that_step():
    """If the plan's nominal leaves eq. 3's domain (non-finite), the step is planned with the
    operating-point model instead of crashing the episode, and the count says so."""
    env = gym.make("SideBySideLine-v0", observation="privileged")
    ltv = make_policy("mpc-exact", env, config=MpcConfig(linearization="plan"))
    ref = make_policy("mpc-exact", env)
    obs, _ = env.reset(seed=1)
    for _ in range(30):  # the same episode prefix for both
        action, _ = ltv.predict(obs)
        ref.predict(obs)
        ref.observe_action(action)
        obs, *_ = env.step(action)

    def diverged(*args, **kwargs):
        raise FloatingPointError("the nominal trajectory left the model's domain")

    ltv.ltv.condense = diverged
    ref.u_tilde, ref.u_d_prev, ref.last_plan = ltv.u_tilde.copy(), ltv.u_d_prev, ltv.last_plan
    a_ltv, _ = ltv.predict(obs)
    a_ref, _ = ref.predict(obs)
    assert ltv.stats.ltv_fallbacks == 1 and ltv.stats.mode == "mpc"
    assert np.array_equal(a_ltv, a_ref)  # exactly the operating-point MPC's command


def test_the_nominal_inputs_are_the_running_sum_numpy_gives():
    """``PlanLinearizer.nominal_inputs`` (compiled) against ``u~(k-1) + np.cumsum(du)`` held
    after Nc, bit for bit, on 2,000 random plans (signed zeros, Nc = Np and Nc < Np)."""
    rng = np.random.default_rng(37)
    for k in range(2000):
        n_c = int(rng.integers(1, 12))
        n_p = int(rng.integers(n_c, 45))
        lin = PlanLinearizer(n_p, n_c, 0.2, 1 / 30)
        du = rng.normal(scale=0.1, size=(n_c, 2))
        du[rng.random((n_c, 2)) < 0.2] = -0.0
        prev = rng.normal(size=2)
        if k % 5 == 0:
            prev[:] = -0.0
        cum = prev[None, :] + np.cumsum(du, axis=0)
        want = cum[np.minimum(np.arange(n_p), n_c - 1)]
        got = lin.nominal_inputs(prev, du)
        assert np.array_equal(got.view(np.int64), want.view(np.int64)), k
