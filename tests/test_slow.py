"""Longer acceptance checks, run by CI after the default suite (`python -m pytest -m slow`)."""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor

import pytest


def _episode(seed: int) -> tuple[float, float, float]:
    from eval.common import rollout

    m = rollout("SideBySideFigure8Obstacles-v0", "mpc", seed).metrics
    return m["collisions"], m["min_clearance_m"], m["min_person_distance_m"]


@pytest.mark.slow
def test_default_mpc_passes_the_obstacle_scenario_without_collisions():
    """20 seeds of the paper's figure-8 with obstacles (Figs. 5 and 7), noisy sensors."""
    with ProcessPoolExecutor(max_workers=2) as pool:
        results = list(pool.map(_episode, range(20)))
    assert sum(r[0] for r in results) == 0
    assert min(r[1] for r in results) > 0.05
    assert min(r[2] for r in results) > 0.05


@pytest.mark.slow
def test_every_deployment_protection_is_guarded_by_a_test():
    """The mutation check: each watchdog, gate and limit switched off in turn makes a
    deployment test fail (python -m eval.mutate_deploy; about 8 minutes)."""
    from eval.mutate_deploy import main

    caught = main([])
    missed = [name for name, ok in caught.items() if not ok]
    assert not missed, f"mutations no test catches: {missed}"
