"""Policies in the real-world scenes: crowds, crossing, head-on and same-way traffic, a
corridor, a doorway, a blind corner, a room entrance, replayed real crowds. Outcomes and social
metrics over seeded episodes (the baseline the next expert must beat).

Run:  python -m eval.scenes                          (scripted, mpc, pid; 10 seeds each)
      python -m eval.scenes --policies mpc dagger --seeds 20 --markdown docs/results.md
      python -m eval.scenes --companion ...      (the person waits for the robot)
      python -m eval.scenes --invisible-robot ... (the simulated crowd does not avoid the robot)
      python -m eval.scenes --env-kwargs '{"robot": {"max_speed_mps": 2.0}}' ...
                                                 (any gym.make overrides, on every scene)

Two tables per run (:mod:`accompany_gym.metrics` defines every figure):

* outcomes, in CrowdNav's classes (success, collision with what, person lost, timeout), with
  the collisions split by who moved into whom (robot / other); success is the env's rule
  judged against the side the controller chose (``eval.common.outcome``; for a controller
  with a fixed side, the env's own ``is_success``);
* social and formation figures: the smallest distance to a bystander, the share of steps with
  a bystander inside the robot's intimate (0.45 m) and personal (1.2 m) space, intimate-space
  entries charged to the robot / to the bystander, bystanders cutting between the robot and
  the person, where the formation fits and the in-formation share there, the Repiso-style
  formation score, and the median time to rejoin after a narrow place.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from accompany_gym.backends import add_arguments, map_jobs
from accompany_gym.config_base import merge_mappings
from eval.common import Episode, cli, fmt, outcome, rollout

SCENES = (
    "SideBySideCrowd-v0",
    "SideBySideCrossing-v0",
    "SideBySideFrontal-v0",
    "SideBySideOvertaking-v0",
    "SideBySideCorridor-v0",
    "SideBySideDoorway-v0",
    "SideBySideCorner-v0",
    "SideBySideRoomEntrance-v0",
    "SideBySideCrowdReplay-v0",
)
OUTCOMES = (
    "success",
    "collision:obstacle",
    "collision:bystander",
    "collision:person",
    "person_lost",
    "timeout",
)


def _run(job: tuple[Any, ...]) -> Episode:
    """One episode: ``(env, policy, seed, companion, invisible[, overrides])``."""
    env, policy, seed = job[:3]
    return rollout(env, policy, seed, _env_kwargs(env, *job[3:]))


def _env_kwargs(
    env: str, companion: bool, invisible: bool, overrides: dict[str, Any] | None = None
) -> dict[str, Any] | None:
    """The ``gym.make`` overrides of one scene: the flags', then ``--env-kwargs`` merged over
    them (nested mappings merge, other values replace)."""
    # The replayed crowd draws its walk among the recording's tracks: one per seed.
    kwargs: dict[str, Any] = {"random_track": True} if "Replay" in env else {}
    if companion:  # the person waits for a robot that falls behind (PersonConfig.companion)
        kwargs["person"] = {"companion": True}
    if invisible:  # the stress row: bystanders walk as if the robot were not there
        kwargs["crowd"] = {"see_robot": False}
    return merge_mappings(kwargs, overrides or {}) or None


def _parse_env_kwargs(text: str | None) -> dict[str, Any]:
    """``--env-kwargs``: a JSON object, or a ValueError that says what was wrong."""
    if text is None:
        return {}
    try:
        value = json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(
            f"--env-kwargs must be a JSON object, e.g. '{{\"robot\": {{\"max_speed_mps\": 2.0}}}}'; "
            f"{text!r} is not JSON ({e.msg} at character {e.pos})"
        ) from None
    if not isinstance(value, dict):
        raise ValueError(
            f"--env-kwargs must be a JSON object of gym.make overrides, got {type(value).__name__}: {text!r}"
        )
    return value


def _refused_overrides(
    scenes: list[str], companion: bool, invisible: bool, overrides: dict[str, Any]
) -> str | None:
    """Each scene built once with its overrides: the first config error, or None (so a typo
    stops the run before any episode, not in every worker)."""
    import gymnasium as gym

    from accompany_gym.config_base import ConfigError

    for env_id in scenes:
        try:
            gym.make(env_id, **(_env_kwargs(env_id, companion, invisible, overrides) or {})).close()
        except (ConfigError, TypeError) as e:
            return f"{env_id}: {e}"
    return None


def _without_a_simulated_crowd(scenes: list[str]) -> list[str]:
    """The scenes whose bystanders could not see the robot anyway: none at all, or a replayed
    recording (its walkers never react)."""
    import gymnasium as gym

    out = []
    for env_id in scenes:
        env = gym.make(env_id)
        crowd = env.unwrapped.cfg.crowd
        env.close()
        if not crowd.count or crowd.replay:
            out.append(env_id)
    return out


def _nanmedian(values: list[float]) -> float:
    finite = [v for v in values if v == v]
    return float(np.median(finite)) if finite else float("nan")


def main(argv: list[str] | None = None) -> dict[str, dict[str, float]]:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument(
        "--policies",
        nargs="+",
        default=["scripted", "mpc", "pid"],
        help="agents.make_policy names or bundle paths (default %(default)s)",
    )
    p.add_argument(
        "--scenes", nargs="+", default=list(SCENES), help="env ids (default: every scene)"
    )
    p.add_argument(
        "--seeds", type=int, default=10, help="episodes per policy and scene (default 10)"
    )
    p.add_argument(
        "--first-seed",
        type=int,
        default=100,
        help="seeds first-seed .. first-seed+seeds-1 (default 100)",
    )
    p.add_argument(
        "--companion",
        action="store_true",
        help="the companion person: waits for a robot that falls behind, steps round it",
    )
    p.add_argument(
        "--invisible-robot",
        action="store_true",
        help="the simulated crowd does not see the robot (a stress row; crowd scenes only)",
    )
    p.add_argument(
        "--env-kwargs",
        default=None,
        metavar="JSON",
        help="gym.make overrides for every scene, merged over the flags' "
        "(e.g. '{\"robot\": {\"max_speed_mps\": 2.0}}')",
    )
    p.add_argument("--workers", type=int, default=2, help="local processes (default 2)")
    p.add_argument(
        "--json",
        type=Path,
        default=None,
        metavar="FILE",
        help="also write every row's figures (unrounded) and the run's conditions here, "
        "for python -m eval.bars",
    )
    add_arguments(p)
    a = p.parse_args(argv)
    if a.seeds < 1:
        p.error(f"--seeds must be >= 1, got {a.seeds}")
    if a.json is not None and not a.json.parent.is_dir():  # before the run, not after it
        p.error(f"--json {a.json}: no folder {a.json.parent}; create it or give another path")
    try:
        overrides = _parse_env_kwargs(a.env_kwargs)
    except ValueError as e:
        p.error(str(e))
    if a.invisible_robot:
        idle = _without_a_simulated_crowd(a.scenes)
        if idle:
            p.error(
                f"--invisible-robot changes nothing in {', '.join(idle)}: no simulated crowd "
                "(none, or a replayed recording). Give crowd scenes only, e.g. "
                "SideBySideCrowd-v0 SideBySideCrossing-v0 SideBySideFrontal-v0 SideBySideOvertaking-v0"
            )
    seeds = list(range(a.first_seed, a.first_seed + a.seeds))
    jobs: list[tuple[Any, ...]] = [
        (env, pol, s, a.companion, a.invisible_robot, overrides)
        for env in a.scenes
        for pol in a.policies
        for s in seeds
    ]
    if overrides:
        refused = _refused_overrides(a.scenes, a.companion, a.invisible_robot, overrides)
        if refused:
            p.error(f"--env-kwargs refused: {refused}")
    eps = map_jobs(_run, jobs, a.backend, a.workers, a.address)
    out: dict[str, dict[str, float]] = {}
    rows_outcome, rows_social = [], []
    k = 0
    for env in a.scenes:
        for pol in a.policies:
            group = eps[k : k + len(seeds)]
            k += len(seeds)
            counts = Counter(outcome(e) for e in group)
            m = {key: float(np.mean([e.metrics[key] for e in group])) for key in group[0].metrics}
            m["min_bystander_distance_m"] = float(
                np.min([e.metrics["min_bystander_distance_m"] for e in group])
            )
            for key in (
                "collisions_robot_caused",
                "collisions_other_caused",
                "intimate_entries_robot",
                "intimate_entries_bystander",
                "cut_throughs",
            ):
                m[key] = float(np.sum([e.metrics[key] for e in group]))
            m["rejoin_time_s"] = _nanmedian([e.metrics["rejoin_time_s"] for e in group])
            m["formation_score"] = _nanmedian([e.metrics["formation_score"] for e in group])
            m.update({f"n_{o}": float(counts[o]) for o in OUTCOMES})
            out[f"{env}/{pol}"] = m
            n = len(group)
            rows_outcome.append(
                f"| {env} | {pol} | {counts['success']}/{n} | "
                f"{counts['collision:obstacle']} / {counts['collision:bystander']} / "
                f"{counts['collision:person']} | {int(m['collisions_robot_caused'])} / "
                f"{int(m['collisions_other_caused'])} | {counts['person_lost']} | {counts['timeout']} |"
            )
            rows_social.append(
                f"| {env} | {pol} | {fmt(m['min_bystander_distance_m'], 2)} | "
                f"{fmt(100 * m['intimate_fraction'], 1)} % | {fmt(100 * m['personal_fraction'], 1)} % | "
                f"{int(m['intimate_entries_robot'])} / {int(m['intimate_entries_bystander'])} | "
                f"{int(m['cut_throughs'])} | {fmt(100 * m['fits_fraction'], 0)} % | "
                f"{fmt(100 * m['in_formation_where_fits'], 0)} % | {fmt(m['formation_score'], 2)} | "
                f"{fmt(m['rejoin_time_s'], 1)} |"
            )
    who = ", the companion person" if a.companion else ""
    who += ", the robot invisible to the crowd" if a.invisible_robot else ""
    who += f", overrides {json.dumps(overrides)}" if overrides else ""
    print(f"\n### Outcomes: seeds {seeds[0]}..{seeds[-1]}, default noisy sensors{who}\n")
    print(
        "| scene | policy | success | collision obstacle / bystander / person | "
        "collisions caused by robot / other | person lost | timeout |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- |")
    print("\n".join(rows_outcome))
    print(f"\n### Social and formation figures: seeds {seeds[0]}..{seeds[-1]}\n")
    print(
        "| scene | policy | min bystander distance [m] | intimate | personal | "
        "intimate entries robot / bystander | cut-throughs | formation fits | "
        "in formation where it fits | formation score (median) | rejoin [s] (median) |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    print("\n".join(rows_social))
    if a.json is not None:
        a.json.write_text(
            json.dumps(
                {
                    "seeds": seeds,
                    "companion": a.companion,
                    "invisible_robot": a.invisible_robot,
                    "overrides": overrides,
                    "rows": out,
                },
                indent=1,
            )
        )
    return out


if __name__ == "__main__":
    cli(main, "eval.scenes")
