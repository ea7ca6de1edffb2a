"""The MPC's QP solvers: ``l <= A x <= u``, ``min 1/2 x'Px + q'x``, one instance per controller.

Two backends with one interface (``solve(p, q, lo, hi, a=None) -> QpResult``), chosen by
``MpcConfig.solver`` through :func:`make_qp`:

* :class:`DaqpQP` (default): DAQP, a dual active-set method for small dense QPs. It returns the
  exact optimum of the active set it finds (feasible to ``primal_tol``), needs no warm start
  and keeps no state between solves, so a problem always gives the same answer. On the
  collection's problems it is several times faster than OSQP (``python -m eval.bench_qp``,
  docs/performance.md).
* :class:`DenseUpperQP`: OSQP (ADMM), the paper's solver. Its answer is accurate to
  ``eps_abs``/``eps_rel`` and depends on the warm start (the previous solve).

OSQP details: ``P`` is stored as a *full* upper triangle (every entry, zeros included) so its sparsity
pattern never changes; each step passes the new values with ``update(Px=...)``. OSQP prints an
error and does not raise when ``Px`` has the wrong length, so the length is checked here.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import osqp
import scipy.sparse as sp

from agents.mpc.problem import MpcConfig

SOLVED = int(osqp.SolverStatus.OSQP_SOLVED)
_INEXACT = {
    int(osqp.SolverStatus.OSQP_MAX_ITER_REACHED),
    int(osqp.SolverStatus.OSQP_SOLVED_INACCURATE),
    int(osqp.SolverStatus.OSQP_TIME_LIMIT_REACHED),
}


@dataclass
class QpResult:
    """``x`` the solution (or None), ``status`` OSQP's status text, ``ok`` usable, ``iters``."""

    x: np.ndarray | None
    status: str
    ok: bool
    iters: int
    solve_time_s: float


def _upper_csc(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """CSC structure of a dense upper triangle: data index order (rows, cols), indices, indptr."""
    rows = np.concatenate([np.arange(c + 1) for c in range(n)])
    cols = np.concatenate([np.full(c + 1, c) for c in range(n)])
    indptr = np.concatenate([[0], np.cumsum(np.arange(1, n + 1))])
    return rows, cols, rows.astype(np.int64), indptr.astype(np.int64)


def _check_sizes(
    p: np.ndarray,
    q: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    a: np.ndarray | None,
    n: int,
    m: int,
    variable_a: bool,
) -> None:
    """Raises on data that does not fit the problem (OSQP would print and go on)."""
    if p.shape != (n, n) or q.shape != (n,) or lo.shape != (m,) or hi.shape != (m,):
        raise ValueError(
            f"QP update has the wrong size: P {p.shape}, q {q.shape}, l {lo.shape}, u {hi.shape}; "
            f"this problem has n = {n} variables and m = {m} constraints"
        )
    if a is not None and (not variable_a or a.shape != (m, n)):
        raise ValueError(
            f"this QP was set up with a constant A, or A has the wrong shape ({a.shape}, "
            f"expected ({m}, {n})): pass a only with a_mask set up"
        )


class DenseUpperQP:
    """``min 1/2 x'Px + q'x  s.t.  l <= A x <= u`` with a dense P pattern.

    ``a_mask`` (same shape as ``a_con``, bool) marks the entries of A that may change; they are
    stored explicitly (zeros included) and updated by ``solve(..., a=A)``. Without a mask, A is
    constant and only its non-zeros are stored.
    """

    def __init__(
        self,
        a_con: np.ndarray,
        eps_abs: float,
        eps_rel: float,
        max_iter: int,
        a_mask: np.ndarray | None = None,
        time_limit_s: float = 0.0,
        accept_residual: float = 0.0,
    ) -> None:
        self.accept_residual = accept_residual
        m, n = a_con.shape
        self.n, self.m = n, m
        self._rows, self._cols, indices, indptr = _upper_csc(n)
        p0 = sp.csc_matrix((np.ones(len(self._rows)), indices, indptr), shape=(n, n))
        p0.data[:] = 0.0
        p0.data[np.flatnonzero(self._rows == self._cols)] = 1.0
        if a_mask is None:
            a_sp = sp.csc_matrix(a_con)
            self._a_idx = None
        else:
            mask = a_mask | (a_con != 0)
            cols, rows = np.nonzero(mask.T)  # column-major order = CSC data order
            indptr_a = np.concatenate([[0], np.cumsum(mask.sum(axis=0))]).astype(np.int64)
            a_sp = sp.csc_matrix(
                (a_con[rows, cols].astype(np.float64), rows.astype(np.int64), indptr_a),
                shape=(m, n),
            )
            self._a_idx = (rows, cols)
        self.solver = osqp.OSQP()
        self.solver.setup(
            p0,
            np.zeros(n),
            a_sp,
            -np.ones(m),
            np.ones(m),
            verbose=False,
            eps_abs=eps_abs,
            eps_rel=eps_rel,
            max_iter=max_iter,
            warm_starting=True,
            polishing=False,  # it prints even with verbose=False; eps 1e-6 is tight enough
            check_termination=5,
            # OSQP's default (0) adapts rho on a schedule derived from the measured setup
            # time, so the iterates depended on the machine's load; a fixed interval makes every
            # solve, and so every episode, reproducible.
            adaptive_rho_interval=25,
            **({"time_limit": time_limit_s} if time_limit_s > 0 else {}),
        )
        self.n_px = len(self._rows)
        # The extension object behind osqp's Python wrapper: calling it directly skips the
        # wrapper's per-call bookkeeping (derivative caches, an info namespace of ~20 fields),
        # about a third of our per-step QP time. Fall back to the public API if it moves.
        self._ext = getattr(self.solver, "_solver", None)
        self._inf = float(self.solver.constant("OSQP_INFTY"))

    def solve(
        self,
        p: np.ndarray,
        q: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
        a: np.ndarray | None = None,
    ) -> QpResult:
        _check_sizes(p, q, lo, hi, a, self.n, self.m, self._a_idx is not None)
        px = p[self._rows, self._cols]
        if not (np.isfinite(px).all() and np.isfinite(q).all()):
            return QpResult(None, "non-finite problem data", False, 0, 0.0)
        ax = None
        if a is not None:
            ax = a[self._a_idx]
            if not np.isfinite(ax).all():
                return QpResult(None, "non-finite constraint data", False, 0, 0.0)
        ext = self._ext
        if ext is None:
            kw = {"Px": px, "q": q, "l": lo, "u": hi}
            if ax is not None:
                kw["Ax"] = ax
            self.solver.update(**kw)
            res = self.solver.solve(raise_error=False)
            info, x = res.info, res.x
        else:
            ext.update_data_vec(q=q, l=np.maximum(lo, -self._inf), u=np.minimum(hi, self._inf))
            ext.update_data_mat(P_x=px, P_i=None, A_x=ax, A_i=None)
            ext.solve()
            info, x = ext.info, ext.solution.x
        status_val = int(info.status_val)
        finite = x is not None and bool(np.isfinite(x).all())
        ok = status_val == SOLVED and finite
        status = str(info.status)
        if (
            not ok
            and finite
            and status_val in _INEXACT
            and max(float(info.prim_res), float(info.dual_res)) <= self.accept_residual
        ):
            ok, status = True, f"inexact ({status})"
        return QpResult(
            np.array(x) if ok else None,
            status,
            ok,
            int(info.iter),
            float(info.solve_time),
        )


# DAQP's exit flags (https://darnstrom.github.io/daqp/parameters).
_DAQP_STATUS = {
    1: "solved",
    2: "solved (soft constraints violated)",
    -1: "primal infeasible",
    -2: "cycling detected",
    -3: "unbounded",
    -4: "iteration limit reached",
    -5: "nonconvex problem",
    -6: "initial active set overdetermined",
    -7: "time limit reached",
}


class DaqpQP:
    """The QP of :class:`DenseUpperQP` solved by DAQP (dense dual active set).

    ``a_con`` is the constraint matrix; with ``a_mask`` the entries it marks may change and
    every ``solve`` must pass the full new ``A`` (as for :class:`DenseUpperQP`). ``max_iter``
    caps the active-set iterations; ``time_limit_s`` (0: none) caps the wall time, which makes
    results depend on the machine's speed (simulations leave it off).
    """

    def __init__(
        self,
        a_con: np.ndarray,
        max_iter: int,
        a_mask: np.ndarray | None = None,
        time_limit_s: float = 0.0,
        primal_tol: float = 1e-6,
    ) -> None:
        import daqp  # a core dependency; imported here so OSQP-only users see the name

        self._daqp = daqp
        self.m, self.n = a_con.shape
        self._a = np.ascontiguousarray(a_con, dtype=np.float64)
        self._a_variable = a_mask is not None
        self._sense = np.zeros(self.m, dtype=np.int32)
        self._settings = {"iter_limit": int(max_iter), "primal_tol": float(primal_tol)}
        if time_limit_s > 0:
            self._settings["time_limit"] = float(time_limit_s)

    def solve(
        self,
        p: np.ndarray,
        q: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
        a: np.ndarray | None = None,
    ) -> QpResult:
        _check_sizes(p, q, lo, hi, a, self.n, self.m, self._a_variable)
        if a is not None:
            if not np.isfinite(a).all():
                return QpResult(None, "non-finite constraint data", False, 0, 0.0)
        if not (np.isfinite(p).all() and np.isfinite(q).all()):
            return QpResult(None, "non-finite problem data", False, 0, 0.0)
        if np.isnan(lo).any() or np.isnan(hi).any():
            return QpResult(None, "non-finite bounds", False, 0, 0.0)
        t0 = time.perf_counter()  # the whole call: DAQP's solve_time leaves out its setup
        x, _f, flag, info = self._daqp.solve(
            p,
            q,
            self._a if a is None else np.ascontiguousarray(a, dtype=np.float64),
            hi,
            lo,
            self._sense,
            **self._settings,
        )
        flag = int(flag)
        ok = flag in (1, 2) and bool(np.isfinite(x).all())
        return QpResult(
            np.array(x) if ok else None,
            _DAQP_STATUS.get(flag, f"daqp exit flag {flag}"),
            ok,
            int(info["iterations"]),
            time.perf_counter() - t0,
        )


class QpSolver(Protocol):
    n: int
    m: int

    def solve(
        self,
        p: np.ndarray,
        q: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
        a: np.ndarray | None = None,
    ) -> QpResult: ...


def make_qp(cfg: MpcConfig, a_con: np.ndarray, a_mask: np.ndarray | None = None) -> QpSolver:
    """The backend ``cfg.solver`` names ("daqp" or "osqp")."""
    if cfg.solver == "daqp":
        return DaqpQP(a_con, cfg.max_iter, a_mask, cfg.time_limit_s)
    if cfg.solver == "osqp":
        return DenseUpperQP(
            a_con,
            cfg.eps_abs,
            cfg.eps_rel,
            cfg.max_iter,
            a_mask=a_mask,
            time_limit_s=cfg.time_limit_s,
            accept_residual=cfg.accept_residual,
        )
    raise ValueError(f"unknown QP solver {cfg.solver!r}; choose 'daqp' or 'osqp'")
