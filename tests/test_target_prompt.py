"""The retrieval target named as a person would (issue 31): the env's point and text, no simulator ids from RGB,
the agents' resolvers, the eval's refusal and the `wrong target` outcome."""

from __future__ import annotations

import re
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest

import dreamgrasp_env  # noqa: F401
from dreamgrasp_env import ActionMode
from dreamgrasp_env.envs.target import colour_name, describe, parse, target_point

RETRIEVAL = "DreamGrasp/TargetRetrieval-v1"
TWO_WINE_GLASSES = 1001  # retrieval-4 test scene: the target and another object are both wine glasses


def _keys_and_strings(x, keys: set, strings: list) -> None:
    if isinstance(x, dict):
        for k, v in x.items():
            keys.add(str(k))
            _keys_and_strings(v, keys, strings)
    elif isinstance(x, list | tuple):
        for v in x:
            _keys_and_strings(v, keys, strings)
    elif isinstance(x, str):
        strings.append(x)


@pytest.fixture(scope="module")
def rgb_env():
    env = gym.make(RETRIEVAL, num_objects=4, object_split="test", obs_mode="rgb", image_size=64)
    yield env
    env.close()


def test_rgb_info_names_no_simulator_instance(rgb_env) -> None:
    obs, info = rgb_env.reset(seed=TWO_WINE_GLASSES)
    assert "masks" not in obs
    assert set(info["target"]) == {"point", "text"}
    bad = np.array([0.5, 0.0, 0.3, 0.0, 0.0, 0.0, 0.2], dtype=np.float32)  # a far-from-unit quaternion: no motion
    _, _, _, _, step = rgb_env.step({"mode": int(ActionMode.CARRY_OUT), "grasp": bad, "place": bad})
    assert step["reason"] == "invalid_action" and step["held"] is False and step["removed_count"] == 0
    for i in (info, step):
        keys, strings = set(), []
        _keys_and_strings(i, keys, strings)
        assert not keys & {"id", "labels", "instances", "grasped", "removed"}, keys
        assert not [s for s in strings if re.search(r"object \d|/\d\d", s)], strings
    assert set(step["target"]) == {"point", "text"}


def test_point_is_inside_the_visible_target_and_text_is_unique() -> None:
    env = gym.make(RETRIEVAL, num_objects=4, object_split="test", image_size=64)
    try:
        for seed in (1000, TWO_WINE_GLASSES, 1002):
            obs, info = env.reset(seed=seed)
            t = info["target"]
            view, u, v = t["point"]
            assert obs["masks"][view, v, u] == t["id"] == env.unwrapped.target_id
            # interior: the pixel's 4-neighbours are the target too (the distance transform's maximum)
            m = obs["masks"][view]
            assert all(m[v + dv, u + du] == t["id"] for dv, du in ((1, 0), (-1, 0), (0, 1), (0, -1)))
            colour, words, _ = parse(t["text"])
            assert words == t["label"] and colour is not None
        # seed 1001: the other wine glass has another colour, so class and colour alone pick the target
        _, info = env.reset(seed=TWO_WINE_GLASSES)
        labels = info["labels"]
        assert list(labels.values()).count("wine glass") == 2 and labels[info["target"]["id"]] == "wine glass"
    finally:
        env.close()


def test_describe_adds_a_place_word_only_for_look_alikes() -> None:
    labels = {1: "cup", 2: "cup", 3: "mug"}
    xy = {1: np.array([0.8, 0.0]), 2: np.array([0.5, 0.05]), 3: np.array([0.5, -0.1])}
    assert describe(1, labels, {1: "red", 2: "blue", 3: "red"}, xy) == "the red cup"
    assert describe(1, labels, {1: "red", 2: "red", 3: "red"}, xy) == "the red cup at the back"
    side = {1: np.array([0.6, 0.15]), 2: np.array([0.6, -0.1]), 3: np.array([0.5, 0.0])}
    assert describe(1, labels, {1: "red", 2: "red", 3: "red"}, side) == "the red cup on the left"
    assert describe(2, labels, {1: "red", 2: "red", 3: "red"}, side) == "the red cup on the right"
    assert parse("the red wine glass on the left") == ("red", "wine glass", "left")
    assert parse("Green beer bottle in front.") == ("green", "beer bottle", "front")


def test_colour_names_ignore_shading() -> None:
    for rgb, name in (((0.85, 0.1, 0.1), "red"), ((0.2, 0.3, 0.9), "blue"), ((0.2, 0.8, 0.25), "green")):
        assert colour_name(rgb) == name
        assert colour_name(np.array(rgb) * 0.4) == name  # darker, same chromaticity
        assert colour_name(np.array(rgb) * 255) == name  # pixels in 0..255
    assert colour_name((0.9, 0.9, 0.9)) == "white" and colour_name((0.05, 0.05, 0.05)) == "black"


def test_target_point_is_the_deepest_interior_pixel() -> None:
    m = np.zeros((2, 20, 20), bool)
    m[1, 2:12, 3:9] = True  # a 10 x 6 block in view 1: deeper than anything in view 0
    m[0, 0:3, 0:3] = True
    view, u, v = target_point(m)
    assert view == 1 and 5 <= u <= 6 and 6 <= v <= 7
    assert target_point(np.zeros((2, 4, 4), bool)) is None


def test_resolvers_on_a_scene_with_two_wine_glasses() -> None:
    from agents.perception.segmentation import ShelfSegmenter, perceive_views
    from agents.perception.target import PointResolver, TargetUnresolved, TextResolver, views_from_masks

    env = gym.make(RETRIEVAL, num_objects=4, object_split="test", obs_mode="rgb", image_size=128)
    try:
        obs, info = env.reset(seed=TWO_WINE_GLASSES)
        truth = env.unwrapped.instance_masks()
        seen = perceive_views(obs, info, ShelfSegmenter())
        views = views_from_masks(obs, info, seen.masks)
        for resolver in (PointResolver(), TextResolver()):
            pick = resolver.resolve(info["target"], views)
            under = truth[views.masks == pick]
            assert np.bincount(under[under > 0]).argmax() == env.unwrapped.target_id, resolver.name
        view, u, v = info["target"]["point"]
        with pytest.raises(TargetUnresolved, match="no perceived instance"):
            PointResolver(radius=2).resolve({"point": [view, 0, 0]}, views)
    finally:
        env.close()


def test_point_on_a_border_takes_the_nearest_mask() -> None:
    from agents.perception.target import PointResolver, SegmentedViews

    masks = np.zeros((1, 10, 10), np.int32)
    masks[0, 2:5, 2:5] = 3
    masks[0, 6:9, 6:9] = 7
    views = SegmentedViews(np.zeros((1, 10, 10, 3), np.uint8), masks, np.eye(3)[None], np.eye(4)[None])
    assert PointResolver().resolve({"point": [0, 3, 3]}, views) == 3
    assert PointResolver().resolve({"point": [0, 5, 5]}, views) in (3, 7)
    assert PointResolver().resolve({"point": [0, 9, 9]}, views) == 7


def test_retrieval_agent_refuses_ids_from_rgb(rgb_env) -> None:
    from agents.perception import OraclePerception
    from agents.planners.retrieval import RetrievalAgent, RetrievalConfig

    obs, info = rgb_env.reset(seed=TWO_WINE_GLASSES)
    agent = RetrievalAgent(OraclePerception(rgb_env), RetrievalConfig(target_by="id"))
    with pytest.raises(ValueError, match="target_by='id' needs obs_mode='rgb\\+masks'"):
        agent.reset(obs, info)
    with pytest.raises(ValueError, match="target_by"):
        RetrievalConfig(target_by="label")


def test_rgb_retrieval_eval_refuses_an_agent_that_cannot_resolve(tmp_path) -> None:
    from agents.evaluation.evaluate import EvalSettings

    (tmp_path / "blind.py").write_text("def make_agent(env, seed):\n    raise AssertionError('never built')\n")
    (tmp_path / "sees.py").write_text(
        "def make_agent(env, seed):\n    raise AssertionError('never built')\n\nmake_agent.resolves_target = True\n"
    )
    blind, sees = f"{tmp_path / 'blind.py'}:make_agent", f"{tmp_path / 'sees.py'}:make_agent"
    with pytest.raises(ValueError, match="cannot resolve the target prompt"):
        EvalSettings(RETRIEVAL, blind, tmp_path / "out", objects=[4], episodes=1, obs_mode="rgb").check()
    EvalSettings(RETRIEVAL, sees, tmp_path / "out", objects=[4], episodes=1, obs_mode="rgb").check()
    EvalSettings(RETRIEVAL, blind, tmp_path / "out", objects=[4], episodes=1).check()  # with masks: the id
    EvalSettings(RETRIEVAL, "dreamgrasp", tmp_path / "out", objects=[4], episodes=1, obs_mode="rgb").check()
    assert not (tmp_path / "out").exists()


def test_wrong_target_is_recorded() -> None:
    from agents.evaluation.episode import carried_wrong_object, target_resolved
    from agents.evaluation.rows import ROW_FIELDS, Failure

    base = SimpleNamespace(
        target_id=1,
        last_grasped=2,
        removed=[2],
        objects={1: SimpleNamespace(label="wine glass"), 2: SimpleNamespace(label="wine glass")},
        target_prompt={"text": "the blue wine glass"},
    )
    env = SimpleNamespace(unwrapped=base)
    carry, place = {"mode": int(ActionMode.CARRY_OUT)}, {"mode": int(ActionMode.PLACE)}
    assert carried_wrong_object(carry, env) == "carried out the wine glass, not the blue wine glass"
    assert carried_wrong_object(place, env) == ""  # an obstacle moved aside is no wrong target
    base.last_grasped, base.removed = 1, [1]
    assert carried_wrong_object(carry, env) == ""
    assert Failure.WRONG_TARGET.value == "wrong target" and "target_resolved" in ROW_FIELDS
    truth = np.zeros((2, 4, 4), np.uint8)
    truth[0, :2], truth[0, 2:] = 1, 2
    mine = np.zeros((2, 4, 4), bool)
    mine[0, :2] = True
    assert target_resolved(mine, truth, 1) == "True" and target_resolved(mine, truth, 2) == "False"
    assert target_resolved(None, truth, 1) == ""


def test_rgb_reperception_keeps_the_predicted_ids() -> None:
    """From RGB the segmenter numbers instances anew each time: a re-perception is renamed after the prediction."""
    import trimesh

    from agents.perception import InstanceEstimate, SceneEstimate
    from agents.planners.retrieval import RetrievalAgent

    def scene(centres: dict[int, tuple[float, float]]) -> SceneEstimate:
        out = {}
        for i, (x, y) in centres.items():
            box = trimesh.creation.box((0.05, 0.05, 0.1))
            box.apply_translation([x, y, 0.05])
            out[i] = InstanceEstimate(i, "an object", box, box)
        return SceneEstimate(out, "test")

    agent = RetrievalAgent(perception=None)
    agent.predicted = scene({1: (0.8, 0.0), 2: (0.5, 0.1), 3: (0.5, -0.1)})
    seen = scene({1: (0.5, -0.09), 2: (0.81, 0.0), 3: (0.3, 0.2)})  # 3 moved far: a new instance
    tracked = agent._track(seen)
    assert set(tracked.instances) == {3, 1, 4}
    assert np.allclose(tracked.instances[1].hull.bounds.mean(0)[:2], [0.81, 0.0])


@pytest.mark.parametrize(
    ("extra", "words"),
    [
        (["--env", "DreamGrasp/ShelfDeclutter-v1", "--target", "the red cup"], "only for a retrieval env"),
        (["--env", RETRIEVAL, "--target-point", "0,12"], "write VIEW,U,V"),
        (["--env", RETRIEVAL, "--target-point", "2,10,10"], "view 0 or 1"),
    ],
)
def test_rollout_target_flags_are_checked_before_anything_runs(tmp_path, capsys, extra, words) -> None:
    from agents.cli import main

    with pytest.raises(SystemExit) as exit_:
        main(["rollout", *extra, "--out", str(tmp_path / "out")])
    assert exit_.value.code == 2 and words in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_the_agent_stops_when_its_carried_out_target_was_not_the_envs() -> None:
    from agents.agent import NoPlan, NoPlanStage
    from agents.planners.retrieval import RetrievalAgent

    agent = RetrievalAgent(perception=None)
    agent.pending = SimpleNamespace(place=None)  # the last action carried "the target" out, cleanly
    with pytest.raises(NoPlan) as stop:
        agent.act({}, {"reason": None, "held": True, "removed_count": 1})
    assert stop.value.stage == NoPlanStage.TARGET_GONE


def test_rgb_retrieval_eval_refusal_is_one_line_from_the_cli(tmp_path, capsys) -> None:
    from agents.cli import main

    (tmp_path / "blind.py").write_text("def make_agent(env, seed):\n    raise AssertionError('never built')\n")
    argv = ["eval", "--env", RETRIEVAL, "--objects", "4", "--episodes", "1", "--obs-mode", "rgb"]
    with pytest.raises(SystemExit) as exit_:
        main([*argv, "--agent", f"{tmp_path / 'blind.py'}:make_agent", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip().splitlines()
    assert exit_.value.code == 2 and "cannot resolve the target prompt" in err[-1]
    assert not (tmp_path / "out").exists()
