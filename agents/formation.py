"""The adaptive formation: a supervisor that picks the desired formation from what the robot
senses (the paper's future work), for any controller that regulates to ``(rho_d, alpha_d)``.

Modes (``FormationSupervisor.mode``):

* ``"side"``: beside the person at ``alpha_d`` (the configured side, ``+-|alpha_d|``). When
  the robot's bearing is within ``switch_within_rad`` of the *other* side and nearer it than
  its own by ``switch_margin_rad``, it takes that side (**side switch**). Falling back behind
  the person (bearing near pi, both sides equally far) never switches.
* ``"pivot"``: the person turns on the spot (turn rate above ``pivot_turn_rate_radps`` at a
  speed below ``pivot_speed_mps``), e.g. a U-turn. The slot then sweeps round them faster
  than any partner walks; a human partner stands and lets the person turn, and so does the
  robot. When the turn ends (below half that rate) it goes on on the side it is nearer: after
  a reversal, the other one.
* ``"standstill"``: the person has stood (speed below ``stop_speed_mps``) for
  ``stop_after_s``. The person walking again (above ``walk_speed_mps``) ends it, on the side
  the robot is nearer then.

In a pivot or a standstill the controller holds still where it is while it is at a
comfortable distance (``|rho - rho_d| <= hold_band_m``), turning on the spot to face the way
the person faces, so a person who turns on the spot is not orbited; outside the band it closes in (or backs off) towards the side slot with the
person taken as standing.

Every decision is kept in ``events`` (step, mode, alpha_d) and the current one in ``mode`` /
``alpha_d``, so an evaluation can judge the formation against the side that was chosen.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from accompany_gym.config_base import ConfigBase, ConfigError, _positive
from accompany_gym.geometry import wrap_angle


@dataclass(frozen=True)
class FormationConfig(ConfigBase):
    """The supervisor's thresholds (SI units)."""

    switch_sides: bool = True
    #: Turning on the spot: faster than this [rad/s] ...
    pivot_turn_rate_radps: float = 1.2
    #: ... while slower than this [m/s].
    pivot_speed_mps: float = 0.6
    #: Switch when the other side's bearing error is smaller than this [rad] ...
    switch_within_rad: float = 0.9
    #: ... and smaller than the own side's by at least this [rad] (hysteresis).
    switch_margin_rad: float = 0.6
    standstill: bool = True
    stop_speed_mps: float = 0.15
    stop_after_s: float = 0.5
    walk_speed_mps: float = 0.3
    #: In a pivot or standstill, hold still while |rho - rho_d| is within this [m] ...
    hold_band_m: float = 0.35
    #: ... turning on the spot to face the person's way at this gain [1/s].
    hold_turn_gain_per_s: float = 2.0

    def __post_init__(self) -> None:
        _positive(
            self, "pivot_turn_rate_radps", "pivot_speed_mps", "switch_within_rad",
            "switch_margin_rad", "stop_speed_mps", "stop_after_s",
            "walk_speed_mps", "hold_band_m", "hold_turn_gain_per_s",
        )
        if self.walk_speed_mps < self.stop_speed_mps:
            raise ConfigError(
                f"FormationConfig.walk_speed_mps ({self.walk_speed_mps}) must be >= "
                f"stop_speed_mps ({self.stop_speed_mps}): the person must walk faster to end a "
                "standstill than to start one"
            )


@dataclass(frozen=True)
class FormationDecision:
    """The formation for this step: its mode, the desired side, and whether to hold still."""

    mode: str  # "side", "pivot" or "standstill"
    alpha_d_rad: float
    hold: bool  # standstill and inside the hold band: stop where it is


class FormationSupervisor:
    """Picks the desired formation each control step (see the module docstring).

    Args:
        cfg: thresholds.
        rho_d_m, alpha_d_rad: the configured formation (the side it starts on).
        ctrl_dt_s: the control period (for the standstill timer).
    """

    def __init__(
        self, cfg: FormationConfig, rho_d_m: float, alpha_d_rad: float, ctrl_dt_s: float
    ) -> None:
        if not 0.0 < abs(alpha_d_rad) < math.pi:
            raise ConfigError(
                f"the supervisor switches between beside-left and beside-right; alpha_d_rad "
                f"must be strictly between -pi and pi and nonzero, got {alpha_d_rad}"
            )
        self.cfg = cfg
        self.rho_d = rho_d_m
        self.alpha_home = alpha_d_rad
        self.dt = ctrl_dt_s
        #: Steps below the stop speed that make a standstill (counted, not summed in float).
        self.stop_steps = max(1, math.ceil(cfg.stop_after_s / ctrl_dt_s - 1e-9))
        self.reset()

    def reset(self) -> None:
        self.alpha_d = self.alpha_home
        self.mode = "side"
        self._slow_steps = 0
        self.steps = 0
        self.switches = 0
        self.events: list[tuple[int, str, float]] = []

    def update(self, zeta: tuple[float, float, float], u_h: tuple[float, float]) -> FormationDecision:
        """One control step with the estimated ``zeta`` and person velocity ``u_h``."""
        c = self.cfg
        self.steps += 1
        v_h = abs(u_h[0])
        rho, alpha = zeta[0], zeta[1]
        mode = self.mode
        if c.standstill:
            self._slow_steps = self._slow_steps + 1 if v_h < c.stop_speed_mps else 0
        pivoting = c.switch_sides and abs(u_h[1]) >= c.pivot_turn_rate_radps and v_h < c.pivot_speed_mps
        if mode == "side":
            if pivoting:
                mode = "pivot"
            elif c.standstill and self._slow_steps >= self.stop_steps:
                mode = "standstill"
        elif mode == "pivot" and abs(u_h[1]) < 0.5 * c.pivot_turn_rate_radps:
            mode = "side"
            self._pick_nearer_side(alpha)  # the turn is over: the side it is on now
        elif mode == "standstill" and v_h > c.walk_speed_mps:
            mode = "side"
            self._pick_nearer_side(alpha)  # walking on: the side it is on now
        if mode == "side" and c.switch_sides:
            own = abs(wrap_angle(alpha - self.alpha_d))
            other = abs(wrap_angle(alpha + self.alpha_d))
            if other < c.switch_within_rad and other < own - c.switch_margin_rad:
                self._set_side(-self.alpha_d)
        if mode != self.mode:
            self.mode = mode
            self.events.append((self.steps, mode, self.alpha_d))
        hold = mode != "side" and abs(rho - self.rho_d) <= c.hold_band_m
        return FormationDecision(mode, self.alpha_d, hold)

    def _pick_nearer_side(self, alpha: float) -> None:
        a = abs(self.alpha_d)
        side = a if abs(wrap_angle(alpha - a)) <= abs(wrap_angle(alpha + a)) else -a
        self._set_side(side)

    def _set_side(self, alpha_d: float) -> None:
        if alpha_d != self.alpha_d:
            self.alpha_d = alpha_d
            self.switches += 1
            self.events.append((self.steps, "switch", alpha_d))
