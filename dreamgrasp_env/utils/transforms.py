"""Pose conversions: the one place where (position, quaternion xyzw) and 4x4 matrices meet.

Conventions: quaternions are xyzw (PyBullet, SciPy); matrices are 4x4 homogeneous, float64.
A pose is a 4x4 matrix everywhere in the planners and the motion model; the 7-vector
[x, y, z, qx, qy, qz, qw] exists only at the env's action boundary (`pose_to_vector`,
`vector_to_pose`). Cameras follow OpenCV (x right, y down, z forward); OpenGL conversion lives here too.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

# OpenCV camera frame -> OpenGL camera frame (y and z flipped).
CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


def quat_to_matrix(quat_xyzw: np.ndarray) -> np.ndarray:
    """3x3 rotation matrix of a unit quaternion (xyzw)."""
    return Rotation.from_quat(np.asarray(quat_xyzw, dtype=float)).as_matrix()


def matrix_to_quat(rotation: np.ndarray) -> np.ndarray:
    """Quaternion xyzw of a 3x3 rotation matrix, with w >= 0 for a unique answer."""
    q = Rotation.from_matrix(np.asarray(rotation, dtype=float)).as_quat()
    return q if q[3] >= 0 else -q


def rotvec_between(q_from: np.ndarray, q_to: np.ndarray) -> np.ndarray:
    """Rotation vector of q_to * q_from^-1 (xyzw), the shorter way round; plain NumPy (fast in IK loops)."""
    x1, y1, z1, w1 = q_to
    x2, y2, z2, w2 = -q_from[0], -q_from[1], -q_from[2], q_from[3]
    w = w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2
    v = np.array(
        [
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )
    if w < 0:
        w, v = -w, -v
    s = float(np.linalg.norm(v))
    if s < 1e-12:
        return 2.0 * v  # small-angle limit
    return v * (2.0 * np.arctan2(s, w) / s)


def pose_to_matrix(position: np.ndarray, quat_xyzw: np.ndarray) -> np.ndarray:
    """4x4 homogeneous transform from a position and a quaternion (xyzw)."""
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(quat_xyzw)
    T[:3, 3] = np.asarray(position, dtype=float)
    return T


def matrix_to_pose(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(position[3], quaternion xyzw[4]) of a 4x4 homogeneous transform."""
    T = np.asarray(T, dtype=float)
    return T[:3, 3].copy(), matrix_to_quat(T[:3, :3])


def pose_to_vector(T: np.ndarray) -> np.ndarray:
    """The action 7-vector [x, y, z, qx, qy, qz, qw] of a 4x4 pose (quaternion with w >= 0)."""
    p, q = matrix_to_pose(T)
    return np.r_[p, q]


def vector_to_pose(v: np.ndarray) -> np.ndarray:
    """The 4x4 pose of an action 7-vector [x, y, z, qx, qy, qz, qw]; the quaternion is normalised."""
    v = np.asarray(v, dtype=float)
    if v.shape != (7,):
        raise ValueError(f"a pose vector has shape (7,) = position[3] + quaternion xyzw[4], got {v.shape}")
    norm = np.linalg.norm(v[3:])
    if not norm > 0.0:
        raise ValueError(f"a pose vector needs a non-zero quaternion, got {v[3:].tolist()}")
    return pose_to_matrix(v[:3], v[3:] / norm)


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform."""
    T = np.asarray(T, dtype=float)
    inv = np.eye(4)
    inv[:3, :3] = T[:3, :3].T
    inv[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return inv


def yaw_quat(yaw: float) -> np.ndarray:
    """Quaternion xyzw of a rotation by `yaw` radians about world z."""
    return np.array([0.0, 0.0, np.sin(yaw / 2.0), np.cos(yaw / 2.0)])


def look_at_cv(eye: np.ndarray, target: np.ndarray, up: np.ndarray = (0.0, 0.0, 1.0)) -> np.ndarray:
    """cam2world (OpenCV convention) of a camera at `eye` looking at `target`."""
    eye = np.asarray(eye, dtype=float)
    forward = np.asarray(target, dtype=float) - eye
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.asarray(up, dtype=float))
    if np.linalg.norm(right) < 1e-8:
        raise ValueError("look_at_cv: `up` is parallel to the viewing direction")
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = right, down, forward, eye
    return T


def is_rigid(T: np.ndarray, atol: float = 1e-5) -> bool:
    """True when T is a 4x4 proper rigid transform (orthonormal rotation, det +1, last row 0 0 0 1)."""
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return False
    R = T[:3, :3]
    return (
        np.allclose(R.T @ R, np.eye(3), atol=atol)
        and abs(np.linalg.det(R) - 1.0) < atol
        and np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=atol)
    )
