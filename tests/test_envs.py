"""The Gymnasium contract of every registered env: checker, seeding, independence, vector envs, bad input."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import dreamgrasp_env
from dreamgrasp_env import DEPRECATED_ENV_IDS, ENV_IDS, LATEST_ENV_IDS, ActionMode, StepReason

OUT_OF_DATE = r".*The environment DreamGrasp/\S+ is out of date\. You should consider upgrading to version `v\d+`"
# gym.make of an out-of-date id warns (a DeprecationWarning, its text coloured: hence the leading .*);
# test_out_of_date_ids_warn_and_make_the_current_env checks it, the tests over every registered id leave it out.
pytestmark = pytest.mark.filterwarnings(f"ignore:{OUT_OF_DATE}:DeprecationWarning")


@pytest.fixture(scope="module", params=LATEST_ENV_IDS)
def env_id(request) -> str:
    """The current id of each env. An out-of-date id makes the same class with other keyword defaults
    (`test_out_of_date_ids_warn_and_make_the_current_env` checks that it makes the same scenes)."""
    return request.param


def test_ids_registered() -> None:
    declutter, retrieval = "DreamGrasp/ShelfDeclutter", "DreamGrasp/TargetRetrieval"
    assert ENV_IDS == [f"{declutter}-v1", f"{retrieval}-v1", f"{declutter}-v0", f"{retrieval}-v0"]
    assert LATEST_ENV_IDS == ENV_IDS[:2]  # declutter, retrieval: the current version of each env
    assert DEPRECATED_ENV_IDS == {f"{declutter}-v0": f"{declutter}-v1", f"{retrieval}-v0": f"{retrieval}-v1"}
    assert all(i in gym.registry for i in dreamgrasp_env.ENV_IDS)
    for old, new in DEPRECATED_ENV_IDS.items():  # Gymnasium's idea of the latest version is ours
        spec = gym.spec(new)
        assert gym.envs.registration.find_highest_version(spec.namespace, spec.name) == spec.version
        assert gym.spec(old).entry_point == spec.entry_point


def test_out_of_date_ids_warn_and_make_the_current_env() -> None:
    """The v0 ids (protocol v2's sampler and v1's target prompt came under them) still make the envs, with
    Gymnasium's out-of-date warning naming v1, and the same scene as v1 for a seed and split; v0 keeps its
    default split ("train"), v1 defaults to the CLI's ("test")."""
    for old, new in DEPRECATED_ENV_IDS.items():
        version = new.rsplit("-", 1)[1]
        with pytest.warns(
            DeprecationWarning, match=f"{old} is out of date. You should consider upgrading to version `{version}`"
        ):
            a = gym.make(old, image_size=32, num_objects=3, object_split="test")
        with warnings.catch_warnings():
            warnings.filterwarnings("error", OUT_OF_DATE, DeprecationWarning)  # the current id does not warn
            b = gym.make(new, image_size=32, num_objects=3)  # the current versions default to the test split
        try:
            (oa, ia), (ob, ib) = a.reset(seed=5), b.reset(seed=5)
            assert ia["instances"] == ib["instances"] and np.array_equal(oa["rgb"], ob["rgb"])
            assert a.unwrapped.object_split == "test" and gym.spec(old).kwargs == {"object_split": "train"}
            assert a.spec.id == old and b.spec.id == new
        finally:
            a.close()
            b.close()


def test_the_env_docstrings_give_each_registered_version_a_history_line() -> None:
    for env_id in ENV_IDS:
        spec = gym.spec(env_id)
        doc = gym.envs.registration.load_env_creator(spec.entry_point).__doc__
        assert "Version history:" in doc and f"\n    * v{spec.version}: " in doc, env_id


def test_check_env_without_warnings(env_id: str) -> None:
    env = gym.make(env_id, image_size=64, render_mode="rgb_array")
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_env(env.unwrapped, skip_render_check=False)
        msgs = [str(w.message) for w in caught if "gymnasium" in str(w.filename) or "env_checker" in str(w.message)]
        assert not msgs, msgs
    finally:
        env.close()


def test_observation_layout(env_id: str) -> None:
    env = gym.make(env_id, image_size=64)
    obs, info = env.reset(seed=1)
    assert obs["rgb"].shape == (2, 64, 64, 3) and obs["rgb"].dtype == np.uint8
    assert obs["masks"].shape == (2, 64, 64)
    ids = set(info["labels"])
    seen = set(np.unique(obs["masks"])) - {0}
    assert seen and seen <= ids, "mask ids must be instance ids from info['labels']"
    # Each visible instance shows its own id in both views where visible: ids are shared across views.
    for view in range(2):
        assert set(np.unique(obs["masks"][view])) - {0} <= ids
    for K, T in zip(obs["intrinsic_cv"], obs["cam2world"], strict=True):
        assert np.allclose(T[3], [0, 0, 0, 1]) and abs(np.linalg.det(T[:3, :3]) - 1) < 1e-4
        assert K[0, 0] > 0 and K[2, 2] == 1
    assert np.allclose(obs["extrinsic_cv"] @ obs["cam2world"], np.eye(4), atol=1e-5)
    assert "boxes" in info["shelf"] and "interior_bounds" in info["shelf"]
    if "TargetRetrieval" in env_id:
        assert info["target"]["id"] in ids and info["target"]["label"] == info["labels"][info["target"]["id"]]
    env.close()


def test_same_seed_same_scene_bitwise(env_id: str) -> None:
    a, b = gym.make(env_id, image_size=64), gym.make(env_id, image_size=64)
    b.reset(seed=123)  # a different history must not matter
    oa, ia = a.reset(seed=7)
    ob, ib = b.reset(seed=7)
    for k in oa:
        assert np.array_equal(oa[k], ob[k]), k
    assert ia["instances"] == ib["instances"]
    pa = {i: t.pose for i, t in a.unwrapped.ground_truth().instances.items()}
    pb = {i: t.pose for i, t in b.unwrapped.ground_truth().instances.items()}
    assert all(np.array_equal(pa[i], pb[i]) for i in pa)
    oc, ic = a.reset(seed=8)
    assert ic["instances"] != ia["instances"] or not np.array_equal(oc["rgb"], oa["rgb"])
    a.close()
    b.close()


def test_two_envs_in_one_process_are_independent() -> None:
    a = gym.make(ENV_IDS[0], image_size=64, num_objects=2)
    b = gym.make(ENV_IDS[0], image_size=64, num_objects=2)
    oa, _ = a.reset(seed=3)
    b.reset(seed=4)
    b.close()  # closing one must leave the other alive and unchanged
    again = a.unwrapped._observation()
    assert np.array_equal(oa["rgb"], again["rgb"])
    a.close()


def test_action_spaces_declare_the_protocol() -> None:
    declutter = gym.make(ENV_IDS[0], image_size=32)
    retrieval = gym.make(ENV_IDS[1], image_size=32)
    try:
        assert list(declutter.action_space.spaces) == ["grasp"]
        space = retrieval.action_space.spaces
        assert set(space) == {"mode", "grasp", "place"} and space["mode"].n == len(ActionMode) == 2
        assert (ActionMode.PLACE, ActionMode.CARRY_OUT) == (0, 1)
        assert all(space[k].shape == (7,) for k in ("grasp", "place"))
    finally:
        declutter.close()
        retrieval.close()


def test_step_reasons_are_todays_strings() -> None:
    assert [r.value for r in StepReason] == ["unreachable", "empty_grasp", "collision", "dropped", "invalid_action"]
    assert StepReason.COLLISION == "collision"


def test_async_vector_env_steps() -> None:
    envs = gym.make_vec(ENV_IDS[0], num_envs=2, vectorization_mode="async", image_size=32, num_objects=2)
    try:
        obs, _ = envs.reset(seed=[0, 1])
        assert obs["rgb"].shape == (2, 2, 32, 32, 3)
        far = np.array([1.5, 1.5, 0.3, 0.0, 0.0, 0.0, 1.0], dtype=np.float32)  # out of reach: a failed step
        action = {"grasp": np.stack([far, far])}
        obs, reward, term, trunc, info = envs.step(action)
        assert list(info["reason"]) == ["unreachable", "unreachable"]
        assert not term.any()
    finally:
        envs.close()


@pytest.fixture(scope="module")
def declutter():
    env = gym.make(ENV_IDS[0], image_size=32, num_objects=2)
    env.reset(seed=0)
    yield env
    env.close()


@pytest.mark.parametrize(
    ("grasp", "match"),
    [
        ([0.6, 0.0, np.nan, 0, 0, 0, 1], "NaN or inf"),
        ([0.6, 0.0, 0.3, 0, 0, np.inf, 1], "NaN or inf"),
        ([0.6, 0.0, 0.3, 0, 0, 1], "shape"),
    ],
)
def test_bad_action_raises(declutter, grasp, match) -> None:
    with pytest.raises(ValueError, match=match):
        declutter.step({"grasp": np.array(grasp)})


GOOD = np.array([0.6, 0.0, 0.3, 0.0, 0.0, 0.0, 1.0])


@pytest.mark.parametrize(
    ("action", "match"),
    [
        ({"place": GOOD}, r"missing key\(s\) \['grasp'\]"),
        ({"grasp": GOOD, "place": GOOD}, r"unknown key\(s\) \['place'\]"),
        (GOOD, "must be a dict"),
    ],
)
def test_malformed_declutter_action_raises(declutter, action, match) -> None:
    with pytest.raises(ValueError, match=match):
        declutter.step(action)


@pytest.fixture(scope="module")
def retrieval():
    env = gym.make(ENV_IDS[1], image_size=32)
    env.reset(seed=0)
    yield env
    env.close()


@pytest.mark.parametrize(
    ("action", "match"),
    [
        ({"grasp": GOOD, "place": GOOD}, r"missing key\(s\) \['mode'\]"),
        ({"mode": 1, "grasp": GOOD, "place": GOOD, "speed": 1.0}, r"unknown key\(s\) \['speed'\]"),
        ({"mode": 2, "grasp": GOOD, "place": GOOD}, "mode.*0 \\(PLACE\\), 1 \\(CARRY_OUT\\)"),
        ({"mode": 1.0, "grasp": GOOD, "place": GOOD}, "mode"),
        ({"mode": 0, "grasp": GOOD, "place": GOOD[:6]}, r"action\['place'\] must have shape"),
        ({"mode": 0, "grasp": GOOD, "place": np.r_[GOOD[:6], np.nan]}, "NaN or inf"),
    ],
)
def test_malformed_retrieval_action_raises(retrieval, action, match) -> None:
    with pytest.raises(ValueError, match=match):
        retrieval.step(action)


def test_carry_out_ignores_place_and_place_is_checked(retrieval) -> None:
    far = np.array([1.6, 0.0, 0.3, 0.0, 0.0, 0.0, 1.0])
    bad_place = {"mode": np.int64(ActionMode.PLACE), "grasp": GOOD, "place": far}
    _, _, _, _, info = retrieval.step(bad_place)
    assert info["reason"] == "unreachable" and "place position" in info["detail"]
    # The same place with CARRY_OUT is ignored: the grasp is what is judged.
    out_of_reach = {"mode": ActionMode.CARRY_OUT, "grasp": far, "place": far}
    _, _, _, _, info = retrieval.step(out_of_reach)
    assert info["reason"] == "unreachable" and "grasp position" in info["detail"]


@pytest.mark.parametrize(
    ("grasp", "reason", "detail"),
    [
        ([0.6, 0.0, 0.3, 0.0, 0.0, 0.0, 2.0], "invalid_action", "far from 1"),
        ([1.6, 0.0, 0.3, 0.0, 0.0, 0.0, 1.0], "unreachable", "reach"),
        ([0.6, 0.0, -0.2, 0.0, 0.0, 0.0, 1.0], "unreachable", "reach"),
    ],
)
def test_bad_pose_is_a_failed_step(declutter, grasp, reason, detail) -> None:
    before = declutter.unwrapped.robot.joint_positions()
    _, reward, term, _, info = declutter.step({"grasp": np.array(grasp)})
    assert info["reason"] == reason and detail in info["detail"]
    assert reward == 0.0 and not term and not info["collision"]
    assert np.allclose(before, declutter.unwrapped.robot.joint_positions()), "a refused action must not move the robot"


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"num_objects": 0}, "num_objects"),
        ({"num_objects": 9}, "num_objects"),
        ({"num_objects": (4, 2)}, "num_objects"),
        ({"colour": "red"}, "unknown argument"),
        ({"obs_mode": "depth"}, "obs_mode"),
        ({"image_size": 3}, "image_size"),
        ({"render_mode": "window"}, "render_mode"),
    ],
)
def test_bad_kwargs(kwargs, match) -> None:
    with pytest.raises(ValueError, match=match):
        gym.make(ENV_IDS[0], **kwargs)


def test_retrieval_needs_obstacles() -> None:
    with pytest.raises(ValueError, match="num_objects"):
        gym.make(ENV_IDS[1], num_objects=2)


def test_rgb_obs_mode_has_no_masks() -> None:
    env = gym.make(ENV_IDS[0], image_size=32, obs_mode="rgb", num_objects=2)
    obs, _ = env.reset(seed=0)
    assert "masks" not in obs and env.observation_space.contains(obs)
    env.close()


def test_render_rgb_array() -> None:
    env = gym.make(ENV_IDS[0], image_size=32, render_mode="rgb_array", num_objects=2)
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3 and frame.std() > 5
    env.close()


def test_ground_truth_render_matches_the_observation() -> None:
    env = gym.make(ENV_IDS[0], image_size=64, num_objects=3)
    obs, info = env.reset(seed=5)
    gt = env.unwrapped.ground_truth()
    assert set(gt.instances) == set(info["labels"])
    views = gt.render(env.unwrapped.cameras)
    assert views.depth.shape == (2, 64, 64) and views.masks.shape == (2, 64, 64)
    # Objects alone: every pixel the observation shows as instance i is instance i in the ground truth too
    # (the ground truth also shows parts the shelf hides, never less).
    for i in info["labels"]:
        seen = obs["masks"] == i
        if seen.sum() > 10:
            assert (views.masks[seen] == i).mean() > 0.97
    alone = gt.render(env.unwrapped.cameras[:1], instance_ids=[1])
    assert set(np.unique(alone.masks)) <= {0, 1} and (alone.masks == 1).any()
    with pytest.raises(KeyError, match="unknown instance"):
        gt.render(env.unwrapped.cameras, instance_ids=[42])
    env.close()
