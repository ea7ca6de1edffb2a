"""The saved policy bundle: one ``.npz`` file that any consumer loads the same way.

Contents (``numpy.savez``, loaded with ``allow_pickle=False`` so loading never runs code):

* ``meta``: UTF-8 JSON as a byte array: format and version, the algorithm, the env id and env
  config it was trained on, the observation layout, the feature spec, the network (layer sizes,
  activation), and a training summary;
* ``feat_mean``, ``feat_std``: feature normalisation statistics;
* ``w0, b0, w1, b1, ...``: the MLP's weights (float32).

Inference is plain numpy: a deployed policy needs no torch. A bundle whose observation layout
or feature spec does not match the env it is used with is refused with the differences listed.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from accompany_gym.observation import ObservationLayout
from agents.learned.features import FeatureSpec, Featurizer

FORMAT = "accompany-gym-policy"
#: Where the previous action sits in the feature vector (agents/learned/features.py).
PREV_ACTION = slice(7, 9)
FORMAT_VERSION = 1


class BundleError(ValueError):
    """A bundle cannot be used: unreadable, of another format, or for another layout."""


@dataclass
class PolicyBundle:
    """An MLP policy with everything needed to run it on an env."""

    weights: list[np.ndarray]
    biases: list[np.ndarray]
    feat_mean: np.ndarray
    feat_std: np.ndarray
    feature_spec: FeatureSpec
    obs_layout: dict[str, Any]
    env_id: str
    env_config: dict[str, Any]
    algo: str
    activation: str = "tanh"
    summary: dict[str, Any] = field(default_factory=dict)
    #: "absolute": action = tanh(net); "delta": action = prev_action + delta_scale tanh(net),
    #: the network predicting the change of the command (as the incremental MPC does).
    output: str = "absolute"
    delta_scale: float = 0.25
    #: RL bundles (SB3 VecNormalize): raw features and normalised inputs clipped to +-this.
    clip_normalised: float | None = None
    #: A residual policy: ``{"base": make_policy name, "scale": s}``; the action applied is
    #: ``clip(base(obs) + s * net(features), -1, 1)`` (agents/learned/residual.py).
    residual: dict[str, Any] | None = None

    def forward(self, x: np.ndarray) -> np.ndarray:
        """Features (..., F) -> actions (..., 2) in [-1, 1]."""
        x = np.asarray(x, dtype=np.float32)
        if self.clip_normalised is not None:
            x = np.clip(x, -10.0, 10.0)
        h = (x - self.feat_mean) / self.feat_std
        if self.clip_normalised is not None:
            h = np.clip(h, -self.clip_normalised, self.clip_normalised)
        for k, (w, b) in enumerate(zip(self.weights, self.biases)):
            h = h @ w + b
            if k < len(self.weights) - 1:
                h = np.tanh(h) if self.activation == "tanh" else np.maximum(h, 0.0)
        if self.output == "delta":
            return np.clip(x[..., PREV_ACTION] + self.delta_scale * np.tanh(h), -1.0, 1.0)
        if self.output == "clip":  # a Gaussian policy's mean, clipped to the action box
            return np.clip(h, -1.0, 1.0)
        return np.tanh(h)

    def save(self, path: str | os.PathLike[str]) -> Path:
        meta = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "algo": self.algo,
            "env_id": self.env_id,
            "env_config": self.env_config,
            "obs_layout": self.obs_layout,
            "feature_spec": self.feature_spec.to_dict(),
            "activation": self.activation,
            "output": self.output,
            "delta_scale": self.delta_scale,
            "clip_normalised": self.clip_normalised,
            "residual": self.residual,
            "layers": [list(w.shape) for w in self.weights],
            "summary": self.summary,
        }
        arrays: dict[str, np.ndarray] = {
            "meta": np.frombuffer(json.dumps(meta).encode("utf-8"), dtype=np.uint8),
            "feat_mean": self.feat_mean.astype(np.float32),
            "feat_std": self.feat_std.astype(np.float32),
        }
        for k, (w, b) in enumerate(zip(self.weights, self.biases)):
            arrays[f"w{k}"] = w.astype(np.float32)
            arrays[f"b{k}"] = b.astype(np.float32)
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "wb") as fh:
            np.savez(fh, **arrays)  # type: ignore[arg-type]
        return path

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> PolicyBundle:
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {k: data[k] for k in data.files}
        except (OSError, ValueError) as exc:
            raise BundleError(f"cannot read policy bundle {str(path)!r}: {exc}") from exc
        if "meta" not in arrays:
            raise BundleError(f"{str(path)!r} is not an accompany-gym policy bundle (no 'meta')")
        meta = json.loads(arrays["meta"].tobytes().decode("utf-8"))
        if meta.get("format") != FORMAT or meta.get("format_version") != FORMAT_VERSION:
            raise BundleError(
                f"{str(path)!r}: format {meta.get('format')!r} v{meta.get('format_version')} is not "
                f"{FORMAT!r} v{FORMAT_VERSION}"
            )
        n = len(meta["layers"])
        return cls(
            weights=[arrays[f"w{k}"] for k in range(n)],
            biases=[arrays[f"b{k}"] for k in range(n)],
            feat_mean=arrays["feat_mean"],
            feat_std=arrays["feat_std"],
            feature_spec=FeatureSpec.from_dict(meta["feature_spec"]),
            obs_layout=meta["obs_layout"],
            env_id=meta["env_id"],
            env_config=meta["env_config"],
            algo=meta["algo"],
            activation=meta["activation"],
            summary=meta.get("summary", {}),
            output=meta.get("output", "absolute"),
            delta_scale=float(meta.get("delta_scale", 0.25)),
            clip_normalised=meta.get("clip_normalised"),
            residual=meta.get("residual"),
        )


class LearnedPolicy:
    """A bundle bound to an env: checks the layout, keeps the featurizer's state.

    ``make_base(name, env)`` builds a residual bundle's base policy (``agents.make_policy``
    passes itself; the bundle module does not import the registry back).
    """

    def __init__(
        self,
        bundle: PolicyBundle,
        env: Any,
        make_base: Callable[[str, Any], Any] | None = None,
    ) -> None:
        layout = ObservationLayout.from_config(env.unwrapped.cfg).to_dict()
        spec = FeatureSpec.for_env(env, bundle.feature_spec.lidar_sectors)
        problems = [
            f"observation {k}: bundle has {bundle.obs_layout.get(k)!r}, env gives {layout[k]!r}"
            for k in layout
            if k != "privileged" and bundle.obs_layout.get(k) != layout[k]
        ] + bundle.feature_spec.mismatch(spec)
        if problems:
            raise BundleError(
                f"this {bundle.algo} bundle was trained on {bundle.env_id} with another observation "
                f"layout; it cannot run on this env: " + "; ".join(problems)
            )
        self.bundle = bundle
        self.featurizer = Featurizer(bundle.feature_spec)
        self.base: Any = None
        if bundle.residual is not None:
            if make_base is None:
                raise BundleError(
                    f"this bundle is a residual on {bundle.residual['base']!r}: load it with "
                    "agents.make_policy(path, env), which builds its base policy"
                )
            self.base = make_base(str(bundle.residual["base"]), env)
            self.scale = float(bundle.residual["scale"])

    def reset(self, seed: int | None = None) -> None:
        self.featurizer.reset()
        if self.base is not None:
            self.base.reset(seed)

    def predict(
        self,
        observation: dict[str, np.ndarray],
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        if episode_start is not None and bool(np.any(episode_start)):
            self.reset()
        action = self.bundle.forward(self.featurizer(observation)).astype(np.float32)
        action = np.where(np.isfinite(action), action, 0.0).astype(np.float32)
        if self.base is not None:
            base, _ = self.base.predict(observation)
            action = np.clip(base + self.scale * action, -1.0, 1.0).astype(np.float32)
            observe = getattr(self.base, "observe_action", None)
            if observe is not None:
                observe(action)
        self.featurizer.observe_action(action)
        return action, state
