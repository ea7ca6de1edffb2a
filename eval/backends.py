"""Where seeded episodes run: this machine's process pool (the default) or a Ray cluster.

Every job is a plain, picklable key (policy, env id, seed, config), and an episode is a pure
function of its key, so the results are the same, bit for bit, whatever the backend, the
number of workers or the order they finish in: :func:`map_jobs` returns them in job order.

``backend="ray"`` (``pip install -e ".[ray]"``) starts a local Ray instance with ``workers``
CPUs, or joins the cluster at ``address`` (``ray start --head`` on one machine, ``ray start
--address=HEAD:6379`` on the others, each with this package installed; then the same command
with ``--backend ray --address HEAD:6379``). A task whose worker dies is run again (Ray's task
retries, ``MAX_RETRIES``); as each job has one result slot, none is counted twice. Progress
goes to stderr.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any, TypeVar

J = TypeVar("J")
R = TypeVar("R")

BACKENDS = ("local", "ray")
#: Times Ray runs a task again after its worker died.
MAX_RETRIES = 3


def add_arguments(parser: Any) -> None:
    """``--backend`` and ``--address`` for a script's argument parser."""
    parser.add_argument(
        "--backend", choices=BACKENDS, default="local",
        help="local: a process pool on this machine; ray: a Ray cluster (pip install -e '.[ray]')",
    )
    parser.add_argument(
        "--address", default=None,
        help="with --backend ray: the cluster to join (HEAD:6379); default a local Ray instance",
    )


def map_jobs(
    fn: Callable[[J], R],
    jobs: Iterable[J],
    backend: str = "local",
    workers: int = 2,
    address: str | None = None,
    progress: bool = True,
) -> list[R]:
    """``[fn(job) for job in jobs]`` on the backend; ``fn`` must be a module-level function."""
    jobs = list(jobs)
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if backend == "local":
        with ProcessPoolExecutor(max_workers=workers) as pool:
            return list(pool.map(fn, jobs))
    return _map_ray(fn, jobs, workers, address, progress)


def _call(fn: Callable[[Any], Any], job: Any) -> Any:
    return fn(job)


def _map_ray(
    fn: Callable[[J], R], jobs: Sequence[J], workers: int, address: str | None, progress: bool
) -> list[R]:
    try:
        import ray
    except ImportError as exc:
        raise SystemExit(f"--backend ray needs Ray: pip install -e '.[ray]' ({exc})") from exc
    started = not ray.is_initialized()
    if started:
        kwargs: dict[str, Any] = {
            "include_dashboard": False,
            "log_to_driver": False,
            "configure_logging": False,
        }
        if address:
            kwargs["address"] = address
        else:  # a local instance: its workers import what this process imports
            kwargs["num_cpus"] = workers
            path = os.pathsep.join(p for p in sys.path if p)
            kwargs["runtime_env"] = {"env_vars": {"PYTHONPATH": path}}
        ray.init(**kwargs)
    try:
        task = ray.remote(num_cpus=1, max_retries=MAX_RETRIES)(_call)
        fn_ref = ray.put(fn)
        refs = [task.remote(fn_ref, job) for job in jobs]
        pending = list(refs)
        done = 0
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            done += len(ready)
            if progress:
                print(f"\r{done}/{len(refs)} episodes", end="", file=sys.stderr, flush=True)
        if progress:
            print(file=sys.stderr)
        return list(ray.get(refs))  # job order, whatever order they finished in
    finally:
        if started:
            ray.shutdown()
