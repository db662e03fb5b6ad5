"""Planner checks on hand-made scenes: carries and places are checked end to end before they are chosen."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from agents.grasps import GraspConfig
from agents.motion import AgentMotion
from agents.perception import InstanceEstimate, SceneEstimate
from agents.planners.common import PlannerConfig, candidate_grasps, place_check, world_of
from agents.planners.declutter import plan_declutter
from agents.planners.retrieval import RetrievalAgent, RetrievalConfig
from dreamgrasp_env.sim.shelf import Shelf, ShelfGeometry

pytestmark = pytest.mark.numerics  # outcome-sensitive: .ci/run runs these again under a second CPU variant

GRASPS = GraspConfig(surface_points=300, keep=40, pool=400)


def _cylinder(i: int, radius: float, height: float, xy: tuple[float, float], z0: float) -> InstanceEstimate:
    mesh = trimesh.creation.cylinder(radius=radius, height=height, sections=32)
    mesh.apply_translation([xy[0], xy[1], z0 + height / 2])
    return InstanceEstimate(i, "cylinder", mesh, mesh.convex_hull)


def _info(shelf: Shelf) -> dict:
    b = shelf.interior_bounds
    table = {"center": [0.36, -0.72, b[0, 2] / 2], "half_extents": [0.16, 0.14, b[0, 2] / 2]}  # as the env's
    return {"shelf": {**shelf.as_dict(), "side_table": table}, "target": {"id": 1, "label": "cylinder"}}


@pytest.fixture(scope="module")
def retrieval_setup():
    """A target at the back, one obstacle at the front, and an agent that has recognised them."""
    shelf = Shelf()
    (x0, _, z0), (x1, _, _) = shelf.interior_bounds
    scene = SceneEstimate(
        {1: _cylinder(1, 0.025, 0.12, (x1 - 0.08, 0.0), z0), 2: _cylinder(2, 0.025, 0.12, (x0 + 0.07, 0.0), z0)},
        "hand-made",
    )

    class HandMade:
        name = "hand-made"

        def perceive(self, obs, info):
            return scene

    agent = RetrievalAgent(HandMade(), RetrievalConfig(planner=PlannerConfig(grasp=GRASPS)), seed=0)
    agent.reset({}, _info(shelf))
    yield agent, scene
    agent.close()


def _executable_obstacle_grasp(agent: RetrievalAgent, scene: SceneEstimate):
    world = world_of(scene, agent.shelf)
    for g in agent.obstacle_grasps[2]:
        paths = agent.motion.grasp_paths(g.pose)
        if paths is not None:
            return world, g, paths
    pytest.fail("no IK-feasible grasp on the front obstacle")


def test_a_place_whose_carried_object_would_hit_something_on_the_way_is_rejected(retrieval_setup) -> None:
    """A free spot inside the shelf: accepted, and the predicted move leaves the object upright on the board.
    A box just beyond the spot, where the carried object (not the hand) comes to rest: rejected, naming
    the box. The hand's own clearance is the same in both cases."""
    agent, scene = retrieval_setup
    world, g, paths = _executable_obstacle_grasp(agent, scene)
    for spot in agent.shelf_spots(scene, 2)[:8]:
        pp = agent._place_in_shelf(scene, g, spot)
        place_paths = agent.motion.place_paths(pp.place)
        if place_paths is not None:
            break
    else:
        pytest.fail("no reachable spot in the shelf")
    ok = place_check(world, scene, g, agent.motion, paths, place_paths)
    assert ok.ok, ok.why
    assert ok.move[2, 2] > 0.98
    placed = scene.instances[2].hull.copy()
    placed.apply_transform(ok.move)
    board = agent.shelf.interior_bounds[0, 2]
    assert abs(placed.bounds[0, 2] - board) < 0.02, "the predicted object must stand on the board"
    # A box just beyond the placed object, on the far side from the hand: 1 cm from the carried object's
    # hull where it comes to rest (inside the 12 mm margin), 2 cm from the fingertips.
    away = agent.motion.frame(place_paths[1][-1])[:3, 2].copy()
    away[2] = 0.0
    away /= np.linalg.norm(away)
    box = trimesh.creation.box((0.05, 0.05, 0.30))
    box.apply_translation(np.r_[placed.bounds.mean(0)[:2] + 0.06 * away[:2], board + 0.15])
    crowded = SceneEstimate({**scene.instances, 9: InstanceEstimate(9, "box", box, box)}, "hand-made")
    blocked = place_check(world_of(crowded, agent.shelf), crowded, g, agent.motion, paths, place_paths)
    assert not blocked.ok and blocked.why.startswith("carried object touches") and "object 9" in blocked.why, (
        blocked.why
    )


def test_side_table_places_plan_with_the_hand_turned_to_the_configured_yaws(retrieval_setup) -> None:
    """An obstacle carried to a side-table slot is placed with the hand's approach at one of the configured
    world yaws; pointing it away from the base (the old choice) sits near a wrist singularity there."""
    agent, scene = retrieval_setup
    world, g, paths = _executable_obstacle_grasp(agent, scene)
    frame = agent.motion.frame(paths[0][-1])
    planned = []
    for yaw in agent.config.table_yaws_deg:
        pp = agent._place_for(scene, g, 0, frame, np.deg2rad(yaw))
        z = pp.place[:3, 2]
        assert np.degrees(np.arctan2(z[1], z[0])) == pytest.approx(yaw, abs=1e-6)
        assert pp.move[2, 2] == pytest.approx(1.0)  # turned about the vertical only: the object stays upright
        planned.append(agent.motion.place_paths(pp.place) is not None)
    assert any(planned)


def test_a_place_that_would_push_the_object_into_the_board_is_rejected(retrieval_setup) -> None:
    """A place pose 3 cm below where the object would stand: the carried object would clip the board on
    its way in (or end inside it, with nothing to stand on), so the place is not chosen."""
    agent, scene = retrieval_setup
    world, g, paths = _executable_obstacle_grasp(agent, scene)
    spots = agent.shelf_spots(scene, 2)
    assert spots, "the hand-made shelf has free spots"
    verdicts = []
    for spot in spots[:6]:
        pp = agent._place_in_shelf(scene, g, spot, agent.motion.frame(paths[0][-1]))
        low = pp.place.copy()
        low[2, 3] -= 0.03
        place_paths = agent.motion.place_paths(low)
        if place_paths is not None:
            verdicts.append(place_check(world, scene, g, agent.motion, paths, place_paths))
    assert verdicts, "no IK-feasible low place pose to check"
    assert not any(v.ok for v in verdicts), [v.why for v in verdicts]
    assert any("shelf/board" in v.why or "surface" in v.why for v in verdicts), [v.why for v in verdicts]


def test_a_tall_object_held_off_its_centre_is_checked_turned_in_the_fingers() -> None:
    """A hull held at its centre is checked as it is; held 8 cm from its centre it is checked swung about
    the closing axis (y), so the swept hull reaches further along x than the hull itself."""
    from agents.planners.common import SWING_MAX, Held, swing_angle

    box = trimesh.creation.box([0.05, 0.05, 0.2])
    centred = Held(0, np.eye(4), np.asarray(box.vertices), np.asarray(box.faces), 0.05)
    assert swing_angle(centred.local) == 0.0 and centred.body().attached_faces is not None
    high = box.copy()
    high.apply_translation([0.0, 0.0, 0.08])  # its centre 8 cm along the approach from the grasp point
    held = Held(0, np.eye(4), np.asarray(high.vertices), np.asarray(high.faces), 0.05)
    assert swing_angle(held.local) == pytest.approx(SWING_MAX)
    body = held.body()
    assert np.ptp(body.attached[:, 0]) > np.ptp(high.vertices[:, 0]) + 0.03


@pytest.mark.parametrize("height,plannable", [(0.20, True), (0.355, False)])
def test_a_pick_whose_lift_would_clip_the_top_board_is_not_planned(height: float, plannable: bool) -> None:
    """An object nearly as tall as the compartment cannot be lifted out without touching the top board: the
    declutter planner finds no grasp for it. The same object 20 cm tall is planned (the control)."""
    shelf = Shelf()
    geometry = ShelfGeometry.from_dict(shelf.as_dict())
    (x0, _, z0), _ = shelf.interior_bounds
    scene = SceneEstimate({1: _cylinder(1, 0.027, height, (x0 + 0.1, 0.05), z0)}, "hand-made")
    motion = AgentMotion(geometry)
    try:
        assert candidate_grasps(scene, np.random.default_rng(0), GRASPS)[1], "the sampler finds body grasps"
        sequence, _, why = plan_declutter(
            scene, geometry, motion, np.random.default_rng(0), PlannerConfig(grasp=GRASPS)
        )
    finally:
        motion.close()
    assert bool(sequence) == plannable, why


def test_retrieval_perceives_again_only_when_a_step_contradicts_its_prediction() -> None:
    """One recognition at reset; after an obstacle move that went as planned the agent plans on its
    prediction (the obstacle's hull where the place put it); after a failed step it perceives again.
    With replan="perceive" it perceives before every decision."""
    shelf = Shelf()
    (x0, _, z0), (x1, _, _) = shelf.interior_bounds
    target = _cylinder(1, 0.025, 0.12, (x1 - 0.06, 0.0), z0)
    blocker = _cylinder(2, 0.03, 0.2, (x1 - 0.06 - 0.025 - 0.03 - 0.015, 0.0), z0)
    scene = SceneEstimate({1: target, 2: blocker}, "hand-made")
    calls = []

    class Counting:
        name = "hand-made"

        def perceive(self, obs, info):
            calls.append(1)
            return scene

    for replan in ("predict", "perceive"):
        calls.clear()
        config = RetrievalConfig(planner=PlannerConfig(grasp=GRASPS), target_trajectories=3, samples=4, replan=replan)
        agent = RetrievalAgent(Counting(), config, seed=0)
        try:
            agent.reset({}, _info(shelf))
            agent.act({}, _info(shelf))
            moved = agent.pending
            assert moved is not None and moved.grasp.instance_id == 2 and moved.place is not None
            ok_step = {**_info(shelf), "reason": None, "grasped": 2}
            predicted, perceived = agent._scene({}, ok_step)
            if replan == "predict":
                assert not perceived and len(calls) == 1
                # object permanence: the blocker's hull is where the place put it
                expect = blocker.hull.copy()
                expect.apply_transform(moved.move)
                assert np.allclose(predicted.instances[2].hull.bounds, expect.bounds, atol=1e-6)
                assert not np.allclose(predicted.instances[2].hull.bounds, blocker.hull.bounds, atol=1e-3)
                failed_step = {**_info(shelf), "reason": "dropped", "grasped": 2}
                target_set, moved_grasps = agent.target_set, agent.obstacle_grasps[2]
                _, perceived = agent._scene({}, failed_step)
                assert perceived and len(calls) == 2
                # The target did not move: its trajectory set carries over. The blocker is seen where the
                # prediction did not put it: its grasps are sampled again on what was seen.
                assert agent.target_set is target_set
                assert agent.obstacle_grasps[2] is not moved_grasps
                lo, hi = blocker.hull.bounds
                centre = np.mean([g.pose[:3, 3] for g in agent.obstacle_grasps[2]], axis=0)
                assert np.all(centre[:2] > lo[:2] - 0.03) and np.all(centre[:2] < hi[:2] + 0.03)
            else:
                assert perceived and len(calls) == 2
        finally:
            agent.close()


def test_a_grasp_that_closes_on_air_is_reported_and_replanned_not_counted_as_removed() -> None:
    """Perception first sees the mug 10 cm beside where it stands (as a reconstruction can misplace an
    instance): the planned grasp closes on air. The env reports `empty_grasp` and removes
    nothing; the agent perceives again, re-plans on what it sees now and carries the mug out."""
    import gymnasium as gym

    import dreamgrasp_env  # noqa: F401
    from agents.perception import OraclePerception
    from agents.planners.declutter import DeclutterAgent

    class FirstLookFloats:
        name = "floating-then-oracle"

        def __init__(self, env) -> None:
            self.oracle = OraclePerception(env)
            self.calls = 0

        def perceive(self, obs, info):
            scene = self.oracle.perceive(obs, info)
            self.calls += 1
            if self.calls == 1:  # 10 cm sideways, towards the middle: the open fingers pass beside the mug
                for i, inst in list(scene.instances.items()):
                    aside = np.eye(4)
                    aside[1, 3] = -0.10 * np.sign(inst.mesh.centroid[1])
                    scene = scene.moved(i, aside)
            return scene

    env = gym.make("DreamGrasp/ShelfDeclutter-v1", num_objects=1, image_size=32)
    perception = FirstLookFloats(env)
    agent = DeclutterAgent(perception, PlannerConfig(), seed=0)
    try:
        obs, info = env.reset(seed=0, options={"objects": ["mug/00"]})
        agent.reset(obs, info)
        obs, reward, terminated, _, step = env.step(agent.act(obs, info))
        assert step["reason"] == "empty_grasp" and step["removed"] == [] and reward == 0 and not terminated, step
        info = {**info, **step}
        action = agent.act(obs, info)
        assert agent.replans == 1 and perception.calls == 2
        assert "re-planned" in agent.decisions[1].note
        obs, reward, terminated, _, step = env.step(action)
        assert step["removed"] == [1] and step["is_success"] and terminated, step
    finally:
        agent.close()
        env.close()


def test_rollout_says_what_it_is_doing_with_elapsed_time(caplog) -> None:
    """With progress on, an episode logs perceiving/planning, then each step's execution and outcome."""
    import logging

    from agents.evaluation.episode import EpisodeSpec, run_episode

    with caplog.at_level(logging.INFO, logger="agents.episode"):
        row = run_episode(EpisodeSpec("DreamGrasp/ShelfDeclutter-v1", "oracle", 2, 0), None, 32, progress=True)
    lines = [r.getMessage() for r in caplog.records if r.name == "agents.episode"]
    assert lines[0].endswith("perceiving (oracle) and planning") and "[0 s]" in lines[0]
    assert sum("executing the pick of object" in m for m in lines) == row["steps"] >= 1
    assert any(m.startswith("ShelfDeclutter-v1 seed 0 [") and "removed [" in m for m in lines)


def test_observed_masks_contradict_a_prediction_only_where_an_instance_moved() -> None:
    """The true scene agrees with its own masks in both views; moving one instance's hull 6 cm sideways
    puts its observed pixels outside the predicted silhouette, and only that instance is named."""
    import gymnasium as gym

    import dreamgrasp_env  # noqa: F401
    from agents.perception import OraclePerception
    from agents.perception.consistency import contradicted, inside_fractions

    env = gym.make("DreamGrasp/TargetRetrieval-v1", num_objects=4, image_size=64, object_split="test")
    try:
        obs, info = env.reset(seed=1000)
        scene = OraclePerception(env).perceive(obs, info)
        assert contradicted(scene, obs) == {}
        assert contradicted(scene, {k: v for k, v in obs.items() if k != "masks"}) == {}  # rgb only: no say
        shift = np.eye(4)
        shift[1, 3] = 0.06
        for i in scene.instances:
            off = contradicted(scene.moved(i, shift), obs)
            assert set(off) == {i} and off[i] < 0.5, (i, off)
        # A hull that explains its masks only partly (shrunk about its centre, as a reconstruction may be):
        # unmoved, it is measured against what recognition explained, and only the moved one is named.
        shrunk = scene
        for i, inst in scene.instances.items():
            c = inst.hull.bounds.mean(0)
            S = np.eye(4)
            S[:3, :3] *= 0.8
            S[:3, 3] = c - 0.8 * c
            shrunk = shrunk.moved(i, S)
        explained = inside_fractions(shrunk, obs)
        assert min(explained.values()) < 0.9, explained  # the absolute check alone would name them all
        assert set(contradicted(shrunk, obs)) == {i for i, v in explained.items() if v < 0.9}
        assert contradicted(shrunk, obs, explained=explained) == {}
        for i in shrunk.instances:
            off = contradicted(shrunk.moved(i, shift), obs, explained=explained)
            assert set(off) == {i}, (i, off, explained)
    finally:
        env.close()


@pytest.mark.numerics
def test_a_seeded_retrieval_episode_succeeds_from_a_single_recognition() -> None:
    """TargetRetrieval-v1, 3 objects, seed 0: the oracle agent moves the obstacles in the target's way on its
    own prediction and carries the target out, perceiving at reset and again only where an observation
    contradicted the prediction, as the paper's MPC does.

    Whether a placed obstacle settles inside its predicted silhouette is chaotic (on AVX2 kernels, or with
    0.2 mm of noise on the grasp, it slid out of it in 3 of 8 runs), so the test asserts the property,
    not the count: every re-perception names its contradiction, and no decision perceives without one.
    Success and the step count held in all 8 runs (benchmarks/episode_stability.py)."""
    import gymnasium as gym

    import dreamgrasp_env  # noqa: F401
    from agents.registry import make_agent

    env = gym.make("DreamGrasp/TargetRetrieval-v1", num_objects=3, object_split="test", image_size=64)
    agent = make_agent("oracle", env, 0)
    try:
        obs, info = env.reset(seed=0)
        agent.reset(obs, info)
        steps, done, step_info = 0, False, {}
        while not done:  # the agent gets reset's info updated by the last step's, as run_episode gives it
            obs, _, terminated, truncated, step_info = env.step(agent.act(obs, {**info, **step_info}))
            steps, done = steps + 1, terminated or truncated
        assert step_info["is_success"], step_info.get("detail")
        assert steps >= 2  # at least one obstacle was moved before the target came out
        later = agent.decisions[1:]
        assert agent.decisions[0].extra["perceived"] and later
        for d in later:  # perceived again exactly when the last step contradicted the prediction, and said why
            assert d.extra["perceived"] == bool(d.extra["contradiction"]), d.extra
        assert any(not d.extra["perceived"] for d in later), "some decision was planned on the prediction"
        assert agent.perceptions == 1 + sum(d.extra["perceived"] for d in later)
    finally:
        agent.close()
        env.close()


def _lying_cylinder(i: int, radius: float, length: float, xy: tuple[float, float], z0: float) -> InstanceEstimate:
    """A solid of revolution on its side, its axis along the shelf's depth (as the hard split lays them)."""
    mesh = trimesh.creation.cylinder(radius=radius, height=length, sections=32)
    mesh.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    mesh.apply_translation([xy[0], xy[1], z0 + radius])
    return InstanceEstimate(i, "cylinder", mesh, mesh.convex_hull)


def test_kept_grasps_of_a_low_lying_object_clear_the_shelf() -> None:
    """On a 5.4 cm toy-sized cylinder lying on the board most sampled grasps put the hand into the board: with the
    shelf given, the kept grasps are only those whose approach and retreat clear it, sampled again at finer
    pitch steps when few do, so the planner still finds one; without it most kept grasps touch the shelf."""
    from agents.collision import Body, CollisionWorld, check_grasp_trajectory

    shelf = Shelf()
    geometry = ShelfGeometry.from_dict(shelf.as_dict())
    (x0, _, z0), _ = shelf.interior_bounds
    scene = SceneEstimate({1: _lying_cylinder(1, 0.027, 0.065, (x0 + 0.24, 0.16), z0)}, "hand-made")
    shelf_only = CollisionWorld(geometry, {})
    hull = scene.instances[1].hull

    def clear(g) -> bool:
        return not check_grasp_trajectory(shelf_only, g.pose, g.width, hull, ignore={Body.object(1)}).hits

    plain = candidate_grasps(scene, np.random.default_rng(0), GRASPS)[1]
    kept = candidate_grasps(scene, np.random.default_rng(0), GRASPS, geometry)[1]
    assert kept and all(clear(g) for g in kept)
    assert sum(clear(g) for g in plain) < len(kept), "the shelf filter and the refill keep more usable grasps"
    motion = AgentMotion(geometry)
    try:
        sequence, _, why = plan_declutter(
            scene, geometry, motion, np.random.default_rng(0), PlannerConfig(grasp=GRASPS)
        )
    finally:
        motion.close()
    assert sequence, why
