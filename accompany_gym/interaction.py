"""The separation-bearing-orientation interaction model between a person and a robot.

State ``zeta = (rho, alpha, beta)`` (paper section III-B, corrected per docs/model.md):

* The robot is a unicycle whose wheel-axle midpoint is ``(x_r, y_r)`` with heading ``yaw_r``.
  The *controlled point* ``P = (x_r + d cos yaw_r, y_r + d sin yaw_r)`` lies a distance
  ``d >= 0`` ahead of the axle.
* ``rho = |P - H|`` is the separation between the person ``H`` and ``P`` [m].
* ``alpha = wrap(atan2(P - H) - yaw_h)`` is the bearing of the line person -> P measured
  counter-clockwise from the person's heading [rad]. ``alpha = +pi/2``: the robot walks on
  the person's **left**; ``alpha = -pi/2`` (the paper's 3 pi/2): on the **right**.
* ``beta = wrap(yaw_h - yaw_r)`` is the relative orientation [rad].
* ``gamma = alpha + beta`` is the bearing of the line H -> P seen from the robot.

Dynamics (paper eq. 3, which is exact under these conventions)::

    rho'   = v_r cos(gamma) - v_h cos(alpha) + d w_r sin(gamma)
    alpha' = (v_h sin(alpha) - v_r sin(gamma) + d w_r cos(gamma)) / rho - w_h
    beta'  = w_h - w_r

The discrete linearisation (paper eq. 4) is computed here at *any* operating point with its
affine term; the paper's printed ``a13`` has the wrong sign (docs/model.md section 3-4). The exact
side-by-side equilibrium for the person's current velocity is :func:`equilibrium`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from numba.extending import register_jitable
from numpy.typing import NDArray

from accompany_gym.compiled import hypot
from accompany_gym.geometry import wrap_angle

Vec3 = tuple[float, float, float]


@register_jitable
def controlled_point(x_r: float, y_r: float, yaw_r: float, d: float) -> tuple[float, float]:
    """The point P a distance ``d`` [m] ahead of the robot's axle midpoint, in the same frame."""
    return x_r + d * math.cos(yaw_r), y_r + d * math.sin(yaw_r)


@register_jitable
def zeta_from_poses(person_pose: Vec3, robot_pose: Vec3, d: float) -> Vec3:
    """``(rho, alpha, beta)`` from the person's pose and the robot's axle pose (same frame).

    Args:
        person_pose: ``(x_h, y_h, yaw_h)`` [m, m, rad].
        robot_pose: ``(x_r, y_r, yaw_r)`` of the wheel-axle midpoint [m, m, rad].
        d: offset of the controlled point ahead of the axle [m].
    """
    px, py = controlled_point(robot_pose[0], robot_pose[1], robot_pose[2], d)
    dx = px - person_pose[0]
    dy = py - person_pose[1]
    rho = hypot(dx, dy)
    alpha = wrap_angle(math.atan2(dy, dx) - person_pose[2])
    beta = wrap_angle(person_pose[2] - robot_pose[2])
    return rho, alpha, beta


def robot_pose_from_zeta(person_pose: Vec3, zeta: Vec3, d: float) -> Vec3:
    """Inverse of :func:`zeta_from_poses`: the robot axle pose that realises ``zeta``."""
    rho, alpha, beta = zeta
    phi = person_pose[2] + alpha
    px = person_pose[0] + rho * math.cos(phi)
    py = person_pose[1] + rho * math.sin(phi)
    yaw_r = wrap_angle(person_pose[2] - beta)
    return px - d * math.cos(yaw_r), py - d * math.sin(yaw_r), yaw_r


@register_jitable
def zeta_error(zeta: Vec3, zeta_d: Vec3) -> Vec3:
    """``zeta - zeta_d`` with both angle errors wrapped to [-pi, pi)."""
    return (
        zeta[0] - zeta_d[0],
        wrap_angle(zeta[1] - zeta_d[1]),
        wrap_angle(zeta[2] - zeta_d[2]),
    )


def zeta_dot(
    zeta: Vec3, u_robot: tuple[float, float], u_person: tuple[float, float], d: float
) -> Vec3:
    """Eq. 3: time derivative of ``zeta`` for robot input ``(v_r, w_r)`` and person ``(v_h, w_h)``.

    Singular at ``rho = 0`` (raises ``ZeroDivisionError`` there).
    """
    rho, alpha, beta = zeta
    v_r, w_r = u_robot
    v_h, w_h = u_person
    g = alpha + beta
    cg = math.cos(g)
    sg = math.sin(g)
    rho_dot = v_r * cg - v_h * math.cos(alpha) + d * w_r * sg
    alpha_dot = (v_h * math.sin(alpha) - v_r * sg + d * w_r * cg) / rho - w_h
    beta_dot = w_h - w_r
    return rho_dot, alpha_dot, beta_dot


def jacobians(
    zeta_op: Vec3, u_op: tuple[float, float], u_person: tuple[float, float], d: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Continuous Jacobians ``A_c = df/dzeta`` (3x3) and ``B_c = df/du`` (3x2) of eq. 3.

    Evaluated at one common operating point ``(zeta_op, u_op)`` and the current person
    velocity ``u_person`` (docs/model.md section 3-4).
    """
    rho, alpha, beta = zeta_op
    v, w = u_op
    v_h, _w_h = u_person
    g = alpha + beta
    cg, sg = math.cos(g), math.sin(g)
    ca, sa = math.cos(alpha), math.sin(alpha)
    a_c = np.array(
        [
            [0.0, -v * sg + v_h * sa + d * w * cg, -v * sg + d * w * cg],
            [
                -(v_h * sa - v * sg + d * w * cg) / rho**2,
                (v_h * ca - v * cg - d * w * sg) / rho,
                -(v * cg + d * w * sg) / rho,
            ],
            [0.0, 0.0, 0.0],
        ]
    )
    b_c = np.array([[cg, d * sg], [-sg / rho, d * cg / rho], [0.0, -1.0]])
    return a_c, b_c


@dataclass(frozen=True)
class DiscreteModel:
    """Forward-Euler discrete error model ``e(k+1) = A e(k) + B u~(k) + c``.

    ``e = zeta - zeta_op`` (angles wrapped) and ``u~ = u - u_op``.

    Attributes:
        A: (3, 3) state matrix ``I + tau A_c``.
        B: (3, 2) input matrix ``tau B_c``.
        c: (3,) affine term ``tau f(zeta_op, u_op, u_person)``; zero at an equilibrium.
    """

    A: NDArray[np.float64]
    B: NDArray[np.float64]
    c: NDArray[np.float64]


def discretize(
    zeta_op: Vec3,
    u_op: tuple[float, float],
    u_person: tuple[float, float],
    d: float,
    tau: float,
) -> DiscreteModel:
    """Paper eq. 4 with the corrections of docs/model.md (a13 sign, affine term kept) at any point."""
    a_c, b_c = jacobians(zeta_op, u_op, u_person, d)
    f = zeta_dot(zeta_op, u_op, u_person, d)
    return DiscreteModel(
        A=np.eye(3) + tau * a_c,
        B=tau * b_c,
        c=tau * np.asarray(f, dtype=np.float64),
    )


@dataclass(frozen=True)
class Equilibrium:
    """The steady side-by-side formation for a person walking at ``(v_h, w_h)``.

    Attributes:
        beta_d: relative orientation the robot must hold [rad]; non-zero on curves if d > 0.
        v_d: robot forward speed [m/s]; the outer partner on a curve walks faster.
        w_d: robot turn rate [rad/s] (= w_h).
        exact: False when no equilibrium exists (the slot is too near the centre of rotation,
            ``|T| < d |w_h|``); the values are then the nearest feasible ones (v_d = 0).
    """

    beta_d: float
    v_d: float
    w_d: float
    exact: bool


def equilibrium(rho_d: float, alpha_d: float, v_h: float, w_h: float, d: float) -> Equilibrium:
    """Exact equilibrium ``(beta_d, v_d, w_d)`` of eq. 3 at ``rho = rho_d, alpha = alpha_d``.

    ``zeta' = 0`` requires ``w_r = w_h`` and ``R(-gamma) [v_r, d w_h] = T`` with
    ``T = [v_h cos(alpha_d), rho_d w_h - v_h sin(alpha_d)]``, so ``v_r = +-sqrt(|T|^2 - d^2 w_h^2)``
    and ``gamma = atan2(d w_h, v_r) - atan2(T_2, T_1)`` (docs/model.md section 3-4). Of the two roots the
    one with ``beta_d`` nearest zero (the robot facing the person's way) is returned.
    For a person at rest the formation is ``beta_d = 0``, ``v_d = w_d = 0``.
    """
    beta_d, v_d, w_d, exact = equilibrium_values(rho_d, alpha_d, v_h, w_h, d)
    return Equilibrium(beta_d, v_d, w_d, exact)


@register_jitable
def equilibrium_values(
    rho_d: float, alpha_d: float, v_h: float, w_h: float, d: float
) -> tuple[float, float, float, bool]:
    """:func:`equilibrium` as a plain tuple ``(beta_d, v_d, w_d, exact)`` (also compiled into
    the env's kernels)."""
    t1 = v_h * math.cos(alpha_d)
    t2 = rho_d * w_h - v_h * math.sin(alpha_d)
    t_sq = t1 * t1 + t2 * t2
    dw = d * w_h
    disc = t_sq - dw * dw
    if t_sq < 1e-18:
        return 0.0, 0.0, w_h, abs(w_h) < 1e-12 or d == 0.0
    exact = disc >= 0.0
    mag = math.sqrt(disc) if exact else 0.0
    phi_t = math.atan2(t2, t1)
    beta = wrap_angle(math.atan2(dw, mag) - phi_t - alpha_d)
    v = mag
    if mag > 0.0:  # the other root, where its beta is nearer zero
        beta_neg = wrap_angle(math.atan2(dw, -mag) - phi_t - alpha_d)
        if abs(beta_neg) < abs(beta):
            beta, v = beta_neg, -mag
    return beta, v, w_h, exact


@register_jitable
def formation_state(
    person_pose: Vec3,
    v_h: float,
    w_h: float,
    robot_pose: Vec3,
    d: float,
    rho_d: float,
    alpha_d: float,
) -> tuple[Vec3, Vec3, tuple[float, float], Vec3, bool]:
    """Where the pair stands against its formation, in one call: ``zeta``, the desired
    ``zeta_d = (rho_d, alpha_d, beta_d)`` for the person's velocity, the equilibrium's
    ``(v_d, w_d)``, the error :func:`zeta_error` and whether the equilibrium is exact."""
    zeta = zeta_from_poses(person_pose, robot_pose, d)
    beta_d, v_d, w_d, exact = equilibrium_values(rho_d, alpha_d, v_h, w_h, d)
    zeta_d = (rho_d, alpha_d, beta_d)
    return zeta, zeta_d, (v_d, w_d), zeta_error(zeta, zeta_d), exact


@njit(cache=True)
def formation_state_flat(
    px: float, py: float, pyaw: float, v_h: float, w_h: float,
    rx: float, ry: float, ryaw: float, d: float, rho_d: float, alpha_d: float,
) -> tuple[Vec3, Vec3, tuple[float, float], Vec3, bool]:
    """:func:`formation_state` compiled, the two poses as six floats (a call with tuple
    arguments costs more to dispatch): the env's step calls it once instead of the four
    functions in the interpreter (the same source, the same numbers)."""
    return formation_state((px, py, pyaw), v_h, w_h, (rx, ry, ryaw), d, rho_d, alpha_d)
