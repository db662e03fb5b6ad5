"""Executes the pick-and-place primitive on the simulated Panda and reports what really happened.

Phases: move to pre-grasp, straight approach, close, lift a little, straight retreat along the
reversed approach, carry (to the bin, or to a place pose), release, home. Every few physics steps
the contacts are read; the first contact of the robot with the shelf or with an object it did not
grasp, or of the carried object with anything but the gripper, stops the motion as a collision.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dreamgrasp_env.sim.motion import VIA_SPACING, MotionPlanner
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

LINE_SPEED = 0.15  # m/s along straight lines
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


class PickPlaceExecutor:
    """Owns the motion side of one env: IK on a kinematic copy, ruckig timing, contact monitoring."""

    def __init__(self, client, robot: Panda, kin: PandaKinematics, shelf: Shelf, names: dict[int, str]):
        self.client = client
        self.robot = robot
        self.kin = kin
        self.shelf = shelf
        self.names = names  # body id -> readable name ("shelf/board", "object 2 (mug)")
        self.planner = MotionPlanner(kin, shelf)
        self.dt = client.getPhysicsEngineParameters()["fixedTimeStep"]
        self.sim_time = 0.0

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
        plan = self.planner.plan_grasp(position, quat)
        if plan is None:
            out.reason = "unreachable"
            out.detail = "no IK solution along the straight approach, lift or retreat (pose and its flip tried)"
            return out
        approach, lift, retreat = plan[0]
        place_paths = None
        if place is not None:
            place_plan = self.planner.plan_place(place)
            if place_plan is None:
                out.reason, out.detail = "unreachable", "no IK solution for the place pose and its straight approach"
                return out
            place_paths = place_plan[0]
        shelf_bodies = {b for b, n in self.names.items() if n.startswith("shelf") or n.startswith("side_table")}
        state = {"touched": {}, "grasped": None, "carry": False, "allowed": set(), "phase": "move to pre-grasp"}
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
                        state["touched"].setdefault(other, (link, state["phase"]))  # first touch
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
                late = {b: t for b, t in state["touched"].items() if b != g}
                if late:  # touched on the way in, before the grasp: which link, and when
                    raise Collision([(f"{link} (during {phase})", self.names[b]) for b, (link, phase) in late.items()])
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
                else:  # via home: the free moves stay the ones checked against the shelf
                    self._move(HOME_Q, monitor)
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
