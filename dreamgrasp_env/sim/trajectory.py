"""Joint trajectory timing with ruckig: state-to-state joint moves and exact polylines of IK via-points."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from ruckig import InputParameter, Result, Ruckig, Synchronization, Trajectory

from dreamgrasp_env.sim.panda import ACC_LIMITS, JERK_LIMITS, VEL_LIMITS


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
