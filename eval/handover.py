"""Whether a learner's lost people were lost causes: each episode where the learner loses the
person is replayed with the expert taking the robot over some seconds before the loss.

Run:  python -m eval.handover [--policy dagger] [--expert mpc-adaptive] [--env SideBySide-v0]
                              [--seeds 30] [--first-seed 1000] [--before-s 1 3 6]
                              [--markdown docs/results.md]

Each episode first runs with ``--policy`` driving while ``--expert`` runs beside it on the same
observations and is told the actions applied (as in DAgger's rounds). Where the person is lost
at ``t``, the same seed is replayed, and from ``t - b`` on (each ``b`` of ``--before-s``) the
expert's own commands drive (it is no longer told anything: its state is its own). The table
counts, for each ``b``, the episodes in which the person is still lost.
"""

from __future__ import annotations

import argparse
from typing import Any

import gymnasium as gym

import accompany_gym  # noqa: F401
from accompany_gym.backends import add_arguments, map_jobs
from agents import make_policy
from eval.common import cli


def replay(
    env_id: str, policy: str, expert: str, seed: int, handover_s: float | None = None
) -> dict[str, Any]:
    """One episode of ``policy`` with ``expert`` beside it, the expert driving from
    ``handover_s`` on (None: never). Returns the end time, whether the person was lost and
    what was hit (None: nothing)."""
    env = gym.make(env_id)
    learner: Any = make_policy(policy, env)
    shadow: Any = make_policy(expert, env)
    obs, info = env.reset(seed=seed)
    learner.reset(seed)
    shadow.reset(seed)
    t_s = 0.0
    while True:
        a_expert, _ = shadow.predict(obs)
        if handover_s is not None and t_s >= handover_s:
            action = a_expert
        else:
            action, _ = learner.predict(obs)
            observe = getattr(shadow, "observe_action", None)
            if observe is not None:
                observe(action)
        obs, _, terminated, truncated, info = env.step(action)
        t_s = float(info["t_s"])
        if terminated or truncated:
            break
    env.close()
    return {"t_s": t_s, "lost": bool(info["person_lost"]), "hit": info.get("collision_with")}


def episode(job: tuple[str, str, str, int, tuple[float, ...]]) -> dict[str, Any]:
    """The learner's episode, and where it lost the person, its replays."""
    env_id, policy, expert, seed, before_s = job
    first = replay(env_id, policy, expert, seed)
    out: dict[str, Any] = {"seed": seed, **first, "replays": {}}
    if first["lost"]:
        for b in before_s:
            out["replays"][b] = replay(env_id, policy, expert, seed, max(0.0, first["t_s"] - b))
    return out


def main(argv: list[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", default="dagger", help="the learner (a name or a bundle path)")
    p.add_argument("--expert", default="mpc-adaptive", help="the policy that takes over")
    p.add_argument("--env", default="SideBySide-v0")
    p.add_argument("--seeds", type=int, default=30)
    p.add_argument("--first-seed", type=int, default=1000)
    p.add_argument("--before-s", type=float, nargs="+", default=[1.0, 3.0, 6.0])
    p.add_argument("--workers", type=int, default=2)
    add_arguments(p)
    a = p.parse_args(argv)
    if a.seeds < 1 or any(not b > 0 for b in a.before_s):
        p.error("--seeds must be >= 1 and every --before-s > 0 [s]")
    seeds = list(range(a.first_seed, a.first_seed + a.seeds))
    before = tuple(a.before_s)
    jobs = [(a.env, a.policy, a.expert, s, before) for s in seeds]
    results = map_jobs(episode, jobs, a.backend, a.workers, a.address)
    lost = [r for r in results if r["lost"]]
    print(
        f"### `{a.policy}`'s people lost, replayed with `{a.expert}` taking over: {a.env}, "
        f"seeds {seeds[0]}..{seeds[-1]}\n"
    )
    print(f"The learner loses the person in {len(lost)} of {len(seeds)} episodes.\n")
    print("| expert takes over before the loss [s] | still lost | ended in a contact instead |")
    print("| --- | --- | --- |")
    for b in before:
        still = sum(r["replays"][b]["lost"] for r in lost)
        hits = sum(r["replays"][b]["hit"] is not None for r in lost)
        print(f"| {b:g} | {still} of {len(lost)} | {hits} |")
    return {"episodes": results}


if __name__ == "__main__":
    cli(main, "eval.handover")
