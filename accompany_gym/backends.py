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

``shared`` is one large object every job needs (a policy bundle, a learner): it goes to each
worker process once and stays there (the pool's initializer; Ray's object store, fetched once per
worker and cached), instead of travelling with every job; ``fn(job, shared)`` is then called.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any, TypeVar

J = TypeVar("J")
R = TypeVar("R")

BACKENDS = ("local", "ray")
#: Times Ray runs a task again after its worker died.
MAX_RETRIES = 3
_NOTHING = object()
#: The shared object of this worker process: (key, value); one at a time.
_shared: tuple[Any, Any] = (None, _NOTHING)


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
    fn: Callable[..., R],
    jobs: Iterable[J],
    backend: str = "local",
    workers: int = 2,
    address: str | None = None,
    progress: bool = True,
    shared: Any = _NOTHING,
) -> list[R]:
    """``[fn(job) for job in jobs]`` (``[fn(job, shared) ...]`` with ``shared``) on the
    backend, in job order; ``fn`` must be a module-level function."""
    jobs = list(jobs)
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if backend == "local":
        return _map_local(fn, jobs, workers, progress, shared)
    return _map_ray(fn, jobs, workers, address, progress, shared)


def _report(done: int, total: int, progress: bool) -> None:
    if progress:
        end = "\n" if done == total else ""
        print(f"\r{done}/{total} jobs", end=end, file=sys.stderr, flush=True)


def _set_shared(key: Any, value: Any) -> None:
    global _shared
    _shared = (key, value)


def _call_local(fn: Callable[..., Any], job: Any) -> Any:
    value = _shared[1]
    return fn(job) if value is _NOTHING else fn(job, value)


def _map_local(
    fn: Callable[..., R], jobs: list[Any], workers: int, progress: bool, shared: Any
) -> list[R]:
    with ProcessPoolExecutor(
        max_workers=workers, initializer=_set_shared, initargs=("local", shared)
    ) as pool:
        futures = {pool.submit(_call_local, fn, job): i for i, job in enumerate(jobs)}
        out: list[Any] = [None] * len(jobs)
        for done, future in enumerate(as_completed(futures), 1):
            out[futures[future]] = future.result()
            _report(done, len(jobs), progress)
        return out


def _call_ray(fn: Callable[..., Any], job: Any, shared_ref: list[Any]) -> Any:
    """In a Ray worker: the shared object comes wrapped in a list, so Ray does not resolve it
    for every task; it is fetched once per worker and kept."""
    if not shared_ref:
        return fn(job)
    ref = shared_ref[0]
    if _shared[0] != ref.hex():
        import ray

        _set_shared(ref.hex(), ray.get(ref))
    return fn(job, _shared[1])


def _map_ray(
    fn: Callable[..., R],
    jobs: Sequence[J],
    workers: int,
    address: str | None,
    progress: bool,
    shared: Any,
) -> list[R]:
    with ray_session(workers, address) as ray:
        task = ray.remote(num_cpus=1, max_retries=MAX_RETRIES)(_call_ray)
        fn_ref = ray.put(fn)
        shared_ref = [] if shared is _NOTHING else [ray.put(shared)]
        refs = [task.remote(fn_ref, job, shared_ref) for job in jobs]
        pending = list(refs)
        done = 0
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            done += len(ready)
            _report(done, len(refs), progress)
        return list(ray.get(refs))  # job order, whatever order they finished in


@contextlib.contextmanager
def ray_session(workers: int, address: str | None = None) -> Iterator[Any]:
    """Ray, initialised for this block: the cluster at ``address``, or a local instance with
    ``workers`` CPUs whose workers import what this process imports; shut down after unless
    Ray was already running. Yields the ``ray`` module."""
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
        else:
            kwargs["num_cpus"] = workers
            path = os.pathsep.join(os.path.abspath(p or os.curdir) for p in sys.path)
            kwargs["runtime_env"] = {"env_vars": {"PYTHONPATH": path}}
        ray.init(**kwargs)
    try:
        yield ray
    finally:
        if started:
            ray.shutdown()
