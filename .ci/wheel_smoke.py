"""Smoke test of the installed wheel, run from outside the checkout by ``.ci/run``.

It proves that a plain ``pip install accompany-gym`` (no extras, not editable) gives a working
package: the code imports from site-packages, every registered id makes, resets and steps,
the shipped networks load and drive, and a shipped recording replays.
"""

from __future__ import annotations

import sys
from pathlib import Path

import gymnasium as gym
import numpy as np

import accompany_gym
import agents
from accompany_gym.data import RECORDINGS

checkout = Path(sys.argv[1]).resolve() if len(sys.argv) > 1 else None
for mod in (accompany_gym, agents):
    where = Path(mod.__file__).resolve()
    assert "site-packages" in where.parts, f"{mod.__name__} imported from {where}, not the wheel"
    assert checkout is None or checkout not in where.parents, f"{mod.__name__} from the checkout"
print(f"accompany_gym {accompany_gym.__version__} from {Path(accompany_gym.__file__).parent}")

for env_id in accompany_gym.ENV_IDS:
    env = gym.make(env_id)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs), env_id
    for _ in range(5):
        obs, reward, term, trunc, info = env.step(env.action_space.sample())
    assert np.isfinite(reward) and env.observation_space.contains(obs), env_id
    env.close()
    print(f"ok  {env_id}")

for name in ("dagger", "bc"):
    env = gym.make("SideBySideFigure8-v0")
    policy = agents.make_policy(name, env)
    obs, _ = env.reset(seed=0)
    policy.reset(0)
    steps = 0
    while True:
        action, _ = policy.predict(obs, deterministic=True)
        obs, _, term, trunc, info = env.step(action)
        steps += 1
        if term or trunc or steps >= 300:
            break
    assert not term and abs(info["zeta_error"][0]) < 0.3, (name, info["zeta_error"])
    print(f"ok  shipped policy {name!r}: {steps} steps, rho error {info['zeta_error'][0]:+.3f} m")

for rec in RECORDINGS:
    env = gym.make("SideBySideReplay-v0", recording=rec)
    env.reset(seed=0)
    n = 0
    while True:
        *_, term, trunc, info = env.step(np.array([0.5, 0.0], np.float32))
        n += 1
        if term or trunc or n >= 60:
            break
    print(f"ok  {env.unwrapped.walker.motion.describe()}")
print("wheel smoke test passed")
