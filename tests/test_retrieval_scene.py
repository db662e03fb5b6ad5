"""Retrieval scenes: the target is blocked by obstacles at reset and free once they are gone (sweep test)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from dreamgrasp_env import ENV_IDS
from dreamgrasp_env.envs.blocking import blocked_fraction, is_retrieval_scene

pytestmark = pytest.mark.numerics  # outcome-sensitive: .ci/run runs these again under a second CPU variant


def test_target_blocked_then_free() -> None:
    env = gym.make(ENV_IDS[1], image_size=32)
    for seed in (0, 1):
        _, info = env.reset(seed=seed)
        gt = env.unwrapped.ground_truth()
        tid = info["target"]["id"]
        target = gt.instances[tid].mesh
        obstacles = [t.mesh for i, t in gt.instances.items() if i != tid]
        assert is_retrieval_scene(target, obstacles, env.unwrapped.shelf)
        blocked, shelf_only = blocked_fraction(target, obstacles, env.unwrapped.shelf)
        assert blocked == 1.0 and shelf_only < 1.0
        # The target stands in the back part of the compartment.
        lo, hi = env.unwrapped.shelf.interior_bounds
        assert target.centroid[0] > lo[0] + 0.5 * (hi[0] - lo[0])
    env.close()


def test_sweep_sees_an_unblocked_target() -> None:
    import trimesh

    from dreamgrasp_env.sim.shelf import Shelf

    shelf = Shelf()
    lo, hi = shelf.interior_bounds
    target = trimesh.creation.cylinder(radius=0.03, height=0.12)
    target.apply_translation([lo[0] + 0.25, 0.0, lo[2] + 0.06])
    assert blocked_fraction(target, [], shelf)[0] < 0.5
    wall = trimesh.creation.box((0.03, 0.5, 0.3))
    wall.apply_translation([lo[0] + 0.08, 0.0, lo[2] + 0.15])
    assert blocked_fraction(target, [wall], shelf)[0] == 1.0
    assert not np.isnan(blocked_fraction(target, [wall], shelf)[1])
