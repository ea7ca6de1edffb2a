"""The MPC's prediction model: the linearised interaction model at an operating point, in the
paper's incremental form (eq. 6).

Two operating points (docs/model.md section 3-4):

* ``"exact"`` (default): the exact side-by-side equilibrium for the person's current velocity,
  ``zeta_op = (rho_d, alpha_d, beta_d*)`` and ``u_d = (v_d*, w_d*)``; the affine term is ~0.
* ``"paper"``: as printed, ``beta_d = 0`` and ``u_d = K_f u_h`` with ``K_f = I``; linearised
  there with the a13 sign fixed, and the affine term dropped as the paper drops it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from accompany_gym.interaction import discretize, equilibrium


@dataclass(frozen=True)
class OperatingPoint:
    """``zeta_op`` (3,), ``u_d`` (2,) feed-forward, and the discrete model there.

    Attributes:
        zeta_op: (rho_d, alpha_d, beta_d) the MPC regulates to.
        u_d: feed-forward velocity (v_d [m/s], w_d [rad/s]).
        A, B, c: ``e(k+1) = A e(k) + B u~(k) + c`` with ``e = zeta - zeta_op``, ``u~ = u - u_d``.
        exact: whether the equilibrium exists for this person velocity (mode "exact").
    """

    zeta_op: tuple[float, float, float]
    u_d: tuple[float, float]
    A: np.ndarray
    B: np.ndarray
    c: np.ndarray
    exact: bool


def feed_forward(
    rho_d: float,
    alpha_d: float,
    u_h: tuple[float, float],
    d: float,
    mode: str = "exact",
) -> tuple[tuple[float, float, float], tuple[float, float], bool]:
    """``(zeta_op, u_d, exact)`` of :func:`operating_point` without its discrete model (what
    the plan-linearised MPC needs: it linearises along its own plan, not here)."""
    if mode == "exact":
        eq = equilibrium(rho_d, alpha_d, u_h[0], u_h[1], d)
        return (rho_d, alpha_d, eq.beta_d), (eq.v_d, eq.w_d), eq.exact
    if mode == "paper":
        return (rho_d, alpha_d, 0.0), (u_h[0], u_h[1]), True
    raise ValueError(f"operating point mode must be 'exact' or 'paper', got {mode!r}")


def operating_point(
    rho_d: float,
    alpha_d: float,
    u_h: tuple[float, float],
    d: float,
    tau: float,
    mode: str = "exact",
) -> OperatingPoint:
    zeta_op, u_d, exact = feed_forward(rho_d, alpha_d, u_h, d, mode)
    m = discretize(zeta_op, u_d, u_h, d, tau)
    # The paper drops the affine term (its operating point is no equilibrium).
    c = m.c if mode == "exact" else np.zeros(3)
    return OperatingPoint(zeta_op, u_d, m.A, m.B, c, exact)


def relinearize(
    op: OperatingPoint,
    zeta: tuple[float, float, float],
    e: np.ndarray,
    u_tilde: np.ndarray,
    u_h: tuple[float, float],
    d: float,
    tau: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The error model linearised at the *current* state and command instead of ``zeta_op``.

    Still in the coordinates ``e = zeta - zeta_op``, ``u~ = u - u_d`` (so the cost, bounds and
    feed-forward are unchanged): with ``A, B, c_lin`` eq. 4 at ``(zeta, u_d + u~)``,
    ``e(k+1) = A e + B u~ + c_lin - (A - I) e_now - B u~_now``, exact to first order around
    where the pair *is* rather than where it should be. Returns ``(A, B, c)``.
    """
    u_lin = (op.u_d[0] + float(u_tilde[0]), op.u_d[1] + float(u_tilde[1]))
    m = discretize(zeta, u_lin, u_h, d, tau)
    c = m.c - (m.A - np.eye(3)) @ e - m.B @ u_tilde
    return m.A, m.B, c


def augment(
    A: np.ndarray,
    B: np.ndarray,
    c: np.ndarray,
    out: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. 6: ``delta = [e; u~(k-1)]``, ``delta(k+1) = A_bar delta + B_bar du + c_bar``.

    Returns ``A_bar`` (5, 5) = [[A, B], [0, I]], ``B_bar`` (5, 2) = [B; I], ``c_bar`` (5,) = [c; 0].
    The output matrix is ``C_bar = [I_3, 0]`` (the corrected dimensions, docs/model.md). ``out``: buffers
    from a previous call to fill in place.
    """
    if out is None:
        a_bar = np.zeros((5, 5))
        a_bar[3, 3] = a_bar[4, 4] = 1.0
        b_bar = np.zeros((5, 2))
        b_bar[3, 0] = b_bar[4, 1] = 1.0
        c_bar = np.zeros(5)
    else:  # preallocated buffers, their constant parts already set
        a_bar, b_bar, c_bar = out
    a_bar[:3, :3] = A
    a_bar[:3, 3:] = B
    b_bar[:3] = B
    c_bar[:3] = c
    return a_bar, b_bar, c_bar
