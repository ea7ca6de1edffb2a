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
