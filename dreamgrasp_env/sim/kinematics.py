"""The Panda's kinematic model: IK with null space, a damped least-squares polish and FK checks, arm clearance.

IK and FK run on a private kinematic copy of the robot (its own DIRECT client), so solving never
disturbs the simulated robot. IK takes its target as (position, quaternion xyzw), the form
PyBullet's solver needs; the motion planner converts its 4x4 poses once, at its entry.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet

from dreamgrasp_env.sim.bullet import BodyKind, BulletSim
from dreamgrasp_env.sim.panda import ARM_JOINTS, FINGER_JOINTS, GRASP_LINK, HAND_LINK, HOME_Q, MAX_OPENING, PANDA_URDF
from dreamgrasp_env.utils.transforms import rotvec_between


@dataclass
class IKResult:
    q: np.ndarray | None  # [7] arm joints, None when no solution
    position_error: float
    angle_error: float
    attempts: int
    touches_obstacle: bool = False  # every solution found comes within the margin of a known obstacle


# Arm links keep this far from the shelf in every planned configuration. At 2 cm the forearm could
# not pass over the board's front edge to reach low objects deep in the compartment (most of their
# approaches failed IK); at 1 cm the oracle's evaluations showed no arm-shelf contact (the env
# reports real contacts, not this margin).
ARM_CLEARANCE = 0.01
_PINV_RCOND = 1e-15 * 7  # numpy's pinv cut-off for a 6x7 matrix (rcond * max(M, N))
# DLS steps stop once this close: a fifth of what `solve_ik` accepts (2 mm, 0.02 rad) and well under the
# arm's tracking error; polishing to 0.1 mm cost three times the iterations for nothing the env can see.
POLISH_POS_TOL = 4e-4
POLISH_ANGLE_TOL = 4e-3
STALL_WINDOW = 8  # DLS iterations


class PandaKinematics:
    """A kinematic-only Panda in its own DIRECT client: IK with restarts and FK, both side-effect free."""

    def __init__(self) -> None:
        self.sim = BulletSim()
        c = self.sim.client
        self.body = c.loadURDF(PANDA_URDF, useFixedBase=True, flags=pybullet.URDF_USE_SELF_COLLISION * 0)
        self.sim.register("panda (kinematic)", self.body, BodyKind.ROBOT)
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
            body = c.createMultiBody(0.0, col, -1, basePosition=list(b.center))
            self.sim.register(f"obstacle {len(self.obstacles)} ({b.name})", body, BodyKind.FIXTURE)
            self.obstacles.append(body)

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
            q, pos_err, ang_err = self._polish(np.asarray(seed, dtype=float), position, quat_xyzw, c)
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

    def _polish(self, q: np.ndarray, position, quat_xyzw, c) -> tuple[np.ndarray, float, float]:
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
        checkpoint = np.inf
        for it in range(self.dls_iterations):
            p, quat = self.fk(q)
            ep = position - p
            er = rotvec_between(quat, q_target)  # rotation taking the current orientation to the target
            err = np.linalg.norm(ep) + 0.1 * np.linalg.norm(er)
            if np.linalg.norm(ep) < POLISH_POS_TOL and np.linalg.norm(er) < POLISH_ANGLE_TOL:
                break
            if it % STALL_WINDOW == 0:  # a seed that does not halve its error in a window is stuck (a limit)
                if err > 0.5 * checkpoint:
                    break
                checkpoint = err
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
