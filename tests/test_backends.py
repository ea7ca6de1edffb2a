"""The evaluation backends: the local pool and Ray give the same results, in job order; a
worker killed mid-run changes nothing and no job is counted twice.

The Ray tests need ``pip install -e ".[ray]"``; skipped without it unless
``ACCOMPANY_GYM_REQUIRE_RAY=1`` (CI sets it)."""

from __future__ import annotations

import os

import pytest

from accompany_gym.backends import map_jobs


def _ray():
    if os.environ.get("ACCOMPANY_GYM_REQUIRE_RAY") == "1":
        import ray  # noqa: F401
    else:
        pytest.importorskip("ray", reason="the Ray backend needs: pip install -e '.[ray]'")


def test_the_local_backend_keeps_job_order_and_refuses_bad_arguments(tmp_path):
    from ray_jobs import square_or_die_once

    jobs = [(k, str(tmp_path)) for k in (5, 1, 4)]
    assert map_jobs(square_or_die_once, jobs, "local", workers=2) == [25, 1, 16]
    with pytest.raises(ValueError, match="backend must be one of"):
        map_jobs(square_or_die_once, jobs, "spark")
    with pytest.raises(ValueError, match="workers must be >= 1"):
        map_jobs(square_or_die_once, jobs, "local", workers=0)


def _loads_per_worker(tmp_path, out):
    path = tmp_path / "loads"  # absent when the workers were forked with it (no pickling)
    loads = path.read_text().split() if path.exists() else []
    pids = {pid for _, pid in out}
    return loads, pids


def test_the_local_pool_sends_the_shared_object_once_per_worker(tmp_path):
    from ray_jobs import CountsItsLoads, plus_shared

    out = map_jobs(
        plus_shared, range(12), "local", workers=2, progress=False,
        shared=CountsItsLoads(str(tmp_path), 100),
    )
    assert [v for v, _ in out] == [100 + k for k in range(12)]
    loads, pids = _loads_per_worker(tmp_path, out)
    assert len(loads) == len(set(loads)) <= 2  # at most once per worker process, not per job


@pytest.mark.ray
def test_ray_sends_the_shared_object_once_per_worker(tmp_path):
    _ray()
    from ray_jobs import CountsItsLoads, plus_shared

    out = map_jobs(
        plus_shared, range(12), "ray", workers=2, progress=False,
        shared=CountsItsLoads(str(tmp_path), 100),
    )
    assert [v for v, _ in out] == [100 + k for k in range(12)]
    loads, pids = _loads_per_worker(tmp_path, out)
    assert len(loads) == len(set(loads)) == len(pids)  # once per worker, not per task
    assert pids == set(map(int, loads))


@pytest.mark.ray
def test_collection_on_ray_gives_the_pool_rows_bit_for_bit():
    """DAgger-style collection (a learner mixed in, DART noise) as Ray tasks: the same rows as
    the local pool, the learner sent once per worker."""
    _ray()
    import numpy as np

    from agents.learned import PRETRAINED, PolicyBundle
    from agents.learned.collect import collect

    bundle = PolicyBundle.load(PRETRAINED / "dagger.npz")
    kwargs = dict(
        env_ids=["SideBySideLine-v0", "SideBySideCircle-v0"], n_envs=3, n_steps=150, seed=4,
        learner=bundle.forward, beta=0.5, vectorization="pool", progress=False,
        action_noise=0.05, expert="mpc-adaptive",  # the shipped network's expert (its features)
    )
    local = collect(**kwargs)
    on_ray = collect(**kwargs, backend="ray")
    assert len(local) == 450
    for name in ("features", "actions", "episode"):
        assert np.array_equal(getattr(local, name), getattr(on_ray, name)), name
    assert len(np.unique(local.episode)) >= 3


@pytest.mark.ray
def test_a_worker_killed_mid_run_changes_nothing(tmp_path):
    _ray()
    from ray_jobs import square_or_die_once

    jobs = [(k, str(tmp_path)) for k in range(8)]
    out = map_jobs(square_or_die_once, jobs, "ray", workers=2, progress=False)
    assert out == [k * k for k in range(8)]
    assert (tmp_path / "attempt-3").exists()  # the worker did die
    runs = (tmp_path / "runs").read_text().split()
    assert sorted(map(int, runs)) == list(range(8))  # every job counted once


@pytest.mark.ray
def test_compare_on_ray_gives_the_local_table_byte_for_byte(capsys):
    _ray()
    from eval import compare

    args = [
        "--policies", "mpc", "pid", "scripted",
        "--scenarios", "SideBySideLine-v0", "SideBySideCircle-v0", "SideBySideCrossing-v0",
        "--seeds", "10", "--no-figure", "--no-timing",
    ]
    compare.main([*args, "--backend", "local"])
    local = capsys.readouterr().out
    compare.main([*args, "--backend", "ray"])
    on_ray = capsys.readouterr().out
    assert local.count("| SideBySide") == 9  # 3 scenes x 3 policies
    assert on_ray == local
