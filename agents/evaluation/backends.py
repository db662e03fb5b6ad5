"""Where episodes run: in this process, in spawned worker processes, or on a Ray cluster.

Every backend gives the same rows for the same specs (an episode depends only on its spec);
rows arrive in completion order through `on_row`. A worker that dies takes no episode with it:
the process backend resubmits the episodes in flight to a new pool (Ray retries its tasks), and
an episode that keeps killing workers is recorded as a failed row with the reason.
"""

from __future__ import annotations

import logging
import os
import signal
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool

from agents.evaluation.episode import EpisodeSpec, EpisodeTimeout, Failure, failed_row, run_episode

BACKENDS = ("serial", "process", "ray")
WORKER_RETRIES = 2  # resubmissions of an episode whose worker died
TASKS_PER_WORKER = 8  # fresh workers now and then: PyBullet and torch keep memory between episodes
log = logging.getLogger(__name__)


def _alarm(signum, frame):
    raise EpisodeTimeout("the episode ran past its time limit")


def _run_spec(args: tuple[EpisodeSpec, int, float | None]) -> dict:
    spec, image_size, time_limit = args
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    if not time_limit:
        return run_episode(spec, None, image_size)
    previous = signal.signal(signal.SIGALRM, _alarm)
    signal.setitimer(signal.ITIMER_REAL, time_limit)
    try:
        return run_episode(spec, None, image_size)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def run_specs(specs: list[EpisodeSpec], backend: str, workers: int, image_size: int,
              on_row: Callable[[dict], None], time_limit: float | None = None) -> None:  # fmt: skip
    """Run episodes on a backend, calling on_row(row) as each finishes (any order).

    time_limit: seconds per episode (None: none); an episode past it is a failed row ("time limit").
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; known: {', '.join(BACKENDS)}")
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    if backend == "serial":
        for s in specs:
            on_row(_run_spec((s, image_size, time_limit)))
    elif backend == "process":
        _run_process(specs, workers, image_size, on_row, time_limit)
    else:
        _run_ray(specs, workers, image_size, on_row, time_limit)


def _run_process(specs, workers, image_size, on_row, time_limit) -> None:
    import multiprocessing as mp

    ctx = mp.get_context("spawn")  # a fresh interpreter per worker: one env per worker, made inside it
    todo = list(specs)
    deaths = {id(s): 0 for s in specs}
    batch = workers * TASKS_PER_WORKER
    while todo:
        lost: list[EpisodeSpec] = []
        # Workers are recycled by giving each pool one batch, not with max_tasks_per_child: on Python
        # 3.11-3.13 a pool whose workers retire at that limit stops replacing them and hangs with work
        # queued (CPython gh-115634; this run hung after 2 workers x 8 episodes).
        for start in range(0, len(todo), batch):
            with ProcessPoolExecutor(workers, mp_context=ctx) as pool:
                futures = {pool.submit(_run_spec, (s, image_size, time_limit)): s for s in todo[start : start + batch]}
                pending = set(futures)
                while pending:
                    done, pending = wait(pending, return_when=FIRST_COMPLETED)
                    for fut in done:
                        try:
                            on_row(fut.result())
                        except BrokenProcessPool:
                            lost.append(futures[fut])
        todo = []
        for s in lost:
            deaths[id(s)] += 1
            if deaths[id(s)] > WORKER_RETRIES:
                log.warning("seed %s (%s objects) killed its worker %d times; recorded as failed",
                            s.seed, s.objects, deaths[id(s)])  # fmt: skip
                on_row(failed_row(s, Failure.ERROR, f"error: the worker died {deaths[id(s)]} times running it"))
            else:
                todo.append(s)
        if todo:
            log.warning("a worker died; resubmitting %d episode(s) to a new pool", len(todo))


def _run_ray(specs, workers, image_size, on_row, time_limit) -> None:
    try:
        import ray
    except ImportError as err:
        raise RuntimeError("the ray backend needs the 'ray' extra: pip install 'dreamgrasp[ray]'") from err
    if not ray.is_initialized():
        address = os.environ.get("RAY_ADDRESS")  # joins an existing cluster when set
        local = {} if address else {"num_cpus": workers, "include_dashboard": False}
        ray.init(address=address, ignore_reinit_error=True, log_to_driver=False, **local)
    remote = ray.remote(max_retries=WORKER_RETRIES)(_run_spec)  # a task whose worker dies is retried
    pending = {remote.remote((s, image_size, time_limit)): s for s in specs}
    while pending:
        (ref,), _ = ray.wait(list(pending), num_returns=1)
        spec = pending.pop(ref)
        try:
            on_row(ray.get(ref))
        except ray.exceptions.RayError as err:  # retries exhausted: recorded, not lost
            on_row(failed_row(spec, Failure.ERROR, f"error: {type(err).__name__}: {str(err).splitlines()[0]}"))
