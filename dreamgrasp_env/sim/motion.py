"""Motion planning for the pick-and-place primitive, on a kinematic model only (no simulation state).

The env's executor plans with it before anything moves; agents build their own (their own
`PandaKinematics`, the published shelf geometry) to check that a grasp will be executable.
Segments: a free joint move to a stage pose outside the shelf (around the shelf through OMPL's
waypoints when the straight joint move would hit it, `free_motion`), a straight approach along the
gripper's z axis, a short lift, and the straight retreat along the reversed approach.

Poses in and out are 4x4 matrices of the grasp-target frame (z approach). Each plan converts its
pose once, at the entry, to the (position, quaternion) form that IK takes.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from dreamgrasp_env.sim.free_motion import free_path
from dreamgrasp_env.sim.kinematics import PandaKinematics
from dreamgrasp_env.sim.panda import HOME_Q
from dreamgrasp_env.sim.shelf import Shelf
from dreamgrasp_env.utils.transforms import matrix_to_pose, matrix_to_quat, pose_to_matrix, quat_to_matrix

VIA_SPACING = 0.01  # m between IK via-poses on straight lines
LIFT = 0.04
PRE_GRASP_MIN = 0.10
FRONT_CLEARANCE = 0.06
STAGE_BACKOFFS = (0.12, 0.06, 0.0)  # joint moves end this far behind a pre-pose (first reachable)
PLACE_FLIP_MAX_TILT_DEG = 10.0  # a place may use the flipped hand only when it points this close to straight down


def approach_distance(position: np.ndarray, approach: np.ndarray, front_x: float) -> float:
    """How far back along -z the pre-grasp lies: out of the shelf's open front when the approach enters it."""
    if position[0] > front_x - FRONT_CLEARANCE and approach[0] > 0.2:
        return max(PRE_GRASP_MIN, (position[0] - front_x + FRONT_CLEARANCE) / approach[0])
    return PRE_GRASP_MIN


def flip_about_approach(quat: np.ndarray) -> np.ndarray:
    """The same parallel-jaw grasp turned 180 degrees about the approach axis (IK's quaternion form)."""
    R = quat_to_matrix(quat)
    return matrix_to_quat(R @ np.diag([-1.0, -1.0, 1.0]))


class MotionPlan(NamedTuple):
    """Joint paths of the straight segments, the pose they reach (the commanded one or its flip), and the
    free move's waypoints from home to the first path's start (`[paths[0][0]]` when straight)."""

    paths: list[np.ndarray]
    pose: np.ndarray  # [4,4]
    via: list[np.ndarray] | None = None  # [K][7], None: straight from home


class MotionPlanner:
    """Joint paths for grasp and place poses (4x4); None where IK fails (pose and its flip tried)."""

    def __init__(self, kin: PandaKinematics, shelf: Shelf) -> None:
        self.kin = kin
        self.shelf = shelf

    def _approach_distance(self, position: np.ndarray, quat: np.ndarray) -> float:
        """`approach_distance` for this planner's shelf."""
        return approach_distance(position, quat_to_matrix(quat)[:, 2], self.shelf.interior_bounds[0, 0])

    def line_ik(
        self, start: np.ndarray, end: np.ndarray, quat: np.ndarray, seed: np.ndarray, clear: bool = False
    ) -> np.ndarray | None:
        """IK at via-poses every VIA_SPACING along a straight line, each seeded by the last; None if any fails."""
        n = max(int(np.ceil(np.linalg.norm(end - start) / VIA_SPACING)), 1)
        qs = []
        q = seed
        for i in range(n + 1):
            p = start + (end - start) * i / n
            res = self.kin.solve_ik(p, quat, seeds=[q], restarts=0 if i else 6)
            if res.q is None or (clear and res.touches_obstacle):
                return None
            if i and np.max(np.abs(res.q - q)) > 0.35:  # a jump between via-poses: not a straight motion
                return None
            q = res.q
            qs.append(q)
        return np.array(qs)

    def _line_plan(
        self, waypoints: list[np.ndarray], quat: np.ndarray, seed: np.ndarray, clear: bool
    ) -> list[np.ndarray] | None:
        """Joint paths of consecutive straight segments through Cartesian waypoints, each seeded by the last."""
        paths = []
        for a, b in zip(waypoints[:-1], waypoints[1:], strict=True):
            path = self.line_ik(a, b, quat, seed, clear)
            if path is None:
                return None
            paths.append(path)
            seed = path[-1]
        return paths

    def plan_grasp(self, pose: np.ndarray, clear: bool | None = None) -> MotionPlan | None:
        """Joint paths (approach, lift, retreat) for the grasp pose (4x4) or its 180-degree flip, planned up front.

        The approach starts at a stage pose behind the pre-grasp, so the free joint move ends away
        from the shelf and the arm enters along a straight line; the retreat reverses it, lifted.
        A plan whose arm stays clear of the shelf is preferred (`clear=None` tries that first, then
        any plan: a commanded pose that hits the shelf is executed and reported, not refused).
        """
        position, quat = matrix_to_pose(pose)
        if clear is None:
            return self._plan_grasp(position, quat, True) or self._plan_grasp(position, quat, False)
        return self._plan_grasp(position, quat, clear)

    def _plan_grasp(self, position: np.ndarray, quat: np.ndarray, clear: bool) -> MotionPlan | None:
        lift = np.array([0.0, 0.0, LIFT])
        for q in (quat, flip_about_approach(quat)):
            if self.kin.solve_ik(position, q, restarts=12).q is None:
                continue
            d = self._approach_distance(position, q)
            z = quat_to_matrix(q)[:, 2]
            for backoff in STAGE_BACKOFFS:
                stage = position - (d + backoff) * z
                start = self.kin.solve_ik(stage, q, seeds=[HOME_Q], restarts=10)
                if start.q is None:
                    continue
                if clear and start.touches_obstacle:
                    continue
                via = None
                if clear:  # straight from home when that is clear, else a path around the shelf (OMPL)
                    via = free_path(self.kin, HOME_Q, start.q)
                    if via is None:
                        continue
                    via = via if len(via) > 1 else None
                paths = self._line_plan([stage, position, position + lift, stage + lift], q, start.q, clear)
                if paths is not None and clear and not self.kin.joint_path_clear(paths[-1][-1], HOME_Q):
                    continue
                if paths is not None:
                    return MotionPlan(paths, pose_to_matrix(position, q), via)
        return None

    def plan_place(self, pose: np.ndarray, clear: bool | None = None) -> MotionPlan | None:
        """Joint paths (in above the spot, down onto it, back out) for a place pose (4x4) or its flip."""
        pos, quat = matrix_to_pose(pose)
        if clear is None:
            return self._plan_place(pos, quat, True) or self._plan_place(pos, quat, False)
        return self._plan_place(pos, quat, clear)

    def _plan_place(self, pos: np.ndarray, quat: np.ndarray, clear: bool) -> MotionPlan | None:
        lift = np.array([0.0, 0.0, LIFT])
        inside = bool(np.all(pos >= self.shelf.interior_bounds[0]) and np.all(pos <= self.shelf.interior_bounds[1]))
        # The flip turns the held object 180 degrees about the approach axis: upside down unless the hand
        # points down. A place that only the flip reaches would put the object down on its top.
        vertical = abs(quat_to_matrix(quat)[2, 2]) > np.cos(np.deg2rad(PLACE_FLIP_MAX_TILT_DEG))
        for q in (quat, flip_about_approach(quat)) if vertical else (quat,):
            z = quat_to_matrix(q)[:, 2]
            for backoff in STAGE_BACKOFFS:
                if inside:  # into the shelf: straight in along the gripper's approach axis
                    pre = pos + lift - (self._approach_distance(pos, q) + backoff) * z
                else:  # onto an open surface: straight down from above
                    pre = pos + lift + np.array([0.0, 0.0, PRE_GRASP_MIN + backoff])
                start = self.kin.solve_ik(pre, q, seeds=[HOME_Q], restarts=8)
                if start.q is None:
                    continue
                if clear and (start.touches_obstacle or not self.kin.joint_path_clear(HOME_Q, start.q)):
                    continue
                paths = self._line_plan([pre, pos + lift, pos, pos - (pos + lift - pre)], q, start.q, clear)
                if paths is not None and clear and not self.kin.joint_path_clear(paths[-1][-1], HOME_Q):
                    continue
                if paths is not None:
                    return MotionPlan(paths, pose_to_matrix(pos, q))
        return None
