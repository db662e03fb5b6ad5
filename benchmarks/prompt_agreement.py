"""Do the text and point prompts name the same instance where the retrieval agent resolves them?

    python benchmarks/prompt_agreement.py --protocol retrieval-4 --agent dreamgrasp

`RetrievalAgent` resolves its target once, at its first perception, from the segmented views and that
perception's reconstruction (`_resolve_target`). This runs exactly that step (the agent's own perception, no
planning) on each protocol scene from RGB alone, resolves the prompt by point and by text, and scores both
with the simulator's truth. Where the two pick the same instance, the episodes of `--target-by text` and
`--target-by point` are the same episode (nothing else in the agent reads the prompt), so a text-prompt eval
need only run the scenes listed as disagreeing. Prints a table and the disagreeing seeds; `--out` writes JSON.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np


def main(argv: list[str] | None = None) -> int:
    import gymnasium as gym

    import dreamgrasp_env  # noqa: F401 - registers the envs
    from agents.evaluation.protocols import get_protocol
    from agents.evaluation.run_folder import atomic_write_json
    from agents.perception.target import TargetUnresolved, make_resolver, segmented_views
    from agents.planners.common import perceive_checked
    from agents.registry import make_agent

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--protocol", default="retrieval-4")
    ap.add_argument("--agent", default="dreamgrasp")
    ap.add_argument("--limit", type=int, default=None, help="the first N scenes")
    ap.add_argument("--out", type=Path, default=None, help="a JSON file for the per-scene picks")
    args = ap.parse_args(argv)
    p = get_protocol(args.protocol)
    if not p.env.startswith("DreamGrasp/TargetRetrieval"):
        ap.error(f"--protocol {p.name}: not a retrieval protocol")
    env = gym.make(p.env, num_objects=p.objects, object_split=p.split, obs_mode="rgb")
    agent = make_agent(args.agent, env, seed=0, target_by="point")
    rows, t0 = [], time.perf_counter()
    try:
        for k, seed in enumerate(p.seeds[: args.limit]):
            obs, info = env.reset(seed=seed)
            truth = env.unwrapped.instance_masks()
            scene = perceive_checked(agent.perception, obs, info)
            views = segmented_views(agent.perception, obs, info)
            row = {"seed": int(seed), "prompt": info["target"]["text"]}
            for by in ("point", "text"):
                try:
                    pick = make_resolver(by).resolve(info["target"], views, scene)
                except TargetUnresolved:
                    pick = None
                under = truth[np.asarray(views.masks) == pick] if pick else np.zeros(0, dtype=int)
                ids, counts = np.unique(under[under > 0], return_counts=True)
                true_id = int(ids[np.argmax(counts)]) if len(ids) else 0
                row[by] = pick
                row[f"{by}_right"] = true_id == env.unwrapped.target_id
            rows.append(row)
            same = "same" if row["point"] == row["text"] else "DIFFERENT"
            print(f"  [{k + 1}/{len(p.seeds[: args.limit])}] seed {seed}: {same} ({row['prompt']!r})", flush=True)
    finally:
        agent.close()
        env.close()
    n = len(rows)
    agree = [r for r in rows if r["point"] == r["text"]]
    print(f"\n{n} scenes of {p.name} from RGB alone, {args.agent}'s perception, {time.perf_counter() - t0:.0f} s\n")
    print("| | scenes | right | accuracy |")
    print("|---|---|---|---|")
    for by in ("point", "text"):
        right = sum(r[f"{by}_right"] for r in rows)
        print(f"| {by} | {n} | {right} | {right / max(n, 1):.3f} |")
    print(f"| point and text name the same instance | {n} | {len(agree)} | {len(agree) / max(n, 1):.3f} |")
    differ = [r["seed"] for r in rows if r["point"] != r["text"]]
    print(f"\ndisagreeing seeds: {differ or 'none'}")
    if args.out:
        atomic_write_json(args.out, {"protocol": p.name, "agent": args.agent, "rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
