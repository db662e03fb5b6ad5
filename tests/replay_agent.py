"""A user agent that fails on purpose, fast and the same way every time (tests/test_replays.py): it grasps the
object nearest the opening straight in along +x, but 1 cm below the board's top, so the fingers run into the
board's front edge on the way in (a collision, which ends the episode). It says its belief: the true
objects' convex hulls (a user's agent may have `belief()`; the eval page shows it)."""

import numpy as np

FRONT_APPROACH = [0.0, np.sqrt(0.5), 0.0, np.sqrt(0.5)]  # xyzw: the gripper's z (approach) along world +x
BELOW_BOARD_M = 0.01


class FingerIntoObject:
    def __init__(self, env, seed: int) -> None:
        self.env = env.unwrapped

    def reset(self, obs: dict, info: dict) -> None:
        self.board_top = float(info["shelf"]["interior_bounds"][0][2])

    def belief(self) -> dict:
        return {i: t.mesh.convex_hull for i, t in self.env.ground_truth().instances.items()}

    def act(self, obs: dict, info: dict) -> dict:
        nearest = min(self.env.ground_truth().instances.values(), key=lambda o: o.pose[0, 3])
        lower, upper = nearest.mesh.bounds
        centre = 0.5 * (lower + upper)
        centre[2] = self.board_top - BELOW_BOARD_M
        return {"grasp": np.array([*centre, *FRONT_APPROACH], dtype=np.float32)}


def make_agent(env, seed: int) -> FingerIntoObject:
    return FingerIntoObject(env, seed)
