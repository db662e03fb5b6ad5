"""The Gymnasium loop: make a shelf env, reset it, step it until the episode ends.

    python examples/gym_loop.py --objects 2 --seed 0
    python examples/gym_loop.py --objects 2 --video runs/videos   # an MP4 of the arm moving (the video extra)

The actions here are scripted: the object nearest the shelf's opening, grasped straight in along +x at its
centre (positions from the simulator's ground truth, as an oracle would have them), carried out to the bin.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import dreamgrasp_env  # noqa: F401 - registers DreamGrasp/ShelfDeclutter-v1 and DreamGrasp/TargetRetrieval-v1

FRONT = [0.0, np.sqrt(0.5), 0.0, np.sqrt(0.5)]  # quaternion xyzw: the gripper's approach (z) axis along world +x


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--image-size", type=int, default=64)
    parser.add_argument("--video", default=None, help="folder for an MP4 (a frame every 24 physics steps)")
    args = parser.parse_args()

    env = gym.make(
        "DreamGrasp/ShelfDeclutter-v1",
        num_objects=args.objects,
        image_size=args.image_size,
        object_split="test",
        render_mode="rgb_array",
        render_substeps=24 if args.video else 0,
    )
    if args.video:
        from dreamgrasp_env.wrappers import RecordVideo

        env = RecordVideo(env, args.video, episode_trigger=lambda _: True, name_prefix="gym_loop")
    obs, info = env.reset(seed=args.seed)
    print(f"labels {info['labels']}; rgb {obs['rgb'].shape}, masks {obs['masks'].shape}")
    done = False
    while not done:
        objects = env.unwrapped.ground_truth().instances.values()
        nearest = min(objects, key=lambda o: o.pose[0, 3])
        centre = nearest.mesh.bounds.mean(axis=0)
        action = {"grasp": np.array([*centre, *FRONT], dtype=np.float32)}
        obs, reward, terminated, truncated, info = env.step(action)
        print(
            f"step {info['steps']}: grasped {info['grasped']}, reward {reward}, reason {info['reason']}, "
            f"removed {info['removed']}"
        )
        done = terminated or truncated
    print(f"success {info['is_success']}")
    env.close()


if __name__ == "__main__":
    main()
