"""A custom agent: `dreamgrasp eval --agent examples/custom_agent.py:make_agent ...` (or my_pkg.my_module:make_agent).

The factory takes the env and a seed and returns an object with reset(obs, info) and act(obs, info) -> action.
This one picks the object nearest the shelf's opening first, straight in along +x at its centre, from the
simulator's ground truth (as the oracle perceives), and carries it out to the bin (ShelfDeclutter-v1).
"""

import numpy as np

from agents import NoPlan

FRONT_APPROACH = [0.0, np.sqrt(0.5), 0.0, np.sqrt(0.5)]  # xyzw: the gripper's z (approach) along world +x


class NearestFirst:
    def __init__(self, env, seed: int) -> None:
        self.env = env.unwrapped  # ground_truth() lives on the env itself, under gymnasium's wrappers

    def reset(self, obs: dict, info: dict) -> None:
        pass

    def act(self, obs: dict, info: dict) -> dict:
        objects = self.env.ground_truth().instances.values()
        if not objects:
            raise NoPlan("no object left")
        nearest = min(objects, key=lambda o: o.pose[0, 3])
        lower, upper = nearest.mesh.bounds
        centre = 0.5 * (lower + upper)
        return {"grasp": np.array([*centre, *FRONT_APPROACH], dtype=np.float32)}


def make_agent(env, seed: int) -> NearestFirst:
    return NearestFirst(env, seed)
