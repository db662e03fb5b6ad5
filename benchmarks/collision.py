"""Gripper collision checks per second against a 5-object shelf scene (python-fcl, coacd gripper).

    python benchmarks/collision.py [--poses 2000]

Prints a table and writes runs/bench/collision.{md,json}.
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
from agents.collision import GripperBody  # noqa: E402
from agents.grasps import sample_antipodal  # noqa: E402
from agents.perception import OraclePerception  # noqa: E402
from agents.planners.common import check, world_of  # noqa: E402
from benchmarks.report import save_measures  # noqa: E402
from dreamgrasp_env.sim.shelf import ShelfGeometry  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--poses", type=int, default=2000)
    args = ap.parse_args()
    env = gym.make("DreamGrasp/ShelfDeclutter-v1", num_objects=5, image_size=32)
    obs, info = env.reset(seed=0)
    scene = OraclePerception(env).perceive(obs, info)
    shelf = ShelfGeometry.from_dict(info["shelf"])
    t = time.perf_counter()
    world = world_of(scene, shelf)
    build_ms = (time.perf_counter() - t) * 1e3
    rng = np.random.default_rng(0)
    lo, hi = shelf.interior_bounds
    poses = []
    for _ in range(args.poses):
        T = np.eye(4)
        yaw, pitch = rng.uniform(-0.6, 0.6), rng.uniform(0.0, 0.6)
        z = np.array([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), -np.sin(pitch)])
        y = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
        T[:3, :3] = np.column_stack([np.cross(y, z), y, z])
        T[:3, 3] = rng.uniform(lo, hi)
        poses.append(T)
    body = GripperBody(0.08)
    world.hits(body, poses[:1])  # build the gripper's tree once
    t = time.perf_counter()
    hits = sum(bool(world.hits(body, [T])) for T in poses)
    pose_s = time.perf_counter() - t
    inst = scene.instances[1]
    grasps = sample_antipodal(inst.mesh, 1, rng)[:100]
    t = time.perf_counter()
    checks_before = world.checks
    for g in grasps:
        check(world, scene, g)
    traj_s = time.perf_counter() - t
    poses_per_traj = (world.checks - checks_before) / max(len(grasps), 1)
    env.close()
    rows = {
        "world build ms (5 hulls + shelf)": round(build_ms, 1),
        "gripper poses checked per s": round(args.poses / pose_s),
        "fraction of random poses in collision": round(hits / args.poses, 3),
        "grasp trajectories (approach + lifted retreat with hull) per s": round(len(grasps) / traj_s, 1),
        "via-poses per trajectory": round(poses_per_traj, 1),
    }
    save_measures("collision", rows, vars(args))


if __name__ == "__main__":
    main()
