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
STAGE_BACKOFF = 0.12  # joint moves end this far behind a pre-pose; a straight line covers the rest
CHECK_EVERY = 4  # physics steps between contact reads
BIN_POSITION = np.array([0.20, 0.55, 0.45])
BIN_QUAT = matrix_to_quat(np.column_stack([[1, 0, 0], [0, -1, 0], [0, 0, -1]]))  # pointing down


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

    def line_ik(self, start: np.ndarray, end: np.ndarray, quat: np.ndarray, seed: np.ndarray) -> np.ndarray | None:
        """IK at via-poses every VIA_SPACING along a straight line, each seeded by the last; None if any fails."""
        n = max(int(np.ceil(np.linalg.norm(end - start) / VIA_SPACING)), 1)
        qs = []
        q = seed
        for i in range(n + 1):
            p = start + (end - start) * i / n
            res = self.kin.solve_ik(p, quat, seeds=[q], restarts=0 if i else 6)
            if res.q is None:
                return None
            if i and np.max(np.abs(res.q - q)) > 0.35:  # a jump between via-poses: not a straight motion
                return None
            q = res.q
            qs.append(q)
        return np.array(qs)

    def plan_grasp(self, position: np.ndarray, quat: np.ndarray) -> tuple[np.ndarray, np.ndarray, float] | None:
        """Joint path of the approach (stage -> pre-grasp -> grasp) for the pose or its 180-degree flip.

        The free joint move ends at a stage pose STAGE_BACKOFF behind the pre-grasp, so the arm
        swings in away from the shelf and enters along a straight line.
        """
        for q in (quat, flip_about_approach(quat)):
            d = self.approach_distance(position, q)
            z = quat_to_matrix(q)[:, 2]
            stage = position - (d + STAGE_BACKOFF) * z
            start = self.kin.solve_ik(stage, q, seeds=[HOME_Q], restarts=10)
            if start.q is None:
                continue
            path = self.line_ik(stage, position, q, start.q)
            if path is not None:
                return path, q, d + STAGE_BACKOFF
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

    def _line(self, start: np.ndarray, end: np.ndarray, quat: np.ndarray, monitor) -> bool:
        path = self.line_ik(start, end, quat, self.robot.arm_q())
        if path is None:
            return False
        seg_time = VIA_SPACING / LINE_SPEED
        lead = plan_joint_motion(self.robot.arm_q(), path[0], self.dt)
        self._run(lead.concat(plan_through_waypoints(path, self.dt, seg_time)), monitor)
        return True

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
        out = StepOutcome()
        start_time = self.sim_time
        plan = self.plan_grasp(position, quat)
        if plan is None:
            out.reason, out.detail = "unreachable", "no IK solution for the pre-grasp or along the straight approach"
            return out
        path, quat, dist = plan
        place_plan = None
        if place is not None:
            place_plan = self.plan_place(place)
            if place_plan is None:
                out.reason, out.detail = "unreachable", "no IK solution for the place pose or its straight approach"
                return out
        z = quat_to_matrix(quat)[:, 2]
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

        try:
            self.robot.command_gripper(MAX_OPENING)
            self._run(plan_joint_motion(self.robot.arm_q(), path[0], self.dt), monitor)
            state["phase"] = "approach"
            self._run(plan_through_waypoints(path, self.dt, VIA_SPACING / LINE_SPEED), monitor)
            state["phase"] = "close"
            self.robot.command_gripper(0.0, force=40.0)
            self._wait(0.5, monitor)
            held = self._finger_contacts() & object_bodies
            if not held:
                out.reason, out.detail = "empty_grasp", "the fingers closed on nothing"
            else:
                g = held.pop()
                state["grasped"] = g
                out.grasped = g
                late = state["touched"] - {g}
                if late:
                    raise Collision([("robot", self.names[b]) for b in sorted(late)])
                # Bodies resting against the object at grasp time may slide along during the first lift.
                state["allowed"] = {p[2] for p in c.getContactPoints(bodyA=g)}
                state["carry"] = True
            grasp_pos = self.kin.fk(self.robot.arm_q())[0]
            lifted = grasp_pos + np.array([0.0, 0.0, LIFT])
            # Lift: contacts with what the object stood on or leaned against are expected.
            state["phase"] = "lift"
            if not self._line(grasp_pos, lifted, quat, monitor):
                out.reason = out.reason or "unreachable"
                out.detail = out.detail or "no IK for the lift"
                return self._finish(out, start_time, monitor)
            state["allowed"] = set()
            state["phase"] = "retreat"
            if not self._line(lifted, lifted - dist * z, quat, monitor):
                out.reason = out.reason or "unreachable"
                out.detail = out.detail or "no IK along the retreat"
                return self._finish(out, start_time, monitor)
            if out.grasped is None:
                return self._finish(out, start_time, monitor)
            state["phase"] = "carry"
            if place_plan is None:
                self._move(bin_q, monitor)
            else:
                self._place(place_plan, monitor, state)
            if out.grasped not in self._finger_contacts():
                out.reason, out.detail = "dropped", "the object slipped out of the gripper during the carry"
            state["carry"] = False
            self.robot.command_gripper(MAX_OPENING)
            self._wait(0.4, monitor)
            out.released_in_bin = place is None
        except Collision as col:
            out.collision, out.reason, out.collision_bodies = True, "collision", col.pairs
            out.detail = f"contact {col} during {state['phase']}"
            out.sim_time = self.sim_time - start_time
            return out
        return self._finish(out, start_time, monitor)

    def plan_place(self, place: tuple[np.ndarray, np.ndarray]) -> tuple | None:
        """Pre-place configuration and line end points for a place pose (or its flip); None if unreachable."""
        pos, quat = place
        for q in (quat, flip_about_approach(quat)):
            d = self.approach_distance(pos, q) + STAGE_BACKOFF
            z = quat_to_matrix(q)[:, 2]
            above = pos + np.array([0.0, 0.0, LIFT])
            pre = above - d * z
            start = self.kin.solve_ik(pre, q, seeds=[HOME_Q], restarts=8)
            if start.q is not None and self.line_ik(pre, above, q, start.q) is not None:
                return start.q, pre, above, pos, q
        return None

    def _place(self, plan: tuple, monitor, state: dict) -> None:
        """Carry to a place pose: pre-place, straight approach above it, lower (release happens after)."""
        q_pre, pre, above, pos, q = plan
        self._move(q_pre, monitor)
        self._line(pre, above, q, monitor)
        state["carry"] = False  # touching down on the surface is the point of placing
        self._line(above, pos, q, monitor)

    def _finish(self, out: StepOutcome, start_time: float, monitor) -> StepOutcome:
        try:
            self.robot.command_gripper(MAX_OPENING)
            self._move(HOME_Q, monitor)
        except Collision as col:
            out.collision, out.reason, out.collision_bodies = True, "collision", col.pairs
            out.detail = f"contact {col} on the way home"
        out.sim_time = self.sim_time - start_time
        return out
