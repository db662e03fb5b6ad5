"""The hard split's acceptance test, a sample: hard objects in poses the split draws, alone in the shelf, have an
executable oracle grasp (`agents.evaluation.library_check`, each pose fixed by `reset(options={"pose": ...})`).

What it asserts: planning only (collision-free approach and retreat, IK along the motion, wrist clear) at one
placement (seed 101, which the benchmark does not use) per sampled (object, pose), for the poses the narrow-side
turn made graspable. The full table, every hard object in every pose at 8 placements with the >= 95 % bar, is
`python benchmarks/hard_graspability.py --seeds 8`.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import dreamgrasp_env  # noqa: F401
from agents.evaluation.library_check import check_object, pose_classes
from agents.registry import make_agent
from dreamgrasp_env.envs.hard import NARROW_YAW_SPAN, pose_draws
from dreamgrasp_env.objects.library import GRASP_SPAN, SOLID_SLABS, default_library

SAMPLE = [
    ("box/03", "upright"),  # a pack 4.9 cm across its narrow side
    ("box/00", "lying h6.2 6.4x16.7"),  # a pack on its face, the narrow side across the shelf
    ("beer_bottle/09", "lying h5.2 5.2x14.2"),  # a round bottle on its side
    ("mug/09", "handle to camera 0"),
]
SEED = 101


@pytest.fixture(scope="module")
def env_and_agent():
    env = gym.make("DreamGrasp/ShelfDeclutter-v1", num_objects=1, image_size=32, object_split="hard")
    agent = make_agent("oracle", env, seed=0)
    yield env, agent
    agent.close()
    env.close()


def test_the_pose_draws_are_every_pose_the_split_draws_and_no_pack_or_flat_bottle_lies_on_a_face_too_wide() -> None:
    lib = default_library()
    assert [str(d) for d in pose_draws(lib, "mug/09")][-2:] == ["handle to camera 0", "handle to camera 1"]
    for name in lib.names("hard"):
        if lib.spec(name).category not in SOLID_SLABS:
            continue
        mesh = lib.mesh(name)
        for R in lib.lying_poses(name):
            assert min(np.ptp((mesh.vertices @ R.T)[:, :2], axis=0)) <= GRASP_SPAN, name
    labels = [label for label, _ in pose_classes(lib, "box/03")]
    assert labels == ["upright", "lying h7.5 4.9x9.1", "lying h9.1 4.9x7.5"]


def test_a_fixed_pose_stands_the_object_so_and_its_narrow_side_spans_the_shelf(env_and_agent) -> None:
    env, _ = env_and_agent
    _, info = env.reset(seed=3, options={"objects": ["box/00"], "pose": "lying 0"})
    assert info["hard"]["poses"] == ["lying"]
    xy = np.asarray(env.unwrapped.ground_truth().instances[1].mesh.vertices)[:, :2]
    theta = np.deg2rad(np.arange(0.0, 180.0, 2.0))
    narrow = theta[np.argmin(np.ptp(xy @ np.stack([np.cos(theta), np.sin(theta)]), axis=0))]
    off_y = abs(np.rad2deg(narrow) - 90.0)
    assert off_y <= np.rad2deg(NARROW_YAW_SPAN) + 5.0, f"the narrow side is {off_y:.0f} degrees off the shelf's width"


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"objects": ["box/00"], "pose": "sideways"}, "pose 'sideways': expected 'upright', 'lying K' or"),
        ({"objects": ["box/00"], "pose": "lying 12"}, "pose 'lying 12': box/00 has 9 lying pose(s) (0..8)"),
        ({"objects": ["box/00"], "pose": "handle to camera 0"}, "only a mug turns its handle"),
        ({"pose": "upright"}, "'pose' needs 'objects'"),
    ],
)
def test_a_pose_the_split_never_draws_is_refused_in_one_line(options, message, env_and_agent) -> None:
    env, _ = env_and_agent
    with pytest.raises(ValueError) as err:
        env.reset(seed=0, options=options)
    assert message in str(err.value) and "\n" not in str(err.value)


def test_only_the_hard_declutter_scenes_take_a_pose() -> None:
    easy = gym.make("DreamGrasp/ShelfDeclutter-v1", num_objects=1, image_size=32)
    hard_retrieval = gym.make("DreamGrasp/TargetRetrieval-v1", image_size=32, object_split="hard")
    try:
        with pytest.raises(ValueError, match=r"only the hard split \(object_split='hard'\) draws poses"):
            easy.reset(seed=0, options={"objects": ["box/00"], "pose": "upright"})
        names = ["cup/04", "box/00", "mug/04", "bottle/04"]
        with pytest.raises(ValueError, match="a retrieval scene draws its own poses"):
            hard_retrieval.reset(seed=0, options={"objects": names, "pose": "upright"})
    finally:
        easy.close()
        hard_retrieval.close()


@pytest.mark.parametrize(("name", "pose"), SAMPLE)
def test_hard_objects_have_an_executable_oracle_grasp_in_the_poses_the_split_draws(name, pose, env_and_agent) -> None:
    env, agent = env_and_agent
    draws = dict(pose_classes(default_library(), name))[pose]
    trials = check_object(name, [SEED], False, env, agent, draws, pose)
    failed = [(t.seed, t.reason, t.funnel) for t in trials if not t.ok]
    assert not failed, failed


def test_hard_retrieval_scenes_lay_objects_down_and_turn_their_narrow_side_across() -> None:
    """The retrieval env's own scene sampler draws the hard poses as declutter's does: objects on their side, and
    every footprint the hand cannot span in all directions turned with its narrow side across the shelf (before,
    its hard scenes stood every object upright at any yaw: a pack with its 5 cm side along the depth was no
    obstacle the oracle could move, retrieval-4-hard seed 1003)."""
    env = gym.make("DreamGrasp/TargetRetrieval-v1", image_size=32, object_split="hard")
    names = ["cup/04", "box/01", "box/08", "flat_bottle/03"]
    poses, turned = [], []
    try:
        for seed in range(3):
            _, info = env.reset(seed=seed, options={"objects": names})
            poses += info["hard"]["poses"]
            for inst in env.unwrapped.ground_truth().instances.values():
                xy = np.asarray(inst.mesh.vertices)[:, :2]
                theta = np.deg2rad(np.arange(0.0, 180.0, 2.0))
                widths = np.ptp(xy @ np.stack([np.cos(theta), np.sin(theta)]), axis=0)
                if widths.max() > 0.075:  # not round: its narrowest direction runs across the shelf (world y)
                    turned.append(abs(np.rad2deg(theta[int(np.argmin(widths))]) - 90.0))
    finally:
        env.close()
    assert "lying" in poses, poses
    assert turned and max(turned) <= 36.0, turned


def test_hard_retrieval_scenes_leave_the_hand_room_by_the_side_walls() -> None:
    """Every object of a hard retrieval scene stands as far from the side walls as the scene sampler keeps
    (`SIDE_MARGIN`, room for the 0.21 m hand): the screen pulled a pack to 3.4 cm of the wall, where no grasp fits."""
    from dreamgrasp_env.envs.scene import SIDE_MARGIN

    env = gym.make("DreamGrasp/TargetRetrieval-v1", image_size=32, object_split="hard")
    gaps = []
    try:
        for seed in (1012, 1016):
            _, info = env.reset(seed=seed)
            lo, hi = np.asarray(info["shelf"]["interior_bounds"])
            truth = env.unwrapped.ground_truth().instances
            for o in env.unwrapped.objects.values():
                r, y = o.asset.footprint_radius, float(truth[o.instance_id].pose[1, 3])
                gaps.append(min(y - r - lo[1], hi[1] - y - r))
    finally:
        env.close()
    assert min(gaps) >= SIDE_MARGIN - 0.01, gaps  # settling moves an object by millimetres
