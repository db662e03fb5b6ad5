"""Canonical instance names (issue 15): the same scene named differently is the same reconstruction and plan.

The simulator's masks and the RGB segmenter name a scene's instances differently. `recon_input` renames them
by where their masks lie, so recon's random draws and the declutter planner's grasp order follow the scene.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from conftest import TINY_RECON

import dreamgrasp_env  # noqa: F401
from agents.motion import AgentMotion
from agents.perception import ReconPerception, recon_input
from agents.perception.views import canonical_names, renamed_masks
from agents.planners.common import PlannerConfig
from agents.planners.declutter import plan_declutter
from dreamgrasp_env.sim.shelf import ShelfGeometry

pytestmark = pytest.mark.numerics  # outcome-sensitive: .ci/run runs these again under a second CPU variant

PERMUTATIONS = ({1: 3, 2: 1, 3: 2}, {1: 7, 2: 5, 3: 6})


@pytest.fixture(scope="module")
def shelf_scene():
    """Three objects on the shelf: (obs with the simulator's masks, info)."""
    env = gym.make("DreamGrasp/ShelfDeclutter-v1", image_size=96, num_objects=3, obs_mode="rgb+masks")
    obs, info = env.reset(seed=3)
    env.close()
    return obs, info


def renamed(obs: dict, info: dict, perm: dict[int, int]) -> tuple[dict, dict]:
    """The observation with every instance id i of both views called perm[i] (labels too)."""
    labels = {perm[int(i)]: v for i, v in info["labels"].items()}
    return {**obs, "masks": renamed_masks(obs["masks"], perm)}, {**info, "labels": labels}


def test_canonical_names_follow_the_masks_not_the_ids(shelf_scene):
    obs, info = shelf_scene
    names = canonical_names(obs["masks"])
    assert sorted(names.values()) == list(range(1, len(names) + 1))
    ref = obs["masks"][0]
    u = {i: np.argwhere(ref == i)[:, 1].mean() for i in names if (ref == i).any()}
    assert sorted(u, key=u.get) == sorted(u, key=names.get)  # left to right in the reference view
    base = recon_input(obs, info)
    for perm in PERMUTATIONS:
        given = recon_input(*renamed(obs, info, perm))
        assert np.array_equal(given.views["masks"], base.views["masks"]), perm
        assert given.labels == base.labels
        assert given.source_ids == {j: perm[i] for j, i in base.source_ids.items()}


def test_permuting_both_views_ids_changes_neither_reconstruction_nor_plan(shelf_scene):
    obs, info = shelf_scene
    geometry = ShelfGeometry.from_dict(info["shelf"])
    motion = AgentMotion(geometry)
    runs = []
    try:
        for perm in ({1: 1, 2: 2, 3: 3}, PERMUTATIONS[1]):  # ids moved and with gaps (a reconstruction each)
            perception = ReconPerception("dreamgrasp_agent_fast", TINY_RECON)
            scene = perception.perceive(*renamed(obs, info, perm))
            last = perception.last  # the reconstruction is renamed at the boundary too: no canonical id leaks
            assert {i.id for i in last.instances} == set(scene.instances) | set(scene.lost_instances), perm
            assert set(last.segmentation.instance_ids) == {i.id for i in last.instances}
            assert set(np.unique(last.views.masks.numpy())) - {0} <= set(perm.values())
            sequence, _, why = plan_declutter(scene, geometry, motion, np.random.default_rng(0), PlannerConfig())
            runs.append((perm, scene, sequence, why))
    finally:
        motion.close()
    (_, scene0, seq0, why0), others = runs[0], runs[1:]
    assert seq0, f"the control plans nothing: {why0}"
    for perm, scene, sequence, why in others:
        assert list(scene.instances) == [perm[i] for i in scene0.instances], "keyed by the observation's ids"
        for i, inst in scene0.instances.items():
            assert np.array_equal(scene.instances[perm[i]].mesh.vertices, inst.mesh.vertices), (perm, i)
        assert why == why0
        assert [perm[g.instance_id] for g in seq0] == [g.instance_id for g in sequence], perm
        assert all(np.array_equal(a.pose, b.pose) for a, b in zip(seq0, sequence, strict=True))


def test_without_canonical_names_the_reconstruction_would_follow_the_naming(shelf_scene):
    """The control for the test above: recon itself draws in id order, so the renaming is what makes it pass."""
    from recon import load_preset, reconstruct

    obs, info = shelf_scene
    base = recon_input(obs, info)
    perm = PERMUTATIONS[0]
    views = dict(base.views, masks=renamed_masks(base.views["masks"], perm))
    labels = {perm[i]: v for i, v in base.labels.items()}
    cfg = load_preset("dreamgrasp_agent_fast", TINY_RECON)
    first = reconstruct(base.views, base.labels, base.workspace, cfg, progress=False)
    second = reconstruct(views, labels, base.workspace, cfg, progress=False)
    assert not np.allclose(first.model.means.detach().numpy(), second.model.means.detach().numpy())


def test_an_unmapped_id_raises_instead_of_passing_through(shelf_scene):
    obs, info = shelf_scene
    given = recon_input(obs, info)
    with pytest.raises(KeyError, match="has no observation id"):
        given.source_id(max(given.source_ids) + 1)
