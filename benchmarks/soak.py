"""Soak: does memory or the descriptor count grow with resets and episodes?

    python benchmarks/soak.py [--resets 200] [--episodes 50] [--every 25] [--objects 2]

Phase 1 resets one env N times (seeds 0..N-1); phase 2 runs M oracle declutter episodes the way a
serial `eval` does (`run_episode`: a new env and agent per episode). Every library asset of the
split is loaded first, so growth from first-time caching (coacd pieces, meshes) is not counted.
Prints a Markdown table of RSS (VmRSS) and open file descriptors every `--every` iterations and the
least-squares slope after the warm-up, in MB per reset and per episode; exits 1 when the reset
slope is over `--bar` (the issue's bar: 0.1 MB per reset).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

ENV_ID = "DreamGrasp/ShelfDeclutter-v1"


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    raise RuntimeError("no VmRSS in /proc/self/status")


def open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


def slope(samples: list[tuple[int, float]], warmup: int) -> float:
    """MB per iteration: least-squares line through the samples after `warmup` iterations."""
    pts = np.array([(i, mb) for i, mb in samples if i >= warmup], dtype=float)
    if len(pts) < 2:
        return float("nan")
    return float(np.polyfit(pts[:, 0], pts[:, 1], 1)[0])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--resets", type=int, default=200, help="env resets in phase 1")
    ap.add_argument("--episodes", type=int, default=50, help="oracle episodes in phase 2")
    ap.add_argument("--every", type=int, default=25, help="a table row every this many iterations")
    ap.add_argument("--warmup", type=int, default=25, help="resets left out of the reset slope")
    ap.add_argument("--episode-warmup", type=int, default=2, help="episodes left out of the episode slope")
    ap.add_argument("--objects", type=int, default=2, help="objects per scene")
    ap.add_argument("--image-size", type=int, default=32, help="camera image size")
    ap.add_argument("--bar", type=float, default=0.1, help="largest acceptable MB per reset")
    ap.add_argument("--json", type=Path, default=None, help="also write the samples and slopes here")
    args = ap.parse_args()

    import gymnasium as gym

    import dreamgrasp_env  # noqa: F401
    from agents.evaluation.episode import EpisodeSpec, run_episode
    from dreamgrasp_env.objects.collision import pieces_obj_file, visual_obj_file
    from dreamgrasp_env.objects.library import default_library

    lib = default_library()
    for name in lib.names("test"):
        asset = lib.asset(name)
        pieces_obj_file(asset.collision_pieces)
        visual_obj_file(asset.mesh)

    rows: list[tuple[str, int, float, int, float]] = []
    t0 = time.perf_counter()

    def sample(phase: str, i: int, samples: list, last: bool) -> None:
        mb = rss_mb()
        samples.append((i, mb))
        if i % args.every == 0 or last:
            rows.append((phase, i, mb, open_fds(), time.perf_counter() - t0))
            print(f"{phase:8s} {i:4d}  {mb:8.1f} MB  {rows[-1][3]:3d} fds  {rows[-1][4]:6.0f} s", file=sys.stderr)

    env = gym.make(ENV_ID, num_objects=args.objects, image_size=args.image_size)
    resets: list[tuple[int, float]] = []
    sample("reset", 0, resets, False)
    for i in range(1, args.resets + 1):
        env.reset(seed=i - 1)
        sample("reset", i, resets, i == args.resets)
    env.close()

    episodes: list[tuple[int, float]] = []
    outcomes = []
    sample("episode", 0, episodes, False)
    for i in range(1, args.episodes + 1):
        row = run_episode(EpisodeSpec(ENV_ID, "oracle", args.objects, 10_000 + i), None, image_size=args.image_size)
        outcomes.append(row["success"])
        sample("episode", i, episodes, i == args.episodes)

    per_reset = slope(resets, args.warmup)
    per_episode = slope(episodes, args.episode_warmup)
    print("| phase | iteration | RSS MB | open fds | elapsed s |")
    print("|---|---:|---:|---:|---:|")
    for phase, i, mb, fds, el in rows:
        print(f"| {phase} | {i} | {mb:.1f} | {fds} | {el:.0f} |")
    print()
    print(f"reset slope after {args.warmup} resets: {per_reset:+.4f} MB/reset (bar {args.bar} MB)")
    if episodes[1:]:
        print(
            f"episode slope after {args.episode_warmup} episodes: {per_episode:+.3f} MB/episode "
            f"({sum(outcomes)}/{len(outcomes)} oracle episodes succeeded)"
        )
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(
            json.dumps(
                {
                    "args": {k: str(v) for k, v in vars(args).items()},
                    "resets": resets,
                    "episodes": episodes,
                    "rows": rows,
                    "mb_per_reset": per_reset,
                    "mb_per_episode": per_episode,
                },
                indent=1,
            )
        )
    return 0 if per_reset < args.bar else 1


if __name__ == "__main__":
    sys.exit(main())
