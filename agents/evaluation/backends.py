"""Where episodes run: in this process, in spawned worker processes, or on a Ray cluster.

Every backend gives the same rows for the same specs (an episode depends only on its spec);
rows arrive in completion order through `on_row`. A worker that dies takes no episode with it:
the process backend resubmits the episodes in flight to a new pool (Ray retries its tasks), and
an episode that keeps killing workers is recorded as a failed row with the reason.

A run the user stops (SIGINT, SIGTERM: `agents.interrupt`) is not a dead worker: the process backend
cancels what is queued, ends and joins its workers and resubmits nothing, Ray cancels its tasks, and
Interrupted goes on up; every row handed to `on_row` before that was written whole.
"""

from __future__ import annotations

import logging
import os
import signal
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

from agents import interrupt
from agents.evaluation.episode import EpisodeSpec, EpisodeTimeout, Failure, failed_row, run_episode
from agents.evaluation.replays import episode_folder

BACKENDS = ("serial", "process", "ray")
WORKER_RETRIES = 2  # resubmissions of an episode whose worker died
TASKS_PER_WORKER = 8  # fresh workers now and then: PyBullet and torch keep memory between episodes
POLL_S = 0.2  # how often the process and Ray loops look for a stop request between results
STOP_JOIN_S = 3.0  # on a stop, how long workers get to end after SIGTERM before they are killed
log = logging.getLogger(__name__)


def _alarm(signum, frame):
    raise EpisodeTimeout("the episode ran past its time limit")


def _run_spec(args: tuple) -> dict:
    """One episode from (spec, image_size, time_limit[, episodes_dir]); with episodes_dir, its pictures, decision
    scenes and episode.json go to its folder there (replays.episode_folder)."""
    spec, image_size, time_limit, *rest = args
    out = episode_folder(rest[0], spec.objects, spec.seed) if rest and rest[0] is not None else None
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    if not time_limit:
        return run_episode(spec, out, image_size)
    previous = signal.signal(signal.SIGALRM, _alarm)
    signal.setitimer(signal.ITIMER_REAL, time_limit)
    try:
        return run_episode(spec, out, image_size)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def run_specs(
    specs: list[EpisodeSpec],
    backend: str,
    workers: int,
    image_size: int,
    on_row: Callable[[dict], None],
    time_limit: float | None = None,
    episodes_dir: Path | None = None,
) -> None:
    """Run episodes on a backend, calling on_row(row) as each finishes (any order).

    time_limit: seconds per episode (None: none); an episode past it is a failed row ("time limit").
    episodes_dir: where each episode keeps its folder (pictures, decision scenes, episode.json, a failure's
    replay); None: no folders.
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; known: {', '.join(BACKENDS)}")
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    if backend == "serial":
        for s in specs:
            row = _run_spec((s, image_size, time_limit, episodes_dir))
            with interrupt.deferred():  # a stop asked for while the row is written comes after it
                on_row(row)
    else:
        run = _run_process if backend == "process" else _run_ray
        with interrupt.deferred():  # a stop is acted on between waits (interrupt.check), never inside a pool's calls
            run(specs, workers, image_size, on_row, time_limit, episodes_dir)


def _run_process(specs, workers, image_size, on_row, time_limit, episodes_dir=None) -> None:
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
            lost += _run_pool(ctx, workers, todo[start : start + batch], image_size, on_row, time_limit, episodes_dir)
        todo = []
        for s in lost:
            deaths[id(s)] += 1
            if deaths[id(s)] > WORKER_RETRIES:
                log.warning(
                    "seed %s (%s objects) killed its worker %d times; recorded as failed",
                    s.seed,
                    s.objects,
                    deaths[id(s)],
                )
                on_row(
                    failed_row(
                        s,
                        Failure.ERROR,
                        f"error: the worker died {deaths[id(s)]} times running it",
                        error_type="WorkerDied",
                    )
                )
            else:
                todo.append(s)
        if todo:
            log.warning("a worker died; resubmitting %d episode(s) to a new pool", len(todo))


def _run_pool(ctx, workers, specs, image_size, on_row, time_limit, episodes_dir=None) -> list[EpisodeSpec]:
    """One pool for `specs` (inside run_specs' deferred block); returns the specs whose worker died, to resubmit.
    On a stop (Interrupted, or a KeyboardInterrupt outside the command line) the pool is ended and the stop goes
    on up."""
    pool = ProcessPoolExecutor(workers, mp_context=ctx, initializer=interrupt.ignore_sigint_in_worker)
    try:
        with interrupt.sigint_blocked():  # the workers spawn here, SIGINT blocked from their first instruction
            futures = {pool.submit(_run_spec, (s, image_size, time_limit, episodes_dir)): s for s in specs}
        pending, lost = set(futures), []
        while pending:
            interrupt.check()
            done, pending = wait(pending, timeout=POLL_S, return_when=FIRST_COMPLETED)
            for fut in done:
                try:
                    row = fut.result()
                except BrokenProcessPool:
                    interrupt.check()  # a worker ended by the stop's signal (SIGTERM to the group) is no death
                    lost.append(futures[fut])
                    continue
                on_row(row)
    except BaseException:
        _stop_pool(pool)
        raise
    pool.shutdown(wait=True)
    return lost


def _stop_pool(pool: ProcessPoolExecutor) -> None:
    """Cancel the queued episodes, end the workers (SIGTERM, then SIGKILL after STOP_JOIN_S) and join them and
    the pool's thread, each wait bounded: a stopped run leaves no process behind and never hangs at exit."""
    import time

    procs = list((pool._processes or {}).values())  # noqa: SLF001 - the executor has no public handle on them
    thread = pool._executor_manager_thread  # noqa: SLF001
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        p.terminate()
    deadline = time.monotonic() + STOP_JOIN_S
    for p in procs:
        p.join(max(0.0, deadline - time.monotonic()))
    for p in procs:
        if p.is_alive():
            p.kill()
            p.join(1.0)
    if thread is not None:
        thread.join(STOP_JOIN_S)


def _run_ray(specs, workers, image_size, on_row, time_limit, episodes_dir=None) -> None:
    try:
        import ray
    except ImportError as err:
        raise RuntimeError("the ray backend needs the 'ray' extra: pip install 'dreamgrasp[ray]'") from err
    started = False
    if not ray.is_initialized():
        address = os.environ.get("RAY_ADDRESS")  # joins an existing cluster when set
        local = {} if address else {"num_cpus": workers, "include_dashboard": False}
        ray.init(address=address, ignore_reinit_error=True, log_to_driver=False, **local)
        interrupt.rearm()  # ray.init puts in its own SIGTERM handler (sys.exit): a SIGTERM is a stop like SIGINT
        started = True
    remote = ray.remote(max_retries=WORKER_RETRIES)(_run_spec)  # a task whose worker dies is retried
    pending = {remote.remote((s, image_size, time_limit, episodes_dir)): s for s in specs}
    try:
        while pending:
            interrupt.check()
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=POLL_S)
            for ref in ready:
                spec = pending.pop(ref)
                try:
                    row = ray.get(ref)
                except ray.exceptions.RayError as err:  # retries exhausted: recorded, not lost
                    interrupt.check()  # a task that failed because the run was stopped is no result
                    row = failed_row(
                        spec,
                        Failure.ERROR,
                        f"error: {type(err).__name__}: {str(err).splitlines()[0]}",
                        error_type=type(err).__name__,
                    )
                on_row(row)
    except BaseException:
        for ref in pending:  # a stop: the tasks still queued or running are cancelled, their workers killed
            ray.cancel(ref, force=True)
        if started:
            ray.shutdown()
        raise
