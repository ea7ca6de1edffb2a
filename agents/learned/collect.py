"""Expert-labelled data collection over vectorised environments.

Each sub-environment is wrapped in :class:`ExpertLabelWrapper`, which runs the expert (the MPC)
and the learner's :class:`~agents.learned.features.Featurizer` *inside the worker* on every
observation it emits and returns them in ``info["expert_action"]`` and ``info["features"]``:
the main process only runs the learner's network. Every emitted observation is a real state, so
each one gives one labelled row.

Autoreset conventions differ and both are handled:

* gymnasium vector envs (``NEXT_STEP``): after a terminal step, the *next* ``step`` call resets
  that sub-env and ignores its action; its info is the reset's (our wrapper's reset labels it).
* SB3 VecEnvs: the reset happens in the *same* step; the returned observation is the reset one,
  the terminal one is in ``info["terminal_observation"]``, and the reset's info (with our
  labels) is in ``venv.reset_infos``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, cast

import gymnasium as gym
import numpy as np

from accompany_gym.perception import PersonTracker
from agents.formation import LostPersonPredictor
from agents.learned.data import Demonstrations
from agents.learned.features import FeatureSpec, Featurizer
from agents.learned.takeover import TakeoverConfig, TakeoverGate

#: The expert that labels demonstrations when none is named: "mpc" (= mpc-robust; the shipped
#: networks are labelled by "mpc-adaptive", train.dagger's default), whose avoidance (soft constraints in the QP, a braking shield) depends only on the current
#: LiDAR scan and state, so a memoryless network can imitate it. "mpc-bd" (the paper's eqs.
#: 11-13) is cheaper to run but integrates a turn-rate ODE the features do not show: its
#: learners did not avoid obstacles.
DEFAULT_EXPERT = "mpc"


class ExpertLabelWrapper(gym.Wrapper):
    """Adds ``info["expert_action"]`` (2,) and ``info["features"]`` (F,) to every reset/step."""

    def __init__(
        self,
        env: gym.Env,
        expert: str = DEFAULT_EXPERT,
        lidar_sectors: int = 16,
        slim_info: bool = False,
        shield_executed: bool = False,
    ) -> None:
        super().__init__(env)
        # slim_info: return only the labels (and collision/lost flags) in info; merging ~20 info
        # keys across async workers every step costs more than the env step itself.
        self.slim_info = slim_info
        from agents import make_policy

        self.expert = make_policy(expert, env)
        # What the expert's decisions depend on (its formation, tracked obstacles) is in the
        # features too (FeatureSpec.for_expert).
        self.feature_spec = FeatureSpec.for_expert(env, self.expert, lidar_sectors)
        self.featurizer = Featurizer(self.feature_spec)
        # The expert's formation runs on the same perception: the featurizer reads its step.
        formation = getattr(self.expert, "formation", None)
        self.shared_formation = (
            formation is not None
            and self.featurizer.formation is not None
            and formation.cfg == self.featurizer.formation.cfg
        )
        # The expert's perception is the featurizer's (same tracker, same observations): when
        # their settings agree, run it once and let the featurizer read the expert's estimate.
        tracker = getattr(self.expert, "tracker", None)
        self.shared_tracker = False
        if (
            isinstance(tracker, PersonTracker)
            and not getattr(self.expert, "use_privileged", False)
            and tracker.config_key() == self.featurizer.tracker.config_key()
        ):
            self.featurizer.tracker = tracker
            self.shared_tracker = True
        # The person the expert coasts beside while the estimate is lost: its predictor (and
        # LiDAR filter) is the featurizer's too when they agree and the perception is shared;
        # the featurizer's calls on it are then no-ops (the scan already seen, the same last
        # estimate) or pure (the prediction).
        lost = getattr(self.expert, "lost_person", None)
        mine = self.featurizer.lost_person
        self.shared_lost_person = (
            self.shared_tracker
            and isinstance(lost, LostPersonPredictor)
            and mine is not None
            and lost.config_key() == mine.config_key()
        )
        if self.shared_lost_person:
            self.featurizer.lost_person = lost
        # shield_executed: every executed action goes through the braking shield the shipped
        # networks run behind (LearnedPolicy's NetworkShield, ShieldConfig()), so the learner
        # drives during collection as it will when deployed; the labels stay the expert's.
        self.executed_shield: Any = None
        if shield_executed:
            from agents.learned.bundle import NetworkShield
            from agents.mpc.shield import ShieldConfig

            self.executed_shield = NetworkShield(ShieldConfig(), env)
        self._last_obs: dict[str, np.ndarray] | None = None

    def _label(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> dict[str, Any]:
        if self.slim_info:
            info = {k: info[k] for k in ("collision", "person_lost", "is_success") if k in info}
        self._last_obs = obs
        tracker = self.featurizer.tracker
        before = tracker.n_updates
        info["expert_action"] = self.expert.predict(obs)[0].astype(np.float32)
        if not self.shared_tracker:
            info["features"] = self.featurizer(obs)
            return info
        if tracker.n_updates != before + 1 or tracker.last_estimate is None:
            raise RuntimeError(
                "the expert did not update its tracker exactly once this step; build the "
                "wrapper with an expert whose predict() runs its perception once"
            )
        formation = getattr(self.expert, "formation", None) if self.shared_formation else None
        info["features"] = self.featurizer.features(obs, tracker.last_estimate, formation)
        return info

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self.expert.reset()
        self.featurizer.reset()
        if self.executed_shield is not None:
            self.executed_shield.reset()
        return obs, self._label(obs, info)

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        a = np.asarray(action, dtype=np.float32)
        if self.executed_shield is not None and self._last_obs is not None:
            # The featurizer has just featurized _last_obs: the shield reads its state.
            a = np.asarray(self.executed_shield(self.featurizer, self._last_obs, a), np.float32)
            action = a
        self.featurizer.observe_action(a)
        observe = getattr(self.expert, "observe_action", None)
        if observe is not None:
            observe(a)  # the expert's incremental state follows what was really applied
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, float(reward), terminated, truncated, self._label(obs, info)


def make_labelled_env(
    env_id: str,
    expert: str = DEFAULT_EXPERT,
    lidar_sectors: int = 16,
    shield_executed: bool = False,
    **env_kwargs: Any,
) -> Callable[[], gym.Env]:
    def thunk() -> gym.Env:
        import accompany_gym  # noqa: F401  (registers the ids in a fresh worker)

        return ExpertLabelWrapper(
            gym.make(env_id, **env_kwargs),
            expert,
            lidar_sectors,
            slim_info=True,
            shield_executed=shield_executed,
        )

    return thunk


Learner = Callable[[np.ndarray], np.ndarray]  # features (n, F) -> actions (n, 2)


def collect(
    env_ids: list[str],
    n_envs: int,
    n_steps: int,
    seed: int,
    learner: Learner | None = None,
    beta: float = 1.0,
    vectorization: str = "async",
    expert: str = DEFAULT_EXPERT,
    progress: bool = True,
    env_kwargs: dict[str, Any] | None = None,
    action_noise: float = 0.0,
    backend: str = "local",
    address: str | None = None,
    shield_executed: bool = False,
    takeover: TakeoverConfig | None = None,
) -> Demonstrations:
    """Runs ``n_steps`` vector steps and returns every visited state with the expert's label.

    In each episode the expert drives with probability ``beta`` (decided per episode, seeded),
    otherwise the learner. Sub-env ``i`` uses ``env_ids[i % len(env_ids)]``. With
    ``action_noise`` > 0 the *executed* expert action gets Gaussian noise of that std (DART):
    the data then covers the small deviations a learner makes and the expert's recoveries from
    them, while the labels stay the clean expert actions. ``vectorization="pool"`` runs whole
    loops in worker processes instead (see :func:`_collect_pool`; the fastest here), on this
    machine (``backend="local"``) or on a Ray cluster (``backend="ray"``, ``address`` to join
    one): the same rows, bit for bit, either way. With ``shield_executed`` every executed
    action (the learner's, the expert's noisy one) goes through the braking shield the shipped
    networks run behind (:class:`ExpertLabelWrapper`). With ``takeover`` the expert also
    drives the learner's episodes while the person is being lost
    (:mod:`agents.learned.takeover`).
    """
    if backend not in ("local", "ray"):
        raise ValueError(f"backend must be 'local' or 'ray', got {backend!r}")
    if backend == "ray" and vectorization != "pool":
        raise ValueError(
            f"backend='ray' runs whole collection loops as tasks: use vectorization='pool', "
            f"got {vectorization!r}"
        )
    if vectorization == "pool":
        return _collect_pool(
            env_ids,
            n_envs,
            n_steps,
            seed,
            learner,
            beta,
            expert,
            env_kwargs,
            action_noise,
            progress,
            backend,
            address,
            shield_executed,
            takeover,
        )
    venv = make_vector_env(env_ids, n_envs, vectorization, expert, env_kwargs, shield_executed)
    try:
        return collect_from(
            venv, env_ids, n_steps, seed, learner, beta, expert, progress, action_noise,
            shield_executed, takeover,
        )
    finally:
        venv.close()


def make_vector_env(
    env_ids: list[str],
    n_envs: int,
    vectorization: str = "async",
    expert: str = DEFAULT_EXPERT,
    env_kwargs: dict[str, Any] | None = None,
    shield_executed: bool = False,
) -> gym.vector.VectorEnv:
    """A gymnasium vector env of :class:`ExpertLabelWrapper` sub-envs."""
    fns = [
        make_labelled_env(
            env_ids[i % len(env_ids)], expert, shield_executed=shield_executed,
            **(env_kwargs or {}),
        )
        for i in range(n_envs)
    ]
    if vectorization == "async":
        return gym.vector.AsyncVectorEnv(fns)
    if vectorization == "sync":
        return gym.vector.SyncVectorEnv(fns)
    raise ValueError(
        f"vectorization must be 'async' or 'sync' (or 'pool' for collect), got {vectorization!r}"
    )


def _executed_actions(
    labels: np.ndarray,
    feats: np.ndarray,
    expert_drives: np.ndarray,
    rng: np.random.Generator,
    action_noise: float,
    learner: Learner | None,
) -> np.ndarray:
    """What the sub-envs execute (n, 2): the expert's labels with DART noise where the expert
    drives, the learner's actions elsewhere. One definition for both collectors, so they draw
    the same random numbers."""
    actions = labels.copy()
    if action_noise > 0:
        actions = np.clip(
            actions + action_noise * rng.standard_normal(actions.shape), -1, 1
        ).astype(np.float32)
    if learner is not None and not np.all(expert_drives):
        learned = learner(feats)
        actions[~expert_drives] = learned[~expert_drives]
    return actions


class _Rows:
    """The labelled rows of a collection, in the order they are visited."""

    def __init__(self) -> None:
        self.features: list[np.ndarray] = []
        self.actions: list[np.ndarray] = []
        self.episode: list[np.ndarray] = []
        #: Steps the expert drove in the learner's episodes (a takeover).
        self.taken_over = 0

    def add(self, features: np.ndarray, actions: np.ndarray, episode: np.ndarray) -> None:
        self.features.append(features)
        self.actions.append(actions)
        self.episode.append(episode)

    def demonstrations(self, meta: dict[str, Any]) -> Demonstrations:
        if meta.get("takeover") is not None:
            meta = {**meta, "takeover_steps": self.taken_over}
        return Demonstrations(
            np.concatenate(self.features).astype(np.float32, copy=False),
            np.concatenate(self.actions).astype(np.float32, copy=False),
            np.concatenate(self.episode).astype(np.int64),
            meta,
        )


Step = tuple[np.ndarray, np.ndarray, np.ndarray, list[tuple[int, np.ndarray, np.ndarray]]]


class _GymVectorStepper:
    """A gymnasium vector env (next-step autoreset: the step after a terminal one resets that
    sub-env, ignores its action and returns the new episode's first labels)."""

    def __init__(self, venv: gym.vector.VectorEnv) -> None:
        self.venv = venv
        self.n = venv.num_envs
        self._ended = np.zeros(self.n, dtype=bool)

    def reset(self, seed: int) -> tuple[np.ndarray, np.ndarray]:
        _, infos = self.venv.reset(seed=seed)
        return self._labels(infos)

    def step(self, actions: np.ndarray) -> Step:
        _, _, term, trunc, infos = self.venv.step(actions)
        started = self._ended  # sub-envs that ended last step were reset by this one
        self._ended = np.logical_or(term, trunc)
        return (*self._labels(infos), started, [])

    @staticmethod
    def _labels(infos: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        return (
            np.asarray(infos["features"], dtype=np.float32),
            np.asarray(infos["expert_action"], dtype=np.float32),
        )


class _SingleEnvStepper:
    """One env without a vector env around it, with the same next-step autoreset (no per-step
    batching, info merging or copies beyond the two label rows)."""

    n = 1

    def __init__(self, env: gym.Env) -> None:
        self.env = env
        self._ended = False

    def reset(self, seed: int) -> tuple[np.ndarray, np.ndarray]:
        _, info = self.env.reset(seed=seed)
        return self._labels(info)

    def step(self, actions: np.ndarray) -> Step:
        if self._ended:
            _, info = self.env.reset()
            self._ended = False
            return (*self._labels(info), np.ones(1, dtype=bool), [])
        _, _, term, trunc, info = self.env.step(actions[0])
        self._ended = bool(term or trunc)
        return (*self._labels(info), np.zeros(1, dtype=bool), [])

    @staticmethod
    def _labels(info: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        return (
            np.array(info["features"], dtype=np.float32)[None],
            np.array(info["expert_action"], dtype=np.float32)[None],
        )


class _Sb3Stepper:
    """An SB3 VecEnv (same-step autoreset): the returned observation of an ended sub-env is
    already the next episode's first; the terminal one's labels are in that step's info, the
    reset's in ``venv.reset_infos``. The terminal row is returned as an extra row."""

    def __init__(self, venv: Any) -> None:
        self.venv = venv
        self.n = venv.num_envs

    def reset(self, seed: int) -> tuple[np.ndarray, np.ndarray]:
        self.venv.reset()
        return self._labels([dict(ri) for ri in self.venv.reset_infos])

    def step(self, actions: np.ndarray) -> Step:
        _, _, dones, step_infos = self.venv.step(actions)
        infos, extra = [], []
        for i in range(self.n):
            if dones[i]:
                extra.append(
                    (i, step_infos[i]["features"][None], step_infos[i]["expert_action"][None])
                )
                infos.append(self.venv.reset_infos[i])
            else:
                infos.append(step_infos[i])
        return (*self._labels(infos), np.asarray(dones, dtype=bool), extra)

    @staticmethod
    def _labels(infos: list[dict[str, Any]]) -> tuple[np.ndarray, np.ndarray]:
        return (
            np.stack([inf["features"] for inf in infos]),
            np.stack([inf["expert_action"] for inf in infos]),
        )


def _collect_loop(
    stepper: Any,
    n_steps: int,
    seed: int,
    learner: Learner | None,
    beta: float,
    action_noise: float,
    steps: Any = None,
    report: Callable[[int], None] | None = None,
    takeover: TakeoverConfig | None = None,
    spec: FeatureSpec | None = None,
) -> _Rows:
    """The one collection loop: every visited state with the expert's label, the expert
    driving an episode with probability ``beta`` (drawn per episode from the seeded stream),
    DART noise on the executed expert action. With ``takeover`` (and a learner; ``spec`` the
    features' spec) the expert also drives the learner's episodes from where the person is
    being lost until it is back (:class:`~agents.learned.takeover.TakeoverGate`). ``steps``
    iterates ``n_steps`` times (a progress bar); ``report(n)`` is called every 256 steps with
    the steps done since the last call."""
    n = stepper.n
    rng = np.random.default_rng(seed)
    rows = _Rows()
    gate: TakeoverGate | None = None
    if takeover is not None and learner is not None:
        if spec is None:
            raise ValueError("a collection with a takeover needs the features' spec")
        gate = TakeoverGate(takeover, spec, n)
    f, a = stepper.reset(seed)
    episode = np.arange(n)
    next_episode = n
    expert_drives = rng.random(n) < beta
    for k in steps if steps is not None else range(n_steps):
        if report is not None and k and k % 256 == 0:
            report(256)
        rows.add(f, a, episode.copy())
        drives = expert_drives
        if gate is not None:
            taken = gate(f)
            rows.taken_over += int(np.count_nonzero(taken & ~expert_drives))
            drives = expert_drives | taken
        actions = _executed_actions(a, f, drives, rng, action_noise, learner)
        f, a, started, terminal_rows = stepper.step(actions)
        for i, fi, ai in terminal_rows:  # the ended episode's last state (same-step autoreset)
            rows.add(fi, ai, np.array([episode[i]]))
        for i in np.flatnonzero(started):
            episode[i] = next_episode
            next_episode += 1
            expert_drives[i] = rng.random() < beta
        if gate is not None and np.any(started):
            gate.reset(started)
    if report is not None and n_steps:
        report(n_steps - 256 * ((n_steps - 1) // 256))
    return rows


def collect_from(
    venv: gym.vector.VectorEnv,
    env_ids: list[str],
    n_steps: int,
    seed: int,
    learner: Learner | None = None,
    beta: float = 1.0,
    expert: str = DEFAULT_EXPERT,
    progress: bool = True,
    action_noise: float = 0.0,
    shield_executed: bool = False,
    takeover: TakeoverConfig | None = None,
) -> Demonstrations:
    """The collection loop of :func:`collect` on an existing gymnasium vector env (reset with
    ``seed``); ``shield_executed`` only says, in the rows' meta, how ``venv`` was built."""
    steps: Any = range(n_steps)
    if progress:
        try:
            from tqdm import tqdm

            steps = tqdm(steps, desc=f"collect (beta={beta:.2f})", unit="step", leave=False)
        except ImportError:  # pragma: no cover
            pass
    # The sub-envs' ExpertLabelWrapper features (Sync/AsyncVectorEnv.get_attr).
    spec = cast(Any, venv).get_attr("feature_spec")[0] if takeover is not None else None
    rows = _collect_loop(
        _GymVectorStepper(venv), n_steps, seed, learner, beta, action_noise, steps,
        takeover=takeover, spec=spec,
    )
    return rows.demonstrations(
        {
            "env_ids": env_ids,
            "expert": expert,
            "seed": seed,
            "beta": beta,
            "n_envs": venv.num_envs,
            "action_noise": action_noise,
            "shield_executed": shield_executed,
            "takeover": _takeover_meta(takeover),
        }
    )


def collect_sb3(venv: Any, n_steps: int, seed: int = 0) -> Demonstrations:
    """The same from an SB3 VecEnv of ExpertLabelWrapper envs (same-step autoreset), the
    expert driving."""
    rows = _collect_loop(_Sb3Stepper(venv), n_steps, seed, None, 1.0, 0.0)
    return rows.demonstrations({"collector": "sb3"})


def collect_single(
    env_id: str,
    n_steps: int,
    seed: int,
    learner: Learner | None = None,
    beta: float = 1.0,
    expert: str = DEFAULT_EXPERT,
    env_kwargs: dict[str, Any] | None = None,
    action_noise: float = 0.0,
    report: Callable[[int], None] | None = None,
    shield_executed: bool = False,
    takeover: TakeoverConfig | None = None,
) -> Demonstrations:
    """:func:`collect_from` on one env without a vector env around it: the same rows, bit for
    bit, as a one-env ``SyncVectorEnv`` (the same loop; the reset step after an episode's end
    is one iteration here too). ``report(n)`` is called every 256 steps with the steps done
    since the last call (progress bars across processes)."""
    env = make_labelled_env(env_id, expert, shield_executed=shield_executed, **(env_kwargs or {}))()
    t0 = time.perf_counter()
    try:
        rows = _collect_loop(
            _SingleEnvStepper(env), n_steps, seed, learner, beta, action_noise, report=report,
            takeover=takeover, spec=env.get_wrapper_attr("feature_spec"),
        )
    finally:
        env.close()
    return rows.demonstrations(
        {
            "env_ids": [env_id],
            "expert": expert,
            "seed": seed,
            "beta": beta,
            "n_envs": 1,
            "action_noise": action_noise,
            "shield_executed": shield_executed,
            "takeover": _takeover_meta(takeover),
            "loop_s": time.perf_counter() - t0,  # reset + loop, not the env's construction
        }
    )


def _parts(
    env_ids: list[str],
    n_envs: int,
    n_steps: int,
    seed: int,
    beta: float,
    expert: str,
    env_kwargs: dict[str, Any] | None,
    action_noise: float,
    shield_executed: bool = False,
    takeover: TakeoverConfig | None = None,
) -> list[tuple]:
    """The collection parts: part ``i`` runs ``env_ids[i % len]`` from seed ``seed + 7919 i``
    (one definition for both backends, so they collect the same rows)."""
    return [
        (env_ids[i % len(env_ids)], n_steps, seed + 7919 * i, beta, expert, env_kwargs,
         action_noise, shield_executed, takeover)
        for i in range(n_envs)
    ]


def _task_worker(part: tuple, learner: Learner | None, queue: Any = None) -> Demonstrations:
    """One part's loop; the learner comes once per worker (``shared``), progress to ``queue``."""
    env_id, n_steps, seed, beta, expert, env_kwargs, action_noise, shield_executed, takeover = part
    report = None if queue is None else queue.put
    return collect_single(
        env_id, n_steps, seed, learner, beta, expert, env_kwargs, action_noise, report,
        shield_executed, takeover,
    )


def _collect_pool(
    env_ids: list[str],
    n_envs: int,
    n_steps: int,
    seed: int,
    learner: Learner | None,
    beta: float,
    expert: str,
    env_kwargs: dict[str, Any] | None,
    action_noise: float,
    progress: bool = False,
    backend: str = "local",
    address: str | None = None,
    shield_executed: bool = False,
    takeover: TakeoverConfig | None = None,
) -> Demonstrations:
    """Each worker process runs its own env, expert and learner for ``n_steps``: no per-step
    inter-process traffic (gymnasium's AsyncVectorEnv spends more time merging infos and
    passing messages than this env takes to step). The learner must pickle (a PolicyBundle's
    ``forward`` does). With ``progress`` the workers report every 256 steps to a bar here.

    Part ``i`` runs ``env_ids[i % len]`` from seed ``seed + 7919 i``; on Ray each part is a
    task (``n_envs`` of them, on as many workers as the cluster has), the learner sent once
    per worker: the parts, and so the rows, are the same as here."""
    tasks = _parts(
        env_ids, n_envs, n_steps, seed, beta, expert, env_kwargs, action_noise, shield_executed,
        takeover,
    )
    if backend == "ray":
        from accompany_gym.backends import map_jobs

        parts = map_jobs(_task_worker, tasks, "ray", n_envs, address, progress, shared=learner)
        return _merge_parts(
            parts, env_ids, expert, seed, beta, n_envs, action_noise, shield_executed, takeover
        )
    import multiprocessing
    import queue as queue_mod
    from concurrent.futures import ProcessPoolExecutor

    bar: Any = None
    manager: Any = None
    counts: Any = None
    if progress:
        try:
            from tqdm import tqdm

            manager = multiprocessing.Manager()
            counts = manager.Queue()
            bar = tqdm(total=n_steps * n_envs, desc=f"collect (beta={beta:.2f})", unit="step")
        except ImportError:  # pragma: no cover
            bar = None

    try:
        with ProcessPoolExecutor(max_workers=n_envs) as pool:
            futures = [pool.submit(_task_worker, part, learner, counts) for part in tasks]
            while bar is not None and not all(f.done() for f in futures):
                try:
                    bar.update(counts.get(timeout=0.2))
                except queue_mod.Empty:
                    pass
            parts = [f.result() for f in futures]
        if bar is not None:
            while True:  # the last reports
                try:
                    bar.update(counts.get_nowait())
                except queue_mod.Empty:
                    break
    finally:
        if bar is not None:
            bar.close()
        if manager is not None:
            manager.shutdown()
    return _merge_parts(
        parts, env_ids, expert, seed, beta, n_envs, action_noise, shield_executed, takeover
    )


def _merge_parts(
    parts: list[Demonstrations],
    env_ids: list[str],
    expert: str,
    seed: int,
    beta: float,
    n_envs: int,
    action_noise: float,
    shield_executed: bool = False,
    takeover: TakeoverConfig | None = None,
) -> Demonstrations:
    out = parts[0]
    for part in parts[1:]:
        out = out.concat(part)
    meta = {
        "env_ids": env_ids,
        "expert": expert,
        "seed": seed,
        "beta": beta,
        "n_envs": n_envs,
        "action_noise": action_noise,
        "shield_executed": shield_executed,
        "vectorization": "pool",
        "worker_loop_s": [float(p.meta.get("loop_s", float("nan"))) for p in parts],
        "takeover": _takeover_meta(takeover),
    }
    if takeover is not None:
        meta["takeover_steps"] = sum(int(p.meta.get("takeover_steps", 0)) for p in parts)
    return Demonstrations(out.features, out.actions, out.episode, meta)


def _takeover_meta(takeover: TakeoverConfig | None) -> dict[str, Any] | None:
    return None if takeover is None else takeover.to_dict()
