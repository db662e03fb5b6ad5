"""dreamgrasp_env: Gymnasium shelf environments with a simulated Franka Panda (PyBullet).

Importing the package registers the environments under the ``DreamGrasp`` namespace::

    import gymnasium as gym
    import dreamgrasp_env  # noqa: F401

    env = gym.make("DreamGrasp/ShelfDeclutter-v0", num_objects=4)

The action protocol's types: `ActionMode` (the retrieval action's `mode`: PLACE or CARRY_OUT) and
`StepReason` (why a step failed; `info["reason"]` is its value).
"""

from gymnasium.envs.registration import register

from dreamgrasp_env.protocol import ActionMode, StepReason

ENV_IDS: list[str] = []

for _name, _entry in (
    ("ShelfDeclutter-v0", "dreamgrasp_env.envs.shelf_env:ShelfDeclutterEnv"),
    ("TargetRetrieval-v0", "dreamgrasp_env.envs.shelf_env:TargetRetrievalEnv"),
):
    _id = f"DreamGrasp/{_name}"
    register(id=_id, entry_point=_entry, disable_env_checker=False)
    ENV_IDS.append(_id)

__all__ = ["ENV_IDS", "ActionMode", "StepReason"]
