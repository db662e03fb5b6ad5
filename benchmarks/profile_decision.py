"""Where an agent's decisions spend their time: seconds and calls per stage over a protocol's first scenes.

Each episode runs in this process under cProfile; a stage is the cumulative time of the functions named in
STAGES (so nested stages overlap: fcl checks inside a place check count in both, and the table says which
contain which). "planning (all)" is the agent's own clock (`Decision.planning_time`, reset's perception
included), the row every other is a part of.

    python benchmarks/profile_decision.py --protocol retrieval-4-dev --scenes 3 --agent dreamgrasp
    python benchmarks/profile_decision.py --protocol declutter-4-dev --scenes 3 --agent oracle --out runs/bench/profile
"""

from __future__ import annotations

import argparse
import cProfile
import json
import pstats
import time
from pathlib import Path

# stage -> (module path suffix, function name) pairs whose cumulative time it is
STAGES: dict[str, list[tuple[str, str]]] = {
    "reconstruction": [("recon/pipeline.py", "reconstruct")],
    "  recon coarse stage": [("recon/stages/coarse.py", "train_coarse")],
    "  recon refine stage": [("recon/stages/refine.py", "train_refine")],
    "  recon TSDF meshes": [("recon/pipeline.py", "gaussians_to_mesh")],
    "grasp sampling": [("agents/grasps.py", "sample_antipodal")],
    "finger clearance (fcl, per grasp)": [("agents/grasps.py", "__call__")],
    "gripper trajectory checks (fcl)": [("agents/collision.py", "check_grasp_trajectory")],
    "  fcl world queries": [("agents/collision.py", "hits")],
    "arm (wrist) checks (fcl)": [("agents/collision.py", "arm_hits")],
    "IK": [("dreamgrasp_env/sim/kinematics.py", "solve_ik")],
    "grasp-motion plans (IK along lines)": [("dreamgrasp_env/sim/motion.py", "plan_grasp")],
    "OMPL detours": [("dreamgrasp_env/sim/free_motion.py", "free_path")],
    "MPC: obstacle actions (place checks)": [("agents/planners/retrieval.py", "_obstacle_actions")],
    "  place checks": [("agents/planners/common.py", "place_check")],
    "MPC: graspability of predicted scenes": [("agents/planners/retrieval.py", "graspability")],
    "declutter sequence": [("agents/planners/declutter.py", "plan_declutter")],
    "observation-consistency check": [("agents/perception/consistency.py", "contradicted")],
}


def stage_table(stats: pstats.Stats) -> dict[str, tuple[float, int]]:
    """(seconds, calls) per stage from a profile: cumulative time of the matching functions."""
    out: dict[str, tuple[float, int]] = {}
    for stage, keys in STAGES.items():
        seconds, calls = 0.0, 0
        for (path, _, name), (_, ncalls, _, cumulative, _) in stats.stats.items():  # type: ignore[attr-defined]
            if any(path.endswith(suffix) and name == fn for suffix, fn in keys):
                seconds, calls = seconds + cumulative, calls + ncalls
        out[stage] = (seconds, calls)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--protocol", default="retrieval-4-dev")
    parser.add_argument("--scenes", type=int, default=3, help="the protocol's first K scenes")
    parser.add_argument("--agent", default="dreamgrasp")
    parser.add_argument("--image-size", type=int, default=None, help="default: 64 for oracle, 256 for recon agents")
    parser.add_argument("--out", type=Path, default=None, help="also write profile.json and the .prof files here")
    args = parser.parse_args(argv)
    if args.scenes < 1:
        parser.error(f"--scenes: need at least one scene, got {args.scenes}")

    import dreamgrasp_env  # noqa: F401
    from agents.evaluation.episode import EpisodeSpec, run_episode
    from agents.evaluation.protocols import get_protocol
    from agents.registry import check_agent_name

    try:
        check_agent_name(args.agent)
        protocol = get_protocol(args.protocol)
    except (KeyError, ValueError) as error:
        parser.error(str(error))
    seeds = list(protocol.seeds)[: args.scenes]
    size = args.image_size or (64 if args.agent == "oracle" else 256)
    total = pstats.Stats()
    planning, decisions, wall = 0.0, 0, 0.0
    rows = []
    for seed in seeds:
        spec = EpisodeSpec(protocol.env, args.agent, protocol.objects, seed, object_split=protocol.split)
        profiler = cProfile.Profile()
        start = time.perf_counter()
        profiler.enable()
        row = run_episode(spec, None, size)
        profiler.disable()
        wall += time.perf_counter() - start
        planning, decisions = planning + float(row["planning_s"]), decisions + int(row["decisions"])
        rows.append(row)
        total.add(profiler)
        if args.out:
            args.out.mkdir(parents=True, exist_ok=True)
            profiler.dump_stats(str(args.out / f"seed{spec.seed}.prof"))
        print(
            f"seed {spec.seed}: success {row['success']}, {row['decisions']} decisions, planning "
            f"{float(row['planning_s']):.1f} s, {row['failure'] or 'ok'}",
            flush=True,
        )
    table = stage_table(total)
    n = len(seeds)
    print(
        f"\n{args.agent} on {args.protocol}, first {n} scenes: {decisions} decisions, "
        f"{planning:.1f} s planning ({planning / max(decisions, 1):.1f} s per decision), {wall:.1f} s wall\n"
    )
    print("| stage | seconds | per decision | share of planning | calls |")
    print("|---|---|---|---|---|")
    print(f"| planning (all) | {planning:.1f} | {planning / max(decisions, 1):.2f} | 100 % | {decisions} |")
    for stage, (seconds, calls) in table.items():
        share = 100 * seconds / planning if planning else float("nan")
        print(f"| {stage} | {seconds:.1f} | {seconds / max(decisions, 1):.2f} | {share:.0f} % | {calls} |")
    if args.out:
        stages = {k: {"seconds": s, "calls": c} for k, (s, c) in table.items()}
        summary = {
            "protocol": args.protocol,
            "agent": args.agent,
            "scenes": n,
            "decisions": decisions,
            "planning_s": planning,
            "wall_s": wall,
            "stages": stages,
            "rows": rows,
        }
        (args.out / "profile.json").write_text(json.dumps(summary, indent=1, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
