"""Planning seconds per decision of the oracle planners on protocol scenes, one episode at a time.

    python benchmarks/planning_time.py --protocols declutter-4-dev retrieval-4-dev --scenes 5

Episodes run serially (the other core stays free, as on a 2-core machine running one job), so the
times are the planner's own. Prints median and 90th percentile per protocol against the bars of
issue 13 (declutter <= 2 s, retrieval <= 5 s) and writes the table and every decision's time to
--out as JSON.
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import numpy as np

from agents.evaluation.episode import EpisodeSpec, run_episode
from agents.evaluation.protocols import get_protocol
from agents.evaluation.results import decision_seconds
from agents.evaluation.run_folder import atomic_write_json

BARS = {"ShelfDeclutter-v1": 2.0, "TargetRetrieval-v1": 5.0}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--protocols", nargs="+", default=["declutter-4-dev", "declutter-6-dev", "retrieval-4-dev"])
    ap.add_argument("--scenes", type=int, default=5, help="first K scenes of each protocol")
    ap.add_argument("--agent", default="oracle")
    ap.add_argument("--out", type=Path, default=Path("runs/bench/planning_time.json"))
    args = ap.parse_args()
    table, t0 = [], time.perf_counter()
    for name in args.protocols:
        p = get_protocol(name)
        times: list[float] = []
        outcomes = []
        for seed in p.seeds[: args.scenes]:
            row = run_episode(EpisodeSpec(p.env, args.agent, p.objects, seed, p.split), None, image_size=64)
            times += decision_seconds(row)
            outcomes.append(bool(row["success"]))
        short = p.env.split("/")[-1]
        med, p90 = (float(np.median(times)), float(np.percentile(times, 90))) if times else (np.nan, np.nan)
        table.append(
            {
                "protocol": name,
                "scenes": args.scenes,
                "decisions": len(times),
                "median_s": med,
                "p90_s": p90,
                "bar_s": BARS.get(short),
                "successes": sum(outcomes),
                "times": times,
            }
        )
    print("| protocol | scenes | decisions | median s | p90 s | bar (median) | met |\n|---|---|---|---|---|---|---|")
    for r in table:
        met = "yes" if r["bar_s"] is not None and r["median_s"] <= r["bar_s"] else "no"
        print(
            f"| {r['protocol']} | {r['scenes']} | {r['decisions']} | {r['median_s']:.2f} | {r['p90_s']:.2f} | "
            f"{r['bar_s']} | {met} |"
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    meta = {"machine": platform.processor() or platform.machine(), "seconds": round(time.perf_counter() - t0, 1)}
    atomic_write_json(args.out, {"table": table, **meta})


if __name__ == "__main__":
    main()
