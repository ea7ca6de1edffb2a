"""Demo: roll out a policy on a scenario and write a picture of the episode.

Run:  python -m eval.demo [--env SideBySideFigure8-v0] [--policy scripted] [--seed 0]
                          [--out eval/figures]

It drives the robot with ``--policy`` (default the scripted slot pursuit,
:class:`agents.scripted.SlotPursuitPolicy`: sensor observation only, no model; any name
:func:`agents.make_policy` knows, e.g. ``mpc``), prints the paper's metrics for the episode
(RMSE of rho, alpha, beta against the desired formation; RMS of the velocity perturbation
u - u_d) and writes a rendered frame with the trails of both walkers.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")

import gymnasium as gym
import numpy as np

import accompany_gym  # noqa: F401
from agents import make_policy
from eval.common import cli


def run(
    env_id: str, seed: int, out_dir: Path, noise_free: bool = False, policy_name: str = "scripted"
) -> dict[str, float]:
    env = gym.make(env_id, render_mode="rgb_array", noise_free=noise_free)
    policy = make_policy(policy_name, env)
    obs, info = env.reset(seed=seed)
    policy.reset(seed)
    errs, u_err = [], []
    frame = env.render()
    steps = 0
    while True:
        action, _ = policy.predict(obs)
        obs, _, terminated, truncated, info = env.step(action)
        steps += 1
        errs.append(info["zeta_error"])
        u_err.append(info["robot_velocity"] - info["u_desired"])
        frame = env.render()  # every step, so the trails are complete
        if terminated or truncated:
            break
    env.close()
    e = np.asarray(errs)
    u = np.asarray(u_err)
    rmse = np.sqrt(np.mean(e**2, axis=0))
    rmsv = np.sqrt(np.mean(u**2, axis=0))
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{env_id.replace('-v0', '').lower()}.png"
    _save_png(frame, path)
    result = {
        "steps": steps,
        "rmse_rho_m": float(rmse[0]),
        "rmse_alpha_rad": float(rmse[1]),
        "rmse_beta_rad": float(rmse[2]),
        "rmsv_v_mps": float(rmsv[0]),
        "rmsv_w_radps": float(rmsv[1]),
        "collision": bool(info["collision"]),
    }
    print(
        f"{env_id} seed {seed}: {steps} steps, RMSE rho {rmse[0]:.3f} m, alpha {rmse[1]:.3f} rad, "
        f"beta {rmse[2]:.3f} rad; RMSV v {rmsv[0]:.3f} m/s, w {rmsv[1]:.3f} rad/s; "
        f"collision: {info['collision']}; picture: {path}"
    )
    return result


def _save_png(frame: np.ndarray, path: Path) -> None:
    import pygame

    surface = pygame.surfarray.make_surface(np.transpose(frame, (1, 0, 2)))
    pygame.image.save(surface, str(path))


def main(argv: list[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--env", default="SideBySideFigure8-v0", help="a registered env id")
    parser.add_argument("--policy", default="scripted", help="a name agents.make_policy knows")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "figures")
    parser.add_argument(
        "--noise-free", action="store_true", help="ideal sensors (the paper's simulation)"
    )
    args = parser.parse_args(argv)
    return run(args.env, args.seed, args.out, args.noise_free, args.policy)


if __name__ == "__main__":
    cli(main, "eval.demo")
