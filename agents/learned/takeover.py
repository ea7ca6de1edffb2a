"""The expert taking the robot over from a learner that is losing the person.

A learner that falls behind after a detour loses the person from states its expert recovers
(docs/results.md, ``handover-dagger-30``). :class:`TakeoverGate` decides, from the learner's
own features (the estimated separation), when the expert drives: from the step the person's
estimated distance exceeds ``takeover_rho_m`` until it has stayed within ``handback_rho_m``
for ``handback_hold_s``. In DAgger's rounds (``DaggerConfig.takeover``) the expert's
catch-ups from the learner's states are then in the data, labelled by an expert that drives
them (in the style of HG-DAgger: Kelly et al., 2019, where a human expert takes over).

The gate reads only features (what the robot perceives), so the same decision can run on a
robot; ``rho = e_zeta[0] + rho_d_m`` (features 0 and the spec's desired separation), taken
only while the person's estimate is valid (feature 9) or predicted (version 3's coasting,
which computes ``e_zeta`` against the predicted person).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from accompany_gym.config_base import ConfigBase, ConfigError
from agents.learned.features import FeatureSpec

#: Where the features hold zeta's error (rho first) and the estimate's validity.
E_RHO, VALID = 0, 9


@dataclass(frozen=True)
class TakeoverConfig(ConfigBase):
    """When the expert takes the robot over from the learner and hands it back.

    Attributes:
        takeover_rho_m: the expert drives from the step the estimated separation exceeds
            this [m] (the env ends the episode as lost beyond ``EnvConfig.rho_lost_m``, 4 m).
        handback_rho_m: ... until the separation has been within this [m] ...
        handback_hold_s: ... for this long [s].
    """

    takeover_rho_m: float = 2.0
    handback_rho_m: float = 1.3
    handback_hold_s: float = 1.0

    def __post_init__(self) -> None:
        if not 0.0 < self.handback_rho_m < self.takeover_rho_m:
            raise ConfigError(
                f"TakeoverConfig: need 0 < handback_rho_m < takeover_rho_m (the expert hands "
                f"back nearer than it takes over), got handback_rho_m={self.handback_rho_m}, "
                f"takeover_rho_m={self.takeover_rho_m}"
            )
        if self.handback_hold_s < 0.0:
            raise ConfigError(
                f"TakeoverConfig.handback_hold_s must be >= 0 [s], got {self.handback_hold_s}"
            )


class TakeoverGate:
    """Per sub-env: whether the expert drives this step (see the module docstring)."""

    def __init__(self, cfg: TakeoverConfig, spec: FeatureSpec, n: int = 1) -> None:
        if spec.rho_d_m >= cfg.handback_rho_m:
            raise ConfigError(
                f"TakeoverConfig.handback_rho_m ({cfg.handback_rho_m} m) must exceed the "
                f"formation's rho_d_m ({spec.rho_d_m} m): the robot in formation would never "
                "be handed back"
            )
        self.cfg = cfg
        self.rho_d_m = float(spec.rho_d_m)
        self.dt_s = float(spec.ctrl_dt_s)
        #: Version 3's coasting flag (the person predicted while the estimate is lost).
        self.coasting_index: int | None = spec.size - 2 if spec.coasting else None
        self.driving = np.zeros(n, dtype=bool)
        self.calm_s = np.zeros(n)
        #: Takeovers so far, per sub-env.
        self.takeovers = np.zeros(n, dtype=np.int64)

    def reset(self, which: np.ndarray | None = None) -> None:
        """Hands the robot back to the learner in the sub-envs ``which`` (bool mask; all if
        None): a new episode starts with the learner."""
        w = slice(None) if which is None else np.asarray(which, dtype=bool)
        self.driving[w] = False
        self.calm_s[w] = 0.0

    def __call__(self, features: np.ndarray) -> np.ndarray:
        """``features`` (n, F) of this step -> (n,) bool, True where the expert drives it."""
        f = np.asarray(features, dtype=np.float64).reshape(len(self.driving), -1)
        rho = f[:, E_RHO] + self.rho_d_m
        known = f[:, VALID] > 0.5
        if self.coasting_index is not None:
            known |= f[:, self.coasting_index] > 0.5
        take = ~self.driving & known & (rho > self.cfg.takeover_rho_m)
        self.takeovers += take
        near = self.driving & (rho < self.cfg.handback_rho_m)
        self.calm_s = np.where(near, self.calm_s + self.dt_s, 0.0)
        back = self.driving & (self.calm_s >= self.cfg.handback_hold_s - 1e-9)
        self.driving = (self.driving | take) & ~back
        self.calm_s[~self.driving] = 0.0
        return self.driving.copy()


@dataclass
class TakeoverStats:
    """What a :class:`TakeoverPolicy` did: who drove the last step, the formation decision of
    the one who drove it (for the metrics), and the episode's counts."""

    alpha_d: float = float("nan")
    formation: str = "side"
    solve_time_s: float = 0.0
    #: The expert drove the last step.
    expert_driving: bool = False
    #: Takeovers and steps the expert drove, this episode.
    takeovers: int = 0
    expert_steps: int = 0
    steps: int = 0


class TakeoverPolicy:
    """A learner with its expert beside it: the expert drives where :class:`TakeoverGate`
    says, from the learner's own features (``make_policy("dagger-takeover", env)``).

    Both run every step, so each keeps its perception and its state: the one not driving is
    told the action applied (the expert's ``observe_action`` keeps its incremental MPC
    state true; the learner's previous-action feature is the executed action). The step
    costs the expert's and the network's time together; the learner alone is the cheap
    policy, this one the learner made safe against losing the person.
    """

    def __init__(self, learner: Any, expert: Any, config: TakeoverConfig | None = None) -> None:
        featurizer = getattr(learner, "featurizer", None)
        if featurizer is None or not hasattr(learner, "last_features"):
            raise TypeError(
                f"TakeoverPolicy needs a learned policy (agents.learned.LearnedPolicy) whose "
                f"features the gate reads, got {type(learner).__name__}"
            )
        self.learner = learner
        self.expert = expert
        self.config = config or TakeoverConfig()
        self.gate = TakeoverGate(self.config, featurizer.spec, 1)
        self.stats = TakeoverStats()

    def reset(self, seed: int | None = None) -> None:
        self.learner.reset(seed)
        self.expert.reset(seed)
        self.gate.reset()
        self.stats = TakeoverStats()

    def predict(
        self,
        observation: dict[str, np.ndarray],
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        if episode_start is not None and bool(np.any(episode_start)):
            self.reset()
        a_expert, _ = self.expert.predict(observation)
        a_learner, _ = self.learner.predict(observation)
        before = int(self.gate.takeovers[0])
        driving = bool(self.gate(self.learner.last_features[None])[0])
        st = self.stats
        st.takeovers += int(self.gate.takeovers[0]) - before
        st.expert_driving = driving
        st.expert_steps += driving
        st.steps += 1
        if driving:
            action = np.asarray(a_expert, dtype=np.float32)
            self.learner.featurizer.observe_action(action)
            driver = getattr(self.expert, "stats", None)
        else:
            action = np.asarray(a_learner, dtype=np.float32)
            observe = getattr(self.expert, "observe_action", None)
            if observe is not None:
                observe(action)
            driver = getattr(self.learner, "stats", None)
        st.alpha_d = float(getattr(driver, "alpha_d", float("nan")))
        st.formation = str(getattr(driver, "formation", "side"))
        st.solve_time_s = float(getattr(getattr(self.expert, "stats", None), "solve_time_s", 0.0))
        return action, state
