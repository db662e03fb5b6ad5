"""Perception hand-offs: the observation-to-recon adapter and the geometry checks at the boundary."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from agents.perception import InstanceEstimate, SceneEstimate, recon_input
from agents.perception.views import ReconInput, carved_points


def _instance(i: int, mesh: trimesh.Trimesh) -> InstanceEstimate:
    return InstanceEstimate(i, "thing", mesh, mesh)


def degenerate_scene() -> SceneEstimate:
    good = trimesh.creation.cylinder(radius=0.03, height=0.12)
    good.apply_translation([0.7, 0.0, 0.22])
    nan = good.copy()
    nan.vertices[0] = np.nan
    zero_area = good.copy()  # every face of a copy collapsed onto one vertex: no area left
    zero_area.vertices[:] = zero_area.vertices[0]
    point = trimesh.Trimesh(vertices=[[0.6, 0.1, 0.2]], faces=np.empty((0, 3), int), process=False)
    empty = trimesh.Trimesh()
    sliver = trimesh.creation.box(extents=[0.05, 0.05, 1e-4])
    mixed = good.copy()  # a good mesh with a few zero-area faces appended (marching cubes makes such)
    mixed = trimesh.Trimesh(
        np.vstack([mixed.vertices, [[0.7, 0.0, 0.3]] * 3]),
        np.vstack([mixed.faces, [[len(good.vertices)] * 3]]),
        process=False,
    )
    return SceneEstimate(
        {
            1: _instance(1, good),
            2: _instance(2, nan),
            3: _instance(3, zero_area),
            4: _instance(4, point),
            5: _instance(5, empty),
            6: _instance(6, sliver),
            7: _instance(7, mixed),
        },
        source="hand-made",
    )


def test_checked_scene_repairs_or_reports_degenerate_instances() -> None:
    scene = degenerate_scene().checked()
    assert sorted(scene.instances) == [1, 2, 7]  # the NaN vertex and the zero-area faces are cut away
    for inst in scene.instances.values():
        assert np.all(np.isfinite(inst.mesh.vertices)) and inst.mesh.nondegenerate_faces().all()
        assert inst.hull.is_volume
    assert scene.lost_ids == [3, 4, 5, 6]
    reasons = {i: lost.reason for i, lost in scene.lost_instances.items()}
    assert "degenerate" in reasons[3] or "flat" in reasons[3]
    assert reasons[4] == "empty mesh" and reasons[5] == "empty mesh" and "flat" in reasons[6]
    assert scene.lost_instances[4].region is not None  # the single point still says where it is
    assert scene.lost_instances[5].region is None


def test_a_clean_instance_passes_unchanged() -> None:
    good = trimesh.creation.box(extents=[0.05, 0.06, 0.1])
    scene = SceneEstimate({1: _instance(1, good)}, "hand-made")
    assert scene.checked().instances[1] is scene.instances[1]


def _two_views(masks: np.ndarray) -> ReconInput:
    from dreamgrasp_env.utils.transforms import look_at_cv

    K = np.array([[60.0, 0, 32], [0, 60.0, 32], [0, 0, 1]])
    c2w = np.stack([look_at_cv(np.array([0.0, y, 0.3]), np.array([0.7, 0.0, 0.25])) for y in (0.18, -0.18)])
    views = {"rgb": np.zeros((2, 64, 64, 3), np.uint8), "masks": masks, "K": np.stack([K, K]), "cam2world": c2w}
    return ReconInput(views, {1: "thing"}, (np.array([0.5, -0.3, 0.15]), np.array([0.9, 0.3, 0.5])), [])


def test_carved_points_lie_where_both_views_see_the_instance() -> None:
    from agents.perception.geometry import region_box

    masks = np.zeros((2, 64, 64), np.uint8)
    masks[:, 28:36, 28:36] = 1  # a small blob at the image centre of both views: near the look-at point
    pts = carved_points(_two_views(masks), 1)
    assert len(pts) > 0
    centre = pts.mean(0)
    assert np.linalg.norm(centre - [0.7, 0.0, 0.25]) < 0.05, centre
    box = region_box(pts)
    assert box.contains([[0.7, 0.0, 0.25]])[0]
    masks[1] = 0  # the second view sees nothing there: nothing can be carved
    assert len(carved_points(_two_views(masks), 1)) == 0


def test_recon_input_skips_a_labelled_object_hidden_in_both_views() -> None:
    obs = {
        "rgb": np.zeros((2, 8, 8, 3), np.uint8),
        "masks": np.zeros((2, 8, 8), np.uint8),
        "intrinsic_cv": np.eye(3)[None].repeat(2, 0),
        "cam2world": np.eye(4)[None].repeat(2, 0),
    }
    obs["masks"][0, 2:4, 2:4] = 2
    info = {"labels": {1: "mug", 2: "bottle"}, "shelf": {"interior_bounds": [[0, 0, 0], [1, 1, 1]]}}
    given = recon_input(obs, info)
    assert given.labels == {1: "bottle"} and given.source_ids == {1: 2}  # canonical id 1 is the env's object 2
    assert given.hidden == [1]  # the env's object 1: the observation's id (no view shows it, so no canonical one)


class _Fixed:
    """A perception that hands the planners a fixed, hand-made scene."""

    name = "hand-made"

    def __init__(self, scene: SceneEstimate) -> None:
        self.scene = scene

    def perceive(self, obs, info):
        return self.scene


def _shelf_scene():
    """degenerate_scene() stood on the shelf's board: the good cylinder (1), the repairable one (7) beside it."""
    from dreamgrasp_env.sim.shelf import Shelf

    shelf = Shelf()
    (x0, y0, z0), (x1, y1, _) = shelf.interior_bounds
    scene = degenerate_scene()
    offsets = {1: [0.0, 0.0], 2: [0.0, 0.12], 7: [0.0, -0.12]}
    for i, inst in scene.instances.items():
        dx, dy = offsets.get(i, [0.0, 0.0])
        for m in {id(inst.mesh): inst.mesh, id(inst.hull): inst.hull}.values():
            finite = np.isfinite(m.vertices).all(axis=1)
            if len(m.vertices) and finite.any():
                lo = m.vertices[finite].min(0)
                m.vertices[finite] += [x1 - 0.1 + dx - 0.7, dy, z0 - lo[2]]
    b = shelf.interior_bounds
    table = {"center": [0.36, -0.72, b[0, 2] / 2], "half_extents": [0.16, 0.14, b[0, 2] / 2]}
    info = {"shelf": {**shelf.as_dict(), "side_table": table}, "target": {"id": 1, "label": "thing"}}
    return scene, info


def test_planners_record_a_reason_for_degenerate_instances_instead_of_raising() -> None:
    from agents.agent import NoPlan
    from agents.collision import Body
    from agents.grasps import GraspConfig
    from agents.planners.common import PlannerConfig, world_of
    from agents.planners.declutter import DeclutterAgent
    from agents.planners.retrieval import RetrievalAgent, RetrievalConfig

    scene, info = _shelf_scene()
    from dreamgrasp_env.sim.shelf import ShelfGeometry

    world = world_of(scene.checked(), ShelfGeometry.from_dict(info["shelf"]))
    assert Body.lost(4) in set(world.world.names.values())  # the single point's box is an obstacle
    planner = PlannerConfig(grasp=GraspConfig(surface_points=200, keep=60, pool=600), max_ik_checks=6)
    agent = DeclutterAgent(_Fixed(scene), planner, seed=0)
    try:
        agent.reset({}, info)  # no exception: the broken instances are set aside with reasons
        assert agent.stop_reason.count("perception lost") == 1
        for i in (3, 4, 5, 6):
            assert f"{i} (" in agent.stop_reason
        assert {3, 4, 5, 6} <= {x.instance_id for x in agent.stop.lost} and all(agent.stop.lost_kinds)  # as data
        planned = {g.instance_id for g in agent.sequence}
        assert planned <= {1, 2, 7}
        with pytest.raises(NoPlan, match="perception lost 3"):
            for _ in range(len(agent.sequence) + 1):
                agent.act({})
    finally:
        agent.close()
    config = RetrievalConfig(planner=planner, target_trajectories=2, samples=2)
    retrieval = RetrievalAgent(_Fixed(scene), config, seed=0)
    try:
        try:
            retrieval.reset({}, info)
            retrieval.act({})
        except NoPlan as err:  # an honest reason is fine; an exception from deep inside is not
            assert str(err)
    finally:
        retrieval.close()


def test_grasp_sampler_ignores_zero_area_faces() -> None:
    """The RTreeError of a 6-object DreamGrasp episode: zero-area faces in the top band gave zero normals,
    NaN closing directions and an R-tree query with NaN bounds."""
    from agents.grasps import GraspConfig, sample_antipodal

    mesh = trimesh.creation.cylinder(radius=0.03, height=0.12)
    top = mesh.vertices[:, 2].argmax()
    mesh = trimesh.Trimesh(mesh.vertices, np.vstack([mesh.faces, [[top, top, top]] * 20]), process=False)
    assert not mesh.nondegenerate_faces().all()
    grasps = sample_antipodal(mesh, 1, np.random.default_rng(0), GraspConfig(surface_points=200, keep=50))
    assert grasps and all(np.all(np.isfinite(g.pose)) for g in grasps)


def test_the_views_see_an_objects_front_not_its_back_and_its_hull_grows_only_behind() -> None:
    """A lone object on the shelf: faces turned to the cameras (at the shelf's open front, -x) and inside its
    masks count as seen, its back does not; the hull grown where unseen moves its back, not its front."""
    import gymnasium as gym

    import dreamgrasp_env  # noqa: F401
    from agents.perception import OraclePerception
    from agents.perception.visibility import grow_unseen, seen_faces, seen_fraction

    env = gym.make("DreamGrasp/ShelfDeclutter-v1", num_objects=1, image_size=96)
    try:
        obs, info = env.reset(seed=0, options={"objects": ["bottle/00"]})
        inst = OraclePerception(env).perceive(obs, info).instances[1]
    finally:
        env.close()
    views = {"masks": obs["masks"], "K": obs["intrinsic_cv"], "cam2world": obs["cam2world"]}
    seen = seen_faces(inst.mesh, 1, views)
    nx = inst.mesh.face_normals[:, 0]
    assert seen[nx < -0.7].mean() > 0.8 and seen[nx > 0.7].mean() < 0.05
    assert 0.3 < seen_fraction(inst.mesh, seen) < 0.8
    grown = grow_unseen(inst.hull, 1, views, margin=0.01)
    assert grown.bounds[1, 0] - inst.hull.bounds[1, 0] > 0.007  # the back moved out
    assert abs(grown.bounds[0, 0] - inst.hull.bounds[0, 0]) < 0.002  # the seen front stayed
    other = {**views, "masks": np.zeros_like(obs["masks"])}  # masks of nothing: no face of instance 1 is seen
    assert not seen_faces(inst.mesh, 1, other).any()


def test_grasps_prefer_contacts_on_surface_the_views_saw() -> None:
    """With the upper part of a cylinder marked seen, the best grasps touch it more often than without the marks
    (which prefer the height of the centre of mass)."""
    import trimesh

    from agents.grasps import GraspConfig, sample_antipodal

    mesh = trimesh.creation.cylinder(radius=0.03, height=0.12, sections=48).subdivide_to_size(0.01)
    mesh.apply_translation([0.7, 0.0, 0.25])
    seen = mesh.triangles_center[:, 2] > 0.27  # the top 4 cm only
    cfg = GraspConfig(surface_points=400, keep=40)

    def on_seen(grasps) -> float:
        ids = [int(mesh.nearest.on_surface([p])[2][0]) for g in grasps for p in g.meta["contacts"]]
        return float(np.mean(seen[ids]))

    plain = sample_antipodal(mesh, 1, np.random.default_rng(0), cfg)
    marked = sample_antipodal(mesh, 1, np.random.default_rng(0), cfg, seen_faces=seen)
    assert on_seen(marked) > on_seen(plain) + 0.1
