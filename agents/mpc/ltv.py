"""The MPC's model linearised along its own plan (LTV-MPC, one real-time-iteration QP a step).

At the operating point (agents/mpc/model.py) the prediction model is one (A, B, c) for the whole
horizon: exact at the formation, wrong far from it (after a detour the QP then predicts a person
who does not walk away). Here each step the model is linearised along a *nominal* trajectory: the
previous plan shifted by one step (its last increment repeated as zero) from the current state,
with the person's velocity held (the constant-velocity walk model of the tracker)::

    u~_i  = u~(k-1) + sum_{j <= min(i, Nc-1)} du_nom_j           nominal inputs, i = 0..Np-1
    e_0   = e(k);  e_{i+1} = e_i + tau f(zeta_op + e_i, u_d + u~_i, u_h)   nominal states (Euler)
    A_i   = I + tau df/dzeta,  B_i = tau df/du   at (zeta_op + e_i, u_d + u~_i)
    c_i   = e_{i+1} - A_i e_i - B_i u~_i

so ``e(i+1) = A_i e(i) + B_i u~(i) + c_i`` is exact to first order around the nominal, in the
same coordinates (e = zeta - zeta_op, u~ = u - u_d) as the operating-point model, so the cost,
bounds, safety rows and feed-forward are unchanged. The condensed prediction
``E = Theta dU + Phi delta + G`` of the augmented system (eq. 6) is built by one recursion over
the horizon (:func:`condense_ltv`). Where the nominal comes within ``rho_min_m`` of the person's
centre (eq. 3 is singular at rho = 0) the linearisation point's rho is held at ``rho_min_m``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from accompany_gym.interaction import zeta_dot


def condense_ltv(
    a_bars: np.ndarray, b_bars: np.ndarray, c_bars: np.ndarray, n_c: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``Theta`` (3 Np, 2 Nc), ``Phi`` (3 Np, 5), ``G`` (3 Np,) of the time-varying augmented
    system ``delta_{i+1} = Abar_i delta_i + Bbar_i du_i + cbar_i`` (``du_i = 0`` for i >= Nc),
    ``E_i = C_bar delta_{i+1}``; ``a_bars`` (Np, 5, 5), ``b_bars`` (Np, 5, 2), ``c_bars`` (Np, 5).

    One recursion on ``X_i = d delta_i / d[dU, delta_0, 1]`` (5, 2 Nc + 6)."""
    n_p = a_bars.shape[0]
    n = 2 * n_c
    x = np.zeros((5, n + 6))
    x[:, n : n + 5] = np.eye(5)
    theta = np.empty((3 * n_p, n))
    phi = np.empty((3 * n_p, 5))
    g = np.empty(3 * n_p)
    for i in range(n_p):
        x = a_bars[i] @ x
        if i < n_c:
            x[:, 2 * i : 2 * i + 2] += b_bars[i]
        x[:, n + 5] += c_bars[i]
        theta[3 * i : 3 * i + 3] = x[:3, :n]
        phi[3 * i : 3 * i + 3] = x[:3, n : n + 5]
        g[3 * i : 3 * i + 3] = x[:3, n + 5]
    return theta, phi, g


class PlanLinearizer:
    """The LTV prediction model along the shifted previous plan (module docstring).

    The nominal rollout, its Jacobians and the condensing run in one compiled kernel
    (:func:`_condense_along_nominal`): in numpy they were 40 Jacobian evaluations and 40 small
    matrix products a step, 58 % of the plan-linearised expert's time (``eval.bench_expert``).
    ``tests/test_ltv.py`` checks the kernel against :func:`~accompany_gym.interaction.jacobians`
    with :func:`condense_ltv`, a brute-force rollout and finite differences.
    """

    def __init__(self, n_p: int, n_c: int, d: float, tau: float, rho_min_m: float = 0.1) -> None:
        if not rho_min_m > 0:
            raise ValueError(
                f"rho_min_m must be > 0 (eq. 3 is singular at rho = 0), got {rho_min_m}"
            )
        if not 1 <= n_c <= n_p:
            raise ValueError(f"need 1 <= n_c <= n_p, got n_c={n_c}, n_p={n_p}")
        self.n_p, self.n_c, self.d, self.tau, self.rho_min = n_p, n_c, d, tau, rho_min_m
        #: The last nominal error trajectory (Np + 1, 3) and inputs u~ (Np, 2), for diagnostics.
        self.e_nominal = np.zeros((n_p + 1, 3))
        self.u_tilde_nominal = np.zeros((n_p, 2))

    def nominal_inputs(self, u_tilde_prev: np.ndarray, du_nominal: np.ndarray) -> np.ndarray:
        """``u~_i`` (Np, 2) of the nominal increments ``du_nominal`` (Nc, 2): ``u~(k-1)``
        plus the increments' running sum, held after step Nc (``_nominal_inputs_kernel``; the
        numbers of ``u~(k-1) + np.cumsum(du, axis=0)``, tests/test_ltv.py)."""
        return _nominal_inputs_kernel(
            np.asarray(u_tilde_prev, dtype=np.float64),
            np.ascontiguousarray(du_nominal, dtype=np.float64), self.n_p,
        )

    def condense(
        self,
        e0: np.ndarray,
        u_tilde_prev: np.ndarray,
        du_nominal: np.ndarray,
        zeta_op: tuple[float, float, float],
        u_d: tuple[float, float],
        u_h: tuple[float, float],
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``Theta, Phi, G`` along the nominal from ``e0`` with increments ``du_nominal``."""
        ut = self.nominal_inputs(np.asarray(u_tilde_prev, dtype=np.float64), du_nominal)
        n_p, n = self.n_p, 2 * self.n_c
        theta = np.empty((3 * n_p, n))
        phi = np.empty((3 * n_p, 5))
        g = np.empty(3 * n_p)
        finite = _condense_along_nominal(
            np.asarray(e0, dtype=np.float64),
            ut,
            float(zeta_op[0]),
            float(zeta_op[1]),
            float(zeta_op[2]),
            float(u_d[0]),
            float(u_d[1]),
            float(u_h[0]),
            float(u_h[1]),
            float(self.d),
            float(self.tau),
            float(self.rho_min),
            self.n_c,
            self.e_nominal,
            theta,
            phi,
            g,
        )
        self.u_tilde_nominal[:] = ut
        if not finite:
            raise FloatingPointError("the nominal trajectory left the model's domain")
        return theta, phi, g


@njit(cache=True)
def _nominal_inputs_kernel(u_prev: np.ndarray, du: np.ndarray, n_p: int) -> np.ndarray:
    """:meth:`PlanLinearizer.nominal_inputs`: the running sum of ``du`` (Nc, 2) per column in
    order, as ``np.cumsum`` adds it, plus ``u_prev``; rows past Nc repeat the last."""
    n_c = du.shape[0]
    out = np.empty((n_p, 2))
    c0 = 0.0
    c1 = 0.0
    for i in range(n_p):
        if i < n_c:
            c0 = du[i, 0] if i == 0 else c0 + du[i, 0]
            c1 = du[i, 1] if i == 0 else c1 + du[i, 1]
            out[i, 0] = u_prev[0] + c0
            out[i, 1] = u_prev[1] + c1
        else:
            out[i, 0] = out[n_c - 1, 0]
            out[i, 1] = out[n_c - 1, 1]
    return out


@njit(cache=True)
def _condense_along_nominal(
    e0, ut, z0, z1, z2, ud0, ud1, vh, wh, d, tau, rho_min, n_c, e, theta, phi, g
):
    """The nominal (Euler steps of eq. 3 from ``e0`` under ``u_d + ut``, written to ``e``),
    the model ``A_i = I + tau df/dzeta, B_i = tau df/du, c_i`` along it (rho held at
    ``rho_min`` or more) and its condensing into ``theta, phi, g`` (as :func:`condense_ltv`
    on the augmented ``[[A_i, B_i], [0, I]]``); False if anything is not finite.

    The recursion keeps only the three error rows of ``X_i = d delta_i / d[dU, delta_0, 1]``:
    the input rows are known (``u~_i = u~_prev + sum_{j <= min(i, Nc-1)} du_j``)."""
    n_p = ut.shape[0]
    n = 2 * n_c
    xe = np.zeros((3, n + 6))  # d e_i / d[dU, e_0, u~_prev, 1]
    xe[0, n] = xe[1, n + 1] = xe[2, n + 2] = 1.0
    a = np.empty((3, 3))
    b = np.empty((3, 2))
    new = np.empty((3, n + 6))
    e[0, 0], e[0, 1], e[0, 2] = e0[0], e0[1], e0[2]
    finite = True
    for i in range(n_p):
        rho = max(z0 + e[i, 0], rho_min)
        alpha = z1 + e[i, 1]
        beta = z2 + e[i, 2]
        v = ud0 + ut[i, 0]
        w = ud1 + ut[i, 1]
        gam = alpha + beta
        cg, sg = math.cos(gam), math.sin(gam)
        ca, sa = math.cos(alpha), math.sin(alpha)
        num = vh * sa - v * sg + d * w * cg
        f0 = v * cg - vh * ca + d * w * sg
        f1 = num / rho - wh
        f2 = wh - w
        # A = I + tau A_c, B = tau B_c (accompany_gym.interaction.jacobians).
        a[0, 0] = 1.0
        a[0, 1] = tau * (-v * sg + vh * sa + d * w * cg)
        a[0, 2] = tau * (-v * sg + d * w * cg)
        a[1, 0] = tau * (-num / (rho * rho))
        a[1, 1] = 1.0 + tau * ((vh * ca - v * cg - d * w * sg) / rho)
        a[1, 2] = tau * (-(v * cg + d * w * sg) / rho)
        a[2, 0] = 0.0
        a[2, 1] = 0.0
        a[2, 2] = 1.0
        b[0, 0] = tau * cg
        b[0, 1] = tau * (d * sg)
        b[1, 0] = tau * (-sg / rho)
        b[1, 1] = tau * (d * cg / rho)
        b[2, 0] = 0.0
        b[2, 1] = -tau
        e[i + 1, 0] = e[i, 0] + tau * f0
        e[i + 1, 1] = e[i, 1] + tau * f1
        e[i + 1, 2] = e[i, 2] + tau * f2
        # e_{i+1} = A_i e_i + B_i u~_i + c_i along the nominal.
        last = min(i, n_c - 1)
        for r in range(3):
            c_r = e[i + 1, r]
            for k in range(3):
                c_r -= a[r, k] * e[i, k]
            c_r -= b[r, 0] * ut[i, 0] + b[r, 1] * ut[i, 1]
            for col in range(n + 6):
                acc = 0.0
                for k in range(3):
                    acc += a[r, k] * xe[k, col]
                new[r, col] = acc
            # + B_i d u~_i / d[...]: the identity on du_0..du_last and on u~_prev.
            for j in range(last + 1):
                new[r, 2 * j] += b[r, 0]
                new[r, 2 * j + 1] += b[r, 1]
            new[r, n + 3] += b[r, 0]
            new[r, n + 4] += b[r, 1]
            new[r, n + 5] += c_r
            if not (
                math.isfinite(c_r)
                and math.isfinite(a[r, 0])
                and math.isfinite(a[r, 1])
                and math.isfinite(a[r, 2])
                and math.isfinite(b[r, 0])
                and math.isfinite(b[r, 1])
            ):
                finite = False
        xe[:, :] = new
        for r in range(3):
            for col in range(n):
                theta[3 * i + r, col] = xe[r, col]
            for col in range(5):
                phi[3 * i + r, col] = xe[r, n + col]
            g[3 * i + r] = xe[r, n + 5]
    return finite


def shifted_plan(last_plan: np.ndarray | None, n_c: int) -> np.ndarray:
    """The previous plan's increments (Nc, 2) shifted by one step, a zero increment appended;
    zeros without a previous plan of this length."""
    out = np.zeros((n_c, 2))
    if last_plan is not None and len(last_plan) == 2 * n_c:
        out[:-1] = np.asarray(last_plan, dtype=np.float64).reshape(n_c, 2)[1:]
    return out


def nonlinear_rollout(
    zeta0: tuple[float, float, float],
    u_robot: np.ndarray,
    u_h: tuple[float, float],
    d: float,
    tau: float,
    substeps: int = 20,
) -> np.ndarray:
    """``zeta`` (len(u_robot), 3) after each step of the robot inputs ``u_robot`` (N, 2) held
    over a period ``tau`` each, the person walking at ``u_h``: eq. 3 integrated by RK4 with
    ``substeps`` steps a period (the reference the prediction models are judged against)."""
    z = np.asarray(zeta0, dtype=np.float64).copy()
    out = np.empty((len(u_robot), 3))
    h = tau / substeps

    def f(s: np.ndarray, u: tuple[float, float]) -> np.ndarray:
        return np.asarray(zeta_dot((s[0], s[1], s[2]), u, u_h, d))

    for k, uk in enumerate(np.asarray(u_robot, dtype=np.float64)):
        u = (float(uk[0]), float(uk[1]))
        for _ in range(substeps):
            k1 = f(z, u)
            k2 = f(z + 0.5 * h * k1, u)
            k3 = f(z + 0.5 * h * k2, u)
            k4 = f(z + h * k3, u)
            z = z + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        out[k] = z
    if not np.all(np.isfinite(out)):
        raise FloatingPointError("the rollout passed through the person's centre (rho = 0)")
    return out
