"""Reinforcement learning with stable-baselines3, on the same features as BC/DAgger.

The raw observation lacks the person's velocity (one EMTM pose), so RL agents see the
:class:`~agents.learned.features.Featurizer` vector through :class:`FeatureObservation` (the
documented flattening). Observation normalisation is SB3's ``VecNormalize``; its statistics are
written beside the model as plain arrays, and the actor is exported into the same pickle-free
:class:`~agents.learned.bundle.PolicyBundle` as the imitation agents.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from agents.learned.bundle import PolicyBundle
from agents.learned.features import FeatureSpec, Featurizer


class FeatureObservation(gym.Wrapper):
    """Replaces the Dict observation by the learned-policy features, ``Box(F,)`` float32."""

    def __init__(self, env: gym.Env, lidar_sectors: int = 16) -> None:
        super().__init__(env)
        self.feature_spec = FeatureSpec.for_env(env, lidar_sectors)
        self.featurizer = Featurizer(self.feature_spec)
        n = self.feature_spec.size
        self.observation_space = spaces.Box(-10.0, 10.0, (n,), dtype=np.float32)

    def _features(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        self.last_observation = obs  # the raw observation (a residual wrapper's base reads it)
        return np.clip(self.featurizer(obs), -10.0, 10.0).astype(np.float32)

    def reset(self, **kwargs: Any) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self.featurizer.reset()
        return self._features(obs), info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        self.featurizer.observe_action(np.asarray(action, dtype=np.float32))
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._features(obs), float(reward), terminated, truncated, info


def export_actor(
    model: Any,
    obs_mean: np.ndarray,
    obs_var: np.ndarray,
    spec: FeatureSpec,
    env_id: str,
    env_config: dict[str, Any],
    obs_layout: dict[str, Any],
    algo: str,
    summary: dict[str, Any] | None = None,
) -> PolicyBundle:
    """The deterministic actor of an SB3 PPO (MlpPolicy, tanh) or SAC model as a bundle.

    PPO's deterministic action is the Gaussian mean clipped to the bounds; SAC's is
    ``tanh(mean)``. VecNormalize's ``(x - mean) / sqrt(var + 1e-8)`` becomes the bundle's
    normalisation.
    """
    import torch

    pol = model.policy
    if algo == "ppo":
        body = [m for m in pol.mlp_extractor.policy_net if isinstance(m, torch.nn.Linear)]
        head = pol.action_net
        output = "clip"
    elif algo == "sac":
        body = [m for m in pol.actor.latent_pi if isinstance(m, torch.nn.Linear)]
        head = pol.actor.mu
        output = "absolute"
    else:
        raise ValueError(f"export_actor supports 'ppo' and 'sac', got {algo!r}")
    linear = [*body, head]
    activation = "tanh" if algo == "ppo" else "relu"
    return PolicyBundle(
        weights=[m.weight.detach().cpu().numpy().T.copy() for m in linear],
        biases=[m.bias.detach().cpu().numpy().copy() for m in linear],
        feat_mean=np.asarray(obs_mean, np.float32),
        feat_std=np.sqrt(np.asarray(obs_var, np.float32) + 1e-8),
        feature_spec=spec,
        obs_layout=obs_layout,
        env_id=env_id,
        env_config=env_config,
        algo=algo,
        activation=activation,
        summary=summary or {},
        output=output,
        clip_normalised=10.0,
    )
