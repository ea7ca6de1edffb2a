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
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from accompany_gym.config_base import ConfigError
from accompany_gym.geometry import relative_pose
from accompany_gym.observation import ObservationLayout
from agents.learned.features import FeatureSpec, Featurizer

FORMAT = "accompany-gym-policy"
#: Where the previous action sits in the feature vector (agents/learned/features.py).
PREV_ACTION = slice(7, 9)
FORMAT_VERSION = 1


def _with_formation_defaults(spec: dict[str, Any]) -> dict[str, Any]:
    """The stored feature spec, its formation's missing fields (the rejoin's, the cut-off)
    filled in as they behaved when the bundle was made (:data:`agents.formation.FORMATION_BEFORE`),
    not with today's defaults: a network's features are computed as in its training."""
    formation = spec.get("formation")
    if not isinstance(formation, dict):
        return spec
    from agents.formation import FORMATION_BEFORE

    missing = {k: v for k, v in FORMATION_BEFORE.items() if k not in formation}
    return {**spec, "formation": {**formation, **missing}} if missing else spec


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
        """Reads and validates a bundle: every failure is a :class:`BundleError` naming the
        file and what is wrong (unreadable or truncated file, another format, a malformed
        ``meta``, missing or mis-shaped arrays, non-finite weights). Nothing in the file is
        executed (``allow_pickle=False``)."""
        name = str(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {k: data[k] for k in data.files}
        except FileNotFoundError as exc:
            raise BundleError(f"no policy bundle at {name!r}") from exc
        except ValueError as exc:
            if "allow_pickle" in str(exc) or "pickle" in str(exc).lower():
                raise BundleError(
                    f"{name!r} is not an accompany-gym policy bundle: not an .npz of plain "
                    "arrays (numpy would have to unpickle it, which a bundle never needs; "
                    "export an SB3 model with agents.learned.export_sb3)"
                ) from exc
            raise BundleError(f"cannot read policy bundle {name!r}: {exc}") from exc
        except Exception as exc:  # a truncated or corrupted zip: BadZipFile, EOFError, zlib
            raise BundleError(
                f"cannot read policy bundle {name!r} (truncated or corrupted?): "
                f"{type(exc).__name__}: {exc}"
            ) from exc
        if "meta" not in arrays:
            raise BundleError(f"{name!r} is not an accompany-gym policy bundle (no 'meta')")
        try:
            meta = json.loads(arrays["meta"].tobytes().decode("utf-8"))
        except (UnicodeDecodeError, ValueError, RecursionError) as exc:
            raise BundleError(f"{name!r}: its meta is not valid JSON ({type(exc).__name__})") from exc
        if not isinstance(meta, dict):
            raise BundleError(f"{name!r}: its meta must be a JSON object, got {type(meta).__name__}")
        if meta.get("format") != FORMAT or meta.get("format_version") != FORMAT_VERSION:
            raise BundleError(
                f"{name!r}: format {meta.get('format')!r} v{meta.get('format_version')} is not "
                f"{FORMAT!r} v{FORMAT_VERSION}"
            )
        try:
            bundle = cls._from_parts(meta, arrays)
        except BundleError as exc:
            raise BundleError(f"{name!r}: {exc}") from None
        except (KeyError, TypeError, ValueError, RecursionError, ConfigError) as exc:
            raise BundleError(f"{name!r}: malformed bundle ({type(exc).__name__}: {exc})") from exc
        return bundle

    @classmethod
    def _from_parts(cls, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> PolicyBundle:
        def need(key: str, kind: type | tuple[type, ...]) -> Any:
            if key not in meta:
                raise BundleError(f"meta has no {key!r}")
            if not isinstance(meta[key], kind):
                raise BundleError(f"meta {key!r} has the wrong type ({type(meta[key]).__name__})")
            return meta[key]

        layers = need("layers", list)
        spec = FeatureSpec.from_dict(_with_formation_defaults(need("feature_spec", dict)))
        activation = need("activation", str)
        if activation not in ("tanh", "relu"):
            raise BundleError(f"activation {activation!r}; allowed: tanh, relu")
        output = meta.get("output", "absolute")
        if output not in ("absolute", "delta", "clip"):
            raise BundleError(f"output {output!r}; allowed: absolute, delta, clip")
        delta_scale = meta.get("delta_scale", 0.25)
        clip = meta.get("clip_normalised")
        residual = meta.get("residual")
        if not isinstance(delta_scale, (int, float)) or not math.isfinite(delta_scale):
            raise BundleError(f"delta_scale must be a finite number, got {delta_scale!r}")
        if clip is not None and not (isinstance(clip, (int, float)) and 0 < clip < math.inf):
            raise BundleError(f"clip_normalised must be null or > 0, got {clip!r}")
        if residual is not None and not (
            isinstance(residual, dict)
            and isinstance(residual.get("base"), str)
            and isinstance(residual.get("scale"), (int, float))
            and math.isfinite(residual["scale"])
        ):
            raise BundleError(f"residual must be {{'base': name, 'scale': number}}, got {residual!r}")
        n = len(layers)
        if n < 1:
            raise BundleError("the network has no layer")
        weights, biases = [], []
        width = spec.size
        for k in range(n):
            for key in (f"w{k}", f"b{k}"):
                if key not in arrays:
                    raise BundleError(f"array {key!r} is missing")
            w, b = arrays[f"w{k}"], arrays[f"b{k}"]
            if w.ndim != 2 or w.shape[0] != width or b.shape != (w.shape[1],):
                raise BundleError(
                    f"layer {k}: weights {w.shape} and bias {b.shape} do not follow an input of "
                    f"{width} (the feature spec has {spec.size} features)"
                )
            width = w.shape[1]
            weights.append(w)
            biases.append(b)
        if width != 2:
            raise BundleError(f"the network outputs {width} values, not 2 (speed, turn rate)")
        for key in ("feat_mean", "feat_std"):
            if key not in arrays or arrays[key].shape != (spec.size,):
                got = arrays[key].shape if key in arrays else "nothing"
                raise BundleError(f"{key} must have shape ({spec.size},), got {got}")
        if not np.all(arrays["feat_std"] > 0):
            raise BundleError("feat_std must be > 0 everywhere")
        for key in ("feat_mean", "feat_std", *(f"{c}{k}" for k in range(n) for c in "wb")):
            a = arrays[key]
            if a.dtype.kind != "f" or not np.isfinite(a).all():
                raise BundleError(f"array {key!r} is not all finite floats: refusing to run it")
        return cls(
            weights=weights,
            biases=biases,
            feat_mean=arrays["feat_mean"],
            feat_std=arrays["feat_std"],
            feature_spec=spec,
            obs_layout=need("obs_layout", dict),
            env_id=need("env_id", str),
            env_config=need("env_config", dict),
            algo=need("algo", str),
            activation=activation,
            summary=meta.get("summary", {}),
            output=output,
            delta_scale=float(delta_scale),
            clip_normalised=clip,
            residual=residual,
        )


@dataclass
class FormationStats:
    """A learned policy's formation decisions (its featurizer's), for the metrics."""

    alpha_d: float = float("nan")
    formation: str = "side"
    solve_time_s: float = 0.0


class NetworkShield:
    """The expert's braking shield for a network's normalised action, reading what it needs
    from the network's :class:`Featurizer` after it featurized ``obs``: the person (or the
    predicted one the expert coasts beside), the LiDAR tracks; the braking path starts from
    the odometry's twist. One definition for the shipped networks (``LearnedPolicy``) and
    for collection that executes shielded actions (``ExpertLabelWrapper``)."""

    def __init__(self, config: Any, env: Any) -> None:
        from agents.base import ControllerSpec
        from agents.mpc.shield import BrakingShield

        c = ControllerSpec.from_env(env)
        self.shield = BrakingShield(
            config,
            c.require_lidar("the braking shield"),
            c.lidar_max_range_m,
            c.robot_radius_m,
            c.person_radius_m,
            c.ctrl_dt_s,
            c.max_accel_mps2,
            c.max_angular_accel_radps2,
            c.lidar_mount_pose,
            c.max_speed_mps,
            c.max_turn_rate_radps,
        )
        self._u_max = (float(c.max_speed_mps), float(c.max_turn_rate_radps))

    def reset(self) -> None:
        self.shield.reset()

    @property
    def cfg(self) -> Any:
        """The shield's :class:`agents.mpc.shield.ShieldConfig`."""
        return self.shield.cfg

    @property
    def active(self) -> bool:
        """Whether the last call changed the action."""
        return bool(self.shield.active)

    def __call__(
        self, featurizer: Featurizer, obs: dict[str, np.ndarray], action: np.ndarray
    ) -> np.ndarray:
        est = featurizer.tracker.last_estimate
        person = None
        u_h: tuple[float, float] = (0.0, 0.0)
        coast = featurizer.coasting_person
        if est is not None and est.valid:
            person = relative_pose(est.person_pose_odom, est.robot_pose_odom)
            u_h = est.person_velocity
        elif est is not None and coast is not None:  # as the expert: the predicted person
            person = relative_pose(coast[0], est.robot_pose_odom)
            u_h = coast[1]
        v_max, w_max = self._u_max
        a = [x if math.isfinite(x) else 0.0 for x in np.asarray(action).tolist()]
        # The braking path starts from the drive's speed now: the wheel odometry's, not the
        # last command (a network's command can jump where the drive only ramps: from a
        # standstill, full speed asked tick after tick was taken as the speed reached, every
        # slower candidate looked out of reach, and the robot crept into the wall it had
        # stopped at). Without odometry, the last command, as the MPC uses.
        twist = obs.get("odom_twist")
        if twist is not None and np.all(np.isfinite(twist)):
            v0, w0 = float(twist[0]), float(twist[1])
        else:
            prev = featurizer.prev_action
            v0, w0 = float(prev[0]) * v_max, float(prev[1]) * w_max
        origin = featurizer.tracker.scan_origin(float(obs["lidar_age"][0]))
        v, w = self.shield.filter(
            a[0] * v_max, a[1] * w_max, v0, w0,
            obs["lidar_ranges"], person, u_h, featurizer.track_rows, origin,
        )
        if not self.shield.active:
            return action  # passed on as it came
        return np.array([v / v_max, w / w_max], dtype=np.float32)


class LearnedPolicy:
    """A bundle bound to an env: checks the layout, keeps the featurizer's state.

    ``make_base(name, env)`` builds a residual bundle's base policy (``agents.make_policy``
    passes itself; the bundle module does not import the registry back).

    ``shield`` (an :class:`agents.mpc.shield.ShieldConfig`) puts the network behind the
    expert's own braking shield: its command, taken as the robot's, is checked against the
    exact braking path among the LiDAR's returns and the person's predicted walk, and slowed
    (or backed away) when it is not safe. The network imitated a shielded expert; the shield
    holds it to the same rule where its imitation is off.
    """

    def __init__(
        self,
        bundle: PolicyBundle,
        env: Any,
        make_base: Callable[[str, Any], Any] | None = None,
        shield: Any = None,
    ) -> None:
        layout = ObservationLayout.from_config(env.unwrapped.cfg).to_dict()
        b = bundle.feature_spec
        spec = FeatureSpec.for_env(env, b.lidar_sectors, b.formation, b.tracks, b.coasting)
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
        #: The features of the last ``predict`` (None before the first).
        self.last_features: np.ndarray | None = None
        self.shield: NetworkShield | None = None if shield is None else NetworkShield(shield, env)
        #: With a formation block: the side and mode its featurizer's formation decided (the
        #: evaluation judges the formation against them, as for the expert); else None.
        f = self.featurizer.formation
        self.stats: FormationStats | None = None if f is None else FormationStats(f.alpha_home)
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
        self.last_features = None
        if self.shield is not None:
            self.shield.reset()
        if self.stats is not None:
            self.stats = FormationStats(self.featurizer.formation.alpha_home)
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
        # A non-finite output is passed on, not hidden: the deployment runner latches a fault
        # on it (a bundle with non-finite weights is refused at load).
        self.last_features = self.featurizer(observation)
        action = self.bundle.forward(self.last_features).astype(np.float32)
        if self.shield is not None and self.base is None:
            action = self._shielded(observation, action)
        if self.stats is not None:
            f = self.featurizer.formation
            self.stats.alpha_d, self.stats.formation = f.alpha_target, f.supervisor.mode
        if self.base is not None:
            base, _ = self.base.predict(observation)
            action = np.clip(base + self.scale * action, -1.0, 1.0).astype(np.float32)
            observe = getattr(self.base, "observe_action", None)
            if observe is not None:
                observe(action)
        self.featurizer.observe_action(action)
        return action, state

    def _shielded(self, obs: dict[str, np.ndarray], action: np.ndarray) -> np.ndarray:
        """The network's action through the braking shield (see the class docstring)."""
        assert self.shield is not None
        return self.shield(self.featurizer, obs, action)
