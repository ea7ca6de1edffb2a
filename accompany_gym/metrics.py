"""Episode metrics: the paper's Table I (RMSE of zeta, RMSV of the velocity perturbation) and
the coordination and safety figures around it. Computed from ``info`` alone.

Definitions:

* ``rmse_*``: root mean square of ``zeta - zeta_nominal`` with ``zeta_nominal = (rho_d,
  alpha_d, 0)``, the paper's desired state (angles wrapped). ``rmse_*_exact`` uses the exact
  desired state instead (``beta_d != 0`` on curves when d > 0).
* ``rmsv_v``, ``rmsv_w``: the paper's RMSV ``sqrt(mean(u~^2))`` with ``u~ = u - u_h`` (its
  ``K_f = I``); ``rmsv_*_exact`` against the exact feed-forward ``u_d`` instead.
* ``in_formation``: fraction of steps within ``EnvConfig.formation_tolerance``.
* ``speed_sync_mps``: mean ``|v_robot - v_d|``.
* ``min_clearance_m`` / ``min_person_distance_m``: smallest surface distances.
* recovery and re-convergence times: :func:`recovery_time`, :func:`reconvergence_times`.

Scenes with bystanders and narrow places:

* ``min_bystander_distance_m``: the smallest surface distance to a bystander (inf: none);
* ``intimate_fraction`` / ``personal_fraction``: share of the steps with a bystander within
  0.45 m / 1.2 m of the robot, surface to surface (Hall's intimate and personal distances;
  the partner is not a bystander);
* ``fits_fraction``: share of the steps where the formation fits (``info["formation_fits"]``),
  ``in_formation_where_fits``: the in-formation share over those steps only;
* :func:`episode_outcome`: "success", "collision:<with what>", "person_lost" or "timeout"
  (CrowdNav's outcome classes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class EpisodeLog:
    """Per-step truth from ``info``; arrays of shape (T, ...) after :meth:`arrays`."""

    t: list[float] = field(default_factory=list)
    zeta: list[np.ndarray] = field(default_factory=list)
    zeta_desired: list[np.ndarray] = field(default_factory=list)
    robot_velocity: list[np.ndarray] = field(default_factory=list)
    person_velocity: list[np.ndarray] = field(default_factory=list)
    u_desired: list[np.ndarray] = field(default_factory=list)
    robot_pose: list[np.ndarray] = field(default_factory=list)
    person_pose: list[np.ndarray] = field(default_factory=list)
    min_obstacle_distance_m: list[float] = field(default_factory=list)
    person_distance_m: list[float] = field(default_factory=list)
    collision: list[bool] = field(default_factory=list)
    in_formation: list[bool] = field(default_factory=list)
    bystander_distance_m: list[float] = field(default_factory=list)
    formation_fits: list[bool] = field(default_factory=list)
    collision_with: list[str] = field(default_factory=list)
    person_lost: list[bool] = field(default_factory=list)
    is_success: list[bool] = field(default_factory=list)

    def append(self, info: dict[str, Any]) -> None:
        self.t.append(float(info["t_s"]))
        for key in (
            "zeta",
            "zeta_desired",
            "robot_velocity",
            "person_velocity",
            "u_desired",
            "robot_pose",
            "person_pose",
        ):
            getattr(self, key).append(np.asarray(info[key], dtype=np.float64))
        self.min_obstacle_distance_m.append(float(info["min_obstacle_distance_m"]))
        self.person_distance_m.append(float(info["person_distance_m"]))
        self.collision.append(bool(info["collision"]))
        self.in_formation.append(bool(info["in_formation"]))
        self.bystander_distance_m.append(float(info.get("bystander_distance_m", math.inf)))
        self.formation_fits.append(bool(info.get("formation_fits", True)))
        self.collision_with.append(str(info.get("collision_with") or ""))
        self.person_lost.append(bool(info.get("person_lost", False)))
        self.is_success.append(bool(info.get("is_success", False)))

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v) for k, v in self.__dict__.items()}


def _wrap(a: np.ndarray) -> np.ndarray:
    return np.mod(a + math.pi, 2 * math.pi) - math.pi


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else math.nan


def episode_metrics(log: EpisodeLog, rho_d: float, alpha_d: float) -> dict[str, float]:
    a = log.arrays()
    z = a["zeta"]
    nominal = np.array([rho_d, alpha_d, 0.0])
    e = z - nominal
    e[:, 1:] = _wrap(e[:, 1:])
    ex = z - a["zeta_desired"]
    ex[:, 1:] = _wrap(ex[:, 1:])
    du_h = a["robot_velocity"] - a["person_velocity"]
    du_d = a["robot_velocity"] - a["u_desired"]
    clear = a["min_obstacle_distance_m"]
    return {
        "steps": float(len(z)),
        "rmse_rho_m": _rms(e[:, 0]),
        "rmse_alpha_rad": _rms(e[:, 1]),
        "rmse_beta_rad": _rms(e[:, 2]),
        "rmse_rho_exact_m": _rms(ex[:, 0]),
        "rmse_alpha_exact_rad": _rms(ex[:, 1]),
        "rmse_beta_exact_rad": _rms(ex[:, 2]),
        "rmsv_v_mps": _rms(du_h[:, 0]),
        "rmsv_w_radps": _rms(du_h[:, 1]),
        "rmsv_v_exact_mps": _rms(du_d[:, 0]),
        "rmsv_w_exact_radps": _rms(du_d[:, 1]),
        "speed_sync_mps": float(np.mean(np.abs(du_d[:, 0]))),
        "in_formation": float(np.mean(a["in_formation"])),
        "collisions": float(
            np.sum(np.diff(np.concatenate([[0], a["collision"].astype(int)])) == 1)
        ),
        "min_clearance_m": float(np.min(clear))
        if np.all(np.isfinite(clear)) or np.any(np.isfinite(clear))
        else math.inf,
        "min_person_distance_m": float(np.min(a["person_distance_m"])),
        "max_abs_rho_error_m": float(np.max(np.abs(ex[:, 0]))),
        **_scene_metrics(a),
    }


#: Hall's intimate and personal distances [m], here surface to surface.
INTIMATE_M = 0.45
PERSONAL_M = 1.2


def _scene_metrics(a: dict[str, np.ndarray]) -> dict[str, float]:
    by = a["bystander_distance_m"]
    fits = a["formation_fits"].astype(bool)
    inf = a["in_formation"].astype(bool)
    return {
        "min_bystander_distance_m": float(np.min(by)) if len(by) else math.inf,
        "intimate_fraction": float(np.mean(by < INTIMATE_M)) if len(by) else 0.0,
        "personal_fraction": float(np.mean(by < PERSONAL_M)) if len(by) else 0.0,
        "fits_fraction": float(np.mean(fits)) if len(fits) else 1.0,
        "in_formation_where_fits": float(np.mean(inf[fits])) if fits.any() else math.nan,
    }


def episode_outcome(log: EpisodeLog) -> str:
    """How the episode ended: "collision:<obstacle|bystander|person>", "person_lost",
    "success" (``info["is_success"]`` at the end) or "timeout"."""
    if not log.t:
        return "timeout"
    for hit, what in zip(log.collision, log.collision_with):
        if hit:
            return f"collision:{what or 'obstacle'}"
    if log.person_lost[-1]:
        return "person_lost"
    return "success" if log.is_success[-1] else "timeout"


def settled(err: np.ndarray, tol: np.ndarray) -> np.ndarray:
    """Per step: every component of ``|err|`` within ``tol``."""
    return np.all(np.abs(err) <= tol, axis=1)


def recovery_time(t: np.ndarray, ok: np.ndarray, t_event: float, hold_s: float = 0.5) -> float:
    """Time from ``t_event`` until ``ok`` holds for ``hold_s`` without a break (inf if never)."""
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    need = max(1, int(round(hold_s / dt)))
    start = int(np.searchsorted(t, t_event))
    run = 0
    for k in range(start, len(t)):
        run = run + 1 if ok[k] else 0
        if run >= need:
            return float(t[k - need + 1] - t_event)
    return math.inf


def reconvergence_times(
    t: np.ndarray, clearance: np.ndarray, ok: np.ndarray, engage_m: float = 2.0, hold_s: float = 0.5
) -> list[float]:
    """For each obstacle pass (an interval with clearance below ``engage_m``), the time from the
    closest approach until the formation is back (``ok`` for ``hold_s``)."""
    near = clearance < engage_m
    out = []
    k = 0
    n = len(t)
    while k < n:
        if near[k]:
            j = k
            while j < n and near[j]:
                j += 1
            closest = k + int(np.argmin(clearance[k:j]))
            out.append(recovery_time(t, ok, float(t[closest]), hold_s))
            k = j
        else:
            k += 1
    return out
