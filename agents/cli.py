"""The `dreamgrasp` command line.

`dreamgrasp demo --out DIR` runs one seeded episode of each env and saves what it saw: the two
input views, their instance masks, a third-person frame per step, and a JSON summary with the
config, seed, versions and timings. Until the planner agents land, each step's grasp comes from
a ground-truth grasp search (an oracle), so the episode is real simulation end to end.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np


def _versions() -> dict[str, str]:
    import importlib.metadata as md

    out = {"python": platform.python_version()}
    for pkg in ("dreamgrasp", "gymnasium", "pybullet", "numpy", "trimesh", "coacd", "python-fcl", "ruckig", "torch"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = "missing"
    return out


def _save_views(obs: dict, path: Path) -> None:
    from PIL import Image

    rgb = np.concatenate(list(obs["rgb"]), axis=1)
    rows = [rgb]
    if "masks" in obs:
        masks = np.concatenate(list(obs["masks"]), axis=1)
        palette = (np.random.default_rng(0).uniform(60, 255, (256, 3))).astype(np.uint8)
        palette[0] = 0
        rows.append(palette[masks])
    Image.fromarray(np.concatenate(rows, axis=0)).save(path)


def _oracle_grasp(env) -> np.ndarray | None:
    """A ground-truth grasp the env can execute, front-most object first (stand-in for the agents)."""
    from dreamgrasp_env.utils.transforms import matrix_to_quat

    gt = env.ground_truth()
    target = getattr(env, "target_id", None)
    order = sorted(gt.instances, key=lambda i: gt.instances[i].mesh.bounds[0, 0])
    if target in order:  # retrieval: the target last, obstacles first
        order = [i for i in order if i != target] + [target]
    for i in order:
        mesh = gt.instances[i].mesh
        lo, hi = mesh.bounds
        c = mesh.bounding_box.centroid
        for frac in (0.5, 0.65, 0.35):
            p = np.array([c[0], c[1], lo[2] + frac * (hi[2] - lo[2])])
            for pitch in np.deg2rad((0.0, 15.0, -10.0, 25.0)):
                for dyaw in np.deg2rad((0.0, 15.0, -15.0, 30.0, -30.0)):
                    yaw = np.arctan2(p[1], p[0]) + dyaw
                    z = np.array([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), -np.sin(pitch)])
                    y = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
                    g = np.r_[p, matrix_to_quat(np.column_stack([np.cross(y, z), y, z]))]
                    if env.executor.planner.plan_grasp(g[:3], g[3:], clear=True) is not None:
                        return g
    return None


def run_demo(out: Path, seed: int, num_objects: int, image_size: int) -> dict:
    import gymnasium as gym
    from PIL import Image
    from tqdm import tqdm

    import dreamgrasp_env

    out.mkdir(parents=True, exist_ok=True)
    summary: dict = {"seed": seed, "num_objects": num_objects, "image_size": image_size, "versions": _versions()}
    summary["episodes"] = []
    for env_id in tqdm(dreamgrasp_env.ENV_IDS, desc="episodes"):
        name = env_id.split("/")[1]
        env = gym.make(env_id, num_objects=num_objects, image_size=image_size, render_mode="rgb_array")
        t0 = time.perf_counter()
        obs, info = env.reset(seed=seed)
        labels = info["labels"]
        reset_s = time.perf_counter() - t0
        _save_views(obs, out / f"{name}_views_step0.png")
        Image.fromarray(env.render()).save(out / f"{name}_third_person_step0.png")
        steps = []
        place = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])
        unwrapped = env.unwrapped
        side = info["shelf"]["side_table"]
        done = False
        while not done:
            grasp = _oracle_grasp(unwrapped)
            if grasp is None:
                steps.append({"reason": "no executable grasp found"})
                break
            if unwrapped.task_name == "retrieval":  # obstacles go onto the side table, gripper pointing down
                c = np.array(side["center"])
                top = c[2] + side["half_extents"][2]
                k = len(steps)
                place = np.r_[c[0] - 0.06 + 0.06 * (k % 3), c[1] + 0.05 - 0.05 * (k // 3), top + 0.12, 1.0, 0, 0, 0]
            t = time.perf_counter()
            obs, reward, terminated, truncated, info = env.step({"grasp": grasp, "place": place})
            steps.append(
                {
                    "grasp": grasp.round(4).tolist(),
                    "reward": reward,
                    "reason": info["reason"],
                    "detail": info["detail"],
                    "grasped": info["grasped"],
                    "removed": info["removed"],
                    "collision_bodies": info["collision_bodies"],
                    "wall_s": round(time.perf_counter() - t, 3),
                    "sim_s": round(info["sim_time"], 2),
                }
            )
            k = len(steps)
            _save_views(obs, out / f"{name}_views_step{k}.png")
            Image.fromarray(env.render()).save(out / f"{name}_third_person_step{k}.png")
            done = terminated or truncated
        summary["episodes"].append(
            {
                "env": env_id,
                "labels": labels,
                "target": getattr(unwrapped, "target_id", None),
                "success": bool(info.get("is_success", False)),
                "steps": steps,
                "reset_s": round(reset_s, 3),
            }
        )
        env.close()
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    return summary


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="dreamgrasp", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="one seeded episode of each env, pictures and a summary saved")
    demo.add_argument("--out", type=Path, default=Path("runs/demo"))
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--objects", type=int, default=4)
    demo.add_argument("--image-size", type=int, default=256)
    args = parser.parse_args(argv)
    if args.command == "demo":
        summary = run_demo(args.out, args.seed, args.objects, args.image_size)
        for ep in summary["episodes"]:
            reasons = [s["reason"] for s in ep["steps"]]
            print(f"{ep['env']}: success={ep['success']} steps={len(ep['steps'])} reasons={reasons}")
        print(f"pictures and summary.json in {args.out.resolve()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
