"""The PID baseline on the interaction errors, with and without velocity feed-forward.

Decoupled loops (docs/model.md section 7), with ``s = sin(alpha_d)`` so either side works:

* speed: ``v~ = s rho_d (kp_a e_a + ki_a int e_a + kd_a de_a)`` -- lagging behind the slot
  (alpha beyond alpha_d) speeds the robot up;
* turn: ``w~ = kp_b e_b - s (kp_r e_r + ki_r int e_r + kd_r de_r)`` -- align with the person,
  and steer towards them when too far.

``feedforward=True`` adds the same exact-equilibrium feed-forward as the MPC,
``u = u_d + u~``; ``False`` commands ``u = u~`` alone, so the integrators must supply the
walking speed. docs/model.md (section 7) notes the second matches the size of the paper's PID row and the first
nearly matches the MPC: the paper's MPC/PID gap is mostly the feed-forward.

Anti-windup: the integrators stop when the output saturates in the direction that would make
it worse, and are clamped to ``integral_limit``. Derivatives are taken on the error with a
first-order low-pass of ``derivative_tau_s``.

How the gains were chosen: a grid search on the line and the figure-8 (noise-free,
true person velocity), kept as they are; ``eval/table1.py`` reports both variants.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from accompany_gym.config_base import ConfigBase
from accompany_gym.interaction import equilibrium, zeta_error
from accompany_gym.perception import PersonTracker
from agents.base import ControllerSpec


@dataclass(frozen=True)
class PidGains(ConfigBase):
    kp_a: float = 1.0
    ki_a: float = 0.1
    kd_a: float = 0.1
    kp_b: float = 2.0
    kp_r: float = 2.0
    ki_r: float = 0.2
    kd_r: float = 0.2
    integral_limit: float = 2.0
    derivative_tau_s: float = 0.1

    @classmethod
    def no_feedforward(cls) -> PidGains:
        """The gains (docs/model.md) for the variant without feed-forward."""
        return cls(
            kp_a=1.0,
            ki_a=0.3,
            kd_a=0.1,
            kp_b=2.0,
            kp_r=0.5,
            ki_r=0.2,
            kd_r=0.2,
            integral_limit=10.0,
        )


class PidPolicy:
    """PID on ``(e_rho, e_alpha, e_beta)`` from the same perception as the MPC."""

    def __init__(
        self,
        spec: ControllerSpec,
        feedforward: bool = True,
        gains: PidGains | None = None,
        use_privileged: bool | None = None,
        tracker: PersonTracker | None = None,
    ) -> None:
        self.spec = spec
        self.rho_d, self.alpha_d, self.d, self.dt = (
            spec.rho_d_m,
            spec.alpha_d_rad,
            spec.control_point_offset_m,
            spec.ctrl_dt_s,
        )
        self.u_max = np.array([spec.max_speed_mps, spec.max_turn_rate_radps])
        self.feedforward = feedforward
        self.gains = gains or (PidGains() if feedforward else PidGains.no_feedforward())
        self.use_privileged = spec.privileged if use_privileged is None else use_privileged
        self.tracker = tracker or spec.person_tracker()
        self.reset()

    @classmethod
    def for_env(cls, env: Any, **kwargs: Any) -> PidPolicy:
        return cls(ControllerSpec.from_env(env), **kwargs)

    def reset(self, seed: int | None = None) -> None:
        self.tracker.reset()
        self.i_a = 0.0
        self.i_r = 0.0
        self.prev: tuple[float, float] | None = None
        self.d_a = 0.0
        self.d_r = 0.0
        self.u_prev = np.zeros(2)

    def predict(
        self,
        observation: dict[str, np.ndarray],
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        if episode_start is not None and bool(np.any(episode_start)):
            self.reset()
        v, w = self.command(observation)
        return np.clip(np.array([v, w]) / self.u_max, -1.0, 1.0).astype(np.float32), state

    def command(self, obs: dict[str, np.ndarray]) -> tuple[float, float]:
        if self.use_privileged:
            z = obs["zeta"]
            zeta = (float(z[0]), float(z[1]), float(z[2]))
            u_h = (float(obs["person_velocity"][0]), float(obs["person_velocity"][1]))
        else:
            est = self.tracker.update(obs)
            if not est.valid:
                dv = np.array([0.1, 0.1])
                self.u_prev = np.sign(self.u_prev) * np.maximum(np.abs(self.u_prev) - dv, 0.0)
                return float(self.u_prev[0]), float(self.u_prev[1])
            zeta, u_h = est.zeta, est.person_velocity
            if not est.velocity_valid:  # one sample: hold the current motion
                twist = np.asarray(self.tracker.twist, dtype=np.float64)
                self.u_prev = twist
                return float(twist[0]), float(twist[1])
        eq = equilibrium(self.rho_d, self.alpha_d, u_h[0], u_h[1], self.d)
        beta_d = eq.beta_d if self.feedforward else 0.0
        e_r, e_a, e_b = zeta_error(zeta, (self.rho_d, self.alpha_d, beta_d))
        g = self.gains
        dt = self.dt
        if self.prev is not None:
            k = dt / (g.derivative_tau_s + dt)
            self.d_a += k * ((e_a - self.prev[0]) / dt - self.d_a)
            self.d_r += k * ((e_r - self.prev[1]) / dt - self.d_r)
        self.prev = (e_a, e_r)
        s = math.sin(self.alpha_d)
        u_ff = np.array([eq.v_d, eq.w_d]) if self.feedforward else np.zeros(2)
        v_t = s * self.rho_d * (g.kp_a * e_a + g.ki_a * self.i_a + g.kd_a * self.d_a)
        w_t = g.kp_b * e_b - s * (g.kp_r * e_r + g.ki_r * self.i_r + g.kd_r * self.d_r)
        u = u_ff + np.array([v_t, w_t])
        sat = np.clip(u, -self.u_max, self.u_max)
        # Conditional integration: do not integrate into a saturated output.
        if not (sat[0] != u[0] and np.sign(u[0] - sat[0]) == np.sign(s * e_a)):
            self.i_a = min(max(self.i_a + e_a * dt, -g.integral_limit), g.integral_limit)
        if not (sat[1] != u[1] and np.sign(u[1] - sat[1]) == np.sign(-s * e_r)):
            self.i_r = min(max(self.i_r + e_r * dt, -g.integral_limit), g.integral_limit)
        if not np.all(np.isfinite(sat)):
            sat = np.zeros(2)
        self.u_prev = sat
        return float(sat[0]), float(sat[1])
