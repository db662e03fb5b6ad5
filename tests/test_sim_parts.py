"""Sim layer and object library: cameras match K, IK matches FK, ruckig ends where asked, meshes are right."""

from __future__ import annotations

import numpy as np
import pytest

from dreamgrasp_env.objects.collision import convex_pieces, is_convex
from dreamgrasp_env.objects.library import ObjectLibrary
from dreamgrasp_env.objects.procedural import MAX_HEIGHT, PROCEDURAL
from dreamgrasp_env.sim.bullet import BulletSim
from dreamgrasp_env.sim.camera import CameraConfig, render
from dreamgrasp_env.sim.kinematics import PandaKinematics
from dreamgrasp_env.sim.panda import VEL_LIMITS
from dreamgrasp_env.sim.trajectory import plan_joint_motion
from dreamgrasp_env.utils.transforms import (
    invert,
    matrix_to_pose,
    pose_to_matrix,
    pose_to_vector,
    quat_to_matrix,
    rotvec_between,
    vector_to_pose,
)

pytestmark = pytest.mark.numerics  # outcome-sensitive: .ci/run runs these again under a second CPU variant


def test_pose_round_trip() -> None:
    rng = np.random.default_rng(0)
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    p = rng.normal(size=3)
    T = pose_to_matrix(p, q)
    p2, q2 = matrix_to_pose(T)
    assert np.allclose(p, p2) and (np.allclose(q, q2) or np.allclose(q, -q2))
    assert np.allclose(invert(T) @ T, np.eye(4))


def test_action_vector_round_trip() -> None:
    """The action boundary: a 4x4 pose to the 7-vector and back; the env normalises the quaternion."""
    rng = np.random.default_rng(2)
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    T = pose_to_matrix(rng.normal(size=3), q)
    v = pose_to_vector(T)
    assert v.shape == (7,) and v[6] >= 0 and np.allclose(vector_to_pose(v), T)
    # A slightly off-norm quaternion gives the rotation of the normalised one, bit for bit.
    w = np.r_[v[:3], 1.02 * v[3:]]
    assert np.array_equal(vector_to_pose(w)[:3, :3], quat_to_matrix(v[3:] * 1.02 / np.linalg.norm(v[3:] * 1.02)))
    with pytest.raises(ValueError, match="shape"):
        vector_to_pose(v[:6])
    with pytest.raises(ValueError, match="non-zero quaternion"):
        vector_to_pose(np.r_[v[:3], 0.0, 0.0, 0.0, 0.0])


def test_rotvec_between_matches_scipy() -> None:
    """The IK loop's quaternion error equals SciPy's rotation vector of R_to R_from^T, near and far."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(3)
    for scale in (1e-6, 0.1, 1.0, 3.1):
        a = Rotation.random(random_state=int(rng.integers(1 << 30)))
        b = Rotation.from_rotvec(scale * rng.normal(size=3) / np.sqrt(3)) * a
        expected = (b * a.inv()).as_rotvec()
        q_from = a.as_quat() * (1 if rng.random() < 0.5 else -1)  # either sign of the same rotation
        assert np.allclose(rotvec_between(q_from, b.as_quat()), expected, atol=1e-9)


def test_rendered_depth_back_projects_onto_the_sphere() -> None:
    """A sphere at a known point: depth + K + cam2world must put its surface pixels on the sphere."""
    sim = BulletSim()
    c = sim.client
    centre, radius = np.array([0.6, 0.1, 0.3]), 0.05
    vis = c.createVisualShape(c.GEOM_SPHERE, radius=radius)
    c.createMultiBody(0.0, -1, vis, basePosition=centre.tolist())
    cam = CameraConfig("t", 96, 80, 50.0, eye=(0.1, -0.1, 0.45), target=tuple(centre))
    img = render(c, cam)
    sim.close()
    v, u = np.nonzero(img.depth > 0)
    assert len(u) > 50
    z = img.depth[v, u]
    K = cam.intrinsic_cv
    pts_cam = np.stack([(u + 0.5 - K[0, 2]) / K[0, 0] * z, (v + 0.5 - K[1, 2]) / K[1, 1] * z, z, np.ones_like(z)])
    pts = (cam.cam2world @ pts_cam)[:3].T
    err = np.abs(np.linalg.norm(pts - centre, axis=1) - radius)
    assert np.median(err) < 3e-3, np.median(err)


def test_ik_solution_matches_fk_and_limits() -> None:
    kin = PandaKinematics()
    rng = np.random.default_rng(1)
    q_true = rng.uniform(kin.lower[:7] * 0.6, kin.upper[:7] * 0.6)
    pos, quat = kin.fk(q_true)
    res = kin.solve_ik(pos, quat, rng=rng)
    assert res.q is not None and kin.within_limits(res.q)
    p2, q2 = kin.fk(res.q)
    assert np.linalg.norm(p2 - pos) < 2e-3 and abs(abs(np.dot(q2, quat)) - 1) < 1e-3
    far = kin.solve_ik(np.array([1.5, 0.0, 0.3]), quat)
    assert far.q is None and far.position_error > 0.3
    kin.close()


def test_ruckig_motion_ends_at_target_within_limits() -> None:
    a, b = np.zeros(7), np.array([0.5, -0.3, 0.2, -0.4, 0.1, 0.6, -0.2])
    traj = plan_joint_motion(a, b, dt=1 / 240, speed=0.4)
    assert np.allclose(traj.positions[0], a) and np.allclose(traj.positions[-1], b, atol=1e-6)
    assert np.all(np.abs(traj.velocities) <= VEL_LIMITS * 0.4 + 1e-6)
    assert np.allclose(traj.velocities[-1], 0.0, atol=1e-6)


@pytest.mark.parametrize("category", list(PROCEDURAL))
def test_procedural_meshes(category: str) -> None:
    lib = ObjectLibrary()
    for i in range(3):
        m = lib.mesh(f"{category}/{i:02d}")
        assert m.is_watertight and m.is_volume
        assert 0.04 < m.extents[2] <= max(MAX_HEIGHT, 0.264) + 1e-6  # TablewareNet ranges
        assert np.allclose(m.center_mass, 0.0, atol=1e-6), "origin at the centre of mass"
        if category in ("cup", "mug", "wine_glass"):
            assert m.volume < 0.6 * m.convex_hull.volume, "cups, mugs and glasses are hollow"


def test_split_is_disjoint_and_covers_every_class() -> None:
    lib = ObjectLibrary()
    train, test = set(lib.names("train")), set(lib.names("test"))
    assert train and test and not train & test
    assert {lib.spec(n).category for n in test} >= set(PROCEDURAL)
    with pytest.raises(ValueError, match="split"):
        lib.names("val")
    with pytest.raises(KeyError, match="unknown object"):
        lib.spec("teapot/00")


def test_coacd_is_cached_by_mesh_hash(tmp_path, monkeypatch) -> None:
    import trimesh

    monkeypatch.setenv("DREAMGRASP_CACHE", str(tmp_path))
    # An L-shaped solid: not convex, small enough for a quick decomposition.
    mesh = trimesh.boolean.union(
        [trimesh.creation.box((0.1, 0.03, 0.03)), trimesh.creation.box((0.03, 0.1, 0.03))], engine="manifold"
    )
    mesh.apply_translation([0.0, 0.0, 0.0])
    assert not is_convex(mesh)
    pieces, hit = convex_pieces(mesh)
    assert not hit and len(pieces) >= 2
    again, hit2 = convex_pieces(mesh)
    assert hit2 and len(again) == len(pieces) and all(np.allclose(a, b) for a, b in zip(pieces, again, strict=True))
    box = trimesh.creation.box((0.05, 0.05, 0.05))
    assert convex_pieces(box)[1] and len(convex_pieces(box)[0]) == 1


# ---------------------------------------------------------------- contact monitoring
def _contact_scene():
    """A tiny world: the Panda at home, a shelf box on its hand, an object on a finger, and, far from
    the robot, a grasped object resting on a second shelf box."""
    from dreamgrasp_env.sim.bullet import BodyKind
    from dreamgrasp_env.sim.panda import FINGER_LINKS, HAND_LINK, Panda

    sim = BulletSim()
    c = sim.client
    robot = Panda(sim)

    def box(name, kind, centre, half, mass=0.0, instance=None):
        col = c.createCollisionShape(c.GEOM_BOX, halfExtents=list(half))
        body = c.createMultiBody(mass, col, -1, basePosition=list(centre))
        return sim.register(name, body, kind, instance, "box" if instance else None)

    hand = np.array(c.getLinkState(robot.body, HAND_LINK)[4])
    finger = np.array(c.getLinkState(robot.body, FINGER_LINKS[0])[0])  # its centre of mass, inside it
    bodies = {
        "shelf": box("shelf/board", BodyKind.SHELF, hand, (0.02, 0.02, 0.02)),
        "touched": box("object 1 (box)", BodyKind.OBJECT, finger, (0.01, 0.01, 0.01), mass=0.1, instance=1),
        "grasped": box("object 2 (box)", BodyKind.OBJECT, (2.0, 2.0, 0.5), (0.03, 0.03, 0.03), mass=0.1, instance=2),
        "support": box("shelf/top", BodyKind.SHELF, (2.0, 2.0, 0.46), (0.05, 0.05, 0.015)),
    }
    c.performCollisionDetection()
    return sim, robot, bodies


def test_contact_monitor_rules() -> None:
    from dreamgrasp_env.envs.contacts import Collision, ContactMonitor

    sim, robot, b = _contact_scene()
    objects = {b["touched"], b["grasped"]}
    try:
        # A robot link on a shelf body is a collision, named by link and body.
        monitor = ContactMonitor(sim, robot.body, robot.link_names, objects)
        with pytest.raises(Collision) as err:
            monitor.check()
        assert any(a.startswith("robot/") and o == "shelf/board" for a, o in err.value.pairs)

        # Without the shelf box: a touch of an object before the grasp is recorded, not raised.
        sim.client.removeBody(b["shelf"])
        sim.client.performCollisionDetection()
        monitor = ContactMonitor(sim, robot.body, robot.link_names, objects)
        monitor.phase = "approach"
        monitor.check()
        link, phase = monitor.touched[b["touched"]]
        assert link.kind == "robot" and link.name.startswith("robot/") and phase == "approach"
        # ... and becomes a collision once the fingers turn out to hold another object.
        with pytest.raises(Collision, match=r"during approach\) - object 1") as err:
            monitor.grasp(b["grasped"])
        (touch,) = err.value.contacts  # the same contact as data: the link, the object (id, label), the phase
        assert (touch.a.kind, touch.b.kind, touch.b.id, touch.b.name, touch.phase) == (
            "robot",
            "object",
            1,
            "box",
            "approach",
        )

        # Carrying: the grasped object on the support is ignored while the support is allowed (lift) ...
        monitor = ContactMonitor(sim, robot.body, robot.link_names, {b["grasped"]})
        monitor.grasp(b["grasped"])  # what it stands on is allowed
        assert b["support"] in monitor.allowed and monitor.carry
        monitor.phase = "lift"
        monitor.check()
        # ... and a collision once nothing is allowed (retreat).
        monitor.allowed = set()
        monitor.phase = "retreat"
        with pytest.raises(Collision, match="object 2 \\(box\\) - shelf/top"):
            monitor.check()
    finally:
        sim.close()


def test_body_registry() -> None:
    from dreamgrasp_env.sim.bullet import BodyKind

    sim, robot, b = _contact_scene()
    try:
        assert sim.kind_of(robot.body) is BodyKind.ROBOT and sim.body_id("panda") == robot.body
        assert sim.ids(BodyKind.SHELF) == {b["shelf"], b["support"]}
        assert sim.name_of(b["grasped"]) == "object 2 (box)" and sim.kind_of(12345) is None
        with pytest.raises(ValueError, match="registered already"):
            sim.register("panda", 99, BodyKind.ROBOT)
        sim.reset()
        assert sim.bodies == {}
    finally:
        sim.close()


def test_a_free_move_blocked_by_a_box_goes_around_it_through_ompl() -> None:
    """The straight joint move from home sweeps the hand through a box; OMPL's path ends at the goal and
    every segment of it passes the same clearance test the straight move failed."""
    from dataclasses import dataclass

    from dreamgrasp_env.sim.free_motion import free_path
    from dreamgrasp_env.sim.panda import GRASP_LINK, HOME_Q

    @dataclass
    class Box:
        name: str
        center: tuple
        half_extents: tuple

    kin = PandaKinematics()
    goal = HOME_Q.copy()
    goal[0] += 1.6
    assert free_path(kin, HOME_Q, goal) == [goal] or np.allclose(free_path(kin, HOME_Q, goal)[0], goal)
    hand, _ = kin.fk((HOME_Q + goal) / 2, GRASP_LINK)  # where the hand passes halfway
    kin.add_box_obstacles([Box("box", tuple(hand), (0.06, 0.06, 0.06))])
    assert not kin.joint_path_clear(HOME_Q, goal)
    path = free_path(kin, HOME_Q, goal)
    assert path is not None and len(path) >= 2 and np.allclose(path[-1], goal)
    assert all(kin.joint_path_clear(a, b) for a, b in zip([HOME_Q, *path[:-1]], path, strict=True))
    other = goal.copy()
    other[1] -= 0.3
    free_path(kin, HOME_Q, other)  # an unrelated query in between does not change the next path
    again = free_path(kin, HOME_Q, goal)
    assert len(again) == len(path) and all(np.array_equal(a, b) for a, b in zip(again, path, strict=True))
    kin.add_box_obstacles([Box("at the goal", tuple(kin.fk(goal, GRASP_LINK)[0]), (0.05, 0.05, 0.05))])
    assert free_path(kin, HOME_Q, goal) is None  # a goal that is not clear has no path
