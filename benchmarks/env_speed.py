"""Env speed on this machine: reset, step and render times, and the coacd cache cold vs warm.

    python benchmarks/env_speed.py [--repeats 3]

Prints a Markdown table and writes it, with the raw numbers, to runs/bench/env_speed.{md,json}.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import gymnasium as gym

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import dreamgrasp_env  # noqa: E402,F401
from agents.agent import NoPlan  # noqa: E402
from agents.perception import OraclePerception  # noqa: E402
from agents.planners.declutter import DeclutterAgent  # noqa: E402
from dreamgrasp_env.sim.camera import render  # noqa: E402


def time_it(fn, repeats: int) -> float:
    samples = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t)
    return statistics.median(samples)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    rows = []
    for n in (2, 4, 6):
        env = gym.make("DreamGrasp/ShelfDeclutter-v1", num_objects=n)
        env.reset(seed=0)  # warm the coacd cache for these instances
        seeds = iter(range(100, 200))
        reset_s = time_it(lambda env=env, seeds=seeds: env.reset(seed=next(seeds)), args.repeats)
        step_s = []
        for s in range(args.repeats):
            obs, info = env.reset(seed=s)
            agent = DeclutterAgent(OraclePerception(env), seed=s)
            try:
                agent.reset(obs, info)
                action = agent.act(obs)
            except NoPlan:
                continue
            finally:
                agent.close()
            t = time.perf_counter()
            _, _, _, _, info = env.step(action)
            step_s.append((time.perf_counter() - t, info["sim_time"], info["reason"]))
        env.close()
        rows.append(
            {
                "what": f"declutter, {n} objects",
                "reset_ms": reset_s * 1e3,
                "step_ms": statistics.median([s[0] for s in step_s]) * 1e3 if step_s else float("nan"),
                "sim_s_per_step": statistics.median([s[1] for s in step_s]) if step_s else float("nan"),
                "step_outcomes": [s[2] for s in step_s],
            }
        )
    env = gym.make("DreamGrasp/ShelfDeclutter-v1", num_objects=4)
    env.reset(seed=0)
    u = env.unwrapped
    render_rows = []
    for px in (128, 256, 512):
        cam = u.cameras[0].with_size(px, px)
        render_rows.append(
            {"px": px, "render_ms": time_it(lambda cam=cam: render(u.sim.client, cam), args.repeats) * 1e3}
        )
    env.close()
    # coacd: a fresh cache folder (cold) against the same call again (warm), on one hollow mug.
    from dreamgrasp_env.objects.collision import convex_pieces
    from dreamgrasp_env.objects.library import ObjectLibrary

    with tempfile.TemporaryDirectory() as tmp:
        os.environ["DREAMGRASP_CACHE"] = tmp
        mesh = ObjectLibrary().mesh("mug/01")
        cold = time_it(lambda: convex_pieces(mesh), 1)
        warm = time_it(lambda: convex_pieces(mesh), args.repeats)
    lines = ["| case | reset ms | step ms (wall) | sim s per step | step outcomes |", "|---|---|---|---|---|"]
    for r in rows:
        cells = [r["what"], f"{r['reset_ms']:.0f}", f"{r['step_ms']:.0f}", f"{r['sim_s_per_step']:.1f}"]
        lines.append("| " + " | ".join([*cells, str(r["step_outcomes"])]) + " |")
    lines += ["", "| render px | ms per view (TinyRenderer) |", "|---|---|"]
    lines += [f"| {r['px']} | {r['render_ms']:.1f} |" for r in render_rows]
    lines += [
        "",
        "| coacd (mug/01) | ms |",
        "|---|---|",
        f"| cold | {cold * 1e3:.0f} |",
        f"| warm (cache hit) | {warm * 1e3:.1f} |",
    ]
    table = "\n".join(lines)
    print(table)
    out = Path("runs/bench")
    out.mkdir(parents=True, exist_ok=True)
    (out / "env_speed.md").write_text(table + "\n")
    (out / "env_speed.json").write_text(
        json.dumps({"rows": rows, "render": render_rows, "coacd_ms": [cold * 1e3, warm * 1e3]}, indent=2)
    )


if __name__ == "__main__":
    main()
