"""Latency of the deploy node over a real ROS 2 middleware (Fast DDS, this machine only).

Run:  python -m eval.bench_ros2 [--seconds 20] [--markdown docs/deployment.md]

Starts the node as ``python -m accompany_gym.deploy run`` does (``"transport": "ros2"``, the
scripted policy at 30 Hz on ``SideBySideLine-v0``), plays a recorded session onto its topics
from a peer node (each scan at a random point within a control period of its recorded
time, as a free-running LiDAR) and measures, per scan, the time from its publication to the next
``/cmd_vel`` the peer receives (both processes read the same monotonic clock). The loop ticks
on its own timer, not on scans, so this is up to one control period plus the transport; the
node-internal part (a scan's arrival in the node to the next tick) comes from the node's log.
Needs the ``[ros2]`` extra; sets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.pop("ROS_LOCALHOST_ONLY", None)
os.environ.setdefault("ROS_DOMAIN_ID", "58")

import numpy as np

from eval.common import cli

CONFIG = {
    "env_id": "SideBySideLine-v0",
    "policy": "scripted",
    "transport": "ros2",
    "rate_hz": 30.0,
    "safety": {"startup_timeout_s": 20.0},
    "emtm": {"position_unit_m": 1.0, "receiver_pose_person": [0.0, 0.0, 0.0]},
}


def main(argv: list[str] | None = None) -> dict[str, float]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=20.0, help="session length (<= 20 s)")
    a = p.parse_args(argv)
    if not 2.0 <= a.seconds <= 20.0:
        p.error(f"--seconds must be in [2, 20], got {a.seconds}")
    import gymnasium as gym

    from accompany_gym.deploy import ScanMsg
    from accompany_gym.deploy.bag import read_bag
    from accompany_gym.deploy.log import read_log
    from accompany_gym.deploy.sim import record_sim
    from agents import make_policy
    from eval.ros2_peer import DeployNode, Peer

    with tempfile.TemporaryDirectory(prefix="bench-ros2-") as tmp:
        work = Path(tmp)
        env = gym.make("SideBySideLine-v0")
        record_sim(env, make_policy("mpc", env), work / "bag", seed=0)
        bag = read_bag(work / "bag")
        t0 = bag.readings[0][0]
        # A free-running LiDAR is not in phase with the loop's timer: each scan goes out at a
        # random (seeded) point within a control period of its recorded time.
        rng = np.random.default_rng(0)
        session = sorted(
            (
                (t - t0 + (float(rng.uniform(0, 1 / 30.0)) if isinstance(r, ScanMsg) else 0.0), r)
                for t, r in bag.readings
                if t - t0 < a.seconds
            ),
            key=lambda x: x[0],
        )
        peer = Peer()
        node = DeployNode(CONFIG, work, duration_s=a.seconds - 1.0)
        try:
            peer.wait_for_node(node)
            peer.play(session)
            rc = node.wait()
        finally:
            peer.close()
        if rc != 0:
            raise SystemExit(f"the node failed: {node.stderr()[-2000:]}")
        cmd_t = np.array([c[0] for c in peer.commands])
        e2e = []
        for s in peer.sent:
            if s.kind != "scan":
                continue
            k = int(np.searchsorted(cmd_t, s.t_s))
            if k < len(cmd_t):
                e2e.append(cmd_t[k] - s.t_s)
        _, ticks = read_log(node.log_path())
        internal = []
        for rec in ticks:
            if rec.get("phase") == "start":
                continue
            for r in rec["inputs"]:
                if isinstance(r, ScanMsg):
                    internal.append(float(rec["t_s"]) - r.arrival_s)
    e2e_ms = 1e3 * np.array(e2e[5:])
    int_ms = 1e3 * np.array(internal[5:])
    out = {
        "scans": float(len(e2e_ms)),
        "e2e_median_ms": float(np.median(e2e_ms)),
        "e2e_p99_ms": float(np.percentile(e2e_ms, 99)),
        "internal_median_ms": float(np.median(int_ms)),
        "internal_p99_ms": float(np.percentile(int_ms, 99)),
    }
    print(f"\n### ROS 2 latency: {int(out['scans'])} scans, 30 Hz loop, Fast DDS on localhost\n")
    print("| from | to | median [ms] | p99 [ms] |")
    print("| --- | --- | --- | --- |")
    print(f"| scan published (peer) | next /cmd_vel received (peer) | {out['e2e_median_ms']:.1f} | {out['e2e_p99_ms']:.1f} |")
    print(f"| scan arrived (node callback) | the tick that used it | {out['internal_median_ms']:.1f} | {out['internal_p99_ms']:.1f} |")
    print(f"\nOne control period is {1e3 / 30.0:.1f} ms; measured {time.strftime('%Y-%m-%d')}.")
    return out


if __name__ == "__main__":
    cli(main, "eval.bench_ros2")
