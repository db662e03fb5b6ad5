"""The object library's acceptance test: every instance that enters a scene is graspable by the oracle
alone in the shelf (`agents.evaluation.library_check`); the excluded ones are named with a reason.

Planning only (collision-free approach and retreat, IK along the motion, wrist clear) at two seeded
placements per object, seeds the benchmark does not use; `benchmarks/library_graspability.py
--execute` also carries every object out in simulation at more placements.
"""

from __future__ import annotations

import gymnasium as gym
import pytest

import dreamgrasp_env  # noqa: F401
from agents.evaluation.library_check import check_object
from agents.registry import make_agent
from dreamgrasp_env.objects.library import EXCLUDED, default_library

NAMES = default_library().names("all")
SEEDS = [101, 102]


@pytest.fixture(scope="module")
def env_and_agent():
    env = gym.make("DreamGrasp/ShelfDeclutter-v1", num_objects=1, image_size=32)
    agent = make_agent("oracle", env, seed=0)
    yield env, agent
    agent.close()
    env.close()


def test_excluded_instances_never_enter_a_scene() -> None:
    lib = default_library()
    assert EXCLUDED and all(name in lib.specs and reason for name, reason in EXCLUDED.items())
    for split in ("train", "test", "all"):
        assert not set(lib.names(split)) & set(EXCLUDED)
    assert set(lib.names("all", include_excluded=True)) >= set(EXCLUDED)


@pytest.mark.parametrize("name", NAMES)
def test_every_library_object_has_an_executable_oracle_grasp_alone_in_the_shelf(name: str, env_and_agent) -> None:
    env, agent = env_and_agent
    trials = check_object(name, SEEDS, execute=False, env=env, agent=agent)
    failed = [(t.seed, t.reason) for t in trials if not t.ok]
    assert not failed, failed
