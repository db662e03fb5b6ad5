"""The planning speed-ups remember work; they must not change an answer.

- `CollisionWorld` shares the grown hull's fcl convex between worlds holding the same hull: hits must be those of
  a world built without the cache, and a moved hull must not be served its old geometry.
- The retrieval MPC computes each distinct prefix's predicted scene and graspability once: the chosen sequence, its
  value and the random draws must be those of the loop that recomputed them per sample.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from agents import collision
from agents.collision import Body, CollisionWorld, GripperBody, line_poses
from agents.gripper import MAX_OPENING
from agents.planners.retrieval import RetrievalAgent, RetrievalConfig
from dreamgrasp_env.sim.shelf import Shelf, ShelfGeometry


def _geometry() -> ShelfGeometry:
    return ShelfGeometry.from_dict(Shelf().as_dict())


def _cup(geometry: ShelfGeometry, dy: float) -> trimesh.Trimesh:
    lo, hi = geometry.interior_bounds
    m = trimesh.creation.cylinder(radius=0.035, height=0.15, sections=24)
    m.apply_translation([0.5 * (lo[0] + hi[0]), dy, lo[2] + 0.075])
    return m.convex_hull


def _approach(geometry: ShelfGeometry, y: float) -> list[np.ndarray]:
    lo, hi = geometry.interior_bounds
    T = np.eye(4)
    T[:3, :3] = [[0, 0, 1], [0, 1, 0], [-1, 0, 0]]  # z (approach) along +x, into the shelf
    T[:3, 3] = [hi[0] - 0.02, y, lo[2] + 0.07]
    return line_poses(T, 0.3)


def test_shared_obstacle_geometry_gives_the_hits_of_a_fresh_world(monkeypatch):
    geometry = _geometry()
    cup = _cup(geometry, 0.0)
    hand = GripperBody(MAX_OPENING)
    for y in (0.0, 0.06, 0.2):  # through the cup, grazing it, clear of it
        cached = CollisionWorld(geometry, {Body.object(1): cup}).hits(hand, _approach(geometry, y))
        with monkeypatch.context() as m:
            m.setattr(collision, "_obstacle_convex", lambda h, margin: collision._convex(collision.inflate(h, margin)))
            fresh = CollisionWorld(geometry, {Body.object(1): cup}).hits(hand, _approach(geometry, y))
        assert cached == fresh
    assert Body.object(1) in CollisionWorld(geometry, {Body.object(1): cup}).hits(
        GripperBody(MAX_OPENING), _approach(geometry, 0.0)
    )


def test_a_moved_hull_is_not_served_its_old_geometry():
    geometry = _geometry()
    here, moved = _cup(geometry, 0.0), _cup(geometry, 0.15)
    CollisionWorld(geometry, {Body.object(1): here})  # cache the unmoved hull
    world = CollisionWorld(geometry, {Body.object(1): moved})
    assert world.hits(GripperBody(MAX_OPENING), _approach(geometry, 0.0)) == set()
    assert Body.object(1) in world.hits(GripperBody(MAX_OPENING), _approach(geometry, 0.15))


def test_two_instances_with_one_hull_keep_their_own_names():
    geometry = _geometry()
    cup = _cup(geometry, 0.0)
    world = CollisionWorld(geometry, {Body.object(1): cup, Body.object(2): cup.copy()})
    assert world.hits(GripperBody(MAX_OPENING), _approach(geometry, 0.0)) == {Body.object(1), Body.object(2)}


class _Scene:
    """A stand-in for SceneEstimate: the moves made so far, in order."""

    def __init__(self, moves: tuple = ()) -> None:
        self.moves = moves

    def moved(self, instance_id: int, T: np.ndarray) -> _Scene:
        return _Scene((*self.moves, (instance_id, float(T[0, 3]))))


class _Action:
    def __init__(self, instance_id: int, dx: float) -> None:
        self.grasp = type("G", (), {"instance_id": instance_id})()
        self.move = np.eye(4)
        self.move[0, 3] = dx


class _Planner:
    """What `_best_sequence` uses of the agent: its config, its generator and `graspability`."""

    def __init__(self, seed: int, horizon: int) -> None:
        self.config = RetrievalConfig(horizon=horizon, samples=8)
        self.rng = np.random.default_rng(seed)
        self.calls = 0

    def graspability(self, scene: _Scene) -> tuple[int, None]:
        self.calls += 1
        value = -(3 + len(scene.moves)) + sum(1 for i, dx in scene.moves if (i + dx * 10) % 3 < 1.5)
        return min(value, 0), None


def _naive(planner: _Planner, scene: _Scene, flat: list) -> tuple[float, list]:
    """The loop before the memo: every sample's prefixes predicted and valued anew."""
    best = None
    for _ in range(planner.config.samples):
        first = flat[int(planner.rng.integers(len(flat)))]
        seq, predicted, moved = [first], scene.moved(first.grasp.instance_id, first.move), {first.grasp.instance_id}
        for _ in range(planner.config.horizon - 1):
            if planner.graspability(predicted)[0] == 0:
                break
            rest = [a for a in flat if a.grasp.instance_id not in moved]
            if not rest:
                break
            nxt = rest[int(planner.rng.integers(len(rest)))]
            seq.append(nxt)
            predicted = predicted.moved(nxt.grasp.instance_id, nxt.move)
            moved.add(nxt.grasp.instance_id)
        value = planner.graspability(predicted)[0] - 0.01 * len(seq)
        if best is None or value > best[0]:
            best = (value, seq)
    return best


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("horizon", [1, 2, 3])
def test_the_mpc_memo_chooses_what_the_plain_loop_chose(seed, horizon):
    flat = [_Action(i, dx) for i in (1, 2, 3) for dx in (0.05, 0.1, 0.2)]
    plain, memo = _Planner(seed, horizon), _Planner(seed, horizon)
    value_a, seq_a = _naive(plain, _Scene(), flat)
    value_b, seq_b = RetrievalAgent._best_sequence(memo, _Scene(), flat)
    assert value_b == value_a
    assert [id(a) for a in seq_b] == [id(a) for a in seq_a]
    assert memo.rng.integers(1 << 30) == plain.rng.integers(1 << 30)  # the same draws were made
    assert memo.calls <= plain.calls
    if horizon > 1:
        assert memo.calls < plain.calls  # 8 samples of 9 actions repeat prefixes
