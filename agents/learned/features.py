"""Features for learned policies: the same perception the MPC uses, then a flat vector.

A single observation does not tell the person's velocity (the EMTM gives a pose), so learned
policies do not read the raw observation: :class:`Featurizer` runs the shared
:class:`~accompany_gym.perception.PersonTracker` on the observation stream and returns, per step
(float32, in this order):

============  ===  ============================================================================
name          n    meaning
============  ===  ============================================================================
e_zeta        3    zeta - zeta_d (the exact equilibrium for the estimated person velocity)
u_d           2    the equilibrium velocity (v_d, w_d) over the robot's limits
odom          2    measured twist over the robot's limits
prev_action   2    the previous action (normalised), 0 after a reset
valid         2    person estimate valid, velocity estimate valid (0/1)
quality       1    EMTM quality of the newest sample
lidar         S    minimum range in each of S equal sectors over the max range (1: free)
============  ===  ============================================================================

The spec (:class:`FeatureSpec`) is stored in every policy bundle and checked on load.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from accompany_gym.config_base import ConfigBase
from accompany_gym.interaction import equilibrium, zeta_error
from accompany_gym.observation import EmtmStatus, ObservationLayout
from accompany_gym.perception import PersonEstimate, PersonTracker

FEATURE_VERSION = 1


@dataclass(frozen=True)
class FeatureSpec(ConfigBase):
    """What fixes the feature vector: the env's observation layout and the formation."""

    version: int
    num_beams: int
    lidar_max_range_m: float
    lidar_sectors: int
    rho_d_m: float
    alpha_d_rad: float
    control_point_offset_m: float
    ctrl_dt_s: float
    max_speed_mps: float
    max_turn_rate_radps: float
    tracker_sample_period_s: float

    @property
    def size(self) -> int:
        return 12 + self.lidar_sectors

    @classmethod
    def for_env(cls, env: Any, lidar_sectors: int = 16) -> FeatureSpec:
        from agents.base import ControllerSpec

        layout = ObservationLayout.from_config(env.unwrapped.cfg)
        c = ControllerSpec.from_env(env)  # the one reading of the robot and the scene
        assert c.tracker_sample_period_s is not None
        return cls(
            version=FEATURE_VERSION,
            num_beams=layout.num_beams,
            lidar_max_range_m=layout.lidar_max_range_m,
            lidar_sectors=lidar_sectors,
            rho_d_m=c.rho_d_m,
            alpha_d_rad=c.alpha_d_rad,
            control_point_offset_m=c.control_point_offset_m,
            ctrl_dt_s=c.ctrl_dt_s,
            max_speed_mps=c.max_speed_mps,
            max_turn_rate_radps=c.max_turn_rate_radps,
            tracker_sample_period_s=c.tracker_sample_period_s,
        )

    def mismatch(self, other: FeatureSpec) -> list[str]:
        """Human-readable differences (empty when the two specs are interchangeable)."""
        a, b = self.to_dict(), other.to_dict()
        return [f"{k}: bundle has {a[k]!r}, env gives {b[k]!r}" for k in a if a[k] != b[k]]


class Featurizer:
    """Stateful: call :meth:`reset` at episode start, :meth:`__call__` on every observation,
    and :meth:`observe_action` with the action actually taken."""

    def __init__(self, spec: FeatureSpec) -> None:
        self.spec = spec
        self.tracker = PersonTracker(
            spec.ctrl_dt_s,
            spec.control_point_offset_m,
            sample_period_s=spec.tracker_sample_period_s,
        )
        self.u_max = np.array([spec.max_speed_mps, spec.max_turn_rate_radps])
        edges = np.linspace(0, spec.num_beams, spec.lidar_sectors + 1).astype(int)
        self._sector_starts = edges[:-1]
        self.reset()

    def reset(self) -> None:
        self.tracker.reset()
        self.prev_action = np.zeros(2, np.float32)

    def observe_action(self, action: np.ndarray) -> None:
        a = np.asarray(action, dtype=np.float32).reshape(2)
        # Non-finite -> 0, else clipped to [-1, 1] (as floats: np.clip is slow on 2 numbers).
        self.prev_action = np.array(
            [min(max(x, -1.0), 1.0) if math.isfinite(x) else 0.0 for x in a.tolist()],
            dtype=np.float32,
        )

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return self.features(obs, self.tracker.update(obs))

    def features(self, obs: dict[str, np.ndarray], est: PersonEstimate) -> np.ndarray:
        """The feature vector from this step's estimate of :attr:`tracker` (already updated
        with ``obs``): lets a caller whose controller runs the same tracker share it."""
        sp = self.spec
        out = np.zeros(sp.size, np.float32)
        if est.valid:
            eq = equilibrium(
                sp.rho_d_m,
                sp.alpha_d_rad,
                est.person_velocity[0],
                est.person_velocity[1],
                sp.control_point_offset_m,
            )
            e = zeta_error(est.zeta, (sp.rho_d_m, sp.alpha_d_rad, eq.beta_d))
            out[0:3] = e
            out[3] = eq.v_d / self.u_max[0]
            out[4] = eq.w_d / self.u_max[1]
        out[5:7] = np.asarray(self.tracker.twist) / self.u_max
        out[7:9] = self.prev_action
        out[9] = float(est.valid)
        out[10] = float(est.velocity_valid)
        q = EmtmStatus.decode(obs["emtm_status"]).quality
        out[11] = q if math.isfinite(q) else 0.0
        ranges = np.asarray(obs["lidar_ranges"], dtype=np.float32)
        ranges = np.where(np.isfinite(ranges), ranges, sp.lidar_max_range_m)
        out[12:] = np.minimum.reduceat(ranges, self._sector_starts) / sp.lidar_max_range_m
        if not np.isfinite(out).all():  # np.nan_to_num alone costs more than the rest here
            np.nan_to_num(out, copy=False, nan=0.0, posinf=1.0, neginf=-1.0)
        return out
