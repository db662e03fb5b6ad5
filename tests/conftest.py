"""Shared fixtures: quiet threads (2 cores), a test-side grasp finder built on ground truth, a tiny recon config."""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
if os.environ.get("PYTEST_XDIST_WORKER_COUNT"):  # `make test` runs one xdist worker per core: a thread each
    _share = (os.cpu_count() or 1) // int(os.environ["PYTEST_XDIST_WORKER_COUNT"])
    os.environ.setdefault("OMP_NUM_THREADS", str(max(1, _share)))

import numpy as np
import pytest

from dreamgrasp_env.utils.transforms import matrix_to_quat, vector_to_pose

# Recon overrides that run a preset end to end in about a second: tests of ids and plumbing, not of quality.
TINY_RECON = {
    "coarse": {"iterations": 4},
    "refine": {"iterations": 0},
    "resolution": 64,
    "model": {"num_gaussians": 1500},
    "export": {"views": 6, "resolution": 32},
}


def grasp_pose(position: np.ndarray, yaw: float, pitch: float) -> np.ndarray:
    """Gripper pose [7]: approach (z) horizontal at `yaw`, pitched down by `pitch`; fingers close horizontally."""
    z = np.array([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), -np.sin(pitch)])
    y = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
    return np.r_[position, matrix_to_quat(np.column_stack([np.cross(y, z), y, z]))]


def find_front_grasp(env, mesh) -> np.ndarray | None:
    """A grasp on a ground-truth mesh that the env's own planner can execute (test helper, not an agent)."""
    lo, hi = mesh.bounds
    c = mesh.bounding_box.centroid
    for frac in (0.45, 0.3, 0.6):
        p = np.array([c[0], c[1], lo[2] + frac * (hi[2] - lo[2])])
        for pitch in (0.0, 15.0, -10.0, 25.0):
            for dyaw in (0.0, 15.0, -15.0, 30.0, -30.0):
                g = grasp_pose(p, np.arctan2(p[1], p[0]) + np.deg2rad(dyaw), np.deg2rad(pitch))
                if env.executor.planner.plan_grasp(vector_to_pose(g), clear=True) is not None:
                    return g
    return None


@pytest.fixture
def one_thread():
    """Small tensors on 2 shared cores: one torch thread avoids OpenMP stalls of seconds per step."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
