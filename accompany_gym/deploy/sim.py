"""A simulated episode as the robot's drivers would publish it: the ``record-sim`` tool.

:func:`record_sim` runs a policy in an env and writes what the sensors delivered at each
control tick (and the commands) into a ROS 2 bag (:mod:`accompany_gym.deploy.bag`). It also
returns the observations and commands of the episode, so a test can check that replaying the
bag through the deployment pipeline reproduces them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from accompany_gym.deploy.bag import BagWriter, TopicConfig, env_config_json
from accompany_gym.geometry import relative_pose
from accompany_gym.policy import Policy
from accompany_gym.sensors.emtm import STATUS_NAMES


@dataclass
class SimRecord:
    """What the episode looked like in the simulator, tick by tick."""

    times_s: list[float] = field(default_factory=list)
    observations: list[dict[str, np.ndarray]] = field(default_factory=list)
    commands: list[tuple[float, float]] = field(default_factory=list)
    infos: list[dict[str, Any]] = field(default_factory=list)


def record_sim(
    env: Any,
    policy: Policy,
    out: str | Path,
    seed: int = 0,
    max_steps: int | None = None,
    topics: TopicConfig | None = None,
    env_id: str = "",
) -> SimRecord:
    """Runs one episode of ``env`` with ``policy`` and writes it as a ROS 2 bag at ``out``.

    The policy's normalised action becomes the ``cmd_vel`` in SI units (the env's scaling).
    """
    base = env.unwrapped
    cfg = base.cfg
    if cfg.observation != "sensors":
        raise ValueError("record-sim needs an env with observation='sensors'")
    rec = SimRecord()
    lid = cfg.lidar
    tx = cfg.emtm.transmitter_pose_robot
    writer = BagWriter(
        out,
        topics,
        custom={"env_id": env_id, "env_config": env_config_json(cfg), "seed": str(seed)},
    )
    pending: list[tuple[str, float, Any]] = []
    try:
        obs, info = env.reset(seed=seed)
        # The readings visible at reset (warm start) and, from now on, every released one.
        pending.append(("emtm", base.emtm.clock.latest_t, base.emtm.clock.latest))
        pending.append(("scan", base.lidar.clock.latest_t, base.lidar.clock.latest))
        base.emtm.clock.listener = lambda ts, r: pending.append(("emtm", ts, r))
        base.lidar.clock.listener = lambda ts, r: pending.append(("scan", ts, r))
        policy.reset(seed)
        v_max, w_max = cfg.robot.max_speed_mps, cfg.robot.max_turn_rate_radps
        k = 0
        while True:
            t = base.t
            for kind, ts, r in pending:
                if kind == "emtm":
                    pose = None if not r.valid else relative_pose((r.x_m, r.y_m, r.yaw_rad), tx)
                    writer.emtm(t, ts, pose, STATUS_NAMES[r.status], r.quality)
                else:
                    writer.scan(
                        t,
                        ts,
                        r.ranges,
                        lid.angle_min_rad,
                        lid.fov_rad / lid.num_beams,
                        lid.min_range_m,
                        lid.max_range_m,
                        1.0 / lid.rate_hz,
                    )
            pending.clear()
            writer.odom(t, float(base._odom[0]), float(base._odom[1]))
            action, _ = policy.predict(obs, None, np.array([k == 0]), deterministic=True)
            a = np.clip(np.asarray(action, np.float64).reshape(2), -1.0, 1.0)
            cmd = (float(a[0]) * v_max, float(a[1]) * w_max)
            writer.cmd_vel(t, *cmd)
            rec.times_s.append(t)
            rec.observations.append(obs)
            rec.commands.append(cmd)
            rec.infos.append(info)
            obs, _, term, trunc, info = env.step(a.astype(np.float32))
            k += 1
            if term or trunc or (max_steps is not None and k >= max_steps):
                break
    finally:
        base.emtm.clock.listener = None
        base.lidar.clock.listener = None
        writer.close()
    return rec
