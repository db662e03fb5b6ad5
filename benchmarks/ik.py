"""IK and grasp-motion planning speed on the agent's kinematic Panda (the planners' main cost).

    python benchmarks/ik.py [--grasps 60] [--seed 0]

Plans the approach, lift and retreat of the best antipodal grasps on a 4-object oracle scene and
times `solve_ik` and `plan_grasp`. Prints a table and writes runs/bench/ik.{md,json}, with the
planned joint paths' checksum so that a speed change can show it plans the same motions.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import dreamgrasp_env  # noqa: E402,F401
from agents.grasps import sample_antipodal  # noqa: E402
from agents.motion import AgentMotion  # noqa: E402
from agents.perception import OraclePerception  # noqa: E402
from benchmarks.report import save_measures  # noqa: E402
from dreamgrasp_env.sim.shelf import ShelfGeometry  # noqa: E402
from dreamgrasp_env.utils.transforms import matrix_to_pose  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--grasps", type=int, default=60)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    env = gym.make("DreamGrasp/ShelfDeclutter-v1", num_objects=4, image_size=32)
    obs, info = env.reset(seed=args.seed)
    scene = OraclePerception(env).perceive(obs, info)
    env.close()
    motion = AgentMotion(ShelfGeometry.from_dict(info["shelf"]))
    rng = np.random.default_rng(args.seed)
    per = max(args.grasps // len(scene.instances), 1)
    grasps = [g for i, inst in sorted(scene.instances.items()) for g in sample_antipodal(inst.mesh, i, rng)[:per]]
    kin = motion.kin
    t = time.perf_counter()
    solved = sum(kin.solve_ik(*matrix_to_pose(g.pose), restarts=4).q is not None for g in grasps)
    ik_s = time.perf_counter() - t
    t = time.perf_counter()
    plans = [motion.grasp_paths(g.pose) for g in grasps]
    plan_s = time.perf_counter() - t
    feasible = [p for p in plans if p is not None]
    checksum = float(sum(np.abs(np.concatenate(p)).sum() for p in feasible))
    motion.close()
    rows = {
        "grasp poses": len(grasps),
        "solve_ik ms per pose (4 restarts)": round(1e3 * ik_s / len(grasps), 1),
        "poses solved": solved,
        "plan_grasp ms per grasp (approach, lift, retreat, clear)": round(1e3 * plan_s / len(grasps), 1),
        "grasps with a plan": len(feasible),
        "joint-path checksum": round(checksum, 3),
    }
    save_measures("ik", rows, vars(args))


if __name__ == "__main__":
    main()
