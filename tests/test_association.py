"""Cross-view association (recon.association): ids shared by geometry and colour, not by the input's numbering."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import TINY_RECON

from recon.association import associate, associate_views
from recon.config import load_preset
from recon.pipeline import reconstruct
from recon.priors.beliefs import silhouette_beliefs
from recon.synthetic import SHELF_WORKSPACE, demo_primitives, front_views
from recon.views import Workspace, make_views

pytestmark = pytest.mark.numerics  # outcome-sensitive: .ci/run runs these again under a second CPU variant

LABELS = {1: "ball", 2: "box", 3: "can"}


@pytest.fixture(scope="module")
def scene():
    return front_views(demo_primitives(), size=96)


def permuted(scene: dict, view: int, perm: dict[int, int]) -> dict:
    """The scene with the ids of one view renamed by `perm` (old -> new)."""
    masks = scene["masks"].copy()
    for old, new in perm.items():
        masks[view][scene["masks"][view] == old] = new
    return {**scene, "masks": masks}


def test_association_undoes_a_permutation_of_one_views_ids(scene):
    for perm in ({1: 2, 2: 1}, {1: 3, 2: 1, 3: 2}, {1: 7, 2: 5, 3: 6}, {}):
        out = associate(
            permuted(scene, 1, perm)["masks"], scene["rgb"], scene["K"], scene["cam2world"], SHELF_WORKSPACE
        )
        assert np.array_equal(out.masks, scene["masks"]), perm
        assert out.mapping[1] == {perm.get(i, i): i for i in (1, 2, 3)}


def test_an_instance_one_view_does_not_show_keeps_an_id_of_its_own(scene):
    masks = scene["masks"].copy()
    masks[0][masks[0] == 3] = 0  # the can is hidden in view 0
    masks[1][scene["masks"][1] == 3] = 1  # and carries the ball's id in view 1 ...
    masks[1][scene["masks"][1] == 1] = 3  # ... whose own pixels carry id 3
    out = associate(masks, scene["rgb"], scene["K"], scene["cam2world"], SHELF_WORKSPACE)
    assert out.mapping[1][3] == 1 and out.mapping[1][2] == 2
    can = out.mapping[1][1]
    assert can not in (1, 2) and np.array_equal(out.masks[1] == can, scene["masks"][1] == 3)


def test_bad_input_is_one_line(scene):
    with pytest.raises(ValueError, match="must agree"):
        associate(scene["masks"][:1], scene["rgb"], scene["K"], scene["cam2world"], SHELF_WORKSPACE)
    with pytest.raises(ValueError, match="reference view 5"):
        associate(scene["masks"], scene["rgb"], scene["K"], scene["cam2world"], SHELF_WORKSPACE, reference=5)


def test_builtin_prior_and_pipeline_are_the_same_when_one_views_ids_are_permuted(scene):
    ws = Workspace.from_any(SHELF_WORKSPACE)
    perm = {1: 3, 2: 1, 3: 2}
    other = permuted(scene, 1, perm)
    # The prior's beliefs on the associated views: identical.
    cfg = load_preset("dreamgrasp_builtin_fast").prior
    beliefs = []
    for s in (scene, other):
        views, labels = make_views(s, {1: "object", 2: "object", 3: "object"})
        shared, _ = associate_views(views, labels, ws)
        beliefs.append(silhouette_beliefs(shared, ws, float(ws.lower[2]), cfg))
    assert sorted(beliefs[0]) == sorted(beliefs[1]) == [1, 2, 3]
    for i in beliefs[0]:
        assert np.array_equal(beliefs[0][i].points, beliefs[1][i].points)
    # The pipeline (a few iterations of the built-in-prior preset): the same instances and geometry.
    runs = [
        reconstruct(s, LABELS, SHELF_WORKSPACE, load_preset("dreamgrasp_builtin_fast", TINY_RECON), progress=False)
        for s in (scene, other)
    ]
    a, b = runs
    assert [(i.id, i.label) for i in a.instances] == [(i.id, i.label) for i in b.instances] == list(LABELS.items())
    assert torch.equal(a.views.masks, b.views.masks)
    assert torch.allclose(a.model.means, b.model.means)
    assert a.priors == b.priors


def test_an_over_segmented_object_is_joined_in_either_view(scene):
    masks = scene["masks"].copy()
    rows = np.flatnonzero((masks[1] == 2).any(1))
    lower_half = (masks[1] == 2) & (np.arange(masks.shape[1])[:, None] > rows.mean())
    masks[1][lower_half] = 9  # the box split in two in view 1
    out = associate(masks, scene["rgb"], scene["K"], scene["cam2world"], SHELF_WORKSPACE)
    assert np.array_equal(out.masks, scene["masks"]) and out.mapping[1][9] == 2
    masks = scene["masks"].copy()
    masks[0][(scene["masks"][0] == 2) & (np.arange(masks.shape[1])[:, None] > rows.mean())] = 9
    out = associate(masks, scene["rgb"], scene["K"], scene["cam2world"], SHELF_WORKSPACE)
    assert np.array_equal(out.masks[0], scene["masks"][0]) and out.mapping[0][9] == 2  # also in the reference view


def test_shared_ids_are_kept_as_given(scene):
    """`reconstruct(..., shared_ids=True)` (the agents' and the benchmark's input: the simulator's masks or the RGB
    path's own association) does not associate again: view 1's ids stay as given, where association would rename
    them (and, where it fails to match, split one object in two)."""
    other = permuted(scene, 1, {1: 3, 2: 1, 3: 2})
    config = load_preset("dreamgrasp_builtin_fast", {**TINY_RECON, "resolution": 96})  # the scene's own size
    run = reconstruct(other, LABELS, SHELF_WORKSPACE, config, False, shared_ids=True)
    masks = run.views.masks.cpu().numpy()
    assert np.array_equal(masks, other["masks"]) and not np.array_equal(masks, scene["masks"])
    assert sorted(i.id for i in run.instances) == [1, 2, 3]
