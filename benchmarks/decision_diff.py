"""Does a speed change keep every answer? Each decision of an agent on a protocol's first scenes, written to a JSON
file, and two such files compared: the instance, the grasp and the place of every decision, the step outcomes and
the row (timings aside). A row diff sees only outcomes; this sees the plans.

    python benchmarks/decision_diff.py --protocol retrieval-4-dev --scenes 3 --agent oracle --out before.json
    python benchmarks/decision_diff.py --protocol retrieval-4-dev --scenes 3 --agent oracle --out after.json
    python benchmarks/decision_diff.py --compare before.json after.json
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

# What a decision is, for the comparison (its seconds and counters of work done are not).
DECISION_KEYS = ("step", "instance_id", "grasp", "place", "note", "candidates_sampled", "after_collision")
ROW_SKIP = ("planning_s", "mean_plan_s", "execution_s", "sim_s", "decision_s")


def record(protocol: str, scenes: int, agent: str, image_size: int | None) -> dict:
    """{seed: {"decisions": [...], "row": {...}, "planning_s": s}} for the protocol's first `scenes` scenes."""
    import dreamgrasp_env  # noqa: F401
    from agents.evaluation.episode import EpisodeSpec, run_episode
    from agents.evaluation.protocols import get_protocol

    proto = get_protocol(protocol)
    size = image_size or (64 if agent == "oracle" else 256)
    out: dict = {}
    for seed in list(proto.seeds)[:scenes]:
        spec = EpisodeSpec(proto.env, agent, proto.objects, seed, object_split=proto.split)
        with tempfile.TemporaryDirectory() as tmp:
            start = time.perf_counter()
            row = run_episode(spec, Path(tmp), size)
            wall = time.perf_counter() - start
            log = json.loads((Path(tmp) / "episode.json").read_text())
        decisions = [{k: d.get(k) for k in DECISION_KEYS} for d in log.get("decisions", [])]
        out[str(seed)] = {
            "decisions": decisions,
            "row": {k: v for k, v in row.items() if k not in ROW_SKIP},
            "planning_s": float(row["planning_s"]),
            "wall_s": wall,
        }
        print(f"seed {seed}: {len(decisions)} decisions, planning {float(row['planning_s']):.1f} s", flush=True)
    return out


def compare(a: dict, b: dict) -> list[str]:
    """One line per difference between two recordings (seeds in both)."""
    lines = []
    for seed in sorted(set(a) & set(b), key=int):
        da, db = a[seed]["decisions"], b[seed]["decisions"]
        if len(da) != len(db):
            lines.append(f"seed {seed}: {len(da)} decisions, then {len(db)}")
        for x, y in zip(da, db, strict=False):
            for k in DECISION_KEYS:
                if x.get(k) != y.get(k):
                    lines.append(f"seed {seed} decision {x.get('step')}: {k} {x.get(k)!r} -> {y.get(k)!r}")
        for k in sorted(set(a[seed]["row"]) | set(b[seed]["row"])):
            if a[seed]["row"].get(k) != b[seed]["row"].get(k):
                lines.append(f"seed {seed} row {k}: {a[seed]['row'].get(k)!r} -> {b[seed]['row'].get(k)!r}")
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--protocol", default="retrieval-4-dev")
    parser.add_argument("--scenes", type=int, default=3)
    parser.add_argument("--agent", default="oracle")
    parser.add_argument("--image-size", type=int, default=None)
    parser.add_argument("--out", type=Path, help="write the recording here")
    parser.add_argument("--compare", nargs=2, type=Path, metavar=("BEFORE", "AFTER"))
    args = parser.parse_args(argv)
    if args.compare:
        a, b = (json.loads(p.read_text()) for p in args.compare)
        lines = compare(a, b)
        seeds = sorted(set(a) & set(b), key=int)
        plan_a = sum(a[s]["planning_s"] for s in seeds)
        plan_b = sum(b[s]["planning_s"] for s in seeds)
        n = sum(len(a[s]["decisions"]) for s in seeds)
        print(f"{len(seeds)} scenes, {n} decisions: planning {plan_a:.1f} s before, {plan_b:.1f} s after")
        print("\n".join(lines) if lines else "every decision and row cell the same")
        return 1 if lines else 0
    if args.out is None:
        parser.error("give --out FILE to record, or --compare BEFORE AFTER")
    if args.scenes < 1:
        parser.error(f"--scenes: need at least one scene, got {args.scenes}")
    args.out.write_text(json.dumps(record(args.protocol, args.scenes, args.agent, args.image_size), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
