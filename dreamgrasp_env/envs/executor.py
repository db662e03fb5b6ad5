"""Executes the pick-and-place primitive on the simulated Panda and reports what really happened.

Phases: move to pre-grasp, straight approach, close, lift a little, straight retreat along the
reversed approach, carry (to the bin, or to a place pose), release, home. Every few physics steps
the contacts are read; the first contact of the robot with the shelf or with an object it did not
grasp, or of the carried object with anything but the gripper, stops the motion as a collision.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dreamgrasp_env.sim.panda import (
    FINGER_LINKS,
    HOME_Q,
    MAX_OPENING,
    JointTrajectory,
    Panda,
    PandaKinematics,
    plan_joint_motion,
    plan_through_waypoints,
)
from dreamgrasp_env.sim.shelf import Shelf
from dreamgrasp_env.utils.transforms import matrix_to_quat, quat_to_matrix

VIA_SPACING = 0.01  # m between IK via-poses on straight lines
LINE_SPEED = 0.15  # m/s along straight lines
LIFT = 0.025
PRE_GRASP_MIN = 0.10
FRONT_CLEARANCE = 0.06
STAGE_BACKOFFS = (0.12, 0.06, 0.0)  # joint moves end this far behind a pre-pose (first reachable)
CHECK_EVERY = 4  # physics steps between contact reads
# Declutter drops objects at home: the arm's home pose hangs the hand over a bin beside the robot, so the
# carry out of the shelf is the reverse of the move in (joint moves near the shelf stay predictable).
BIN_Q = HOME_Q


@dataclass
class StepOutcome:
    """What the primitive did; the env turns it into reward, termination and `info`."""

    reason: str | None = None  # None on a clean run; else unreachable, empty_grasp, collision, dropped, invalid_action
    grasped: int | None = None  # body id
    collision: bool = False
    collision_bodies: list[tuple[str, str]] = field(default_factory=list)
    released_in_bin: bool = False
    sim_time: float = 0.0
    detail: str = ""


class Collision(Exception):
    def __init__(self, pairs: list[tuple[str, str]]):
        super().__init__(", ".join(f"{a} - {b}" for a, b in pairs))
        self.pairs = pairs


def flip_about_approach(quat: np.ndarray) -> np.ndarray:
    """The same parallel-jaw grasp turned 180 degrees about the approach axis."""
    R = quat_to_matrix(quat)
    return matrix_to_quat(R @ np.diag([-1.0, -1.0, 1.0]))


class PickPlaceExecutor:
    """Owns the motion side of one env: IK on a kinematic copy, ruckig timing, contact monitoring."""

    def __init__(self, client, robot: Panda, kin: PandaKinematics, shelf: Shelf, names: dict[int, str]):
        self.client = client
        self.robot = robot
        self.kin = kin
        self.shelf = shelf
        self.names = names  # body id -> readable name ("shelf/board", "object 2 (mug)")
        self.dt = client.getPhysicsEngineParameters()["fixedTimeStep"]
        self.sim_time = 0.0

    # ---------------------------------------------------------------- planning helpers
    def approach_distance(self, position: np.ndarray, quat: np.ndarray) -> float:
        """How far back along -z the pre-grasp lies: out of the shelf's open front when the approach enters it."""
        z = quat_to_matrix(quat)[:, 2]
        front = self.shelf.interior_bounds[0, 0]
        if position[0] > front - FRONT_CLEARANCE and z[0] > 0.2:
            return max(PRE_GRASP_MIN, (position[0] - front + FRONT_CLEARANCE) / z[0])
        return PRE_GRASP_MIN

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

    def plan_grasp(
        self, position: np.ndarray, quat: np.ndarray, clear: bool | None = None
    ) -> tuple[list[np.ndarray], np.ndarray] | None:
        """Joint paths (approach, lift, retreat) for the grasp pose or its 180-degree flip, planned up front.

        The approach starts at a stage pose behind the pre-grasp, so the free joint move ends away
        from the shelf and the arm enters along a straight line; the retreat reverses it, lifted.
        A plan whose arm stays clear of the shelf is preferred (`clear=None` tries that first, then
        any plan: a commanded pose that hits the shelf is executed and reported, not refused).
        """
        if clear is None:
            return self.plan_grasp(position, quat, True) or self.plan_grasp(position, quat, False)
        lift = np.array([0.0, 0.0, LIFT])
        for q in (quat, flip_about_approach(quat)):
            if self.kin.solve_ik(position, q, restarts=12).q is None:
                continue
            d = self.approach_distance(position, q)
            z = quat_to_matrix(q)[:, 2]
            for backoff in STAGE_BACKOFFS:
                stage = position - (d + backoff) * z
                start = self.kin.solve_ik(stage, q, seeds=[HOME_Q], restarts=10)
                if start.q is None:
                    continue
                if clear and start.touches_obstacle:
                    continue
                paths = self._line_plan([stage, position, position + lift, stage + lift], q, start.q, clear)
                if paths is not None:
                    return paths, q
        return None

    def plan_place(
        self, place: tuple[np.ndarray, np.ndarray], clear: bool | None = None
    ) -> tuple[list[np.ndarray], np.ndarray] | None:
        """Joint paths (in above the spot, down onto it, back out) for a place pose or its flip."""
        if clear is None:
            return self.plan_place(place, True) or self.plan_place(place, False)
        pos, quat = place
        lift = np.array([0.0, 0.0, LIFT])
        for q in (quat, flip_about_approach(quat)):
            z = quat_to_matrix(q)[:, 2]
            for backoff in STAGE_BACKOFFS:
                pre = pos + lift - (self.approach_distance(pos, q) + backoff) * z
                start = self.kin.solve_ik(pre, q, seeds=[HOME_Q], restarts=8)
                if start.q is None:
                    continue
                if clear and start.touches_obstacle:
                    continue
                paths = self._line_plan([pre, pos + lift, pos, pos - (pos + lift - pre)], q, start.q, clear)
                if paths is not None:
                    return paths, q
        return None

    # ---------------------------------------------------------------- execution
    def _run(self, traj: JointTrajectory, monitor) -> None:
        for i in range(1, len(traj.positions)):
            self.robot.command_arm(traj.positions[i], traj.velocities[i])
            self.client.stepSimulation()
            self.sim_time += self.dt
            if i % CHECK_EVERY == 0 or i == len(traj.positions) - 1:
                monitor()

    def _wait(self, seconds: float, monitor) -> None:
        q = self.robot.arm_q()
        steps = int(seconds / self.dt)
        self._run(JointTrajectory(np.repeat(q[None], steps + 1, 0), np.zeros((steps + 1, 7)), self.dt), monitor)

    def _move(self, q_target: np.ndarray, monitor) -> None:
        self._run(plan_joint_motion(self.robot.arm_q(), q_target, self.dt), monitor)

    def _finger_contacts(self) -> set[int]:
        """Bodies touched by both fingers."""
        c, r = self.client, self.robot.body
        sets = [{p[2] for p in c.getContactPoints(bodyA=r, linkIndexA=link)} for link in FINGER_LINKS]
        return sets[0] & sets[1]

    def execute(
        self,
        position: np.ndarray,
        quat: np.ndarray,
        object_bodies: set[int],
        place: tuple[np.ndarray, np.ndarray] | None,
        bin_q: np.ndarray,
    ) -> StepOutcome:
        """Plan every segment first (nothing moves if any is infeasible), then run them under contact monitoring."""
        out = StepOutcome()
        start_time = self.sim_time
        plan = self.plan_grasp(position, quat)
        if plan is None:
            out.reason = "unreachable"
            out.detail = "no IK solution along the straight approach, lift or retreat (pose and its flip tried)"
            return out
        approach, lift, retreat = plan[0]
        place_paths = None
        if place is not None:
            place_plan = self.plan_place(place)
            if place_plan is None:
                out.reason, out.detail = "unreachable", "no IK solution for the place pose and its straight approach"
                return out
            place_paths = place_plan[0]
        shelf_bodies = {b for b, n in self.names.items() if n.startswith("shelf") or n.startswith("side_table")}
        state = {"touched": set(), "grasped": None, "carry": False, "allowed": set(), "phase": "move to pre-grasp"}
        r = self.robot.body
        c = self.client

        def monitor() -> None:
            pairs = []
            for p in c.getContactPoints(bodyA=r):
                other, link = p[2], f"robot/{self.robot.link_names[p[3]]}"
                if other in shelf_bodies:
                    pairs.append((link, self.names[other]))
                elif other in object_bodies:
                    if state["grasped"] is None:
                        state["touched"].add(other)
                    elif other != state["grasped"]:
                        pairs.append((link, self.names[other]))
            g = state["grasped"]
            if g is not None and state["carry"]:
                for p in c.getContactPoints(bodyA=g):
                    other = p[2]
                    if other == r or other in state["allowed"]:
                        continue
                    if other in shelf_bodies or other in object_bodies:
                        pairs.append((self.names[g], self.names[other]))
            if pairs:
                raise Collision(sorted(set(pairs)))

        seg = VIA_SPACING / LINE_SPEED
        try:
            self.robot.command_gripper(MAX_OPENING)
            self._move(approach[0], monitor)
            state["phase"] = "approach"
            self._run(plan_through_waypoints(approach, self.dt, seg), monitor)
            state["phase"] = "close"
            self.robot.command_gripper(0.0, force=40.0)
            self._wait(0.5, monitor)
            held = self._finger_contacts() & object_bodies
            if held:
                g = min(held)
                state["grasped"] = out.grasped = g
                late = state["touched"] - {g}
                if late:
                    raise Collision([("robot", self.names[b]) for b in sorted(late)])
                # What the object stood on or leaned against may touch it during the lift.
                board = {b for b, n in self.names.items() if n == "shelf/board"}
                state["allowed"] = {p[2] for p in c.getContactPoints(bodyA=g)} | board
                state["carry"] = True
            else:
                out.reason, out.detail = "empty_grasp", "the fingers closed on nothing"
            state["phase"] = "lift"
            self._run(plan_through_waypoints(lift, self.dt, seg), monitor)
            state["allowed"] = set()
            state["phase"] = "retreat"
            self._run(plan_through_waypoints(retreat, self.dt, seg), monitor)
            if out.grasped is not None:
                state["phase"] = "carry"
                if place_paths is None:
                    self._move(bin_q, monitor)
                else:
                    self._move(place_paths[0][0], monitor)
                    self._run(plan_through_waypoints(place_paths[0], self.dt, seg), monitor)
                    state["carry"] = False  # touching down on the surface is the point of placing
                    self._run(plan_through_waypoints(place_paths[1], self.dt, seg), monitor)
                if out.grasped not in self._finger_contacts():
                    out.reason, out.detail = "dropped", "the object slipped out of the gripper during the carry"
                state["carry"] = False
                state["phase"] = "release"
                self.robot.command_gripper(MAX_OPENING)
                self._wait(0.4, monitor)
                if place_paths is not None:
                    state["phase"] = "back out from the place pose"
                    self._run(plan_through_waypoints(place_paths[2], self.dt, seg), monitor)
                out.released_in_bin = place_paths is None
            state["phase"] = "return home"
            self._move(HOME_Q, monitor)
        except Collision as col:
            out.collision, out.reason, out.collision_bodies = True, "collision", col.pairs
            out.detail = f"contact {col} during {state['phase']}"
        out.sim_time = self.sim_time - start_time
        return out
