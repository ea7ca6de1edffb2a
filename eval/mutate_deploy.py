"""Mutation check of the deployment's protections: switch each watchdog, gate and limit off
in turn and run the deployment tests; every mutation must make at least one test fail.

Run:  python -m eval.mutate_deploy              (about 5 minutes on 2 cores)
      python -m eval.mutate_deploy --only lidar-timeout odom-timeout

Each mutation is a textual change to one source file, applied to a copy of the package in a
temporary folder (the checkout is never touched). A mutation whose text is no longer in the
source is reported as stale (the check then fails: the list must follow the code).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from eval.common import REPO, cli

TESTS = [
    "tests/test_deploy.py",
    "tests/test_deploy_faults.py",
    "tests/test_deploy_live.py",
    "tests/test_deploy_replay.py",
    "tests/test_safety.py",
]


@dataclass(frozen=True)
class Mutation:
    name: str
    file: str
    old: str
    new: str
    what: str


S = "accompany_gym/deploy/safety.py"
R = "accompany_gym/deploy/runner.py"
P = "accompany_gym/deploy/pipeline.py"
E = "accompany_gym/deploy/emtm.py"
MUTATIONS = [
    Mutation(
        "lidar-timeout", S, "if not (health.lidar_age_s <= c.lidar_timeout_s) or ranges is None:",
        "if False:", "no stop when scans stop coming",
    ),
    Mutation(
        "scan-validity", S, "if health.lidar_fault is not None:", "if False:",
        "an invalid scan (no return, NaN beams) is not a fault",
    ),
    Mutation(
        "scan-judged", P, "why = scan_fault(scan, self.lidar_cfg.max_invalid_fraction)",
        "why = None", "raw scans are not judged at all",
    ),
    Mutation(
        "odom-timeout", S, "if not (health.odom_age_s <= c.odom_timeout_s):", "if False:",
        "no stop when odometry stops",
    ),
    Mutation(
        "emtm-hold", S, "if not (health.emtm_age_s <= c.emtm_hold_s):", "if False:",
        "no stop when the person is not tracked",
    ),
    Mutation(
        "stop-zone", S, "if n_stop >= c.stop_min_points:", "if False:",
        "obstacles in the stop zone do not stop the robot",
    ),
    Mutation(
        "scan-motion", S, "origin = self.scan_origin(health.scan_age_s)", "origin = None",
        "a late scan's returns are taken as seen now",
    ),
    Mutation(
        "odom-path", P, "scan_age_s=max(now_s - self.scan_sample_s, 0.0),", "scan_age_s=0.0,",
        "the pipeline does not tell how old the scan is",
    ),
    Mutation(
        "slow-zone", S, "elif n_slow >= c.stop_min_points:", "elif False:",
        "obstacles in the slow zone do not slow it",
    ),
    Mutation(
        "latched-fault", S, 'state, urgent = "fault", True', 'state, urgent = "ok", False',
        "a latched fault does not stop",
    ),
    Mutation(
        "speed-limit", S,
        "target_v = min(max(target_v, -c.max_reverse_speed_mps), c.max_speed_mps)",
        "target_v = target_v", "no speed limit",
    ),
    Mutation(
        "turn-limit", S,
        "target_w = min(max(target_w, -c.max_turn_rate_radps), c.max_turn_rate_radps)",
        "target_w = target_w", "no turn-rate limit",
    ),
    Mutation(
        "ramp", S, "return current + min(max(target - current, -step), step)",
        "return target", "commands step instead of ramping",
    ),
    Mutation(
        "non-finite", S, "if not (math.isfinite(v_in) and math.isfinite(w_in)):", "if False:",
        "a NaN command passes",
    ),
    Mutation(
        "future-stamps", R, "t <= now + 1e-6", "True",
        "readings stamped in the future or NaN are trusted",
    ),
    Mutation(
        "latency-gate", R,
        "if math.isfinite(lat) and -c.max_clock_skew_s <= lat <= c.max_input_latency_s:",
        "if True:", "readings sampled in the future or long before arrival are trusted",
    ),
    Mutation(
        "deadline", R, "action, _ = future.result(timeout=budget)",
        "action, _ = future.result()", "a hung policy is waited for",
    ),
    Mutation(
        "policy-output", R, "if a.shape != (2,) or not np.isfinite(a).all():",
        "if a.shape != (2,):", "a non-finite policy output is not a fault",
    ),
    Mutation(
        "exit-ramp", R, "            self.ramp_down(sleep)\n", "            self._send(0.0, 0.0)\n",
        "the run ends with a step to zero",
    ),
    Mutation(
        "warmup-zeros", R, "self.actuator.send(0.0, 0.0)\n        finally:",
        "pass\n        finally:", "the start-up falls silent while the policy warms up",
    ),
    Mutation(
        "daemon-worker", R, "daemon=True", "daemon=False",
        "a policy hung for good keeps the deploy process from ending",
    ),
    Mutation(
        "emtm-gate", E, "if math.hypot(r.x_m - prev.x_m, r.y_m - prev.y_m) <= allowed:",
        "if True:", "EMTM pose jumps are accepted",
    ),
    Mutation(
        "emtm-quality", E, "if math.isfinite(q) and q < geo.reject_quality:", "if False:",
        "low-quality EMTM samples are accepted",
    ),
]


def run_one(m: Mutation | None, workers: int) -> tuple[bool, float, str]:
    """(the tests passed, seconds, the last lines of their output) on a mutated copy."""
    with tempfile.TemporaryDirectory(prefix="mutate-") as tmp:
        root = Path(tmp)
        for part in ("accompany_gym", "agents", "tests", "eval", "train", "pyproject.toml"):
            src = REPO / part
            if src.is_dir():
                shutil.copytree(src, root / part, ignore=shutil.ignore_patterns("__pycache__"))
            else:
                shutil.copy(src, root / part)
        if m is not None:
            f = root / m.file
            text = f.read_text()
            if m.old not in text:
                return True, 0.0, f"STALE: {m.old!r} is not in {m.file}"
            f.write_text(text.replace(m.old, m.new, 1))
        t0 = time.perf_counter()
        env = {**os.environ, "PYTHONPATH": str(root), "PYTHONDONTWRITEBYTECODE": "1"}
        cmd = [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *TESTS]
        if workers > 1:
            cmd += ["-n", str(workers)]
        proc = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True)
        lines = proc.stdout.strip().splitlines()
        # The failing tests' names (pytest's short summary) and the last lines.
        failed = [ln for ln in lines[:-3] if ln.startswith(("FAILED", "ERROR"))]
        tail = "\n".join(failed + lines[-3:])
        return proc.returncode == 0, time.perf_counter() - t0, tail


def main(argv: list[str] | None = None) -> dict[str, bool]:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--only", nargs="*", default=None, help="mutation names to run")
    p.add_argument("--workers", type=int, default=2)
    a = p.parse_args(argv)
    chosen = [m for m in MUTATIONS if a.only is None or m.name in a.only]
    unknown = set(a.only or ()) - {m.name for m in MUTATIONS}
    if unknown:
        p.error(f"unknown mutations {sorted(unknown)}; known: {', '.join(m.name for m in MUTATIONS)}")
    ok, secs, tail = run_one(None, a.workers)
    if not ok:
        raise SystemExit(f"the unmutated tests fail; fix them first:\n{tail}")
    print(f"\nUnmutated: the deployment tests pass ({secs:.0f} s).\n")
    print("| mutation | what it switches off | caught |")
    print("| --- | --- | --- |")
    caught: dict[str, bool] = {}
    for m in chosen:
        passed, secs, tail = run_one(m, a.workers)
        stale = tail.startswith("STALE")
        caught[m.name] = not passed and not stale
        verdict = "stale (not in the code)" if stale else ("yes" if not passed else "**NO**")
        print(f"| `{m.name}` ({m.file.rsplit('/', 1)[-1]}) | {m.what} | {verdict} |")
    print(f"\n{sum(caught.values())} of {len(caught)} mutations caught.")
    return caught


if __name__ == "__main__":
    result = cli(main, "eval.mutate_deploy")
    raise SystemExit(0 if all(result.values()) else 1)
