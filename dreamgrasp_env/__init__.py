"""dreamgrasp_env: Gymnasium shelf environments with a simulated Franka Panda (PyBullet).

Importing the package registers the environments under the ``DreamGrasp`` namespace::

    import gymnasium as gym
    import dreamgrasp_env  # noqa: F401

    env = gym.make("DreamGrasp/ShelfDeclutter-v1", num_objects=4)

`LATEST_ENV_IDS` names the current version of each env (declutter, retrieval); `ENV_IDS` every registered
id, out-of-date versions too (as `gym.registry` holds them); `DEPRECATED_ENV_IDS` maps an out-of-date id to
its env's current one. The env classes' docstrings give each version's history.

The action protocol's types: `ActionMode` (the retrieval action's `mode`: PLACE or CARRY_OUT) and
`StepReason` (why a step failed; `info["reason"]` is its value).
"""

from gymnasium.envs.registration import register

from dreamgrasp_env.protocol import ActionMode, StepReason

# Every registered version, each env's current one first. `gym.make` of an older version still makes its env and,
# since a newer version is registered, Gymnasium warns (DeprecationWarning): "The environment
# DreamGrasp/ShelfDeclutter-v0 is out of date. You should consider upgrading to version `v1`."
_VERSIONS = (  # (name, version, entry point, keyword defaults that version keeps)
    ("ShelfDeclutter", 1, "dreamgrasp_env.envs.shelf_env:ShelfDeclutterEnv", {}),
    ("TargetRetrieval", 1, "dreamgrasp_env.envs.shelf_env:TargetRetrievalEnv", {}),
    # v0's ids make today's envs (protocol v2's declutter sampler, the target prompt) with v0's default object
    # split, "train": kept so runs naming them resume; the current versions default to the CLI's "test".
    ("ShelfDeclutter", 0, "dreamgrasp_env.envs.shelf_env:ShelfDeclutterEnv", {"object_split": "train"}),
    ("TargetRetrieval", 0, "dreamgrasp_env.envs.shelf_env:TargetRetrievalEnv", {"object_split": "train"}),
)

ENV_IDS: list[str] = []
DEPRECATED_ENV_IDS: dict[str, str] = {}
_latest: dict[str, str] = {}  # env name -> its current id

for _name, _version, _entry, _kwargs in _VERSIONS:
    _id = f"DreamGrasp/{_name}-v{_version}"
    register(id=_id, entry_point=_entry, disable_env_checker=False, kwargs=_kwargs)
    ENV_IDS.append(_id)
    if _latest.setdefault(_name, _id) != _id:
        DEPRECATED_ENV_IDS[_id] = _latest[_name]

LATEST_ENV_IDS: list[str] = list(_latest.values())

__all__ = ["DEPRECATED_ENV_IDS", "ENV_IDS", "LATEST_ENV_IDS", "ActionMode", "StepReason"]
