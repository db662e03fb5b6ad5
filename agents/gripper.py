"""The Panda hand as convex pieces in the grasp frame, for collision checks with python-fcl.

The grasp frame is the `panda_grasptarget` link: z is the approach, y the closing axis, origin
between the fingertips. The hand and finger collision meshes of `pybullet_data/franka_panda` are
decomposed with coacd once (cached on disk by mesh hash, like the objects).
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pybullet_data
import trimesh

from dreamgrasp_env.objects.collision import convex_pieces

MESH_DIR = Path(pybullet_data.getDataPath()) / "franka_panda" / "meshes" / "collision"
HAND_TO_GRASP = 0.105  # panda_grasptarget sits 0.105 m along the hand's z axis
FINGER_JOINT_Z = 0.0584
MAX_OPENING = 0.08
FINGER_DEPTH = 0.05  # finger pad length along z


@functools.lru_cache(maxsize=1)
def _pieces() -> tuple[list[np.ndarray], list[np.ndarray]]:
    hand = trimesh.load(MESH_DIR / "hand.obj", force="mesh")
    finger = trimesh.load(MESH_DIR / "finger.obj", force="mesh")
    return convex_pieces(hand)[0], convex_pieces(finger)[0]


def gripper_pieces(width: float) -> list[np.ndarray]:
    """Vertex arrays of the hand's convex pieces in the grasp frame, fingers opened to `width`."""
    width = float(np.clip(width, 0.0, MAX_OPENING))
    hand, finger = _pieces()
    to_grasp = np.array([0.0, 0.0, -HAND_TO_GRASP])
    out = [p + to_grasp for p in hand]
    flip = np.diag([-1.0, -1.0, 1.0])  # the right finger is the left one turned about z
    for sign, R in ((1.0, np.eye(3)), (-1.0, flip)):
        offset = np.array([0.0, sign * width / 2.0, FINGER_JOINT_Z]) + to_grasp
        out += [p @ R.T + offset for p in finger]
    return out
