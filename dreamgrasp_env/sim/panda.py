"""The Franka Panda: IK with null space and FK checks, ruckig joint trajectories, gripper control.

IK and FK run on a private kinematic copy of the robot (its own DIRECT client), so solving never
disturbs the simulated robot. Poses refer to the `panda_grasptarget` link (between the fingertips),
whose z axis is the approach direction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet
from ruckig import InputParameter, Result, Ruckig, Synchronization, Trajectory

from dreamgrasp_env.sim.bullet import BulletSim
from dreamgrasp_env.utils.transforms import rotvec_between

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


@dataclass
class IKResult:
    q: np.ndarray | None  # [7] arm joints, None when no solution
    position_error: float
    angle_error: float
    attempts: int
    touches_obstacle: bool = False  # every solution found comes within the margin of a known obstacle


@dataclass
class JointTrajectory:
    """Joint positions and velocities sampled at a fixed time step (offline ruckig result)."""

    positions: np.ndarray  # [T,7]
    velocities: np.ndarray  # [T,7]
    dt: float

    @property
    def duration(self) -> float:
        return self.dt * max(len(self.positions) - 1, 0)

    def concat(self, other: JointTrajectory) -> JointTrajectory:
        return JointTrajectory(
            np.concatenate([self.positions, other.positions[1:]]),
            np.concatenate([self.velocities, other.velocities[1:]]),
            self.dt,
        )


# Arm links keep this far from the shelf in every planned configuration. At 2 cm the forearm could
# not pass over the board's front edge to reach low objects deep in the compartment (most of their
# approaches failed IK); at 1 cm the oracle's evaluations showed no arm-shelf contact (the env
# reports real contacts, not this margin).
ARM_CLEARANCE = 0.01
_PINV_RCOND = 1e-15 * 7  # numpy's pinv cut-off for a 6x7 matrix (rcond * max(M, N))


class PandaKinematics:
    """A kinematic-only Panda in its own DIRECT client: IK with restarts and FK, both side-effect free."""

    def __init__(self) -> None:
        self.sim = BulletSim()
        c = self.sim.client
        self.body = c.loadURDF(PANDA_URDF, useFixedBase=True, flags=pybullet.URDF_USE_SELF_COLLISION * 0)
        self.movable = [j for j in range(c.getNumJoints(self.body)) if c.getJointInfo(self.body, j)[2] != c.JOINT_FIXED]
        info = [c.getJointInfo(self.body, j) for j in self.movable]
        self.lower = np.array([i[8] for i in info])
        self.upper = np.array([i[9] for i in info])
        self.ranges = self.upper - self.lower
        assert len(self.movable) == 9, "panda.urdf should have 9 movable DoFs (7 arm + 2 fingers)"
        self.obstacles: list[int] = []
        self.dls_iterations = 60
        self._width: float | None = None  # finger opening last set

    def add_box_obstacles(self, boxes) -> None:
        """Static boxes (objects with `center` and `half_extents`) that IK solutions must not touch."""
        c = self.sim.client
        for b in boxes:
            col = c.createCollisionShape(c.GEOM_BOX, halfExtents=list(b.half_extents))
            self.obstacles.append(c.createMultiBody(0.0, col, -1, basePosition=list(b.center)))

    def in_collision(self, q7: np.ndarray, margin: float | None = None, hand_margin: float = 0.002) -> bool:
        """True when the arm at q7 (fingers open) comes within `margin` (default `ARM_CLEARANCE`) of an obstacle.

        The hand and fingers get only `hand_margin`: a grasp near the board is legitimate, and the
        gripper's own clearance is the business of the grasp planner's collision checks.
        """
        margin = ARM_CLEARANCE if margin is None else margin
        self._set(q7)
        c = self.sim.client
        c.performCollisionDetection()
        for o in self.obstacles:
            for p in c.getClosestPoints(self.body, o, margin):
                if p[3] < HAND_LINK or p[8] < hand_margin:
                    return True
        return False

    def _set(self, q7: np.ndarray, width: float = MAX_OPENING) -> None:
        c = self.sim.client
        c.resetJointStatesMultiDof(self.body, ARM_JOINTS, [[float(v)] for v in q7])  # one call, not seven
        if width != self._width:  # the fingers rarely change: skip two resets per FK in the IK loops
            for j in FINGER_JOINTS:
                c.resetJointState(self.body, j, width / 2.0)
            self._width = width

    def fk(self, q7: np.ndarray, link: int = GRASP_LINK) -> tuple[np.ndarray, np.ndarray]:
        """World position and quaternion xyzw of `link` for arm joints q7."""
        self._set(q7)
        state = self.sim.client.getLinkState(self.body, link, computeForwardKinematics=True)
        return np.array(state[4]), np.array(state[5])

    def joint_path_clear(self, q_from: np.ndarray, q_to: np.ndarray, step: float = 0.05) -> bool:
        """True when the straight joint-space path between two configurations keeps clear of obstacles."""
        n = max(int(np.ceil(np.max(np.abs(q_to - q_from)) / step)), 1)
        return not any(self.in_collision(q_from + (q_to - q_from) * i / n) for i in range(n + 1))

    def within_limits(self, q7: np.ndarray, tol: float = 1e-6) -> bool:
        return bool(np.all(q7 >= self.lower[:7] - tol) and np.all(q7 <= self.upper[:7] + tol))

    def solve_ik(
        self,
        position: np.ndarray,
        quat_xyzw: np.ndarray,
        seeds: list[np.ndarray] | None = None,
        rng: np.random.Generator | None = None,
        restarts: int = 8,
        pos_tol: float = 2e-3,
        angle_tol: float = 2e-2,
        avoid_obstacles: bool = True,
    ) -> IKResult:
        """IK for the grasp-target link, checked by FK and joint limits; re-seeds on failure.

        Seeds are tried first (e.g. the previous via-pose's solution), then random restarts drawn
        from `rng` (a fixed generator when none is given, so results are reproducible). With
        `avoid_obstacles`, an arm configuration clear of the registered obstacles is preferred; when
        none is found the touching one is returned, flagged, so a commanded collision still happens.
        """
        c = self.sim.client
        rng = rng if rng is not None else np.random.default_rng(0)
        candidates = [np.asarray(s, dtype=float) for s in (seeds or [])] + [HOME_Q.copy()]
        best = IKResult(None, np.inf, np.inf, 0)
        fallback: IKResult | None = None
        attempts = 0
        while attempts < len(candidates) + restarts:
            seed = candidates[attempts] if attempts < len(candidates) else rng.uniform(self.lower[:7], self.upper[:7])
            attempts += 1
            q, pos_err, ang_err = self._refine(np.asarray(seed, dtype=float), position, quat_xyzw, c)
            if pos_err < pos_tol and ang_err < angle_tol:
                if avoid_obstacles and self.obstacles and self.in_collision(q):
                    # Right pose, maybe the wrong arm configuration: keep it in case every one touches.
                    fallback = fallback or IKResult(q, pos_err, ang_err, attempts, touches_obstacle=True)
                    continue
                return IKResult(q, pos_err, ang_err, attempts)
            if pos_err + 0.1 * ang_err < best.position_error + 0.1 * best.angle_error:
                best = IKResult(None, pos_err, ang_err, attempts)
        if fallback is not None:
            fallback.attempts = attempts
            return fallback
        best.attempts = attempts
        return best

    def _refine(self, q: np.ndarray, position, quat_xyzw, c) -> tuple[np.ndarray, float, float]:
        """PyBullet's null-space IK from q, then damped least squares with joint limits to finish.

        PyBullet's solver often stalls a few centimetres off near joint limits; the DLS steps
        (6-D error, clamped to the limits) close that gap.
        """
        self._set(q)
        sol = c.calculateInverseKinematics(
            self.body,
            GRASP_LINK,
            list(map(float, position)),
            list(map(float, quat_xyzw)),
            lowerLimits=list(self.lower),
            upperLimits=list(self.upper),
            jointRanges=list(self.ranges),
            restPoses=list(np.r_[q, MAX_OPENING / 2, MAX_OPENING / 2]),
            maxNumIterations=100,
            residualThreshold=1e-6,
        )
        q = np.clip(np.array(sol[:7]), self.lower[:7], self.upper[:7])
        lo, hi = self.lower[:7], self.upper[:7]
        mid = (lo + hi) / 2
        position = np.asarray(position, dtype=float)
        q_target = np.asarray(quat_xyzw, dtype=float)
        q_target = q_target / np.linalg.norm(q_target)
        zeros = [0.0] * 9
        for _ in range(self.dls_iterations):
            p, quat = self.fk(q)
            ep = position - p
            er = rotvec_between(quat, q_target)  # rotation taking the current orientation to the target
            if np.linalg.norm(ep) < 1e-4 and np.linalg.norm(er) < 1e-3:
                break
            jl, ja = c.calculateJacobian(self.body, GRASP_LINK, [0.0, 0.0, 0.0], list(q) + [0.04, 0.04], zeros, zeros)
            J = np.vstack([np.array(jl)[:, :7], np.array(ja)[:, :7]])
            # One SVD gives both the damped least-squares step J^T (J J^T + l^2 I)^-1 e and the
            # null-space projector I - pinv(J) J (the same numbers as solve + pinv, at half the cost).
            U, S, Vt = np.linalg.svd(J, full_matrices=False)
            dq = Vt.T @ (S / (S**2 + 0.05**2) * (U.T @ np.r_[ep, er]))
            V_r = Vt[S > S.max() * _PINV_RCOND]
            bias = 0.05 * (mid - q)
            dq += bias - V_r.T @ (V_r @ bias)  # stay away from the limits
            q = np.clip(q + np.clip(dq, -0.3, 0.3), lo, hi)
        p, quat = self.fk(q)
        pos_err = float(np.linalg.norm(p - position))
        return q, pos_err, float(np.linalg.norm(rotvec_between(quat, q_target)))

    def close(self) -> None:
        self.sim.close()


def plan_joint_motion(
    q_from: np.ndarray,
    q_to: np.ndarray,
    dt: float,
    speed: float = 0.4,
    v_from: np.ndarray | None = None,
    v_to: np.ndarray | None = None,
    min_duration: float = 0.0,
) -> JointTrajectory:
    """Time-optimal jerk-limited state-to-state motion with ruckig (offline, no waypoints API)."""
    otg = Ruckig(7)
    inp = InputParameter(7)
    inp.current_position = list(map(float, q_from))
    inp.current_velocity = list(map(float, v_from if v_from is not None else np.zeros(7)))
    inp.current_acceleration = [0.0] * 7
    inp.target_position = list(map(float, q_to))
    inp.target_velocity = list(map(float, v_to if v_to is not None else np.zeros(7)))
    inp.target_acceleration = [0.0] * 7
    inp.max_velocity = list(VEL_LIMITS * speed)
    inp.max_acceleration = list(ACC_LIMITS * speed * 0.5)
    inp.max_jerk = list(JERK_LIMITS * speed * 0.1)
    if min_duration > 0:
        inp.minimum_duration = float(min_duration)
    if v_from is None and v_to is None:
        # Rest to rest: phase synchronisation keeps the path a straight line in joint space, so a
        # collision check of the linear interpolation is a check of the executed path.
        inp.synchronization = Synchronization.Phase
    traj = Trajectory(7)
    result = otg.calculate(inp, traj)
    if result not in (Result.Working, Result.Finished):
        raise RuntimeError(f"ruckig could not time-parametrise the motion: {result}")
    n = max(int(np.ceil(traj.duration / dt)), 1)
    pos, vel = np.empty((n + 1, 7)), np.empty((n + 1, 7))
    for i in range(n + 1):
        p, v, _ = traj.at_time(min(i * dt, traj.duration))
        pos[i], vel[i] = p, v
    return JointTrajectory(pos, vel, dt)


def plan_through_waypoints(
    waypoints: np.ndarray, dt: float, segment_time: float, speed: float = 0.4
) -> JointTrajectory:
    """Follow a polyline of joint waypoints exactly, timed by a 1-DoF ruckig profile on its arc length.

    Dense IK via-points of a straight Cartesian line, joined linearly in joint space, stay on that
    line; the path parameter s(t) is time-optimal and jerk-limited (ruckig, state to state), and no
    joint exceeds its share of the limits. `segment_time` caps the speed at one segment per that time.
    """
    waypoints = np.asarray(waypoints, dtype=float)
    if len(waypoints) < 2:
        return JointTrajectory(waypoints[:1].copy(), np.zeros((1, 7)), dt)
    seg = np.linalg.norm(np.diff(waypoints, axis=0), axis=1)
    s_knots = np.r_[0.0, np.cumsum(seg)]
    length = float(s_knots[-1])
    if length < 1e-9:
        return JointTrajectory(waypoints[:1].copy(), np.zeros((1, 7)), dt)
    # Limits on ds/dt such that every joint stays within its scaled limits on the steepest segment.
    dirs = np.diff(waypoints, axis=0) / np.maximum(seg[:, None], 1e-12)
    worst = np.max(np.abs(dirs), axis=0) + 1e-9
    v_max = min(float(np.min(VEL_LIMITS * speed / worst)), float(np.mean(seg)) / segment_time)
    a_max = float(np.min(ACC_LIMITS * speed * 0.5 / worst))
    j_max = float(np.min(JERK_LIMITS * speed * 0.1 / worst))
    otg, inp, traj = Ruckig(1), InputParameter(1), Trajectory(1)
    inp.current_position, inp.current_velocity, inp.current_acceleration = [0.0], [0.0], [0.0]
    inp.target_position, inp.target_velocity, inp.target_acceleration = [length], [0.0], [0.0]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [v_max], [a_max], [j_max]
    if otg.calculate(inp, traj) not in (Result.Working, Result.Finished):
        raise RuntimeError("ruckig could not time-parametrise the path")
    n = max(int(np.ceil(traj.duration / dt)), 1)
    pos, vel = np.empty((n + 1, 7)), np.empty((n + 1, 7))
    for i in range(n + 1):
        sp, sv, _ = traj.at_time(min(i * dt, traj.duration))
        k = int(np.clip(np.searchsorted(s_knots, sp[0], side="right") - 1, 0, len(seg) - 1))
        u = (sp[0] - s_knots[k]) / max(seg[k], 1e-12)
        pos[i] = waypoints[k] + (waypoints[k + 1] - waypoints[k]) * np.clip(u, 0.0, 1.0)
        vel[i] = dirs[k] * sv[0]
    return JointTrajectory(pos, vel, dt)


class Panda:
    """The simulated robot in an env's client: fixed base at the origin, motors, gripper."""

    def __init__(self, client) -> None:
        self.client = client
        self.body = client.loadURDF(PANDA_URDF, basePosition=[0, 0, 0], useFixedBase=True)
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

    def gripper_width(self) -> float:
        q = self.joint_positions()
        return float(q[7] + q[8])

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
