"""RGB-only perception (issue 15): the default segmenter, labels without ground truth, the rgb path into recon,
and the SAM loader on tiny random weights."""

from __future__ import annotations

import colorsys

import gymnasium as gym
import numpy as np
import pytest
from conftest import TINY_RECON

import dreamgrasp_env  # noqa: F401
from agents.perception import ReconPerception, recon_input
from agents.perception.segmentation import (
    NEUTRAL_LABEL,
    ForegroundComponents,
    ShelfSegmenter,
    match_instances,
    perceive_views,
)
from agents.perception.views import canonical_names, renamed_masks

SIZE = 128


@pytest.fixture(scope="module")
def touching():
    """A cup and, touching it right behind, a bottle of a similar red (HSV hues 0.02 and 0.03, saturation and
    value 0.8): one blob of foreground in both views. (obs with the simulator's masks, info)"""
    env = gym.make("DreamGrasp/ShelfDeclutter-v1", image_size=SIZE, obs_mode="rgb+masks")
    _, info = env.reset(seed=0, options={"objects": ["cup/02", "bottle/03"]})
    u = env.unwrapped
    c = u.sim.client
    bodies = [u.objects[i].body for i in sorted(u.objects)]
    radius = [0.5 * float(np.max(np.subtract(*c.getAABB(b)[::-1])[:2])) for b in bodies]
    for b, x, hue in ((bodies[0], 0.62, 0.02), (bodies[1], 0.62 + sum(radius), 0.03)):
        pos, quat = c.getBasePositionAndOrientation(b)
        c.resetBasePositionAndOrientation(b, (x, 0.0, pos[2]), quat)
        c.changeVisualShape(b, -1, rgbaColor=(*colorsys.hsv_to_rgb(hue, 0.8, 0.8), 1.0))
    lo = [np.array(c.getAABB(b)[0]) for b in bodies]
    hi = [np.array(c.getAABB(b)[1]) for b in bodies]
    assert abs(hi[0][0] - lo[1][0]) < 2e-3  # their boxes touch
    obs = u._observation()
    env.close()
    return obs, info


def test_two_touching_objects_of_similar_colour_are_two_instances(touching):
    obs, info = touching
    truth = obs["masks"]
    assert all(len(np.unique(m)) == 3 for m in truth)  # both objects show in both views
    for segmenter, split in ((ShelfSegmenter(), True), (ForegroundComponents(), False)):
        masks = segmenter.segment(obs["rgb"], obs["intrinsic_cv"], obs["cam2world"], info["shelf"])
        for v in range(2):
            _, ious = match_instances(masks[v], truth[v])
            assert (min(ious.values()) > 0.9) == split, (segmenter.name, v, ious)  # the baseline merges them


def test_perception_reads_neither_the_simulators_masks_nor_its_labels(touching):
    obs, info = touching
    rgb_only = {k: v for k, v in obs.items() if k != "masks"}
    seen = perceive_views(rgb_only, {"shelf": info["shelf"]})
    assert len(seen.labels) == 2 and all(isinstance(x, str) and x for x in seen.labels.values())
    for v in range(2):  # ids shared across the views, each true object one id in both
        matched, ious = match_instances(seen.masks[v], obs["masks"][v])
        assert min(ious.values()) > 0.9
        if v == 0:
            first = matched
    assert matched == first
    given = recon_input(rgb_only, {"shelf": info["shelf"], "labels": {1: "planted", 2: "planted"}})
    assert "planted" not in given.labels.values() and given.hidden == []
    assert np.array_equal(given.views["masks"], renamed_masks(seen.masks, canonical_names(seen.masks)))


def test_empty_shelf_is_background_and_bad_input_is_one_line(touching):
    obs, info = touching
    seg = ShelfSegmenter()
    fg = seg.foreground(obs["rgb"], obs["intrinsic_cv"], obs["cam2world"], info["shelf"])
    truth = obs["masks"] > 0
    assert (fg & ~truth).sum() <= 0.002 * truth.size and (truth & ~fg).sum() <= 0.02 * truth.sum()
    with pytest.raises(ValueError, match=r"rgb must be \[V,H,W,3\]"):
        seg.segment(obs["rgb"][..., 0], obs["intrinsic_cv"], obs["cam2world"], info["shelf"])
    with pytest.raises(ValueError, match="K must be"):
        seg.segment(obs["rgb"], obs["intrinsic_cv"][:1], obs["cam2world"], info["shelf"])
    with pytest.raises(ValueError, match="info\\['shelf'\\]"):
        perceive_views({k: v for k, v in obs.items() if k != "masks"}, {})


def test_recon_perception_runs_on_rgb_alone(touching):
    obs, info = touching
    perception = ReconPerception("cgc_fast", TINY_RECON)
    scene = perception.perceive({k: v for k, v in obs.items() if k != "masks"}, {"shelf": info["shelf"]})
    assert len(scene.instances) + len(scene.lost_instances) == 2
    assert perception.last_input.labels.keys() == {1, 2}
    assert set(perception.last_input.labels.values()) <= {"cup", "mug", "bottle", "wine glass", "toy", NEUTRAL_LABEL}


def _painted(obs: dict, paint: dict) -> np.ndarray:
    """The views with each object's pixels (simulator masks) repainted: id -> a function (v, u) -> [..., 3] colour in
    0..1, times the rendered shading (the pixel's brightness over the object's brightest), as a print would be."""
    rgb = obs["rgb"].astype(float)
    out = rgb.copy()
    for v in range(len(rgb)):
        for i, colour in paint.items():
            sel = obs["masks"][v] == i
            rows, cols = np.nonzero(sel)
            shade = rgb[v][sel].mean(-1)
            out[v][sel] = 255 * colour(rows, cols) * (shade / shade.max())[:, None]
    return np.clip(np.round(out), 0, 255).astype(np.uint8)


def _plain(a):
    return lambda r, c: np.tile(np.array(a, dtype=float), (len(r), 1))


def test_touching_plain_objects_of_different_colours_stay_two(touching):
    """The texture-aware merging (issue 30) leaves two touching plain objects, a blue cup and a yellow bottle, apart."""
    obs, info = touching
    rgb = _painted(obs, {1: _plain((0.15, 0.3, 0.9)), 2: _plain((0.9, 0.8, 0.1))})
    masks = ShelfSegmenter().segment(rgb, obs["intrinsic_cv"], obs["cam2world"], info["shelf"])
    for v in range(2):
        _, ious = match_instances(masks[v], obs["masks"][v])
        assert len(np.unique(masks[v])) == 3 and min(ious.values()) > 0.9, (v, ious)


def test_printed_objects_of_hard_scenes_are_found_whole_on_average():
    """Hard dev scenes 0-5 (four objects printed with the hard split's textures, seeded light), first view: every
    object is matched, and the mean IoU of the matches is over 0.72 (0.81 on this machine; the colour regions alone,
    before the texture joining, gave 0.53 over the benchmark's scenes). One scene's worst object is not asserted: it
    moves with the render (seed 3's lying beer bottle, 0.54 on a fresh install, over 0.7 before), and the aggregate is
    benchmarks/segmentation.py --split hard's table, whose bars the segmenter still misses."""
    env = gym.make(
        "DreamGrasp/ShelfDeclutter-v1", num_objects=4, object_split="hard", image_size=256, obs_mode="rgb+masks"
    )
    segmenter, ious = ShelfSegmenter(), []
    try:
        for seed in range(6):
            obs, info = env.reset(seed=seed)
            masks = segmenter.segment(obs["rgb"], obs["intrinsic_cv"], obs["cam2world"], info["shelf"])
            _, matched = match_instances(masks[0], obs["masks"][0])
            assert len(matched) == 4, (seed, matched)
            ious += list(matched.values())
    finally:
        env.close()
    assert np.mean(ious) > 0.72, np.round(ious, 2)


def _label_rects(
    regions: dict[int, tuple[slice, slice]], colours: dict[int, tuple[float, float, float]], shape=(40, 40)
):
    """A label image of rectangles and the chromaticity/brightness images that colour them (plain, one per region)."""
    labels = np.zeros(shape, dtype=np.int32)
    chroma = np.zeros((*shape, 3))
    for i, (rows, cols) in regions.items():
        labels[rows, cols] = i
        chroma[rows, cols] = colours[i]
    return labels, chroma, np.full(shape, 0.6)


def test_an_occluder_across_three_pieces_of_one_object_is_not_a_print():
    """Retrieval-4 seed 1011: a plain cup in front of the plain target cuts it into three pieces; the cup touches
    the target's colour three times, as a print's two colours do. A print repeats both its colours (stripes), or
    one colour lies on the other, whose pieces reach further down the image (a label on a bottle); the occluder,
    standing in front, reaches lowest."""
    from agents.perception.segmentation import SegmenterConfig, _texture_merge

    purple, green = (0.31, 0.20, 0.49), (0.20, 0.59, 0.21)

    def joined(regions: dict, colours: dict) -> int:
        labels, chroma, bright = _label_rects(regions, colours)
        return len(np.unique(_texture_merge(labels, chroma, bright, SegmenterConfig()))) - 1

    cut = {1: (slice(5, 30), slice(0, 8)), 3: (slice(5, 30), slice(20, 28)), 4: (slice(0, 5), slice(8, 20))}
    occluder = {**cut, 2: (slice(5, 36), slice(8, 20))}  # in front: its bottom is the lowest
    assert joined(occluder, {1: purple, 2: green, 3: purple, 4: purple}) == 4  # nothing joined
    label = {**cut, 2: (slice(5, 22), slice(8, 20)), 5: (slice(22, 30), slice(8, 20))}  # the bottle below it too
    assert joined(label, {1: purple, 2: green, 3: purple, 4: purple, 5: purple}) == 1
    stripes = {k + 1: (slice(5, 30), slice(6 * k, 6 * k + 6)) for k in range(5)}  # A B A B A
    assert joined(stripes, {k + 1: (purple, green)[k % 2] for k in range(5)}) == 1  # one print


def test_a_band_is_joined_to_its_bottle_but_a_piece_of_a_cut_object_is_left_to_its_own():
    """A band with one region above and below it is part of that region (a label on a bottle); a region whose
    colour another region has is a piece of an occluded object (retrieval-4 seed 1041), not a band."""
    from agents.perception.segmentation import SegmenterConfig, _sandwich_merge

    red, blue, yellow = (0.6, 0.2, 0.2), (0.2, 0.2, 0.6), (0.45, 0.45, 0.1)
    bottle = {1: (slice(0, 10), slice(10, 20)), 2: (slice(10, 14), slice(10, 20)), 3: (slice(14, 30), slice(10, 20))}
    labels, chroma, bright = _label_rects(bottle, {1: red, 2: blue, 3: red})
    labels[14:30, 10:20] = 1  # the bottle is one region above and below its band
    joined = _sandwich_merge(labels, chroma, bright, SegmenterConfig())
    assert set(np.unique(joined)) == {0, 1}
    labels, chroma, bright = _label_rects(
        {**bottle, 4: (slice(30, 40), slice(0, 6))}, {1: red, 2: yellow, 3: red, 4: yellow}
    )
    labels[14:30, 10:20] = 1
    assert set(np.unique(_sandwich_merge(labels, chroma, bright, SegmenterConfig()))) == {0, 1, 2, 4}


def test_a_plain_hidden_target_is_not_joined_to_the_cup_in_front_of_it():
    """Retrieval-4 seed 1011 (and 1016): a plain cup in front of the plain target cuts it into three pieces in view
    0; the texture joining once took the three contacts for a print and joined them."""
    env = gym.make("DreamGrasp/TargetRetrieval-v1", image_size=256, obs_mode="rgb+masks")
    try:
        obs, info = env.reset(seed=1011)
    finally:
        env.close()
    masks = ShelfSegmenter().segment(obs["rgb"], obs["intrinsic_cv"], obs["cam2world"], info["shelf"])
    _, ious = match_instances(masks[0], obs["masks"][0])
    assert min(ious.values()) > 0.95, ious  # joined, the cup and the target were one instance at IoU 0.6
    assert len(np.unique(masks[1])) - 1 >= len(np.unique(obs["masks"][1])) - 1  # nor anything joined in view 1
