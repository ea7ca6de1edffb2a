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
* intrusions counted both ways: ``intimate_entries_robot`` / ``intimate_entries_bystander``
  (and ``personal_*``) count the times a bystander's distance fell below the threshold,
  charged to the robot when it was closing in on that bystander at least as fast as the
  bystander on it (``info["bystander_closing_mps"]``), else to the bystander;
* ``collisions_robot_caused`` / ``collisions_other_caused``: contacts split by who moved
  into whom (``info["collision_mover"]``; walls and static obstacles never move);
* ``cut_throughs``: the times a bystander walked between the robot and the person
  (``info["bystander_between"]`` turning on);
* ``fits_fraction``: share of the steps where the formation fits (``info["formation_fits"]``:
  on either side of the person, since the controllers choose their side),
  ``in_formation_where_fits``: the in-formation share over those steps only;
* ``rejoin_time_s`` / ``rejoin_time_max_s``: median and largest time from the end of a narrow
  place (the formation fits again) until the robot is in formation for 0.5 s (inf: never; nan:
  no narrow place);
* ``formation_score``: a Repiso-style score in [0, 1] over the steps where the formation
  fits: per step 1 when the controlled point is within ``SCORE_INNER_M`` of its slot, falling
  linearly to 0 at ``SCORE_OUTER_M`` (Repiso et al. grade a side-by-side robot by zones around
  its ideal position; the radii here are ours);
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
    collision_mover: list[str] = field(default_factory=list)
    bystander_between: list[bool] = field(default_factory=list)
    bystander_closing_mps: list[np.ndarray] = field(default_factory=list)
    #: The controller's own formation decisions, per step (``record_decision``; empty when
    #: the policy makes none): the side it regulated to [rad] and its mode ("side",
    #: "pivot", "standstill"; "fixed" for a controller without a supervisor).
    alpha_chosen: list[float] = field(default_factory=list)
    formation_mode: list[str] = field(default_factory=list)

    def record_decision(self, alpha_d_rad: float, mode: str) -> None:
        """The policy's formation decision for the step ``append`` logs next (or last)."""
        self.alpha_chosen.append(float(alpha_d_rad))
        self.formation_mode.append(str(mode))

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
        self.collision_mover.append(str(info.get("collision_mover") or ""))
        self.bystander_between.append(bool(info.get("bystander_between", False)))
        self.bystander_closing_mps.append(
            np.asarray(info.get("bystander_closing_mps", (0.0, 0.0)), dtype=np.float64)
        )

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v) for k, v in self.__dict__.items()}


def _wrap(a: np.ndarray) -> np.ndarray:
    return np.mod(a + math.pi, 2 * math.pi) - math.pi


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else math.nan


def episode_metrics(
    log: EpisodeLog,
    rho_d: float,
    alpha_d: float,
    control_point_offset_m: float | None = None,
    tolerance: tuple[float, float, float] | None = None,
) -> dict[str, float]:
    """The episode's figures. With the robot's ``d`` and the env's ``formation_tolerance``,
    and decisions recorded in the log, also the in-formation share against the side the
    controller chose (``in_formation_chosen``)."""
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
    chosen = chosen_formation(a, rho_d, control_point_offset_m, tolerance)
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
        "in_formation_chosen": float(np.mean(chosen[1])),
        "collisions": float(
            np.sum(np.diff(np.concatenate([[0], a["collision"].astype(int)])) == 1)
        ),
        "min_clearance_m": float(np.min(clear))
        if np.all(np.isfinite(clear)) or np.any(np.isfinite(clear))
        else math.inf,
        "min_person_distance_m": float(np.min(a["person_distance_m"])),
        "max_abs_rho_error_m": float(np.max(np.abs(ex[:, 0]))),
        **_scene_metrics(a, ex, *chosen),
        **_decision_metrics(a, z, chosen[0]),
    }


def chosen_formation(
    a: dict[str, np.ndarray],
    rho_d: float,
    d: float | None,
    tol: tuple[float, float, float] | None,
) -> tuple[np.ndarray, np.ndarray]:
    """Per step of an episode's arrays (:meth:`EpisodeLog.arrays`): the desired zeta (T, 3)
    and the in-formation flags (T,) against the side the controller chose each step (its
    recorded ``alpha_chosen``, with that side's exact equilibrium beta_d, and the env's test of
    ``info["in_formation"]``); a step in line with the person (single file, alpha near 0 or
    pi) is not in formation: the formation is side by side. Where it chose the env's own side, or
    made no decision, or ``d``/``tol`` are not given: the env's ``zeta_desired`` and
    ``in_formation``, bit for bit."""
    from accompany_gym.interaction import equilibrium

    zd = a["zeta_desired"].astype(np.float64).copy()
    ok = a["in_formation"].astype(bool).copy()
    chosen = a["alpha_chosen"].astype(np.float64)
    if len(chosen) != len(zd):
        return zd, ok
    other = np.flatnonzero(np.isfinite(chosen) & (chosen != zd[:, 1]))
    zd[other, 1] = chosen[other]
    if d is None or tol is None:  # alpha alone (beta_d and the test need d and tol)
        return zd, ok
    z, u_h = a["zeta"], a["person_velocity"]
    for k in other:
        if abs(math.sin(zd[k, 1])) < 0.5:  # in line with the person (single file): not beside
            ok[k] = False
            continue
        zd[k, 2] = equilibrium(rho_d, float(zd[k, 1]), float(u_h[k, 0]), float(u_h[k, 1]), d).beta_d
        e = _wrap(z[k, 1:] - zd[k, 1:])
        ok[k] = abs(z[k, 0] - rho_d) <= tol[0] and abs(e[0]) <= tol[1] and abs(e[1]) <= tol[2]
    return zd, ok


def _decision_metrics(a: dict[str, np.ndarray], z: np.ndarray, zd: np.ndarray) -> dict[str, float]:
    """The formation judged against the side the controller chose: alpha's RMSE over the steps
    it held a side (not while it stood for a pivoting or standing person or walked in single
    file), and how often it switched sides; NaN / 0 without recorded decisions."""
    chosen = a["alpha_chosen"].astype(np.float64)
    if len(chosen) != len(z):
        return {"rmse_alpha_chosen_rad": math.nan, "side_switches": 0.0, "holding_fraction": 0.0}
    side = np.isin(a["formation_mode"], ("side", "fixed")) & np.isfinite(chosen)
    e = _wrap(z[:, 1] - zd[:, 1])
    sides = chosen[np.isfinite(chosen) & (np.abs(np.sin(chosen)) > 0.5)]  # not single file
    switches = np.count_nonzero(np.diff(np.sign(np.sin(sides))) != 0.0)
    return {
        "rmse_alpha_chosen_rad": _rms(e[side]),
        "side_switches": float(switches),
        "holding_fraction": float(1.0 - np.mean(side)),
    }


#: Hall's intimate and personal distances [m], here surface to surface.
INTIMATE_M = 0.45
PERSONAL_M = 1.2


#: Repiso-style score: full inside this distance of the slot, none beyond the outer one [m].
SCORE_INNER_M = 0.25
SCORE_OUTER_M = 1.0


def _onsets(flag: np.ndarray) -> np.ndarray:
    """Indices where a boolean series turns on (the first step counts when it starts on)."""
    f = flag.astype(bool)
    return np.flatnonzero(f & ~np.concatenate([[False], f[:-1]]))


def slot_distance(zeta: np.ndarray, zeta_desired: np.ndarray) -> np.ndarray:
    """Distance [m] of the controlled point from its slot, (T,) from zeta and zeta_d (T, 3):
    both are polar positions (rho, alpha) in the person's frame."""
    r, a = zeta[:, 0], zeta[:, 1]
    rd, ad = zeta_desired[:, 0], zeta_desired[:, 1]
    return np.sqrt(np.maximum(r * r + rd * rd - 2 * r * rd * np.cos(a - ad), 0.0))


def formation_score(dist_m: np.ndarray) -> np.ndarray:
    """Per-step Repiso-style score in [0, 1] from the slot distance [m]."""
    return np.clip((SCORE_OUTER_M - dist_m) / (SCORE_OUTER_M - SCORE_INNER_M), 0.0, 1.0)


def rejoin_times(t: np.ndarray, fits: np.ndarray, ok: np.ndarray, hold_s: float = 0.5) -> list[float]:
    """For every narrow place passed (``fits`` turning on again after being off), the time
    until ``ok`` (in formation) holds for ``hold_s`` (inf if never)."""
    f = fits.astype(bool)
    back = np.flatnonzero(f[1:] & ~f[:-1]) + 1
    return [recovery_time(t, ok, float(t[k]), hold_s) for k in back]


def _scene_metrics(
    a: dict[str, np.ndarray], ex: np.ndarray, zd: np.ndarray, inf: np.ndarray
) -> dict[str, float]:
    """Social and narrow-place figures; the formation (in formation, its score, the rejoin)
    judged against the chosen formation ``zd`` / ``inf`` (:func:`chosen_formation`)."""
    by = a["bystander_distance_m"]
    fits = a["formation_fits"].astype(bool)
    n = len(by)
    out = {
        "min_bystander_distance_m": float(np.min(by)) if n else math.inf,
        "intimate_fraction": float(np.mean(by < INTIMATE_M)) if n else 0.0,
        "personal_fraction": float(np.mean(by < PERSONAL_M)) if n else 0.0,
        "fits_fraction": float(np.mean(fits)) if len(fits) else 1.0,
        "in_formation_where_fits": float(np.mean(inf[fits])) if fits.any() else math.nan,
    }
    closing = a["bystander_closing_mps"].reshape(-1, 2) if n else np.zeros((0, 2))
    robot_first = closing[:, 0] >= closing[:, 1]
    for name, limit in (("intimate", INTIMATE_M), ("personal", PERSONAL_M)):
        on = _onsets(by < limit) if n else np.zeros(0, dtype=np.int64)
        out[f"{name}_entries_robot"] = float(np.sum(robot_first[on]))
        out[f"{name}_entries_bystander"] = float(np.sum(~robot_first[on]))
    hits = _onsets(a["collision"]) if n else np.zeros(0, dtype=np.int64)
    movers = a["collision_mover"][hits] if len(hits) else np.zeros(0, dtype=str)
    out["collisions_robot_caused"] = float(np.sum(movers == "robot"))
    out["collisions_other_caused"] = float(len(hits) - np.sum(movers == "robot"))
    out["cut_throughs"] = float(len(_onsets(a["bystander_between"]))) if n else 0.0
    rejoin = rejoin_times(a["t"], fits, inf) if n else []
    out["rejoin_time_s"] = float(np.median(rejoin)) if rejoin else math.nan
    out["rejoin_time_max_s"] = float(np.max(rejoin)) if rejoin else math.nan
    if n and fits.any():
        score = formation_score(slot_distance(a["zeta"], zd))
        out["formation_score"] = float(np.mean(score[fits]))
    else:
        out["formation_score"] = math.nan
    return out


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
