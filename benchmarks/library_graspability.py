"""The object library's acceptance check, every instance: alone in the shelf at seeded placements,
does the oracle plan an executable grasp (and, with --execute, carry the object out)?

    python benchmarks/library_graspability.py --seeds 5 --execute --out runs/library_check

Prints one row per object (rate, failures) and writes trials.csv and summary.json. Objects under
the acceptance rate belong in `dreamgrasp_env.objects.library.EXCLUDED` with the measured figure.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import gymnasium as gym
from tqdm import tqdm

import dreamgrasp_env  # noqa: F401 - registers the envs
from agents.evaluation.library_check import ACCEPT_RATE, Trial, check_object, rate, write_acceptance
from agents.registry import make_agent
from dreamgrasp_env.objects.library import default_library


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5, help="placements per object (seeds 0..N-1)")
    ap.add_argument("--execute", action="store_true", help="also execute the planned grasp in the env")
    ap.add_argument("--names", nargs="*", help="only these instances (default: the whole library)")
    ap.add_argument("--include-excluded", action="store_true", help="also check the excluded instances")
    ap.add_argument("--out", type=Path, default=Path("runs/library_check"))
    args = ap.parse_args()
    lib = default_library()
    names = args.names or lib.names("all", include_excluded=args.include_excluded)
    args.out.mkdir(parents=True, exist_ok=True)
    env = gym.make("DreamGrasp/ShelfDeclutter-v1", num_objects=1, image_size=32)
    agent = make_agent("oracle", env, seed=0)
    trials, t0 = [], time.perf_counter()
    try:
        for name in tqdm(names, desc="objects"):
            try:
                trials += check_object(name, list(range(args.seeds)), args.execute, env, agent)
            except RuntimeError as e:  # the sampler finds no placement where it stands
                trials += [_no_scene(name, s, e) for s in range(args.seeds)]
    finally:
        agent.close()
        env.close()
    per = {}
    print("| object | ok | rate | failures |\n|---|---|---|---|")
    for name in names:
        mine = [t for t in trials if t.name == name]
        per[name] = {"ok": sum(t.ok for t in mine), "n": len(mine), "rate": rate(mine)}
        fails = "; ".join(f"seed {t.seed}: {t.reason[:70]}" for t in mine if not t.ok)
        flag = "" if per[name]["rate"] >= ACCEPT_RATE else " **below**"
        print(f"| {name} | {per[name]['ok']}/{per[name]['n']} | {per[name]['rate']:.2f}{flag} | {fails} |")
    below = write_acceptance(args.out, trials, per, "objects", {"seeds": args.seeds, "execute": args.execute}, t0)
    print(f"\n{sum(t.ok for t in trials)}/{len(trials)} trials ok; below {ACCEPT_RATE}: {below or 'none'}")


def _no_scene(name: str, seed: int, err: Exception) -> Trial:
    return Trial(name, seed, False, None, f"no placement: {err}", 0.0)


if __name__ == "__main__":
    main()
