"""Agents on oracle perception: collision checks match PyBullet, plans run in simulation, evaluation reproduces."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
import trimesh

from agents.agent import NoPlan, NoPlanStage
from agents.collision import Body, CollisionWorld, GripperBody
from agents.evaluation import EpisodeSpec, run_episode, run_specs, summarize, wilson
from agents.grasps import GraspConfig
from agents.gripper import gripper_pieces
from agents.perception import OraclePerception, SceneEstimate
from agents.planners.common import PlannerConfig
from agents.planners.declutter import DeclutterAgent
from dreamgrasp_env import ENV_IDS
from dreamgrasp_env.objects.collision import pieces_obj_file
from dreamgrasp_env.sim.bullet import BulletSim
from dreamgrasp_env.sim.shelf import Shelf, ShelfGeometry
from dreamgrasp_env.utils.transforms import matrix_to_pose

TIMING = {"planning_s", "mean_plan_s", "execution_s", "decision_s"}  # wall-clock; sim_s is simulated time


def _random_pose(rng: np.random.Generator, centre: np.ndarray, spread: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix()
    T[:3, 3] = centre + rng.uniform(-spread, spread, 3)
    return T


def test_gripper_collisions_agree_with_pybullet() -> None:
    """fcl on the convex-decomposed gripper against PyBullet's closest points on the same pieces."""
    shelf = Shelf()
    geometry = ShelfGeometry.from_dict(shelf.as_dict())
    box = trimesh.creation.box((0.06, 0.06, 0.12))
    box.apply_translation([0.62, 0.1, 0.22])
    world = CollisionWorld(geometry, {Body.object(1): box}, margin=0.0)
    sim = BulletSim()
    c = sim.client
    shelf.build(sim)
    col = c.createCollisionShape(c.GEOM_BOX, halfExtents=[0.03, 0.03, 0.06])
    c.createMultiBody(0.0, col, -1, basePosition=[0.62, 0.1, 0.22])
    grip_col = c.createCollisionShape(c.GEOM_MESH, fileName=str(pieces_obj_file(gripper_pieces(0.08))))
    gripper = c.createMultiBody(0.0, grip_col, -1)
    rng = np.random.default_rng(0)
    agree = checked = colliding = 0
    for centre in (np.array([0.62, 0.1, 0.22]), np.array([0.5, -0.3, 0.2]), np.array([0.8, 0.3, 0.5])):
        for _ in range(40):
            T = _random_pose(rng, centre, 0.12)
            p, q = matrix_to_pose(T)
            c.resetBasePositionAndOrientation(gripper, p.tolist(), q.tolist())
            c.performCollisionDetection()
            others = [c.getBodyUniqueId(i) for i in range(c.getNumBodies())]
            dists = [pt[8] for b in others if b != gripper for pt in c.getClosestPoints(gripper, b, 0.05)]
            d = min(dists) if dists else 0.05
            if abs(d) < 0.003:
                continue  # within PyBullet's contact margin either answer is right
            checked += 1
            colliding += d < 0
            agree += bool(world.hits(GripperBody(0.08), [T])) == (d < 0)
    sim.close()
    assert checked > 60 and agree == checked, f"{agree}/{checked} agree"
    assert 0.1 * checked < colliding < 0.9 * checked, "the poses must include both hits and misses"


def test_wrist_collisions_agree_with_pybullet() -> None:
    """The wrist links placed by the agent's FK collide with a box exactly where PyBullet's arm does."""
    from agents.collision import ARM_LINKS
    from agents.motion import AgentMotion

    shelf = Shelf()
    motion = AgentMotion(ShelfGeometry.from_dict(shelf.as_dict()))
    kin = motion.kin
    c = kin.sim.client
    col = c.createCollisionShape(c.GEOM_BOX, halfExtents=[0.03, 0.03, 0.03])
    probe = c.createMultiBody(0.0, col, -1)
    rng = np.random.default_rng(1)
    agree = checked = colliding = 0
    for _ in range(60):
        q = rng.uniform(kin.lower[:7], kin.upper[:7])
        link_poses = motion.arm_link_poses([q[None]])
        centre = link_poses[0][int(rng.integers(len(ARM_LINKS)))][:3, 3] + rng.uniform(-0.12, 0.12, 3)
        box = trimesh.creation.box((0.06, 0.06, 0.06))
        box.apply_translation(centre)
        world = CollisionWorld(ShelfGeometry.from_dict(shelf.as_dict()), {Body.object(9): box}, margin=0.0)
        kin._set(q)
        c.resetBasePositionAndOrientation(probe, centre.tolist(), [0, 0, 0, 1])
        c.performCollisionDetection()
        d = min(
            [pt[8] for link in ARM_LINKS for pt in c.getClosestPoints(kin.body, probe, 0.05, linkIndexA=link)],
            default=0.05,
        )
        if abs(d) < 0.003:
            continue
        checked += 1
        colliding += d < 0
        agree += bool(world.arm_hits(link_poses)) == (d < 0)
    motion.close()
    assert checked > 40 and agree == checked, f"{agree}/{checked} agree"
    assert 0.1 * checked < colliding < 0.9 * checked, "the configurations must include both hits and misses"


@pytest.fixture(scope="module")
def declutter_env():
    env = gym.make(ENV_IDS[0], num_objects=2, object_split="test", image_size=32)
    yield env
    env.close()


@pytest.mark.numerics
def test_planned_grasp_removes_a_free_standing_object() -> None:
    env = gym.make(ENV_IDS[0], num_objects=1, object_split="train", image_size=32)
    for seed in range(5):
        obs, info = env.reset(seed=seed)
        agent = DeclutterAgent(OraclePerception(env), seed=seed)
        agent.reset(obs, info)
        if not agent.sequence:  # no executable grasp on this instance: try the next scene
            agent.close()
            continue
        d = agent.decisions[0]
        assert d.candidates_sampled >= d.after_collision >= d.after_ik >= 1 and d.planning_time > 0
        _, reward, term, _, step = env.step(agent.act(obs))
        agent.close()
        assert step["grasped"] == 1 and step["removed"] == [1] and reward == 1.0
        assert step["is_success"] and term and not step["collision"]
        break
    else:
        pytest.fail("no plan on five single-object scenes")
    env.close()


@pytest.mark.numerics
def test_oracle_declutter_of_a_seeded_scene_succeeds(tmp_path) -> None:
    row = run_episode(EpisodeSpec(ENV_IDS[0], "oracle", 2, 1), tmp_path, image_size=64)
    assert row["success"] and row["steps"] == 2 and row["collisions"] == 0, row
    log = json.loads((tmp_path / "episode.json").read_text())
    assert len(log["decisions"]) == 2 and all(d["grasp"] is not None for d in log["decisions"])
    assert (tmp_path / "step02_views.png").exists() and (tmp_path / "step00_third_person.png").exists()


def test_perception_with_no_instances_is_a_recorded_failure() -> None:
    class Empty:
        name = "empty"

        def perceive(self, obs, info):
            return SceneEstimate({}, "empty")

    env = gym.make(ENV_IDS[0], num_objects=2, image_size=32)
    obs, info = env.reset(seed=0)
    agent = DeclutterAgent(Empty())
    with pytest.raises(NoPlan, match="no instances") as err:
        agent.reset(obs, info)
    assert err.value.stage == NoPlanStage.NO_INSTANCES and err.value.lost == ()  # the stage as data
    env.close()


def test_process_backend_gives_the_serial_rows() -> None:
    specs = [EpisodeSpec(ENV_IDS[0], "oracle", 1, s) for s in (1, 2)]  # 1 object: the rows, not the planning
    serial, process = [], []
    run_specs(specs, "serial", 1, 32, serial.append)
    run_specs(specs, "process", 2, 32, process.append)

    def key(rows):
        return sorted(({k: v for k, v in r.items() if k not in TIMING} for r in rows), key=lambda r: r["seed"])

    assert key(serial) == key(process)


def test_ray_backend_gives_the_serial_rows() -> None:
    pytest.importorskip("ray")
    specs = [EpisodeSpec(ENV_IDS[0], "oracle", 1, 1)]
    serial, remote = [], []
    run_specs(specs, "serial", 1, 32, serial.append)
    run_specs(specs, "ray", 1, 32, remote.append)
    strip = [{k: v for k, v in r.items() if k not in TIMING} for r in serial + remote]
    assert strip[0] == strip[1]


def test_wilson_interval_and_summary() -> None:
    lo, hi = wilson(18, 20)
    assert 0.68 < lo < 0.70 and 0.97 < hi < 0.98  # textbook values for 18/20
    assert wilson(0, 10)[0] == 0.0 and wilson(10, 10)[1] == 1.0
    rows = [
        {"objects": "2", "seed": "0", "success": "True", "steps": "2", "mean_plan_s": "1.0", "reason": ""},
        {"objects": "2", "seed": "1", "success": "False", "steps": "1", "mean_plan_s": "3.0", "reason": "collision"},
    ]
    (s,) = summarize(rows)
    assert s["success_rate"] == 0.5 and s["mean_steps"] == 1.5 and s["failure_reasons"] == {"collision": 1}


def test_cli_refuses_bad_input(tmp_path, capsys) -> None:
    from agents.cli import main

    for args, message in (
        (["--env", ENV_IDS[0], "--agent", "psychic"], "unknown agent"),
        (["--env", "DreamGrasp/Juggle-v0"], "unknown env"),
        (["--env", ENV_IDS[0], "--episodes", "0"], "at least one episode"),
    ):
        with pytest.raises(SystemExit) as stop:
            main(["eval", *args, "--out", str(tmp_path / "a")])
        assert stop.value.code == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "a").exists()
    other = tmp_path / "other"
    other.mkdir()
    (other / "config.json").write_text(json.dumps({"env": ENV_IDS[1], "agent": "oracle"}))
    with pytest.raises(SystemExit, match="another run"):
        main(["eval", "--env", ENV_IDS[0], "--episodes", "1", "--out", str(other)])


# ---------------------------------------------------------------- planners and sampler on hand-made geometry
def _instance(i: int, label: str, mesh: trimesh.Trimesh):
    from agents.perception import InstanceEstimate

    return InstanceEstimate(i, label, mesh, mesh.convex_hull)


def _hand_made_info(shelf: Shelf) -> dict:
    """`reset` info as the retrieval env gives it: the shelf with its side table, and the target."""
    b = shelf.interior_bounds
    table = {"center": [0.36, -0.72, b[0, 2] / 2], "half_extents": [0.16, 0.14, b[0, 2] / 2]}  # as the env's
    return {"shelf": {**shelf.as_dict(), "side_table": table}, "target": {"id": 1, "label": "cylinder"}}


def test_retrieval_moves_the_obstacle_that_blocks_every_approach() -> None:
    """A target cylinder at the back of the shelf, one tall cylinder right in front of it: the MPC must
    first pick and place the obstacle, not reach for the target."""
    from agents.planners.retrieval import RetrievalAgent, RetrievalConfig
    from dreamgrasp_env import ActionMode

    shelf = Shelf()
    (x0, _, z0), (x1, _, _) = shelf.interior_bounds
    target = trimesh.creation.cylinder(radius=0.025, height=0.12)
    target.apply_translation([x1 - 0.06, 0.0, z0 + 0.06])
    blocker = trimesh.creation.cylinder(radius=0.03, height=0.2)
    blocker.apply_translation([x1 - 0.06 - 0.025 - 0.03 - 0.015, 0.0, z0 + 0.1])
    scene = SceneEstimate({1: _instance(1, "cylinder", target), 2: _instance(2, "cylinder", blocker)}, "hand-made")

    class HandMade:
        name = "hand-made"

        def perceive(self, obs, info):
            return scene

    grasp = GraspConfig(surface_points=300, keep=100, pool=1000)
    config = RetrievalConfig(planner=PlannerConfig(grasp=grasp), target_trajectories=3, samples=4)
    agent = RetrievalAgent(HandMade(), config, seed=0)
    try:
        agent.reset({}, _hand_made_info(shelf))
        graspability, _ = agent.graspability(scene)
        assert graspability < 0, "the obstacle must block every target trajectory"
        action = agent.act({})
        d = agent.decisions[0]
        assert d.instance_id == 2 and action["mode"] == ActionMode.PLACE, d
        assert d.sequences_sampled == 4 and d.after_collision == 0 and d.place is not None
        assert np.allclose(action["grasp"], d.grasp, atol=1e-5) and np.allclose(action["place"], d.place, atol=1e-5)
    finally:
        agent.close()


@pytest.mark.parametrize("shape", ["box", "cylinder"])
def test_antipodal_pairs_have_the_expected_width_and_cone(shape: str) -> None:
    """Box: every pair spans one of its side lengths (measured along the face normal; the closing line
    may tilt inside the cone); cylinder: its diameter, up to the chord and tilt the cone allows. Both
    contact normals lie within the friction cone of the closing line."""
    from agents.grasps import sample_antipodal

    if shape == "box":
        sides = (0.05, 0.06, 0.12)
        mesh = trimesh.creation.box(sides)
    else:
        sides = (0.06,)  # diameter
        mesh = trimesh.creation.cylinder(radius=0.03, height=0.12, sections=64)
    mesh.apply_translation([0.65, 0.0, 0.22])
    cfg = GraspConfig(surface_points=400, keep=400)
    grasps = sample_antipodal(mesh, 1, np.random.default_rng(0), cfg)
    assert len(grasps) > 50
    cone = np.arctan(cfg.friction)
    for g in grasps:
        p1, p2 = g.meta["contacts"]
        assert np.isclose(g.width, np.linalg.norm(p2 - p1))
        axis = (p2 - p1) / g.width
        assert np.allclose(np.abs(g.pose[:3, 1] @ axis), 1.0)  # the grasp frame's y is the closing line
        normals = [mesh.face_normals[trimesh.proximity.closest_point(mesh, p[None])[2][0]] for p in (p1, p2)]
        for n, inward in zip(normals, (axis, -axis), strict=True):  # outward normals against the squeeze
            assert np.arccos(np.clip(-n @ inward, -1, 1)) <= cone + 1e-6
        if shape == "box":
            across = abs(normals[0] @ (p2 - p1))  # the width measured across the two parallel faces
            assert min(abs(across - e) for e in sides) < 1e-6, (across, sides)
        else:
            assert sides[0] * np.cos(cone) - 1e-6 <= g.width <= sides[0] / np.cos(cone) + 1e-6
    best = grasps[0].width  # the best-scored pair squeezes straight across
    assert min(abs(best - e) for e in sides) < 2e-3, (best, sides)


def test_a_retreat_that_leaves_the_wall_an_object_stands_by_is_free_one_that_lifts_into_the_top_is_not() -> None:
    """An object 9 mm from the back wall (inside the 12 mm margin before it moves): the front grasp's lift and
    retreat move it away, so the wall does not count; the same object 9 mm under the top board does count,
    since the lift moves it towards the board."""
    from agents.collision import check_grasp_trajectory

    geometry = ShelfGeometry.from_dict(Shelf().as_dict())
    lo, hi = geometry.interior_bounds

    def front_grasp(centre: np.ndarray) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = np.column_stack([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])  # z into the shelf
        T[:3, 3] = centre
        return T

    r = 0.03
    by_wall = trimesh.creation.cylinder(radius=r, height=0.12)
    by_wall.apply_translation([hi[0] - r - 0.009, 0.0, lo[2] + 0.06])
    world = CollisionWorld(geometry, {Body.object(1): by_wall})
    check = check_grasp_trajectory(world, front_grasp(by_wall.centroid), 0.06, by_wall, ignore={Body.object(1)})
    assert Body.shelf("back") not in check.hits, check

    tall = trimesh.creation.cylinder(radius=r, height=hi[2] - lo[2] - 0.009)
    tall.apply_translation([0.65, 0.0, lo[2] + (hi[2] - lo[2] - 0.009) / 2])
    world = CollisionWorld(geometry, {Body.object(1): tall})
    check = check_grasp_trajectory(world, front_grasp(tall.centroid), 0.06, tall, ignore={Body.object(1)})
    assert Body.shelf("top") in check.retreat, check
