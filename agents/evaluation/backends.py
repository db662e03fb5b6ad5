"""Where episodes run: in this process, in spawned worker processes, or on a Ray cluster.

Every backend gives the same rows for the same specs (an episode depends only on its spec);
rows arrive in completion order through `on_row`.
"""

from __future__ import annotations

import os
from collections.abc import Callable

from agents.evaluation.episode import EpisodeSpec, run_episode

BACKENDS = ("serial", "process", "ray")


def _run_spec(args: tuple[EpisodeSpec, int]) -> dict:
    spec, image_size = args
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    return run_episode(spec, None, image_size)


def run_specs(specs: list[EpisodeSpec], backend: str, workers: int, image_size: int,
              on_row: Callable[[dict], None]) -> None:  # fmt: skip
    """Run episodes on a backend, calling on_row(row) as each finishes (any order)."""
    if backend == "serial":
        for s in specs:
            on_row(_run_spec((s, image_size)))
    elif backend == "process":
        import multiprocessing as mp

        ctx = mp.get_context("spawn")  # a fresh interpreter per worker: one env per worker, made inside it
        with ctx.Pool(workers, maxtasksperchild=8) as pool:
            for row in pool.imap_unordered(_run_spec, [(s, image_size) for s in specs]):
                on_row(row)
    elif backend == "ray":
        try:
            import ray
        except ImportError as err:
            raise RuntimeError("the ray backend needs the 'ray' extra: pip install 'dreamgrasp[ray]'") from err
        if not ray.is_initialized():
            address = os.environ.get("RAY_ADDRESS")  # joins an existing cluster when set
            local = {} if address else {"num_cpus": workers, "include_dashboard": False}
            ray.init(address=address, ignore_reinit_error=True, log_to_driver=False, **local)
        remote = ray.remote(max_retries=3)(_run_spec)  # a task whose worker dies is retried: no episode is lost
        pending = [remote.remote((s, image_size)) for s in specs]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            on_row(ray.get(done[0]))
    else:
        raise ValueError(f"unknown backend {backend!r}; known: {', '.join(BACKENDS)}")
