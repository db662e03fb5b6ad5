"""Build every first-use cache once, so no episode, reconstruction or test pays for it.

A fresh machine has three caches to fill (all under `$DREAMGRASP_CACHE`, default ~/.cache/dreamgrasp):
the compiled C++ rasterizer (30-60 s), the coacd decompositions and OBJ files of every library object
(about 1-3 s each, 86 objects) and the Panda hand's pieces. Without this step each is built the first
time something needs it, in the middle of a demo, an eval or a test. `make` runs it right after the
install (`python -m agents.warm`); it is idempotent and takes a few seconds (6 s measured) when the caches are warm.
"""

from __future__ import annotations

import argparse
import logging
import os
import time
from concurrent.futures import ProcessPoolExecutor

log = logging.getLogger("agents.warm")


def _object_files(name: str) -> bool:
    """Decompose one library object and write the OBJ files PyBullet loads; True when it was cached."""
    from dreamgrasp_env.objects import collision
    from dreamgrasp_env.objects.library import default_library

    asset = default_library().asset(name)
    collision.pieces_obj_file(asset.collision_pieces)
    collision.visual_obj_file(asset.mesh)
    return asset.cache_hit


def warm_objects(workers: int) -> tuple[int, int]:
    """Every library object's collision cache (in `workers` processes); (objects, built now)."""
    from dreamgrasp_env.objects.library import default_library

    names = list(default_library().specs)
    if workers <= 1:
        hits = [_object_files(n) for n in names]
    else:
        import multiprocessing as mp

        with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
            hits = list(pool.map(_object_files, names))
    return len(names), hits.count(False)


def warm(workers: int | None = None, rasterizer: bool = True) -> dict[str, float]:
    """Fill the caches; seconds per part."""
    workers = workers or min(2, os.cpu_count() or 1)
    times: dict[str, float] = {}
    start = time.perf_counter()
    objects, built = warm_objects(workers)
    times["objects"] = time.perf_counter() - start
    log.info("object collision caches: %d objects, %d built now, %.1f s", objects, built, times["objects"])
    start = time.perf_counter()
    from agents.gripper import gripper_pieces

    gripper_pieces(0.08)
    times["gripper"] = time.perf_counter() - start
    if rasterizer:
        start = time.perf_counter()
        from recon.rasterize import _cpp

        ok = _cpp.load() is not None
        times["rasterizer"] = time.perf_counter() - start
        log.info(
            "CPU rasterizer: %s, %.1f s",
            "ready" if ok else "unavailable (the torch backend will run)",
            times["rasterizer"],
        )
    return times


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m agents.warm", description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=None, help="processes for the object caches (default: 2)")
    parser.add_argument("--no-rasterizer", action="store_true", help="skip building the C++ rasterizer")
    args = parser.parse_args(argv)
    if args.workers is not None and args.workers < 1:
        parser.error(f"--workers: need at least one worker, got {args.workers}")
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    times = warm(args.workers, rasterizer=not args.no_rasterizer)
    where = os.environ.get("DREAMGRASP_CACHE", "~/.cache/dreamgrasp")
    log.info("caches ready in %.1f s (%s)", sum(times.values()), where)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
