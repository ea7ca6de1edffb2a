"""The LiDAR multi-target tracker (agents.tracking) against the env's ground truth.

Run:  python -m eval.tracking [--seeds 3] [--markdown docs/controllers.md]

For each crowd scene (bodies, and legs at scan height with leg pairing), a robot driven by the
scripted pursuit, default noisy LiDAR at 10 Hz, the tracker fed the true robot pose (so the
figures are the tracker's, not the odometry's): per scan, each bystander within 8 m is matched
to the nearest confirmed track within 0.5 m (one track per bystander); each scene as bodies
and as legs, with the tracker's defaults, with one dropped beam bridged
(``TrackerConfig.bridge_missing_beams=1``) and with two motion models (IMM); and
``SideBySide-v0``, whose targets are its shuttling obstacles. Figures: the velocity
error of matched tracks with at least 5 updates (RMS and 90th percentile; and within 1 s after
the target turned round: its velocity against the one a step before below zero), identity
switches per target-minute matched, false tracks per minute (confirmed tracks more than 0.4 m from
every disc, wall and box of the world, for 3 scans or more), and the share of bystander-scans matched.
"""

from __future__ import annotations

import argparse
import math
from typing import Any

import gymnasium as gym
import numpy as np

import accompany_gym  # noqa: F401
from accompany_gym.sensors.lidar import beam_angles
from agents import make_policy
from agents.tracking import MultiTargetTracker, TrackerConfig
from eval.common import cli, fmt

SCENES = ("SideBySideCrowd-v0", "SideBySideCrossing-v0", "SideBySideFrontal-v0")


def evaluate(
    env_id: str, seed: int, legs: bool = False, steps: int = 900, bridge: int = 0,
    tracker: dict[str, Any] | None = None,
) -> dict[str, float]:
    """One episode's figures (module docstring); ``tracker``: more ``TrackerConfig`` fields.
    The targets are the bystanders, or in a scene without any its moving obstacles."""
    env = gym.make(env_id, rho_lost_m=100.0, **({"crowd": {"legs": True}} if legs else {}))
    u: Any = env.unwrapped
    obs, _ = env.reset(seed=seed)
    policy = make_policy("scripted", env)
    policy.reset(seed)
    cfg = u.cfg
    trk = MultiTargetTracker(
        beam_angles(cfg.lidar), cfg.lidar.max_range_m,
        TrackerConfig(pair_legs=legs, bridge_missing_beams=bridge, **(tracker or {})),
        cfg.lidar.mount_pose_robot,
    )
    last_t = None
    verr: list[float] = []
    turned: list[float] = []  # the velocity errors within 1 s after a target turned round
    last_v: dict[int, tuple[float, float]] = {}
    turned_at: dict[int, float] = {}
    switches = matched = seen = scans = 0
    owner: dict[int, int] = {}
    false_run: dict[int, int] = {}
    for _ in range(steps):
        obs, _, term, trunc, _ = env.step(policy.predict(obs)[0])
        scan, t_scan = u.lidar.read(u.t)
        if t_scan == last_t:
            continue
        last_t = t_scan
        scans += 1
        pose = u.world.robot_pose()
        p = u.world.person
        c, s = math.cos(pose[2]), math.sin(pose[2])
        dx, dy = p.x - pose[0], p.y - pose[1]
        tracks = trk.update(t_scan, obs["lidar_ranges"], pose, (c * dx + s * dy, -s * dx + c * dy))
        if scans < 10:  # the tracker's warm-up
            continue
        targets = getattr(u, "_bystanders", np.zeros(0, dtype=int))
        if len(targets) == 0:
            targets = np.flatnonzero(u.world.obstacles.moving)
        by = u.world.obstacles.centres[targets]
        vb = u._circle_velocities(targets)
        for b in range(len(by)):
            v_now = (float(vb[b, 0]), float(vb[b, 1]))
            if math.hypot(*v_now) > 3.0:  # a bystander put back at the crowd's edge
                last_v.pop(b, None)
                continue
            prev = last_v.get(b)
            if prev is not None and prev[0] * v_now[0] + prev[1] * v_now[1] < 0.0:
                turned_at[b] = t_scan
            if math.hypot(*v_now) > 0.05:
                last_v[b] = v_now
        used: set[int] = set()
        for b in range(len(by)):
            if math.hypot(by[b, 0] - pose[0], by[b, 1] - pose[1]) > 8.0:
                continue
            seen += 1
            best, best_d = None, 0.5
            for t in tracks:
                d = math.hypot(t.x[0] - by[b, 0], t.x[1] - by[b, 1])
                if t.id not in used and d < best_d:
                    best, best_d = t, d
            if best is None:
                continue
            used.add(best.id)
            matched += 1
            if best.hits >= 5:
                verr.append(math.hypot(best.x[2] - vb[b, 0], best.x[3] - vb[b, 1]))
                if t_scan - turned_at.get(b, -math.inf) <= 1.0:
                    turned.append(verr[-1])
            if b in owner and owner[b] != best.id:
                switches += 1
            owner[b] = best.id
        world_obstacles = u.world.obstacles
        for t in tracks:
            if t.id in used:
                continue
            tx, ty = float(t.x[0]), float(t.x[1])
            # Near a disc, wall or box of the world (its own surface distance), or the person.
            if world_obstacles.min_distance(tx, ty, 0.0) <= 0.4:
                continue
            if math.hypot(p.x - tx, p.y - ty) - cfg.person.radius_m <= 0.4:
                continue
            false_run[t.id] = false_run.get(t.id, 0) + 1
        if term or trunc:
            break
    minutes = max(scans - 10, 1) * (1.0 / cfg.lidar.rate_hz) / 60.0
    matched_minutes = matched * (1.0 / cfg.lidar.rate_hz) / 60.0
    v = np.array(verr) if verr else np.array([math.nan])
    vt = np.array(turned) if turned else np.array([math.nan])
    return {
        "scans": float(scans),
        "vel_rmse_mps": float(np.sqrt(np.mean(v**2))),
        "turned_rmse_mps": float(np.sqrt(np.mean(vt**2))),
        "turned_scans": float(len(turned)),
        "vel_p90_mps": float(np.percentile(v, 90)),
        "switches_per_min": switches / max(matched_minutes, 1e-9),
        "false_per_min": sum(1 for n in false_run.values() if n >= 3) / minutes,
        "matched_fraction": matched / max(seen, 1),
    }


#: The two-model tracker (``TrackerConfig.manoeuvre_accel_std_mps2``) as measured here.
IMM = {"manoeuvre_accel_std_mps2": 6.0}
#: Scenes whose targets are shuttling obstacles (no bystanders, so no legs).
MOVER_SCENES = ("SideBySide-v0",)


def main(argv: list[str] | None = None) -> dict[str, dict[str, float]]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--mover-seeds", type=int, default=40,
                   help="seeds of the scenes with shuttling obstacles (their turns are rare)")
    p.add_argument("--scenes", nargs="+", default=[*SCENES, *MOVER_SCENES])
    a = p.parse_args(argv)
    if a.seeds < 1 or a.mover_seeds < 1:
        p.error("--seeds and --mover-seeds must be >= 1")
    out: dict[str, dict[str, float]] = {}
    print(
        f"\n### Tracker against ground truth: seeds 1..{a.seeds} (shuttling obstacles: "
        f"1..{a.mover_seeds}), 30 s each, default noisy LiDAR\n"
    )
    print(
        "| scene | seen as | velocity error RMS / p90 [m/s] | within 1 s of a turn, RMS [m/s] | "
        "identity switches per target-minute | false tracks per minute | target-scans matched |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- |")
    variants: tuple[tuple[str, bool, int, dict[str, Any] | None], ...] = (
        ("bodies", False, 0, None),
        ("two legs (paired)", True, 0, None),
        ("bodies, a dropped beam bridged", False, 1, None),
        ("two legs, a dropped beam bridged", True, 1, None),
        ("bodies, two motion models (IMM)", False, 0, IMM),
    )
    for env_id in a.scenes:
        movers = env_id in MOVER_SCENES
        seeds = range(1, (a.mover_seeds if movers else a.seeds) + 1)
        for label, legs, bridge, tracker in variants:
            if movers and legs:
                continue
            runs = [evaluate(env_id, seed, legs, bridge=bridge, tracker=tracker) for seed in seeds]
            m = {k: float(np.nanmean([r[k] for r in runs])) for k in runs[0]}
            key = ("legs" if legs else "bodies") + ("+bridge" if bridge else "")
            key += "+imm" if tracker else ""
            out[f"{env_id}/{key}"] = m
            label = label.replace("bodies", "shuttling discs") if movers else label
            print(
                f"| {env_id} | {label} | "
                f"{fmt(m['vel_rmse_mps'], 2)} / {fmt(m['vel_p90_mps'], 2)} | "
                f"{fmt(m['turned_rmse_mps'], 2)} | "
                f"{fmt(m['switches_per_min'], 2)} | {fmt(m['false_per_min'], 1)} | "
                f"{fmt(100 * m['matched_fraction'], 0)} % |"
            )
    return out


if __name__ == "__main__":
    cli(main, "eval.tracking")
