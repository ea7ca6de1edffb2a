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

import numpy as np

from accompany_gym.interaction import jacobians, zeta_dot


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
    """The LTV prediction model along the shifted previous plan (module docstring)."""

    def __init__(self, n_p: int, n_c: int, d: float, tau: float, rho_min_m: float = 0.1) -> None:
        if not rho_min_m > 0:
            raise ValueError(f"rho_min_m must be > 0 (eq. 3 is singular at rho = 0), got {rho_min_m}")
        self.n_p, self.n_c, self.d, self.tau, self.rho_min = n_p, n_c, d, tau, rho_min_m
        self._a = np.zeros((n_p, 5, 5))
        self._a[:, 3, 3] = self._a[:, 4, 4] = 1.0
        self._b = np.zeros((n_p, 5, 2))
        self._b[:, 3, 0] = self._b[:, 4, 1] = 1.0
        self._c = np.zeros((n_p, 5))
        #: The last nominal error trajectory (Np + 1, 3) and inputs u~ (Np, 2), for diagnostics.
        self.e_nominal = np.zeros((n_p + 1, 3))
        self.u_tilde_nominal = np.zeros((n_p, 2))

    def nominal_inputs(self, u_tilde_prev: np.ndarray, du_nominal: np.ndarray) -> np.ndarray:
        """``u~_i`` (Np, 2) of the nominal increments ``du_nominal`` (Nc, 2)."""
        cum = u_tilde_prev[None, :] + np.cumsum(du_nominal, axis=0)
        idx = np.minimum(np.arange(self.n_p), self.n_c - 1)
        return cum[idx]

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
        tau, d = self.tau, self.d
        ut = self.nominal_inputs(np.asarray(u_tilde_prev, dtype=np.float64), du_nominal)
        e = self.e_nominal
        e[0] = e0
        eye = np.eye(3)
        for i in range(self.n_p):
            z = (
                max(zeta_op[0] + e[i, 0], self.rho_min),
                zeta_op[1] + e[i, 1],
                zeta_op[2] + e[i, 2],
            )
            u = (u_d[0] + ut[i, 0], u_d[1] + ut[i, 1])
            a_c, b_c = jacobians(z, u, u_h, d)
            f = zeta_dot(z, u, u_h, d)
            a = eye + tau * a_c
            b = tau * b_c
            e[i + 1, 0] = e[i, 0] + tau * f[0]
            e[i + 1, 1] = e[i, 1] + tau * f[1]
            e[i + 1, 2] = e[i, 2] + tau * f[2]
            self._a[i, :3, :3] = a
            self._a[i, :3, 3:] = b
            self._b[i, :3] = b
            self._c[i, :3] = e[i + 1] - a @ e[i] - b @ ut[i]
        self.u_tilde_nominal[:] = ut
        if not (np.all(np.isfinite(self._a)) and np.all(np.isfinite(self._c))):
            raise FloatingPointError("the nominal trajectory left the model's domain")
        return condense_ltv(self._a, self._b, self._c, self.n_c)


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
