"""The agent's own motion model: a kinematic Panda in its own PyBullet client and the published shelf.

It answers "will the env be able to execute this grasp?" (collision-free IK along the straight
approach, lift and retreat) and gives the ruckig trajectory of that motion, without touching the
env's simulation.
"""

from __future__ import annotations

import numpy as np

from dreamgrasp_env.sim.bullet import TIME_STEP
from dreamgrasp_env.sim.kinematics import PandaKinematics
from dreamgrasp_env.sim.motion import MotionPlanner
from dreamgrasp_env.sim.panda import HOME_Q
from dreamgrasp_env.sim.shelf import ShelfGeometry
from dreamgrasp_env.sim.trajectory import JointTrajectory, plan_joint_motion, plan_through_waypoints
from dreamgrasp_env.utils.transforms import pose_to_matrix

JOINT_STEP = 0.03  # rad: at most this much joint motion between two checked poses of a joint move (~2 cm at the hand)


class AgentMotion:
    """IK feasibility and trajectories on the agent's private kinematic model."""

    def __init__(self, shelf: ShelfGeometry) -> None:
        self.kin = PandaKinematics()
        self.kin.add_box_obstacles(shelf.boxes)
        self.planner = MotionPlanner(self.kin, shelf)
        self.ik_checks = 0  # motion plans computed (remembered ones not counted)
        # The plans depend on the pose and the published shelf only (seeded IK), so each pose is planned
        # once per episode: the MPC asks again for the same obstacle grasps and places every decision.
        self._plans: dict[tuple, list[np.ndarray] | None] = {}

    def _plan(self, kind: str, pose: np.ndarray) -> list[np.ndarray] | None:
        key = (kind, *np.round(np.asarray(pose, dtype=float)[:3], 7).ravel())
        if key not in self._plans:
            self.ik_checks += 1
            plan = (self.planner.plan_grasp if kind == "grasp" else self.planner.plan_place)(pose, clear=True)
            self._plans[key] = None if plan is None else plan.paths
        return self._plans[key]

    def grasp_paths(self, pose: np.ndarray) -> list[np.ndarray] | None:
        """Joint paths (approach, lift, retreat) for a grasp pose (4x4) with the arm clear of the shelf, or None."""
        return self._plan("grasp", pose)

    def place_paths(self, pose: np.ndarray) -> list[np.ndarray] | None:
        """Joint paths (in, down, back out) for a place pose (4x4) with the arm clear of the shelf, or None."""
        return self._plan("place", pose)

    def frame(self, q: np.ndarray) -> np.ndarray:
        """World pose (4x4) of the grasp frame at arm configuration q (FK)."""
        return pose_to_matrix(*self.kin.fk(q))

    def joint_move_poses(self, q0: np.ndarray, q1: np.ndarray, step: float = JOINT_STEP) -> list[np.ndarray]:
        """Grasp-frame poses along the joint-space move q0 -> q1 (the env's rest-to-rest ruckig moves are
        phase-synchronised: straight lines in joint space), no joint moving more than `step` rad between
        two, excluding q0. Twelve samples per move, as before, let a carried cup swing 10 cm between
        checks and clip the shelf's base (declutter-6 seed 1000)."""
        samples = max(int(np.ceil(np.max(np.abs(q1 - q0)) / step)), 1)
        return [self.frame(q0 + (q1 - q0) * i / samples) for i in range(1, samples + 1)]

    def path_poses(self, paths: list[np.ndarray]) -> list[np.ndarray]:
        """Grasp-frame poses at every configuration of the given joint paths."""
        return [self.frame(q) for path in paths for q in path]

    def carry_poses(self, paths: list[np.ndarray]) -> list[np.ndarray]:
        """Grasp-frame poses (4x4) along the joint move from the retreat's end back home, via FK.

        The env carries the object home this way (home hangs it over the bin); checking these poses
        with the object's hull attached catches a tall object swung into the shelf's top.
        """
        return self.joint_move_poses(paths[-1][-1], HOME_Q)

    def arm_link_poses(self, paths: list[np.ndarray], stride: int = 2) -> list[list[np.ndarray]]:
        """World poses (4x4) of the wrist links (`ARM_LINKS`) at every `stride`-th configuration of the paths."""
        from agents.collision import ARM_LINKS

        qs = np.concatenate(paths)
        qs = np.concatenate([qs[::stride], qs[-1:]])
        return [[pose_to_matrix(*self.kin.fk(q, link)) for link in ARM_LINKS] for q in qs]

    @staticmethod
    def trajectory(paths: list[np.ndarray], segment_time: float = 0.0667) -> JointTrajectory:
        """Home -> approach start, then the straight segments, time-parametrised with ruckig."""
        traj = plan_joint_motion(HOME_Q, paths[0][0], TIME_STEP)
        for path in paths:
            traj = traj.concat(plan_joint_motion(traj.positions[-1], path[0], TIME_STEP))
            traj = traj.concat(plan_through_waypoints(path, TIME_STEP, segment_time))
        return traj

    def close(self) -> None:
        self.kin.close()
