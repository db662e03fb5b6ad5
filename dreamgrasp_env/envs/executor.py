"""Executes the pick-and-place primitive on the simulated Panda and reports what really happened.

Phases: move to pre-grasp, straight approach, close, lift a little, straight retreat along the
reversed approach, carry (to the bin, or to a place pose), release, home. Every few physics steps
a `ContactMonitor` reads the contacts; the first contact of the robot with the shelf or with an
object it did not grasp, or of the carried object with anything but the gripper, stops the motion
as a collision.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dreamgrasp_env.envs.contacts import Collision, Contact, ContactMonitor
from dreamgrasp_env.protocol import StepReason
from dreamgrasp_env.sim.bullet import BulletSim
from dreamgrasp_env.sim.kinematics import PandaKinematics
from dreamgrasp_env.sim.motion import VIA_SPACING, MotionPlanner
from dreamgrasp_env.sim.panda import FINGER_LINKS, HOME_Q, MAX_OPENING, Panda
from dreamgrasp_env.sim.shelf import Shelf
from dreamgrasp_env.sim.trajectory import JointTrajectory, plan_joint_motion, plan_through_waypoints

LINE_SPEED = 0.15  # m/s along straight lines
CHECK_EVERY = 4  # physics steps between contact reads
# Declutter drops objects at home: the arm's home pose hangs the hand over a bin beside the robot, so the
# carry out of the shelf is the reverse of the move in (joint moves near the shelf stay predictable).
BIN_Q = HOME_Q


@dataclass
class StepOutcome:
    """What the primitive did, as data; the env turns it into reward, termination and `info`. `detail` is the
    sentence for people, made from the fields (never parsed back)."""

    reason: StepReason | None = None  # None on a clean run
    grasped: int | None = None  # body id
    collision: bool = False
    collision_bodies: list[tuple[str, str]] = field(default_factory=list)  # readable names (with instance ids)
    contacts: list[Contact] = field(default_factory=list)  # the forbidden contacts: bodies as data, phase of each
    phase: str = ""  # the phase the primitive was in when it stopped ("" when it did not move)
    released_in_bin: bool = False
    sim_time: float = 0.0
    detail: str = ""


class PickPlaceExecutor:
    """Owns the motion side of one env: IK on a kinematic copy, ruckig timing, contact monitoring.

    Body names and kinds come from the simulator's registry.
    """

    def __init__(self, sim: BulletSim, robot: Panda, kin: PandaKinematics, shelf: Shelf):
        self.sim = sim
        self.client = sim.client
        self.robot = robot
        self.kin = kin
        self.shelf = shelf
        self.planner = MotionPlanner(kin, shelf)
        self.dt = self.client.getPhysicsEngineParameters()["fixedTimeStep"]
        self.sim_time = 0.0
        self._segment_time = VIA_SPACING / LINE_SPEED

    # ---------------------------------------------------------------- motion under monitoring
    def _run(self, traj: JointTrajectory, monitor: ContactMonitor) -> None:
        for i in range(1, len(traj.positions)):
            self.robot.command_arm(traj.positions[i], traj.velocities[i])
            self.client.stepSimulation()
            self.sim_time += self.dt
            if i % CHECK_EVERY == 0 or i == len(traj.positions) - 1:
                monitor.check()

    def _line(self, path: np.ndarray, monitor: ContactMonitor) -> None:
        """Follow a straight segment's IK via-points exactly."""
        self._run(plan_through_waypoints(path, self.dt, self._segment_time), monitor)

    def _wait(self, seconds: float, monitor: ContactMonitor) -> None:
        q = self.robot.arm_q()
        steps = int(seconds / self.dt)
        self._run(JointTrajectory(np.repeat(q[None], steps + 1, 0), np.zeros((steps + 1, 7)), self.dt), monitor)

    def _move(self, q_target: np.ndarray, monitor: ContactMonitor) -> None:
        self._run(plan_joint_motion(self.robot.arm_q(), q_target, self.dt), monitor)

    def _finger_contacts(self) -> set[int]:
        """Bodies touched by both fingers."""
        c, r = self.client, self.robot.body
        sets = [{p[2] for p in c.getContactPoints(bodyA=r, linkIndexA=link)} for link in FINGER_LINKS]
        return sets[0] & sets[1]

    # ---------------------------------------------------------------- the primitive
    def execute(
        self, grasp: np.ndarray, object_bodies: set[int], place: np.ndarray | None, bin_q: np.ndarray
    ) -> StepOutcome:
        """Pick at `grasp` (4x4) and carry to the bin (`place` None) or put down at `place` (4x4).

        Every segment is planned first (nothing moves if any is infeasible), then run under contact
        monitoring.
        """
        out = StepOutcome()
        start_time = self.sim_time
        plan = self.planner.plan_grasp(grasp)
        if plan is None:
            out.reason = StepReason.UNREACHABLE
            out.detail = "no IK solution along the straight approach, lift or retreat (pose and its flip tried)"
            return out
        place_paths = None
        if place is not None:
            place_plan = self.planner.plan_place(place)
            if place_plan is None:
                out.reason = StepReason.UNREACHABLE
                out.detail = "no IK solution for the place pose and its straight approach"
                return out
            place_paths = place_plan.paths
        monitor = ContactMonitor(self.sim, self.robot.body, self.robot.link_names, object_bodies)
        try:
            self._pick(plan.paths, object_bodies, monitor, out, plan.via)
            if out.grasped is not None:
                self._carry_and_release(place_paths, bin_q, monitor, out)
            monitor.phase = "return home"
            self._move(HOME_Q, monitor)
        except Collision as col:
            out.collision, out.reason, out.collision_bodies = True, StepReason.COLLISION, col.pairs
            out.contacts = col.contacts
            out.detail = f"contact {col} during {monitor.phase}"
        out.phase = monitor.phase
        out.sim_time = self.sim_time - start_time
        return out

    def _pick(
        self,
        paths: list[np.ndarray],
        object_bodies: set[int],
        monitor: ContactMonitor,
        out: StepOutcome,
        via: list[np.ndarray] | None = None,
    ) -> None:
        """Free move to the stage (through `via` when planned around the shelf), straight approach, close,
        lift, retreat; records what the fingers hold."""
        approach, lift, retreat = paths
        self.robot.command_gripper(MAX_OPENING)
        for q in via or [approach[0]]:
            self._move(q, monitor)
        monitor.phase = "approach"
        self._line(approach, monitor)
        monitor.phase = "close"
        self.robot.command_gripper(0.0, force=40.0)
        self._wait(0.5, monitor)
        held = self._finger_contacts() & object_bodies
        if held:
            out.grasped = min(held)
            monitor.grasp(out.grasped)
        else:
            out.reason, out.detail = StepReason.EMPTY_GRASP, "the fingers closed on nothing"
        monitor.phase = "lift"
        self._line(lift, monitor)
        monitor.allowed = set()
        monitor.phase = "retreat"
        self._line(retreat, monitor)

    def _carry_and_release(
        self, place_paths: list[np.ndarray] | None, bin_q: np.ndarray, monitor: ContactMonitor, out: StepOutcome
    ) -> None:
        """Carry to the bin or down onto the place pose, release, and back out from a place."""
        monitor.phase = "carry"
        if place_paths is None:
            self._move(bin_q, monitor)
        else:  # via home: the free moves stay the ones checked against the shelf
            self._move(HOME_Q, monitor)
            monitor.phase = "carry to the place"
            self._move(place_paths[0][0], monitor)
            monitor.phase = "in to the place"
            self._line(place_paths[0], monitor)
            monitor.phase = "touch down"
            monitor.carry = False  # touching down on the surface is the point of placing
            self._line(place_paths[1], monitor)
        if out.grasped not in self._finger_contacts():
            out.reason, out.detail = StepReason.DROPPED, "the object slipped out of the gripper during the carry"
        monitor.carry = False
        monitor.phase = "release"
        self.robot.command_gripper(MAX_OPENING)
        self._wait(0.4, monitor)
        if place_paths is not None:
            monitor.phase = "back out from the place pose"
            self._line(place_paths[2], monitor)
        out.released_in_bin = place_paths is None
