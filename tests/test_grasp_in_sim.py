"""Pick-and-place executed in PyBullet: a ground-truth grasp removes an object; driving into the board collides."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from conftest import find_front_grasp, grasp_pose

from dreamgrasp_env import ENV_IDS
from dreamgrasp_env.utils.transforms import vector_to_pose

pytestmark = pytest.mark.numerics  # outcome-sensitive: .ci/run runs these again under a second CPU variant


def test_grasp_from_ground_truth_removes_a_free_standing_object() -> None:
    env = gym.make(ENV_IDS[0], image_size=32, num_objects=1)
    for seed in range(6):
        env.reset(seed=seed)
        mesh = env.unwrapped.ground_truth().instances[1].mesh
        g = find_front_grasp(env.unwrapped, mesh)
        if g is None:
            continue
        _, reward, term, trunc, info = env.step({"grasp": g})
        assert not info["collision"], info
        assert info["grasped"] == 1 and info["removed"] == [1] and reward == 1.0
        assert info["is_success"] and term
        assert env.unwrapped.ground_truth().instances == {}
        break
    else:
        pytest.fail("no executable ground-truth grasp on six single-object scenes")
    env.close()


def test_grasp_into_the_board_collides() -> None:
    env = gym.make(ENV_IDS[0], image_size=32, num_objects=2)
    env.reset(seed=3)
    board_top = env.unwrapped.shelf.interior_bounds[0, 2]
    lo, hi = env.unwrapped.shelf.interior_bounds
    # A free spot on the board (away from both objects), with the grasp point 1 cm below its surface.
    gt = env.unwrapped.ground_truth()
    centres = [m.mesh.centroid[:2] for m in gt.instances.values()]
    spot = None
    for y in np.linspace(lo[1] + 0.15, hi[1] - 0.15, 9):
        p = np.array([lo[0] + 0.12, y])
        if all(np.linalg.norm(p - c) > 0.16 for c in centres):
            spot = p
            break
    assert spot is not None
    # The steepest reachable approach that ends 1 cm inside the board.
    for pitch in (20.0, 35.0, 45.0):
        g = grasp_pose(np.array([spot[0], spot[1], board_top - 0.01]), np.arctan2(spot[1], spot[0]), np.deg2rad(pitch))
        if env.unwrapped.executor.planner.plan_grasp(vector_to_pose(g)) is not None:
            break
    _, reward, term, trunc, info = env.step({"grasp": g})
    assert info["collision"] and term and not info["is_success"], info
    assert any(a.startswith("robot/") and b == "shelf/board" for a, b in info["collision_bodies"])
    assert info["reason"] == "collision" and "approach" in info["detail"]
    # the same outcome as data: the phase, and each contact's bodies (kind, id, label, link) and phase
    assert info["phase"] == "approach" and info["contacts"]
    board = [c for c in info["contacts"] if c["b"]["label"] == "shelf/board"]
    assert board and all(c["a"]["kind"] == "robot" and c["a"]["link"] and c["b"]["kind"] == "shelf" for c in board)
    assert all(c["phase"] == "approach" for c in board)
    env.close()
