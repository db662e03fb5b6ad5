"""The library's acceptance check over the hard split's poses: every hard object, in every pose the split
draws (upright, each distinct lying pose, a mug's handle to each camera), alone in the shelf at seeded
placements: does the oracle plan an executable grasp (and, with --execute, carry the object out)?

    python benchmarks/hard_graspability.py --seeds 8 --out runs/hard_check

Prints one row per object and pose (rate, the commonest failure and the planner's candidate funnel for
it) and writes trials.csv and summary.json. A pose under the acceptance rate that no approach can take
belongs out of the split's pose draw (`dreamgrasp_env.objects.library.lying_poses`), with the reason.
"""

from __future__ import annotations

import argparse
import time
from collections import Counter
from pathlib import Path

import gymnasium as gym

import dreamgrasp_env  # noqa: F401 - registers the envs
from agents.evaluation.library_check import ACCEPT_RATE, Trial, check_object, pose_classes, rate, write_acceptance
from agents.evaluation.run_folder import atomic_write
from agents.registry import make_agent
from dreamgrasp_env.objects.library import default_library


def run(names: list[str], seeds: int, execute: bool, poses: list[str] | None = None) -> list[Trial]:
    """Trials of every (object, pose class) at seeds 0..seeds-1, the seeds cycling through the class's poses."""
    lib = default_library()
    env = gym.make("DreamGrasp/ShelfDeclutter-v1", num_objects=1, image_size=32, object_split="hard")
    agent = make_agent("oracle", env, seed=0)
    trials: list[Trial] = []
    try:
        for name in names:
            for label, draws in pose_classes(lib, name):
                if poses and not any(label.startswith(p) for p in poses):
                    continue
                t0 = time.perf_counter()
                try:
                    mine = check_object(name, list(range(seeds)), execute, env, agent, draws, label)
                except RuntimeError as e:  # the sampler finds no placement where it stands
                    mine = [Trial(name, s, False, None, f"no placement: {e}", 0.0, label) for s in range(seeds)]
                trials += mine
                print(f"  {name} {label}: {sum(t.ok for t in mine)}/{len(mine)} ({time.perf_counter() - t0:.0f} s)")
    finally:
        agent.close()
        env.close()
    return trials


def table(trials: list[Trial]) -> tuple[str, dict]:
    """The Markdown table (object, pose, ok, rate, commonest failure) and the per-row summary."""
    rows, per = ["| object | pose | ok | rate | commonest failure (funnel) |", "|---|---|---|---|---|"], {}
    keys = list(dict.fromkeys((t.name, t.pose) for t in trials))
    for name, pose in keys:
        mine = [t for t in trials if t.name == name and t.pose == pose]
        r = rate(mine)
        fails = [t for t in mine if not t.ok]
        worst = ""
        if fails:
            reason, n = Counter(t.reason[:60] for t in fails).most_common(1)[0]
            funnel = next(t.funnel for t in fails if t.reason[:60] == reason)
            worst = f"{n}x {reason} ({funnel})"
        flag = "" if r >= ACCEPT_RATE else " **below**"
        rows.append(f"| {name} | {pose} | {sum(t.ok for t in mine)}/{len(mine)} | {r:.2f}{flag} | {worst} |")
        per[f"{name} | {pose}"] = {"ok": sum(t.ok for t in mine), "n": len(mine), "rate": r}
    return "\n".join(rows), per


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=8, help="placements per object and pose (seeds 0..N-1)")
    ap.add_argument("--execute", action="store_true", help="also execute the planned grasp in the env")
    ap.add_argument("--names", nargs="*", help="only these instances (default: the hard split)")
    ap.add_argument("--poses", nargs="*", help="only pose classes starting with these words ('upright', 'lying')")
    ap.add_argument("--out", type=Path, default=Path("runs/hard_check"))
    args = ap.parse_args()
    names = args.names or default_library().names("hard")
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    trials = run(names, args.seeds, args.execute, args.poses)
    text, per = table(trials)
    print(text)
    settings = {"seeds": args.seeds, "execute": args.execute}
    below = write_acceptance(args.out, trials, per, "rows", settings, t0)
    atomic_write(args.out / "table.md", text + "\n")
    print(f"\n{sum(t.ok for t in trials)}/{len(trials)} trials ok; {len(below)} of {len(per)} rows below {ACCEPT_RATE}")


if __name__ == "__main__":
    main()
