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

from accompany_gym.observation import ObservationLayout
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


def export_sb3(
    model: Any,
    env: gym.Env,
    vecnormalize: Any = None,
    summary: dict[str, Any] | None = None,
) -> PolicyBundle:
    """Your own stable-baselines3 PPO or SAC model as a policy bundle.

    Args:
        model: a PPO or SAC model (``MlpPolicy``) trained on :class:`FeatureObservation` of
            this env (the features every learned policy here reads).
        env: the env it was trained on, bare or wrapped in FeatureObservation (its feature
            spec, observation layout, id and config go into the bundle).
        vecnormalize: the ``VecNormalize`` it was trained behind, or the path of a
            ``vecnormalize.npz`` with ``mean`` and ``var`` (as ``train/rl.py`` writes), or None
            when the features were not normalised.

    Returns the bundle; ``bundle.save(path)`` writes it and ``agents.make_policy(path, env)``
    loads it (numpy inference, nothing executed from the file).
    """
    algo = {"PPO": "ppo", "SAC": "sac"}.get(type(model).__name__)
    if algo is None:
        raise ValueError(
            f"export_sb3 exports PPO and SAC models, got a {type(model).__name__}; "
            "train one of those on FeatureObservation(env)"
        )
    spec = None
    wrapped: Any = env
    while wrapped is not None:
        if isinstance(wrapped, FeatureObservation):
            spec = wrapped.feature_spec
            break
        wrapped = getattr(wrapped, "env", None)
    if spec is None:
        spec = FeatureSpec.for_env(env)
    n = spec.size
    obs_shape = getattr(model.observation_space, "shape", None)
    if obs_shape != (n,):
        raise ValueError(
            f"the model observes shape {obs_shape}, but this env's features have ({n},): "
            "train it on FeatureObservation(env) of the same env and LiDAR sectors"
        )
    if vecnormalize is None:
        mean, var = np.zeros(n), np.full(n, 1.0 - 1e-8)  # the bundle's std is sqrt(var + 1e-8)
    elif isinstance(vecnormalize, (str, bytes)) or hasattr(vecnormalize, "__fspath__"):
        stats = np.load(vecnormalize, allow_pickle=False)
        mean, var = stats["mean"], stats["var"]
    else:
        mean, var = vecnormalize.obs_rms.mean, vecnormalize.obs_rms.var
    cfg = env.unwrapped.cfg  # type: ignore[attr-defined]
    env_id = env.spec.id if env.spec is not None else ""
    return export_actor(
        model,
        mean,
        var,
        spec,
        env_id,
        cfg.to_dict(),
        ObservationLayout.from_config(cfg).to_dict(),
        algo,
        summary,
    )
