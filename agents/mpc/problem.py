"""The condensed MPC problem (paper eqs. 7-8, corrected per docs/model.md section 5).

Decision ``x = [dU; eps]`` with ``dU = [du_0; ...; du_{Nc-1}]`` (each du in R^2) and the slack
``eps``. Predictions over ``Np`` steps::

    E = Theta dU + Phi delta + G          E = [e(k+1); ...; e(k+Np)]  (3 Np,)

with ``Theta`` block (i, j) = ``C_bar A_bar^(i-j) B_bar`` for i >= j (else 0), ``Phi`` block i =
``C_bar A_bar^(i+1)`` and ``G`` the accumulated affine term. Cost
``sum_i e_i' q e_i + sum_j du_j' r du_j + sigma eps^2`` gives ``P = 2 blkdiag(Theta' Q Theta + R,
sigma)`` and ``q = [2 Theta' Q (Phi delta + G); 0]``.

Constraints (rows of the constant matrix ``A_con``)::

    S dU - eps 1 <= 1 (x) u_max - b          soft upper input bound, b = 1 (x) (u_d + u~(k-1))
    S dU + eps 1 >= 1 (x) u_min - b          soft lower input bound
    du_lo <= dU <= du_hi                     hard increment bounds (first step shifted)
    0 <= eps <= M

``S = tril(ones(Nc)) (x) I_2`` sums the increments into inputs.

**Reachable input bounds** (ours, ``MpcConfig.reachable_input_bounds``): when the previous
command ``b`` is already beyond a limit (the person sped up, the feed-forward jumped, or the
avoidance's share of the turn rate pushed the MPC's part out), the hard increment bounds allow
no return faster than ``du_max`` a step, so the soft bound was violated by force and the slack
took it. One slack serves every row, so that forced violation let the *other* channel exceed
its limit for free, and OSQP needed thousands of iterations (multipliers ~ 2 sigma eps on two
nearly opposite active rows; 5 % of the random-walk steps took 2,000-4,000). Row j's
bound is therefore loosened to what the increments can reach by step j, plus
``reachable_bound_margin`` (which keeps the two rows from coinciding, a degenerate active set)::

    upper_j = max(u_max - b, sum_{i<=j} du_lo_i + margin),  lower_j = min(u_min - b, sum_{i<=j} du_hi_i - margin)

Inside the limits nothing changes; beyond them the plan returns at the fastest allowed rate
(to within the margin) with no slack, and the slack is left for violations the optimiser
chooses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from accompany_gym.config_base import ConfigBase, ConfigError

#: Where the MPC's prediction model is linearised (MpcConfig.linearization).
LINEARIZATIONS = ("operating-point", "plan")


@dataclass(frozen=True)
class MpcConfig(ConfigBase):
    """MPC parameters (defaults: docs/model.md section 5).

    Attributes:
        horizon_pred: prediction horizon Np [steps].
        horizon_ctrl: control horizon Nc [steps], 1 <= Nc <= Np.
        q: state weights (rho, alpha, beta).
        r: increment weights (v, w).
        sigma: slack weight.
        slack_max: M, the upper bound of the slack.
        du_max: increment bounds |du| per step (v [m/s], w [rad/s]).
        rate_limit_command: shift the first increment bounds by the feed-forward change so the
            *real* command changes by at most du_max per step (docs/model.md section 5).
        operating_point: "exact" (equilibrium feed-forward and beta_d) or "paper".
        relinearize_beyond: linearise the model at the current state and command
            (agents/mpc/model.py ``relinearize``) instead of at zeta_op when |e_rho| [m] or
            |e_alpha| [rad] exceeds this; inf (default): never, as the paper; 0: always.
            Opt-in; measured in docs/experiments.md (fewer lost persons on SideBySide-v0,
            more collisions).
        linearization: where the prediction model is linearised: "operating-point" (the paper:
            one model at the formation for the whole horizon) or "plan" (LTV-MPC: along the
            previous plan shifted by a step, agents/mpc/ltv.py; valid far from the formation).
            "plan" takes the place of ``relinearize_beyond``.
        solver: the QP backend (agents/mpc/qp.py): "daqp" (default; a dense dual active-set
            solver, exact to its feasibility tolerance 1e-6; faster on these small QPs: eval/bench_qp.py)
            or "osqp" (ADMM, the paper's solver; accurate to eps_abs/eps_rel).
        eps_abs, eps_rel: OSQP tolerances (the default 1e-3 is too loose for expert labels);
            not used by DAQP.
        max_iter: iteration cap (OSQP: ADMM iterations; DAQP: active-set changes).
        time_limit_s: wall-time cap per solve (0: none); a solve that hits it counts as
            failed and the controller falls back (agents/mpc/controller.py). It makes episodes
            depend on the machine's speed, so simulations leave it off; ``max_iter`` bounds the
            time deterministically.
        accept_residual: OSQP only: a solve stopped by ``max_iter`` (or "solved inaccurate") is
            used when its primal and dual residuals are below this (0: never); OSQP's iterate
            after a few thousand warm-started iterations is usually a better command than the
            fallback.
        reachable_input_bounds: loosen each soft input bound to what the increment bounds can
            reach (module docstring); False gives the corrected rows as first written.
        reachable_bound_margin: how far beyond the reachable return path [m/s, rad/s] a
            loosened bound lies (> 0 avoids a degenerate active set).
    """

    horizon_pred: int = 20
    horizon_ctrl: int = 5
    q: tuple[float, float, float] = (10.0, 10.0, 1.0)
    r: tuple[float, float] = (1.0, 1.0)
    sigma: float = 1e5
    slack_max: float = 5.0
    du_max: tuple[float, float] = (0.1, 0.1)
    rate_limit_command: bool = True
    operating_point: str = "exact"
    relinearize_beyond: float = field(default=math.inf, metadata={"allow_inf": True})
    linearization: str = "operating-point"
    solver: str = "daqp"
    eps_abs: float = 1e-6
    eps_rel: float = 1e-6
    max_iter: int = 4000
    time_limit_s: float = 0.0
    accept_residual: float = 0.0
    reachable_input_bounds: bool = True
    reachable_bound_margin: float = 0.01

    def __post_init__(self) -> None:
        if not 1 <= self.horizon_ctrl <= self.horizon_pred:
            raise ConfigError(
                f"MpcConfig: need 1 <= horizon_ctrl <= horizon_pred, got {self.horizon_ctrl}, {self.horizon_pred}"
            )
        if min(self.q) < 0 or min(self.r) <= 0 or self.sigma <= 0 or self.slack_max <= 0:
            raise ConfigError("MpcConfig: q must be >= 0, r > 0, sigma > 0, slack_max > 0")
        if not (math.isfinite(self.time_limit_s) and self.time_limit_s >= 0):
            raise ConfigError(f"MpcConfig.time_limit_s must be >= 0, got {self.time_limit_s}")
        if not (math.isfinite(self.reachable_bound_margin) and self.reachable_bound_margin >= 0):
            raise ConfigError(
                f"MpcConfig.reachable_bound_margin must be >= 0, got {self.reachable_bound_margin}"
            )
        if min(self.du_max) <= 0:
            raise ConfigError(f"MpcConfig.du_max must be > 0, got {self.du_max}")
        if not self.relinearize_beyond >= 0:  # also rejects NaN
            raise ConfigError(
                f"MpcConfig.relinearize_beyond must be >= 0 (inf: never), got {self.relinearize_beyond}"
            )
        if self.linearization not in LINEARIZATIONS:
            raise ConfigError(
                f"MpcConfig.linearization must be one of {', '.join(LINEARIZATIONS)}, got "
                f"{self.linearization!r}"
            )
        if self.linearization == "plan" and self.relinearize_beyond != math.inf:
            raise ConfigError(
                "MpcConfig: linearization='plan' linearises along the plan at every state; "
                "leave relinearize_beyond at inf"
            )
        if self.solver not in ("daqp", "osqp"):
            raise ConfigError(f"MpcConfig.solver must be 'daqp' or 'osqp', got {self.solver!r}")
        if self.max_iter < 1:
            raise ConfigError(f"MpcConfig.max_iter must be >= 1, got {self.max_iter}")
        if self.operating_point not in ("exact", "paper"):
            raise ConfigError(
                f"MpcConfig.operating_point must be 'exact' or 'paper', got {self.operating_point!r}"
            )


class Condenser:
    """Builds Theta, Phi and G for a horizon; index tables are made once."""

    def __init__(self, n_p: int, n_c: int) -> None:
        self.n_p, self.n_c = n_p, n_c
        i = np.arange(n_p)[:, None]
        j = np.arange(n_c)[None, :]
        # Block (i, j) of Theta is M[i - j]; index n_p selects an all-zero block.
        self.block_index = np.where(i >= j, i - j, n_p)
        self._powers = np.empty((n_p + 1, 5, 5))
        self._powers[0] = np.eye(5)
        self._m = np.zeros((n_p + 1, 3, 2))
        # Theta[3 i + r, 2 j + c] = M[i - j][r, c], as one gather from the flat M.
        r = np.arange(3)[None, :, None, None]
        c = np.arange(2)[None, None, None, :]
        blk = self.block_index[:, None, :, None]
        self._theta_index = (blk * 6 + r * 2 + c).reshape(3 * n_p, 2 * n_c)

    def condense(
        self, a_bar: np.ndarray, b_bar: np.ndarray, c_bar: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Returns ``Theta`` (3 Np, 2 Nc), ``Phi`` (3 Np, 5), ``G`` (3 Np,)."""
        n_p = self.n_p
        # Powers A_bar^k, k = 0..Np, by doubling: A^(k+1..k+j) = A^(1..j) @ A^k, so about
        # log2(Np) batched products instead of Np small ones. C_bar = [I_3 0] keeps rows 0-2.
        pw = self._powers
        pw[1] = a_bar
        k = 1
        while k < n_p:
            j = min(k, n_p - k)
            np.matmul(pw[1 : j + 1], pw[k], out=pw[k + 1 : k + j + 1])
            k += j
        rows = pw[:, :3, :]
        m = self._m
        np.matmul(rows[:n_p], b_bar, out=m[:n_p])  # C_bar A_bar^i B_bar
        theta = m.reshape(-1)[self._theta_index]
        phi = rows[1:].reshape(3 * n_p, 5)
        g = np.cumsum(rows[:n_p] @ c_bar, axis=0).reshape(3 * n_p)
        return theta, phi, g


def constraint_matrix(n_c: int) -> np.ndarray:
    """The constant ``A_con`` (6 Nc + 1, 2 Nc + 1) of the QP (dense; OSQP gets it sparse)."""
    n = 2 * n_c
    s = np.kron(np.tril(np.ones((n_c, n_c))), np.eye(2))
    a = np.zeros((3 * n + 1, n + 1))
    a[:n, :n] = s
    a[:n, n] = -1.0
    a[n : 2 * n, :n] = s
    a[n : 2 * n, n] = 1.0
    a[2 * n : 3 * n, :n] = np.eye(n)
    a[3 * n, n] = 1.0
    return a


class BoundsBuilder:
    """``l, u`` of the QP rows for a step; the constant parts are built once."""

    def __init__(self, cfg: MpcConfig, u_min: np.ndarray, u_max: np.ndarray) -> None:
        self.cfg = cfg
        n_c = cfg.horizon_ctrl
        n = 2 * n_c
        self.n, self.n_c = n, n_c
        self.lo = np.empty(3 * n + 1)
        self.hi = np.empty(3 * n + 1)
        self.lo[:n] = -np.inf
        self.hi[n : 2 * n] = np.inf
        self.du_max = np.asarray(cfg.du_max, dtype=np.float64)
        self.lo[2 * n : 3 * n] = np.tile(-self.du_max, n_c)
        self.hi[2 * n : 3 * n] = np.tile(self.du_max, n_c)
        self.lo[3 * n] = 0.0
        self.hi[3 * n] = cfg.slack_max
        self.u_max = np.asarray(u_max, dtype=np.float64)
        self.u_min = np.asarray(u_min, dtype=np.float64)
        # What the increments can reach by step j without the first step's shift:
        # -/+ (j + 1) du_max; the shift moves every cumulative sum by the same amount.
        self._reach = np.arange(1, n_c + 1, dtype=np.float64)[:, None] * self.du_max
        self._margin = cfg.reachable_bound_margin

    def __call__(
        self,
        u_d: tuple[float, float],
        u_tilde_prev: np.ndarray,
        du_d: tuple[float, float] = (0.0, 0.0),
    ) -> tuple[np.ndarray, np.ndarray]:
        """``du_d = u_d(k) - u_d(k-1)``; with ``rate_limit_command`` the first increment is
        bounded so that ``|u(k) - u(k-1)| <= du_max``. Returns fresh copies."""
        rate = self.cfg.rate_limit_command
        s0, s1 = (-du_d[0], -du_d[1]) if rate else (0.0, 0.0)
        _bounds_kernel(
            self.lo, self.hi, self.u_min, self.u_max, self.du_max, self._reach,
            float(u_d[0] + u_tilde_prev[0]), float(u_d[1] + u_tilde_prev[1]), float(s0),
            float(s1), rate, self.cfg.reachable_input_bounds, float(self._margin),
        )  # fmt: skip
        return self.lo.copy(), self.hi.copy()


@njit(cache=True)
def _np_maximum(a: float, b: float) -> float:
    """``np.maximum`` of two floats: a NaN propagated, the second of two equal ones (so
    ``(-0.0, 0.0)`` gives ``0.0`` and ``(0.0, -0.0)`` gives ``-0.0``, as numpy does here)."""
    if a != a:
        return a
    return a if a > b else b


@njit(cache=True)
def _np_minimum(a: float, b: float) -> float:
    """``np.minimum`` of two floats: a NaN propagated, the second of two equal ones."""
    if a != a:
        return a
    return a if a < b else b


@njit(cache=True)
def _bounds_kernel(
    lo: np.ndarray,
    hi: np.ndarray,
    u_min: np.ndarray,
    u_max: np.ndarray,
    du_max: np.ndarray,
    reach: np.ndarray,
    b0: float,
    b1: float,
    s0: float,
    s1: float,
    rate_limit: bool,
    reachable: bool,
    margin: float,
) -> None:
    """:meth:`BoundsBuilder.__call__`'s rows written in place, element by element in the
    arithmetic of the numpy expressions it replaced (``_bounds_numpy`` in
    tests/test_mpc.py, bit for bit): the soft input rows ``u_max - b`` / ``u_min - b``
    (``b = u_d + u~(k-1)``), with ``reachable`` widened to what the increments can reach
    (``shift -/+ reach +/- margin``), and with ``rate_limit`` the first increment's bounds
    ``shift -/+ du_max``, ``shift = -du_d``."""
    n_c = reach.shape[0]
    n = 2 * n_c
    for j in range(n_c):
        for i in range(2):
            bi = b0 if i == 0 else b1
            si = s0 if i == 0 else s1
            h = u_max[i] - bi
            low = u_min[i] - bi
            if reachable:
                h = _np_maximum(h, si - reach[j, i] + margin)
                low = _np_minimum(low, si + reach[j, i] - margin)
            hi[2 * j + i] = h
            lo[n + 2 * j + i] = low
    if rate_limit:
        lo[2 * n] = s0 - du_max[0]
        lo[2 * n + 1] = s1 - du_max[1]
        hi[2 * n] = s0 + du_max[0]
        hi[2 * n + 1] = s1 + du_max[1]


def bounds(
    cfg: MpcConfig,
    u_d: tuple[float, float],
    u_tilde_prev: np.ndarray,
    u_min: np.ndarray,
    u_max: np.ndarray,
    du_d: tuple[float, float] = (0.0, 0.0),
) -> tuple[np.ndarray, np.ndarray]:
    """``l, u`` of the QP rows for this step (see :class:`BoundsBuilder`)."""
    return BoundsBuilder(cfg, u_min, u_max)(u_d, u_tilde_prev, du_d)


class CostBuilder:
    """Dense ``P`` (2 Nc + 1)^2 and ``q`` of the QP; weights are tiled once."""

    def __init__(self, cfg: MpcConfig) -> None:
        n_p, n_c = cfg.horizon_pred, cfg.horizon_ctrl
        # The factor 2 of P and q folded into the weights (a power of two: the same numbers).
        self.qd2 = 2.0 * np.tile(np.asarray(cfg.q, dtype=np.float64), n_p)
        self.n = 2 * n_c
        self.diag_r = 2.0 * np.tile(np.asarray(cfg.r, dtype=np.float64), n_c)
        self.sigma2 = 2.0 * cfg.sigma
        self._idx = np.arange(self.n)

    def __call__(
        self, theta: np.ndarray, phi: np.ndarray, g: np.ndarray, delta: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        n = self.n
        qt = theta * self.qd2[:, None]
        p = np.zeros((n + 1, n + 1))
        np.matmul(theta.T, qt, out=p[:n, :n])
        p[self._idx, self._idx] += self.diag_r
        p[n, n] = self.sigma2
        qv = np.zeros(n + 1)
        np.matmul(qt.T, phi @ delta + g, out=qv[:n])
        return p, qv


def cost(
    cfg: MpcConfig, theta: np.ndarray, phi: np.ndarray, g: np.ndarray, delta: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Dense ``P`` (2 Nc + 1)^2 and ``q`` (2 Nc + 1,) of the QP (see :class:`CostBuilder`)."""
    return CostBuilder(cfg)(theta, phi, g, delta)
