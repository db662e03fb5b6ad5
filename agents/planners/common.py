"""What both planners share: candidate grasps per instance and the collision world of a scene."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from agents.collision import CollisionWorld, TrajectoryCheck, check_grasp_trajectory
from agents.grasps import FingerClearance, Grasp, GraspConfig, sample_antipodal
from agents.perception import SceneEstimate
from dreamgrasp_env.sim.shelf import ShelfGeometry


def obstacle_name(instance_id: int) -> str:
    return f"object {instance_id}"


def lost_name(instance_id: int) -> str:
    return f"lost object {instance_id}"


def perceive_checked(perception, obs: dict, info: dict) -> SceneEstimate:
    """Perception's scene with unusable geometry repaired or moved to `lost_instances` (`SceneEstimate.checked`)."""
    return perception.perceive(obs, info).checked()


def lost_note(scene: SceneEstimate) -> str:
    """What perception lost, for a stop reason ('' when nothing)."""
    if not scene.lost_instances:
        return ""
    return "; perception lost " + ", ".join(f"{i} ({v.reason})" for i, v in sorted(scene.lost_instances.items()))


@dataclass
class PlannerConfig:
    """Settings shared by the planners (a named field per knob, as configs go)."""

    grasp: GraspConfig = field(default_factory=GraspConfig)
    check_target_vs_obstacles: bool = True  # the paper turns this off for the noisy baselines
    max_ik_checks: int = 25  # per decision: IK is the expensive part


def candidate_grasps(scene: SceneEstimate, rng: np.random.Generator, cfg: GraspConfig) -> dict[int, list[Grasp]]:
    """The best `cfg.keep` antipodal grasps per instance whose open fingers reach the grasp without
    cutting the object, found by walking the best `cfg.pool` in score order (on a wide bottle the
    best-scored body grasps leave the fingers no room; its neck grasps score lower)."""
    out = {}
    pool = replace(cfg, keep=cfg.pool)
    for i, inst in sorted(scene.instances.items()):
        clear = FingerClearance(inst.collision_mesh if inst.collision_mesh is not None else inst.mesh)
        kept: list[Grasp] = []
        for g in sample_antipodal(inst.mesh, i, rng, pool):
            if clear(g):
                kept.append(g)
                if len(kept) >= cfg.keep:
                    break
        out[i] = kept
    return out


def world_of(scene: SceneEstimate, shelf: ShelfGeometry) -> CollisionWorld:
    """The shelf, every instance's hull, and the box where each lost instance may be (occupied, not free)."""
    obstacles = {obstacle_name(i): inst.hull for i, inst in scene.instances.items()}
    obstacles |= {lost_name(i): v.region for i, v in scene.lost_instances.items() if v.region is not None}
    return CollisionWorld(shelf, obstacles)


def carry_clear(world: CollisionWorld, scene: SceneEstimate, grasp: Grasp, poses: list[np.ndarray]) -> bool:
    """True when the gripper holding the object's hull misses the shelf along the carry home."""
    from agents.collision import GripperBody

    hull = scene.instances[grasp.instance_id].hull
    local = (np.c_[hull.vertices, np.ones(len(hull.vertices))] @ np.linalg.inv(grasp.pose).T)[:, :3]
    body = GripperBody(grasp.width + 0.004, local, np.asarray(hull.faces))
    return not world.hits(body, poses, ignore={obstacle_name(grasp.instance_id)})


def check(world: CollisionWorld, scene: SceneEstimate, grasp: Grasp, attach_hull: bool = True) -> TrajectoryCheck:
    """C(P) of a grasp trajectory in the scene, ignoring the grasped instance itself."""
    inst = scene.instances[grasp.instance_id]
    return check_grasp_trajectory(
        world, grasp.pose, grasp.width, inst.hull if attach_hull else None, ignore={obstacle_name(grasp.instance_id)}
    )


def arm_clear(world: CollisionWorld, grasp: Grasp, link_poses: list[list[np.ndarray]]) -> bool:
    """True when the wrist links miss every other instance along the grasp's joint paths."""
    return not world.arm_hits(link_poses, ignore={obstacle_name(grasp.instance_id)})
