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
