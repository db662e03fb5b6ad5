"""The simulated Franka Panda in an env's client (panda-gym's robot): motors, gripper, link names.

Its kinematic model and IK live in `sim/kinematics.py`, trajectory timing in `sim/trajectory.py`.
Poses refer to the `panda_grasptarget` link (between the fingertips), whose z axis is the approach
direction.
"""

from __future__ import annotations

import numpy as np
import pybullet

from dreamgrasp_env.sim.bullet import BodyKind, BulletSim

PANDA_URDF = "franka_panda/panda.urdf"
ARM_JOINTS = list(range(7))
FINGER_JOINTS = [9, 10]
GRASP_LINK = 11
HAND_LINK = 8
FINGER_LINKS = (9, 10)
MAX_OPENING = 0.08
# Arm turned to the right (-y) side, behind the front cameras, out of their view.
HOME_Q = np.array([-1.571, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
# Franka's documented limits; motions use a fraction of them.
VEL_LIMITS = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])
ACC_LIMITS = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])
JERK_LIMITS = np.array([7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0])
TORQUE_LIMITS = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])


class Panda:
    """The simulated robot in a `BulletSim`: fixed base at the origin, motors, gripper; registered as "panda"."""

    def __init__(self, sim: BulletSim) -> None:
        self.client = client = sim.client
        self.body = client.loadURDF(PANDA_URDF, basePosition=[0, 0, 0], useFixedBase=True)
        sim.register("panda", self.body, BodyKind.ROBOT)
        self.link_names = {-1: "base"}
        for j in range(client.getNumJoints(self.body)):
            self.link_names[j] = client.getJointInfo(self.body, j)[12].decode().removeprefix("panda_")
        for j in FINGER_LINKS:
            client.changeDynamics(self.body, j, lateralFriction=1.5, spinningFriction=0.1, frictionAnchor=1)
        self.reset(HOME_Q)

    def reset(self, q7: np.ndarray, width: float = MAX_OPENING) -> None:
        """Teleport (no dynamics) to a configuration; used only at episode start."""
        c = self.client
        for j, v in zip(ARM_JOINTS, q7, strict=True):
            c.resetJointState(self.body, j, float(v))
        for j in FINGER_JOINTS:
            c.resetJointState(self.body, j, width / 2.0)
        self.command_arm(np.asarray(q7), np.zeros(7))
        self.command_gripper(width, force=40.0)

    def joint_positions(self) -> np.ndarray:
        """[9] arm and finger joint positions."""
        states = self.client.getJointStates(self.body, ARM_JOINTS + FINGER_JOINTS)
        return np.array([s[0] for s in states])

    def arm_q(self) -> np.ndarray:
        return self.joint_positions()[:7]

    def command_arm(self, q7: np.ndarray, v7: np.ndarray) -> None:
        self.client.setJointMotorControlArray(
            self.body,
            ARM_JOINTS,
            pybullet.POSITION_CONTROL,
            targetPositions=list(map(float, q7)),
            targetVelocities=list(map(float, v7)),
            forces=list(TORQUE_LIMITS * 2.0),
            positionGains=[0.5] * 7,
            velocityGains=[1.0] * 7,
        )

    def command_gripper(self, width: float, force: float = 40.0) -> None:
        """Drive both fingers toward half `width` each, pushing with at most `force` newtons."""
        target = float(np.clip(width, 0.0, MAX_OPENING)) / 2.0
        self.client.setJointMotorControlArray(
            self.body,
            FINGER_JOINTS,
            pybullet.POSITION_CONTROL,
            targetPositions=[target, target],
            forces=[force, force],
            positionGains=[0.05, 0.05],
        )

    def grasp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        state = self.client.getLinkState(self.body, GRASP_LINK, computeForwardKinematics=True)
        return np.array(state[4]), np.array(state[5])
