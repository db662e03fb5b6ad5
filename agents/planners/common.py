"""What both planners share: candidate grasps per instance and the collision world of a scene."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import trimesh

from agents.agent import Lost
from agents.collision import Body, CollisionWorld, GripperBody, TrajectoryCheck, check_grasp_trajectory
from agents.grasps import FingerClearance, Grasp, GraspConfig, sample_antipodal
from agents.gripper import MAX_OPENING
from agents.perception import InstanceEstimate, SceneEstimate
from dreamgrasp_env.sim.panda import HOME_Q
from dreamgrasp_env.sim.shelf import ShelfGeometry


def perceive_checked(perception, obs: dict, info: dict) -> SceneEstimate:
    """Perception's scene with unusable geometry repaired or moved to `lost_instances` (`SceneEstimate.checked`)."""
    return perception.perceive(obs, info).checked()


def lost_of(scene: SceneEstimate) -> list[Lost]:
    """What perception lost, as a stop reason carries it (by id)."""
    return [Lost(i, v.kind, v.reason) for i, v in sorted(scene.lost_instances.items())]


@dataclass
class PlannerConfig:
    """Settings shared by the planners (a named field per knob, as configs go)."""

    grasp: GraspConfig = field(default_factory=GraspConfig)
    check_target_vs_obstacles: bool = True  # the paper turns this off for the noisy baselines
    max_ik_checks: int = 25  # per decision: IK is the expensive part


def candidate_grasps(
    scene: SceneEstimate,
    rng: np.random.Generator,
    cfg: GraspConfig,
    shelf: ShelfGeometry | None = None,
    attach_hull: bool = True,
) -> dict[int, list[Grasp]]:
    """The best `cfg.keep` antipodal grasps per instance whose open fingers reach the grasp without
    cutting the object, found by walking the best `cfg.pool` in score order (on a wide bottle the
    best-scored body grasps leave the fingers no room; its neck grasps score lower). Instances are sampled in
    the scene's order (perception's canonical order), not by id, so renaming them changes no draw.

    With `shelf`, a grasp whose approach or retreat touches the shelf itself is skipped in the walk (no pick
    ever frees it), and an instance left with fewer than `cfg.refill_below` is sampled again
    (`cfg.refill_rounds` draws at `cfg.refill_rolls` rolls): on a toy lying on the board 4 of 336 kept grasps
    cleared the shelf, so the kept set, not the planner, decided that it had none."""
    out = {}
    shelf_only = CollisionWorld(shelf, {}) if shelf is not None else None
    for i, inst in scene.instances.items():
        out[i] = _kept_grasps(i, inst, rng, cfg, shelf_only, inst.hull if attach_hull else None)
    return out


def _kept_grasps(
    instance_id: int,
    inst: InstanceEstimate,
    rng: np.random.Generator,
    cfg: GraspConfig,
    shelf_only: CollisionWorld | None,
    hull: trimesh.Trimesh | None,
) -> list[Grasp]:
    """One instance's kept grasps, best first (`candidate_grasps`)."""
    clear = FingerClearance(inst.collision_mesh if inst.collision_mesh is not None else inst.mesh)
    ignore = {Body.object(instance_id)}
    pool = replace(cfg, keep=cfg.pool)
    draws = [pool] + (
        [replace(pool, approach_rolls=cfg.refill_rolls)] * cfg.refill_rounds if shelf_only is not None else []
    )
    kept: list[Grasp] = []
    for r, draw in enumerate(draws):
        if r > 0 and len(kept) >= cfg.refill_below:
            break
        for g in sample_antipodal(inst.mesh, instance_id, rng, draw, inst.seen_faces):
            if not clear(g):
                continue
            if shelf_only is not None and check_grasp_trajectory(shelf_only, g.pose, g.width, hull, ignore).hits:
                continue
            kept.append(g)
            if len(kept) >= cfg.keep:
                break
        if len(kept) >= cfg.keep:
            break
    kept.sort(key=lambda g: -g.score)  # stable: a single draw keeps its order
    return kept


def world_of(scene: SceneEstimate, shelf: ShelfGeometry) -> CollisionWorld:
    """The shelf, every instance's hull, and the box where each lost instance may be (occupied, not free)."""
    obstacles = {Body.object(i): inst.hull for i, inst in scene.instances.items()}
    obstacles |= {Body.lost(i): v.region for i, v in scene.lost_instances.items() if v.region is not None}
    return CollisionWorld(shelf, obstacles)


@dataclass
class Held:
    """The grasped instance's hull in the grasp frame the env will really close in (FK at the end of the
    pick plan's approach: the env may have flipped the pose about its approach axis)."""

    instance_id: int
    frame: np.ndarray  # [4,4] world grasp frame at closing
    local: np.ndarray  # [V,3] hull vertices in that frame
    faces: np.ndarray  # [F,3]
    width: float

    def body(self) -> GripperBody:
        """The hand closed on the hull, the hull widened by the turn it may take in the fingers (`swing_angle`)."""
        angle = swing_angle(self.local)
        if angle == 0.0:
            return GripperBody(self.width + 0.004, self.local, self.faces)
        turned = [self.local @ _ry(a).T for a in (-angle, 0.0, angle)]
        return GripperBody(self.width + 0.004, np.concatenate(turned))


# A tall object held off its centre of mass turns in the fingers on the carry's accelerations (a cup held
# by its top swung 10 cm into the shelf's base, declutter-6): its hull is checked turned about the closing
# axis (the grasp frame's y) by up to SWING_MAX, in proportion to how far its centre lies from the grasp.
SWING_MAX = np.deg2rad(10.0)
SWING_FULL_AT = 0.06  # m from the grasp point (in the plane the turn moves it) for the full angle


def swing_angle(local: np.ndarray) -> float:
    """How far (rad) a held hull (grasp-frame vertices) may turn about the closing axis."""
    c = local.mean(0)
    lever = float(np.hypot(c[0], c[2]))
    return float(SWING_MAX * min(lever / SWING_FULL_AT, 1.0)) if lever > 0.01 else 0.0


def _ry(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def held_hull(scene: SceneEstimate, grasp: Grasp, motion, paths: list[np.ndarray]) -> Held:
    frame = motion.frame(paths[0][-1])
    hull = scene.instances[grasp.instance_id].hull
    local = (np.c_[hull.vertices, np.ones(len(hull.vertices))] @ np.linalg.inv(frame).T)[:, :3]
    return Held(grasp.instance_id, frame, local, np.asarray(hull.faces), grasp.width)


def carry_hits(world: CollisionWorld, scene: SceneEstimate, grasp: Grasp, motion, paths: list[np.ndarray]) -> set[Body]:
    """What the gripper holding the object's hull touches along the carry home (retreat's end -> home,
    where the arm hangs over the bin)."""
    held = held_hull(scene, grasp, motion, paths)
    return world.hits(held.body(), motion.carry_poses(paths), ignore={Body.object(grasp.instance_id)})


def carry_clear(world: CollisionWorld, scene: SceneEstimate, grasp: Grasp, motion, paths: list[np.ndarray]) -> bool:
    """True when the carry home misses the shelf and the other objects (`carry_hits`)."""
    return not carry_hits(world, scene, grasp, motion, paths)


@dataclass
class PlaceCheck:
    """Whether a pick-and-place can be executed as checked, and where it leaves the object."""

    ok: bool
    move: np.ndarray  # [4,4] world transform of the object (pick pose -> place pose), as FK predicts it
    why: str = ""  # what it would touch, when not ok


def support_of(shelf: ShelfGeometry, hull_bottom: np.ndarray) -> Body | None:
    """The shelf part (world name) an object whose lowest point is `hull_bottom` would stand on."""
    for b in shelf.boxes:
        c, h = np.asarray(b.center), np.asarray(b.half_extents)
        top = c[2] + h[2]
        if np.all(np.abs(hull_bottom[:2] - c[:2]) <= h[:2]) and -0.005 <= hull_bottom[2] - top <= 0.03:
            return Body.shelf(b.name)
    return None


def place_check(
    world: CollisionWorld,
    scene: SceneEstimate,
    grasp: Grasp,
    motion,
    grasp_paths: list[np.ndarray],
    place_paths: list[np.ndarray],
) -> PlaceCheck:
    """The whole carry of a pick-and-place, as the env executes it: the held hull from home to the place's
    start, in and down onto the spot (the support it lands on excepted), upright at release; the open
    hand backing out past the object where it now stands; the wrist against the other objects along
    the place paths. The shelf's own clearance of the arm is IK's (`AgentMotion.place_paths`)."""
    own = Body.object(grasp.instance_id)
    held = held_hull(scene, grasp, motion, grasp_paths)
    release = motion.frame(place_paths[1][-1])
    move = release @ np.linalg.inv(held.frame)
    if move[2, 2] < np.cos(np.deg2rad(10.0)):
        return PlaceCheck(False, move, "the place pose would not leave the object upright")
    placed = scene.instances[grasp.instance_id].hull.copy()
    placed.apply_transform(move)
    lowest = placed.vertices[np.argmin(placed.vertices[:, 2])]
    bottom = np.r_[placed.bounds.mean(0)[:2], lowest[2]]
    support = support_of(world.shelf, bottom)
    if support is None:
        return PlaceCheck(False, move, "no surface under the place pose")
    into = motion.joint_move_poses(HOME_Q, place_paths[0][0]) + motion.path_poses(place_paths[:1])
    body = held.body()  # one held body (its swing allowance computed once) for both checks
    hit = world.hits(body, into, ignore={own})
    hit |= world.hits(body, motion.path_poses(place_paths[1:2]), ignore={own, support})
    if hit:
        return PlaceCheck(False, move, "carried object touches " + ", ".join(map(str, sorted(hit))))
    # The placed object itself is ignored (the fingers open around it), so the current world serves.
    hit = world.hits(GripperBody(MAX_OPENING), motion.path_poses(place_paths[2:3]), ignore={own})
    hit |= world.arm_hits(motion.arm_link_poses(place_paths), ignore={own})
    if hit:
        return PlaceCheck(False, move, "hand or wrist touches " + ", ".join(map(str, sorted(hit))))
    return PlaceCheck(True, move)


def check(world: CollisionWorld, scene: SceneEstimate, grasp: Grasp, attach_hull: bool = True) -> TrajectoryCheck:
    """C(P) of a grasp trajectory in the scene, ignoring the grasped instance itself."""
    inst = scene.instances[grasp.instance_id]
    return check_grasp_trajectory(
        world, grasp.pose, grasp.width, inst.hull if attach_hull else None, ignore={Body.object(grasp.instance_id)}
    )


def arm_clear(world: CollisionWorld, grasp: Grasp, link_poses: list[list[np.ndarray]]) -> bool:
    """True when the wrist links miss every other instance along the grasp's joint paths."""
    return not world.arm_hits(link_poses, ignore={Body.object(grasp.instance_id)})
