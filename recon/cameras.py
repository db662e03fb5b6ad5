"""Camera helpers shared by the priors, the synthetic scenes and TSDF export: look-at poses and novel-view rigs.

Cameras follow OpenCV (x right, y down, z forward); a viewmat is world-to-camera.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor


@dataclass
class NovelCameras:
    """Cameras for guidance renders: viewmats [V,4,4] (world-to-camera), Ks [V,3,3], size."""

    viewmats: Tensor
    Ks: Tensor
    width: int
    height: int
    elevations: Tensor  # [V] radians
    azimuths: Tensor  # [V] radians


def look_at_viewmat(eye: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """World-to-camera (OpenCV: x right, y down, z forward) of a camera at `eye` looking at `target`."""
    forward = target - eye
    forward = forward / np.linalg.norm(forward)
    up = np.asarray(up, dtype=float)
    if abs(np.dot(forward, up)) > 0.999:
        up = np.array([0.0, 1.0, 0.0])
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    c2w = np.eye(4)
    c2w[:3, 0], c2w[:3, 1], c2w[:3, 2], c2w[:3, 3] = right, down, forward, eye
    return np.linalg.inv(c2w)


def hemisphere_cameras(
    centre: np.ndarray,
    radius: float,
    count: int,
    size: int,
    fov_deg: float,
    rng: np.random.Generator,
    elevation_range_deg: tuple[float, float] = (0.0, 60.0),
) -> NovelCameras:
    """`count` cameras uniform on a hemisphere around `centre`, each looking at it."""
    z_lo, z_hi = (math.sin(math.radians(e)) for e in elevation_range_deg)
    elev = np.arcsin(rng.uniform(z_lo, z_hi, count))
    azim = rng.uniform(-math.pi, math.pi, count)
    f = 0.5 * size / math.tan(math.radians(fov_deg) / 2)
    K = np.array([[f, 0, size / 2], [0, f, size / 2], [0, 0, 1]])
    mats = []
    for e, a in zip(elev, azim, strict=True):
        eye = centre + radius * np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])
        mats.append(look_at_viewmat(eye, centre))
    return NovelCameras(
        torch.tensor(np.stack(mats), dtype=torch.float32),
        torch.tensor(np.stack([K] * count), dtype=torch.float32),
        size,
        size,
        torch.tensor(elev),
        torch.tensor(azim),
    )
